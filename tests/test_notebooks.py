"""The tutorial notebooks: parameters, stripped outputs, and a run of each under nbval.

Each notebook is prepared into notebooks/build/ with its tiny configuration (papermill
``prepare_only``: parameters injected, nothing executed) and then executed by nbval in a pytest
subprocess with ``--nbval-lax``: any error fails, and the golden cells (tagged
``nbval-check-output``, committed with their outputs) must reproduce their outputs exactly.
"""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from metareg.notebooks import (
    at_defaults,
    check_parameters,
    check_quotes,
    exercises,
    kernel_environment,
    main,
    notebooks,
    parameter_names,
    prepare,
    source_digest,
    stale_copies,
    tiny_parameters,
)

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = notebooks(ROOT / "notebooks")
BUILD = ROOT / "notebooks" / "build"
EXERCISES = [
    (notebook, number, change)
    for notebook in NOTEBOOKS
    for number, change in exercises(notebook).items()
    if isinstance(change, dict)
]


def test_ten_chapters():
    assert [p.name[:2] for p in NOTEBOOKS] == [f"{i:02d}" for i in range(10)]


@pytest.mark.parametrize("notebook", NOTEBOOKS, ids=lambda p: p.stem)
def test_tiny_config_defines_only_known_parameters(notebook):
    params = tiny_parameters(notebook)
    assert params, f"{notebook.name} has no tiny configuration"
    check_parameters(notebook, params)


@pytest.mark.parametrize("notebook", NOTEBOOKS, ids=lambda p: p.stem)
def test_committed_stripped_with_golden_cells_only(notebook):
    nb = json.loads(notebook.read_text())
    assert nb["metadata"]["kernelspec"]["name"] == "python3"
    for cell in nb["cells"]:
        if cell["cell_type"] != "code":
            continue
        tags = cell["metadata"].get("tags", [])
        if "keep_output" in tags:
            assert "nbval-check-output" in tags and cell["outputs"], "a golden cell needs its output"
        else:
            assert not cell["outputs"], f"{notebook.name}: outputs committed in a non-golden cell"


def _try_it(nb: dict) -> str:
    """The markdown of a chapter's "Try it" section (the rest of its cell)."""
    for cell in nb["cells"]:
        if cell["cell_type"] == "markdown" and "## Try it" in "".join(cell["source"]):
            return "".join(cell["source"]).split("## Try it", 1)[1]
    return ""


@pytest.mark.parametrize("notebook", [p for p in NOTEBOOKS if exercises(p)], ids=lambda p: p.stem)
def test_every_exercise_is_a_parameter_change_or_a_cell(notebook):
    """Each numbered "Try it" item is listed in configs/exercises/<chapter>.yaml, as parameters the
    chapter defines or as a cell of the chapter tagged exercise-<number>."""
    nb = json.loads(notebook.read_text())
    numbered = [int(line.split(".")[0]) for line in _try_it(nb).splitlines() if line[:1].isdigit()]
    listed = exercises(notebook)
    assert numbered == list(listed), (
        f"{notebook.name}: Try it has {numbered}, the exercises file {list(listed)}"
    )
    tags = {t for c in nb["cells"] for t in c["metadata"].get("tags", [])}
    for number, change in listed.items():
        if change == "cell":
            assert f"exercise-{number}" in tags, f"{notebook.name}: no cell tagged exercise-{number}"
        else:
            check_parameters(notebook, change)


def test_at_defaults_compares_with_the_parameters_cell(tmp_path, monkeypatch):
    import nbformat

    nb = nbformat.v4.new_notebook()
    nb.cells = [
        nbformat.v4.new_code_cell(
            "a = 1  # one\nb = [2, 3]\ndata_root = 'data'", metadata={"tags": ["parameters"]}
        )
    ]
    (tmp_path / "notebooks").mkdir()
    (tmp_path / "metareg").mkdir()
    (tmp_path / "pyproject.toml").write_text("")
    nbformat.write(nb, str(tmp_path / "notebooks" / "99_x.ipynb"))
    monkeypatch.chdir(tmp_path)
    assert at_defaults("99_x", {"a": 1, "b": [2, 3], "data_root": "elsewhere"})
    assert not at_defaults("99_x", {"a": 1, "b": [2, 4], "data_root": "data"})


