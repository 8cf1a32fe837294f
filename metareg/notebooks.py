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
    "exercises",
    "check_quotes",
    "at_defaults",
    "load_or_reproduce",
    "noisy_pairs",
    "relative_output",
    "noise_sweep",
    "notebooks",
    "kernel_environment",
    "prepare",
    "build_book",
    "source_digest",
    "stale_copies",
    "main",
    "book_main",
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


def _relative(path: str | os.PathLike) -> str:
    """``path`` relative to the repository root when it lies inside it."""
    try:
        return str(Path(path).resolve().relative_to(repo_root()))
    except ValueError:
        return str(path)


class _RelativeStream:
    """A text stream that writes through to ``stream`` with the repository root cut from paths."""

    def __init__(self, stream, root: str):
        self._stream, self._root = stream, root

    def write(self, text: str) -> int:
        return self._stream.write(text.replace(self._root, ""))

    def __getattr__(self, name):
        return getattr(self._stream, name)


def relative_output() -> None:
    """From now on, paths that the package prints (trained or reused runs, generated data) are
    shown relative to the repository root, so that a chapter's output reads the same on every
    machine. Called once at the top of a chapter; calling it again changes nothing."""
    root = str(repo_root()) + os.sep
    for name in ("stdout", "stderr"):
        stream = getattr(sys, name)
        if not isinstance(stream, _RelativeStream):
            setattr(sys, name, _RelativeStream(stream, root))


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
        print(f"loading {_relative(path)} (recompute=True evaluates again)")
        return json.loads(path.read_text())
    paths = {"data_root": repo_path(data_root), "runs": repo_path(runs), "results": repo_path(results)}
    return reproduce(table, reproduction, **paths, **kwargs)[table]


def noisy_pairs(pairs, kind: str, strength: float, limit: int | None = None, seed: int = 0) -> list[dict]:
    """The first ``limit`` clean pair items of ``pairs`` with one noise of the paper at another strength.

    kind: 'gd' (``strength`` = the Gaussian's std; the paper: 0.05), 'di' (points kept around one
    random point; the paper: 1536) or 'po' (outliers added to each cloud; the paper: 148). Each
    pair's noise is drawn from a generator seeded by (seed, index), the same at every strength, so
    a sweep compares the same pairs with more or less of the same noise.
    """
    import numpy as np
    import torch

    from .data import noise as noise_fns

    apply = {
        "gd": lambda pair, rng: noise_fns.position_drift(pair, rng, std=float(strength)),
        "di": lambda pair, rng: noise_fns.data_incompleteness(pair, rng, keep=int(strength)),
        "po": lambda pair, rng: noise_fns.outliers(pair, rng, count=int(strength)),
    }.get(kind)
    if apply is None:
        raise ValueError(f"noise kind must be 'gd', 'di' or 'po', got {kind!r}.")
    out = []
    for i in range(len(pairs) if limit is None else min(limit, len(pairs))):
        item = pairs[i]
        pair = {k: v.numpy() for k, v in item.items() if k != "label"}
        noisy = apply(pair, np.random.default_rng([seed, i]))
        noisy = {k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in noisy.items()}
        if "label" in item:
            noisy["label"] = item["label"]
        out.append(noisy)
    return out


def noise_sweep(
    models: dict, pairs, config, kind: str, strengths, limit: int | None = None, device: str = "cpu"
) -> dict[str, list[float]]:
    """EPE of every model (name -> MetaRegistration) on :func:`noisy_pairs` at each strength."""
    from .engine.evaluate import evaluate, model_predictor

    epe = {name: [] for name in models}
    for strength in strengths:
        items = noisy_pairs(pairs, kind, strength, limit)
        for name, model in models.items():
            epe[name].append(evaluate(model_predictor(model), items, config, device=device)["epe"])
    return epe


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


def exercises(notebook: str | os.PathLike) -> dict[int, dict | str]:
    """The "Try it" exercises of a notebook (``configs/exercises/<stem>.yaml`` beside it), {} if none.

    Exercise number -> the parameters it changes (a mapping, run over the tiny configuration by
    the tests), or the string ``"cell"`` when it is a short cell of the chapter itself, tagged
    ``exercise-<number>``, which runs with the chapter.
    """
    import yaml

    notebook = Path(notebook)
    path = notebook.parent / "configs" / "exercises" / f"{notebook.stem}.yaml"
    if not path.is_file():
        return {}
    data = yaml.safe_load(path.read_text()) or {}
    bad = {
        k: v for k, v in data.items() if not isinstance(k, int) or not (isinstance(v, dict) or v == "cell")
    }
    if not isinstance(data, dict) or bad:
        raise ValueError(f"{path}: each exercise number must map to parameters or 'cell', got {bad}.")
    return dict(sorted(data.items()))


