"""Provenance: what a result file or a checkpoint records about the run that made it.

Every results file that a command of the project writes (``reproduce``, ``evaluate --json``,
``bench``, the benchmark drivers) and every training checkpoint carries :func:`provenance`: the
commit the run started from and whether the tree was clean, the date, the CPU, torch and Python,
the command line, and where a configuration is involved its preset, its pairing and a digest of
it. The one line a Markdown result carries is :func:`provenance_line`, the same everywhere:

    Provenance: 2026-12-22, AMD EPYC (2 cores), commit 5026897, torch 2.13.0+cpu, `python -m metareg ...`

One rule for the commit: it is the one checked out when the command started. A run whose tree had
uncommitted changes says so ("commit 5026897 with uncommitted changes"), since no commit then holds
the code that ran.
"""

from __future__ import annotations

import datetime
import hashlib
import json
import os
import platform
import shlex
import subprocess
import sys
from pathlib import Path

__all__ = [
    "provenance",
    "provenance_line",
    "config_digest",
    "shown_command",
    "shown_path",
    "shown_arg",
    "cpu_name",
    "git_state",
]

#: The repository holding the package (results name files inside it relative to it).
REPOSITORY = Path(__file__).resolve().parents[2]


def cpu_name() -> str:
    """The CPU's model name ('AMD EPYC', 'Intel(R) Xeon(R) ...'), or the architecture if unknown."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def git_state(root: str | os.PathLike = REPOSITORY) -> tuple[str | None, bool | None]:
    """(short commit, tree clean?) of the git checkout at ``root``; (None, None) outside one.

    Clean means no tracked file differs from the commit; untracked files (run folders, data)
    are not code that ran, so they do not count.
    """

    def git(*args: str) -> str:
        return subprocess.run(
            ["git", "-C", str(root), *args], capture_output=True, text=True, check=True, timeout=30
        ).stdout.strip()

    try:
        commit = git("rev-parse", "--short=7", "HEAD")
        dirty = git("status", "--porcelain", "--untracked-files=no")
    except (OSError, subprocess.SubprocessError):
        return None, None
    return commit, not dirty


def shown_path(path: str | os.PathLike) -> str:
    """``path`` as a results file records it: relative to the repository root where it lies
    inside the repository (a shipped model, say), so that a committed table names no folder of
    one machine; as given otherwise."""
    try:
        return str(Path(path).resolve().relative_to(REPOSITORY))
    except ValueError:
        return str(path)


def shown_arg(arg: str) -> str:
    """An argument as a results file shows it: a path inside the repository relative to its root
    (:func:`shown_path`); an absolute path elsewhere by its last part only (a folder of one machine
    means nothing to a reader), e.g. '.../runs'."""
    if not arg.startswith(os.sep):
        return arg
    shown = shown_path(arg)
    if shown != arg or not Path(arg).name:
        return shown
    return f".../{Path(arg).name}"


def shown_command(argv: list[str] | None = None) -> str:
    """The command line of this process as a reader would type it from the repository root:
    ``python -m metareg ...`` for the package's entry point, ``python <script> ...`` otherwise."""
    argv = list(sys.argv if argv is None else argv)
    if not argv:
        return "python"
    first = Path(argv[0])
    if first.name == "__main__.py" and first.parent.name == "metareg":
        head = ["python", "-m", "metareg"]
    elif first.name in ("pytest", "__main__.py") or "pytest" in first.name:
        head = ["python", "-m", "pytest"]
    else:
        head = ["python", shown_arg(argv[0])]
    return " ".join(shlex.quote(a) for a in [*head, *(shown_arg(a) for a in argv[1:])])


#: Configuration fields added after digests were first recorded, with the value that leaves the
#: model as it was before them. At that value a field is left out of the digest, so that the
#: digests already written into result files and model cards still name their configurations.
LATER_FIELDS = {("meta", "norm"): "batch", ("meta", "theta2_warmup"): 0}


def config_digest(config) -> str:
    """First 12 hex digits of the SHA-256 of a configuration's canonical JSON (a :class:`Config`
    or its dict): equal digests mean equal configurations."""
    d = config.to_dict() if hasattr(config, "to_dict") else config
    d = {k: dict(v) if isinstance(v, dict) else v for k, v in d.items()}
    for (section, name), neutral in LATER_FIELDS.items():
        if section in d and d[section].get(name, neutral) == neutral:
            d[section].pop(name, None)
    text = json.dumps(d, sort_keys=True, separators=(",", ":"), default=list)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def provenance(config=None, command: str | None = None, **fields) -> dict:
    """What a result records about the run that made it (plain data, for JSON and checkpoints).

    Args:
        config: the run's :class:`metareg.core.config.Config` (or its dict), if one is involved:
            adds its preset, its training pairing and :func:`config_digest`.
        command: the command line (default: this process's, see :func:`shown_command`).
        fields: more entries (the reproduction preset, the dataset, ...), stored as given.
    """
    import torch

    commit, clean = git_state()
    out = {
        "commit": commit,
        "tree_clean": clean,
        "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d"),
        "time_utc": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "cpu": cpu_name(),
        "cores": os.cpu_count(),
        "threads": torch.get_num_threads(),
        "torch": str(torch.__version__),  # a str subclass, which weights-only loading refuses
        "python": platform.python_version(),
        "command": command if command is not None else shown_command(),
    }
    if config is not None:
        d = config.to_dict() if hasattr(config, "to_dict") else config
        out["preset"] = d.get("preset")
        out["pairing"] = d.get("train", {}).get("pairing", "one_to_one")
        out["config_digest"] = config_digest(d)
    out.update(fields)
    return out


def provenance_line(p: dict) -> str:
    """The one provenance line of a Markdown result, from a :func:`provenance` dict."""
    if p.get("commit") is None:
        commit = "no git checkout"
    else:
        commit = f"commit {p['commit']}" + ("" if p.get("tree_clean") else " with uncommitted changes")
    cores = f" ({p['cores']} cores)" if p.get("cores") else ""
    return f"Provenance: {p['date']}, {p['cpu']}{cores}, {commit}, torch {p['torch']}, `{p['command']}`"