def test_check_quotes_names_every_stale_number():
    check_quotes([("1.23", "1.23")])
    check_quotes([("1.23", "9.99")], at_defaults=False)
    with pytest.raises(AssertionError, match=r"1.23 \(now 1.24\), 5% \(now 6%\)"):
        check_quotes([("1.23", "1.24"), ("0.5", "0.5"), ("5%", "6%")])


def test_executed_copies_are_fresh():
    """Each chapter's executed copy in notebooks/executed/ was made from the chapter's current
    source; `python notebooks/build_book.py 05 --copies` remakes one, `--copies` alone all."""
    stale = stale_copies(ROOT / "notebooks" / "executed", ROOT / "notebooks")
    changed = {k: v for k, v in stale.items() if v != "no executed copy"}
    assert not changed, "stale executed copies: " + "; ".join(f"{k}: {v}" for k, v in changed.items())
    assert len(stale) < len(NOTEBOOKS), "no executed copy at all"


def test_source_digest_ignores_outputs_and_ids_not_sources(tmp_path):
    nb = json.loads(NOTEBOOKS[0].read_text())
    digest = source_digest(nb)
    executed = json.loads(json.dumps(nb))
    for k, cell in enumerate(executed["cells"]):
        cell["id"] = f"x{k}"
        if cell["cell_type"] == "code":
            cell["outputs"] = [{"output_type": "stream", "name": "stdout", "text": ["1\n"]}]
            cell["execution_count"] = k
    assert source_digest(executed) == digest
    executed["cells"][-1]["source"] = ["changed"]
    assert source_digest(executed) != digest
    (tmp_path / "copies").mkdir()
    (tmp_path / NOTEBOOKS[0].name).write_text(json.dumps(nb))
    assert stale_copies(tmp_path / "copies", tmp_path) == {NOTEBOOKS[0].name: "no executed copy"}
    nb["metadata"]["metareg"] = {"source_digest": digest}
    (tmp_path / "copies" / NOTEBOOKS[0].name).write_text(json.dumps(nb))
    assert stale_copies(tmp_path / "copies", tmp_path) == {}


def test_unknown_parameter_is_refused(tmp_path, capsys):
    notebook = NOTEBOOKS[0]
    (tmp_path / "configs" / "tiny").mkdir(parents=True)
    (tmp_path / notebook.name).write_text(notebook.read_text())
    (tmp_path / "configs" / "tiny" / f"{notebook.stem}.yaml").write_text("no_such_knob: 1\n")
    with pytest.raises(ValueError, match="no_such_knob"):
        check_parameters(tmp_path / notebook.name, {"no_such_knob": 1})
    assert main(["--prepare-only", "--folder", str(tmp_path), "--out", str(tmp_path / "build")]) == 2
    assert "no_such_knob" in capsys.readouterr().err
    assert not (tmp_path / "build").exists()


def test_parameter_names_reads_assignments():
    nb = {
        "cells": [
            {
                "cell_type": "code",
                "metadata": {"tags": ["parameters"]},
                "source": "a = 1  # one\nb: int = 2\nc, d = 3, 4\nprint(a)\n",
            }
        ]
    }
    assert parameter_names(nb) == ["a", "b", "c", "d"]