def check_quotes(quotes: list[tuple[str, str]], at_defaults: bool = True) -> None:
    """Check the numbers a chapter's reading quotes against what the chapter computed or read.

    quotes: (the text as the reading quotes it, the value formatted the same way), e.g.
    ``("1.1133", f"{epe:.4f}")``. The reading describes the defaults, so with ``at_defaults``
    False (a tiny configuration, an exercise) nothing is checked. Raises AssertionError naming
    every quote that no longer holds.
    """
    if not at_defaults:
        return
    stale = [f"{shown} (now {value})" for shown, value in quotes if shown != value]
    assert not stale, "the reading quotes numbers the chapter no longer gives: " + ", ".join(stale)


def at_defaults(
    chapter: str, namespace: dict, ignore: tuple[str, ...] = ("data_root", "runs", "device")
) -> bool:
    """Whether every parameter of a chapter (``notebooks/<chapter>.ipynb``) still holds the default
    written in its ``parameters`` cell, in ``namespace`` (the kernel's ``globals()``): what the
    readings describe. Call it before any cell rewrites a parameter. Parameters in ``ignore``
    (where data and runs live, the device) change no number a reading quotes."""
    nb = json.loads((repo_root() / "notebooks" / f"{chapter}.ipynb").read_text())
    for node in ast.parse(_parameters_source(nb, chapter)).body:
        if isinstance(node, (ast.Assign, ast.AnnAssign)):
            target = node.targets[0] if isinstance(node, ast.Assign) else node.target
            if isinstance(target, ast.Name) and target.id not in ignore:
                if namespace.get(target.id) != ast.literal_eval(node.value):
                    return False
    return True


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


def _title(nb: dict, fallback: str) -> str:
    for cell in nb["cells"]:
        if cell["cell_type"] == "markdown":
            src = "".join(cell["source"]) if isinstance(cell["source"], list) else cell["source"]
            for line in src.splitlines():
                if line.startswith("# "):
                    return line[2:].strip()
    return fallback


def source_digest(notebook: str | os.PathLike | dict) -> str:
    """SHA-256 of what a chapter says and runs: each cell's type, source and tags (not its outputs,
    ids or other metadata), so that stripping or executing a chapter leaves it unchanged."""
    import hashlib

    nb = notebook if isinstance(notebook, dict) else json.loads(Path(notebook).read_text())
    cells = [
        [
            c["cell_type"],
            "".join(c["source"]) if isinstance(c["source"], list) else c["source"],
            c.get("metadata", {}).get("tags", []),
        ]
        for c in nb["cells"]
    ]
    return hashlib.sha256(json.dumps(cells, sort_keys=True).encode()).hexdigest()


def stale_copies(copies: str | os.PathLike, folder: str | os.PathLike | None = None) -> dict[str, str]:
    """Chapters of ``folder`` whose executed copy in ``copies`` is missing or was made from another
    source (:func:`source_digest`): chapter name -> why."""
    stale = {}
    for chapter in notebooks(folder):
        copy = Path(copies) / chapter.name
        if not copy.is_file():
            stale[chapter.name] = "no executed copy"
            continue
        made_from = json.loads(copy.read_text())["metadata"].get("metareg", {}).get("source_digest")
        if made_from != source_digest(chapter):
            stale[chapter.name] = "the chapter changed after its executed copy was made"
    return stale


