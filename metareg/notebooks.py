"""Run the tutorial notebooks headless, and the helpers they share for paths and parameters.

    python notebooks/run_all.py                  # every notebook, tiny configs -> notebooks/build/
    python notebooks/run_all.py --prepare-only   # inject the tiny parameters, do not execute
    python notebooks/run_all.py --full 05        # one notebook with its real (default) parameters

Every notebook in ``notebooks/`` named ``NN_*.ipynb`` has a cell tagged ``parameters`` (papermill's
convention) that holds every knob, with the real experiment as its defaults. The tiny
configuration ``notebooks/configs/tiny/<notebook stem>.yaml`` overrides some of them so that the
notebook runs in about a minute on two CPU cores. A configuration key that the notebook's
parameters cell does not assign is an error (papermill would only warn and run the defaults).

Paths in the parameters are relative to the repository root (:func:`repo_path`), so a notebook
finds the same ``data/`` and ``runs/`` whether jupyter, papermill or nbval started its kernel, and
in whichever folder.
"""

from __future__ import annotations

import argparse
import ast
import json
import os
import sys
import time
from pathlib import Path

__all__ = [
    "repo_root",
    "repo_path",
    "parameter_names",
    "tiny_parameters",
    "check_parameters",
    "load_or_reproduce",
    "notebooks",
    "kernel_environment",
    "prepare",
    "main",
]

HEADLESS_ENV = {
    "PYVISTA_OFF_SCREEN": "true",
    "PYVISTA_JUPYTER_BACKEND": "static",
    "VTK_DEFAULT_OPENGL_WINDOW": "vtkEGLRenderWindow",
}


def repo_root(start: str | os.PathLike | None = None) -> Path:
    """The nearest folder at or above ``start`` (default: the working directory) that holds
    ``pyproject.toml`` and ``metareg/``; the working directory itself when there is none (an
    installed package used outside the repository)."""
    here = Path(start or os.getcwd()).resolve()
    for folder in (here, *here.parents):
        if (folder / "pyproject.toml").is_file() and (folder / "metareg").is_dir():
            return folder
    return here


def repo_path(path: str | os.PathLike) -> Path:
    """``path`` itself when absolute, else relative to :func:`repo_root`."""
    path = Path(path).expanduser()
    return path if path.is_absolute() else repo_root() / path


def load_or_reproduce(
    table: str,
    reproduction: str = "quick",
    data_root: str | os.PathLike = "data",
    runs: str | os.PathLike = "runs",
    results: str | os.PathLike = "results",
    recompute: bool = False,
    **kwargs,
) -> dict:
    """One table of :func:`metareg.reproduce.reproduce`: read from ``results/<reproduction>/<table>.json``
    when it exists (and not ``recompute``), else reproduced, which reuses or trains the runs it needs.
    Paths are relative to the repository root; ``kwargs`` go to :func:`~metareg.reproduce.reproduce`
    (``device``, ``progress``)."""
    from .reproduce import reproduce

    path = repo_path(results) / reproduction / f"{table}.json"
    if path.is_file() and not recompute:
        print(f"loading {path} (recompute=True evaluates again)")
        return json.loads(path.read_text())
    paths = {"data_root": repo_path(data_root), "runs": repo_path(runs), "results": repo_path(results)}
    return reproduce(table, reproduction, **paths, **kwargs)[table]


# ------------------------------------------------------------------ parameters
def _parameters_source(nb: dict, where: str) -> str:
    cells = [c for c in nb["cells"] if "parameters" in c.get("metadata", {}).get("tags", [])]
    if len(cells) != 1:
        raise ValueError(f"{where} must have exactly one cell tagged 'parameters', found {len(cells)}.")
    src = cells[0]["source"]
    return "".join(src) if isinstance(src, list) else src


def parameter_names(notebook: str | os.PathLike | dict) -> list[str]:
    """Names assigned at the top level of a notebook's ``parameters`` cell, in order."""
    nb = notebook if isinstance(notebook, dict) else json.loads(Path(notebook).read_text())
    tree = ast.parse(_parameters_source(nb, str(notebook) if not isinstance(notebook, dict) else "notebook"))
    names: list[str] = []
    for node in tree.body:
        targets = []
        if isinstance(node, ast.Assign):
            targets = node.targets
        elif isinstance(node, ast.AnnAssign):
            targets = [node.target]
        for t in targets:
            for n in ast.walk(t):
                if isinstance(n, ast.Name) and n.id not in names:
                    names.append(n.id)
    return names