@pytest.mark.notebooks
@pytest.mark.parametrize("notebook", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_runs_under_nbval(notebook):
    out = BUILD / notebook.name
    prepare(notebook, out, tiny_parameters(notebook), execute=False)
    cmd = [
        sys.executable,
        "-m",
        "pytest",
        "-q",
        "-p",
        "no:cacheprovider",
        "--nbval-lax",
        "--nbval-current-env",
        "--nbval-cell-timeout=600",
        str(out),
    ]
    run = subprocess.run(
        cmd, cwd=ROOT, env=kernel_environment(ROOT), capture_output=True, text=True, timeout=1200
    )
    assert run.returncode == 0, (
        f"{notebook.name} failed under nbval:\n{run.stdout[-6000:]}\n{run.stderr[-2000:]}"
    )


@pytest.mark.notebooks
@pytest.mark.parametrize(
    "notebook, number, change", EXERCISES, ids=[f"{p.stem}-try{k}" for p, k, _ in EXERCISES]
)
def test_exercise_runs(notebook, number, change):
    """A "Try it" parameter change, over the chapter's tiny configuration, runs without an error."""
    out = BUILD / "exercises" / f"{notebook.stem}_try{number}.ipynb"
    # a cell's limit as nbval's for whole chapters: an exercise may train a few hundred tiny steps
    prepare(notebook, out, {**tiny_parameters(notebook), **change}, execute=True, timeout=1200)


def _pair(n: int = 64, seed: int = 0) -> dict:
    import torch

    g = torch.Generator().manual_seed(seed)
    source = torch.rand(n, 3, generator=g) * 2 - 1
    return {
        "source": source,
        "target": source + 0.1,
        "flow": torch.full((n, 3), 0.1),
        "mask": torch.ones(n, dtype=torch.bool),
        "label": torch.tensor(3),
    }


def test_noisy_pairs_follow_the_strength():
    from metareg.notebooks import noisy_pairs

    pairs = [_pair(64, i) for i in range(3)]
    clean = noisy_pairs(pairs, "gd", 0.0)
    assert all(torch_equal(c["source"], p["source"]) for c, p in zip(clean, pairs))
    drift = noisy_pairs(pairs, "gd", 0.5, limit=2)
    assert len(drift) == 2 and 0.3 < float((drift[0]["source"] - pairs[0]["source"]).std()) < 0.7
    assert [len(p["source"]) for p in noisy_pairs(pairs, "di", 40)] == [40, 40, 40]
    po = noisy_pairs(pairs, "po", 10)
    assert len(po[0]["source"]) == 74 and int((~po[0]["mask"]).sum()) == 10
    assert int(po[0]["label"]) == 3
    # the same generator per pair at every strength: more outliers extend the same draw
    assert torch_equal(noisy_pairs(pairs, "gd", 0.2)[1]["source"], noisy_pairs(pairs, "gd", 0.2)[1]["source"])
    with pytest.raises(ValueError, match="noise kind"):
        noisy_pairs(pairs, "blur", 1.0)


def torch_equal(a, b) -> bool:
    import torch

    return bool(torch.equal(a, b))


def test_relative_output_cuts_the_repository_root(capsys, monkeypatch):
    from metareg import notebooks as nbmod

    monkeypatch.setattr(sys, "stdout", sys.stdout)
    nbmod.relative_output()
    nbmod.relative_output()  # a second call wraps nothing twice
    print(f"reusing {ROOT / 'runs' / 'x' / 'checkpoint.pt'}")
    assert capsys.readouterr().out == f"reusing {Path('runs') / 'x' / 'checkpoint.pt'}\n"


@pytest.mark.notebooks
def test_book_page_has_outputs_equations_and_pictures(tmp_path):
    import nbformat

    from metareg.notebooks import build_book

    nb = nbformat.v4.new_notebook()
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    nb.cells = [
        nbformat.v4.new_markdown_cell("# 0. A chapter\n\n$$\\theta = \\theta_1 + \\theta_2$$"),
        nbformat.v4.new_code_cell("x = 1  # a knob", metadata={"tags": ["parameters"]}),
        nbformat.v4.new_code_cell(
            "import matplotlib\nmatplotlib.use('Agg')\n%matplotlib inline\nimport matplotlib.pyplot as plt\n"
            "print('answer', 6 * 7)\nplt.plot([0, 1], [x, 2])"
        ),
    ]
    (tmp_path / "src").mkdir()
    nbformat.write(nb, str(tmp_path / "src" / "00_chapter.ipynb"))
    seconds = build_book(tmp_path / "book", folder=tmp_path / "src", timeout=120)
    assert list(seconds) == ["00_chapter"]
    page = (tmp_path / "book" / "00_chapter.html").read_text()
    assert "answer 42" in page and "data:image/png;base64" in page
    assert "mathjax" in page.lower() and "\\theta_1" in page
    assert '<a href="00_chapter.html">' in (tmp_path / "book" / "index.html").read_text()