def build_book(
    out: str | os.PathLike | None = None,
    only: list[str] | None = None,
    folder: str | os.PathLike | None = None,
    timeout: int | None = None,
    mathjax: str | None = None,
    copies: str | os.PathLike | None = None,
) -> dict[str, float]:
    """Execute every chapter at its default parameters and write it as a web page.

    Each chapter runs headless through papermill (its outputs go to ``out/executed/``) and is
    converted by nbconvert's ``lab`` template to ``out/<chapter>.html``, with its pictures embedded
    in the page and its equations typeset by MathJax in the browser; ``out/index.html`` lists the
    chapters. ``mathjax`` replaces nbconvert's MathJax address (a CDN) by another, e.g. a local
    copy for reading offline. With ``copies`` (``notebooks/executed``), each executed chapter is
    also written there, without papermill's metadata and with the :func:`source_digest` of the
    chapter it was made from, for a reader on the repository's web page. Returns the seconds each
    chapter took to execute.
    """
    import nbformat
    from nbconvert import HTMLExporter

    folder = Path(folder) if folder else repo_root() / "notebooks"
    out = Path(out) if out else folder / "build" / "book"
    (out / "executed").mkdir(parents=True, exist_ok=True)
    exporter = HTMLExporter(template_name="lab", **({"mathjax_url": mathjax} if mathjax else {}))
    seconds, pages = {}, []
    chapters = notebooks(folder)  # previous / next links run over every chapter
    for nb_path in notebooks(folder, only):
        k = chapters.index(nb_path)
        t0 = time.perf_counter()
        executed = out / "executed" / nb_path.name
        prepare(nb_path, executed, {}, execute=True, timeout=timeout)
        seconds[nb_path.stem] = time.perf_counter() - t0
        nb = nbformat.read(str(executed), as_version=4)
        nb.metadata.pop("papermill", None)
        for cell in nb.cells:
            cell.metadata.pop("papermill", None)
        if copies is not None:
            Path(copies).mkdir(parents=True, exist_ok=True)
            nb.metadata["metareg"] = {"source_digest": source_digest(nb_path)}
            nbformat.write(nb, str(Path(copies) / nb_path.name))
        title = _title(nb, nb_path.stem)
        links = ['<a href="index.html">contents</a>']
        if k > 0:
            links.insert(0, f'<a href="{chapters[k - 1].stem}.html">previous</a>')
        if k + 1 < len(chapters):
            links.append(f'<a href="{chapters[k + 1].stem}.html">next</a>')
        nav = " | ".join(links)
        nb.cells = [nbformat.v4.new_markdown_cell(nav), *nb.cells, nbformat.v4.new_markdown_cell(nav)]
        body, _ = exporter.from_notebook_node(nb, resources={"metadata": {"name": title}})
        (out / f"{nb_path.stem}.html").write_text(body, encoding="utf-8")
        pages.append((nb_path.stem, title))
        print(
            f"{nb_path.name:<34} {seconds[nb_path.stem]:7.1f} s -> {out / (nb_path.stem + '.html')}",
            flush=True,
        )
    # the contents list every chapter, also those a partial build (``only``) left as they were
    built = dict(pages)
    every = [(p.stem, built.get(p.stem) or _title(json.loads(p.read_text()), p.stem)) for p in chapters]
    items = "\n".join(f'<li><a href="{stem}.html">{html_escape(title)}</a></li>' for stem, title in every)
    (out / "index.html").write_text(
        "<!DOCTYPE html>\n<html><head><meta charset='utf-8'><title>metareg: the tutorial</title></head>\n"
        "<body style='font-family: sans-serif; max-width: 50em; margin: 2em auto'>\n"
        "<h1>metareg: the tutorial</h1>\n<p>The chapters of <i>3D Meta-Registration</i>, executed at "
        "their default parameters.</p>\n<ol start='0'>\n" + items + "\n</ol>\n</body></html>\n",
        encoding="utf-8",
    )
    return seconds


def html_escape(text: str) -> str:
    import html

    return html.escape(text)


def book_main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python notebooks/build_book.py",
        description="Execute every chapter at its default parameters and write the book as HTML.",
    )
    parser.add_argument("only", nargs="*", help="chapter name prefixes (e.g. 00 05); default: all")
    parser.add_argument("--out", default=None, help="output folder (default: notebooks/build/book)")
    parser.add_argument("--timeout", type=int, default=None, help="per-cell timeout in seconds")
    parser.add_argument(
        "--mathjax", default=None, help="MathJax address for the pages (default: nbconvert's CDN)"
    )
    parser.add_argument(
        "--copies",
        action="store_true",
        help="also write each executed chapter to notebooks/executed/ (committed, for the web page)",
    )
    args = parser.parse_args(argv)
    if not notebooks(None, args.only):
        print(f"no chapters matching {args.only}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    try:
        copies = repo_root() / "notebooks" / "executed" if args.copies else None
        seconds = build_book(args.out, args.only, timeout=args.timeout, mathjax=args.mathjax, copies=copies)
    except Exception as err:  # papermill's error names the failing cell; the page is not written
        print(f"error: {type(err).__name__}: {str(err).strip().splitlines()[-1][:300]}", file=sys.stderr)
        return 1
    print(f"{len(seconds)} chapters in {time.perf_counter() - t0:.0f} s")
    return 0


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