def tiny_parameters(notebook: str | os.PathLike) -> dict:
    """The tiny configuration of a notebook (``configs/tiny/<stem>.yaml`` beside it), {} if none."""
    import yaml

    notebook = Path(notebook)
    path = notebook.parent / "configs" / "tiny" / f"{notebook.stem}.yaml"
    if not path.is_file():
        return {}
    data = yaml.safe_load(path.read_text()) or {}
    if not isinstance(data, dict):
        raise ValueError(f"{path} must be a mapping of parameter names to values.")
    return data


def check_parameters(notebook: str | os.PathLike, parameters: dict) -> None:
    """Raise ValueError naming every key of ``parameters`` the notebook does not define."""
    known = parameter_names(notebook)
    unknown = [k for k in parameters if k not in known]
    if unknown:
        raise ValueError(
            f"{Path(notebook).name}: parameter(s) {', '.join(unknown)} are not defined in its "
            f"'parameters' cell (defined: {', '.join(known)})."
        )


def notebooks(folder: str | os.PathLike | None = None, only: list[str] | None = None) -> list[Path]:
    """The chapter notebooks ``NN_*.ipynb`` of ``folder`` (default: ``<repo>/notebooks``), in order;
    ``only`` keeps those whose name starts with one of its entries (e.g. '05' or '05_unseen')."""
    folder = Path(folder) if folder else repo_root() / "notebooks"
    found = sorted(p for p in folder.glob("[0-9][0-9]_*.ipynb"))
    if only:
        found = [p for p in found if any(p.name.startswith(o) for o in only)]
    return found


def kernel_environment(root: str | os.PathLike | None = None) -> dict:
    """os.environ for a headless kernel: off-screen pyvista, and ``root`` first on PYTHONPATH so
    that the kernel imports this checkout's metareg (not another installed copy)."""
    env = dict(os.environ)
    for k, v in HEADLESS_ENV.items():
        env.setdefault(k, v)
    root = str(Path(root or repo_root()).resolve())
    parts = [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p and p != root]
    env["PYTHONPATH"] = os.pathsep.join([root, *parts])
    return env


def prepare(notebook: Path, out: Path, parameters: dict, execute: bool, timeout: int | None = None) -> None:
    """Inject ``parameters`` with papermill into ``out`` (and run it when ``execute``)."""
    import papermill

    check_parameters(notebook, parameters)
    out.parent.mkdir(parents=True, exist_ok=True)
    os.environ.update(kernel_environment(repo_root(notebook.parent)))  # the kernel inherits it
    papermill.execute_notebook(
        str(notebook),
        str(out),
        parameters=parameters,
        prepare_only=not execute,
        kernel_name="python3",
        cwd=str(notebook.parent),
        progress_bar=False,
        execution_timeout=timeout,
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python notebooks/run_all.py",
        description="Run every tutorial notebook headless through papermill into notebooks/build/.",
    )
    parser.add_argument("only", nargs="*", help="notebook name prefixes (e.g. 00 05); default: all")
    parser.add_argument("--prepare-only", action="store_true", help="inject parameters, do not execute")
    parser.add_argument("--full", action="store_true", help="the real experiments (default parameters)")
    parser.add_argument("--out", default=None, help="output folder (default: notebooks/build)")
    parser.add_argument("--timeout", type=int, default=None, help="per-cell timeout in seconds")
    parser.add_argument("--folder", default=None, help="folder of the notebooks (default: <repo>/notebooks)")
    args = parser.parse_args(argv)

    folder = Path(args.folder) if args.folder else repo_root(Path(__file__).parent) / "notebooks"
    out = Path(args.out) if args.out else folder / "build"
    todo = notebooks(folder, args.only)
    if not todo:
        print(f"no notebooks matching {args.only or 'NN_*.ipynb'} in {folder}", file=sys.stderr)
        return 2
    plans = []
    for nb in todo:  # check every configuration before running anything
        params = {} if args.full else tiny_parameters(nb)
        try:
            check_parameters(nb, params)
        except ValueError as err:
            print(f"error: {err}", file=sys.stderr)
            return 2
        plans.append((nb, params))
    failed = []
    for nb, params in plans:
        t0 = time.perf_counter()
        target = out / nb.name
        try:
            prepare(nb, target, params, execute=not args.prepare_only, timeout=args.timeout)
            status = "prepared" if args.prepare_only else "ok"
        except Exception as err:  # papermill raises PapermillExecutionError; keep going, report at the end
            failed.append(nb.name)
            status = f"FAILED ({type(err).__name__}: {str(err).strip().splitlines()[-1][:200]})"
        print(f"{nb.name:<34} {status:<10} {time.perf_counter() - t0:6.1f} s -> {target}", flush=True)
    if failed:
        print(f"{len(failed)} notebook(s) failed: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
