"""Every command the READMEs print parses: a renamed flag or subcommand cannot break one silently.

The commands are read from the fenced code blocks and inline code of README.md, notebooks/README.md
and every results/**/README.md: ``python -m metareg ...`` goes through the package's own parser,
``python <script>.py ...`` through the script's, stopped right after parsing (nothing runs). Lines
that show a pattern rather than a command (``...``, ``{a,b}``, ``[--flag]``, ``<files>``, ``$var``)
are left out.
"""

import argparse
import contextlib
import importlib.util
import re
import shlex
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", ROOT / "notebooks" / "README.md", *sorted((ROOT / "results").rglob("README.md"))]
PATTERN = re.compile(r"(\.\.\.|[{}\[\]<>$|]|\bN\b|tableN|--preset P\b)")


def _commands(path: Path) -> list[str]:
    text = path.read_text()
    found = []
    for block in re.findall(r"```(?:bash|sh)?\n(.*?)```", text, re.S):
        joined = re.sub(r"\\\n\s*", " ", block)
        for line in joined.splitlines():
            line = line.split("  #")[0].split(" # ")[0].strip()
            for part in re.split(r"\s*(?:&&|;)\s*", line):
                if part.startswith("python ") and not part.startswith("python3 -m venv"):
                    found.append(part)
    for code in re.findall(r"`(python [^`]+)`", re.sub(r"```.*?```", "", text, flags=re.S)):
        found.append(" ".join(code.replace("\\", " ").split()))
    return [c for c in found if not PATTERN.search(c)]


CASES = sorted({(str(p.relative_to(ROOT)), c) for p in DOCS for c in _commands(p)})


class _Parsed(Exception):
    pass


@contextlib.contextmanager
def _stop_after_parsing():
    """ArgumentParser.parse_args (and parse_intermixed_args) parse as usual, then stop the
    program (nothing runs)."""
    originals = {n: getattr(argparse.ArgumentParser, n) for n in ("parse_args", "parse_intermixed_args")}

    def stopping(original):
        def parse(self, args=None, namespace=None):
            original(self, args, namespace)
            raise _Parsed

        return parse

    for name, original in originals.items():
        setattr(argparse.ArgumentParser, name, stopping(original))
    try:
        yield
    finally:
        for name, original in originals.items():
            setattr(argparse.ArgumentParser, name, original)


def test_the_documents_print_commands():
    # a change of format that hid every command from this test would pass it vacuously
    assert len(CASES) > 40
    assert any("reproduce table2 --preset long" in c for _, c in CASES)
    assert any(c.startswith("python benchmarks/registration.py") for _, c in CASES)


@pytest.mark.parametrize(("doc", "command"), CASES, ids=[f"{d}: {c[:70]}" for d, c in CASES])
def test_a_documented_command_parses(doc, command, monkeypatch):
    words = shlex.split(command)
    assert words[0] == "python", command
    if words[1:3] == ["-m", "pytest"]:
        pytest.skip("pytest's own command line")
    if words[1:3] == ["-m", "metareg"]:
        from metareg.cli import build_parser

        try:
            build_parser().parse_args(words[3:])
        except SystemExit as err:
            pytest.fail(f"{doc}: `{command}` does not parse (exit {err.code})")
        return
    script = ROOT / words[1]
    assert script.is_file(), f"{doc}: `{command}` names {words[1]}, which does not exist"
    if words[2:3] == ["--check"] or script.parent.name in ("examples", "notebooks"):
        pytest.skip("a helper script without an argparse main")
    spec = importlib.util.spec_from_file_location(f"documented_{script.stem}", script)
    module = importlib.util.module_from_spec(spec)
    monkeypatch.setattr(sys, "argv", [str(script), *words[2:]])
    monkeypatch.syspath_prepend(str(script.parent))
    spec.loader.exec_module(module)
    main = getattr(module, "main", None)
    assert main is not None, f"{script.name} has no main()"
    with _stop_after_parsing():
        try:
            main()
        except _Parsed:
            return
        except SystemExit as err:
            pytest.fail(f"{doc}: `{command}` does not parse (exit {err.code})")
    pytest.fail(f"{script.name}'s main() returned without parsing its arguments")
