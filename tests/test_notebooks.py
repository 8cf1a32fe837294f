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
    check_parameters,
    kernel_environment,
    main,
    notebooks,
    parameter_names,
    prepare,
    tiny_parameters,
)

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = notebooks(ROOT / "notebooks")
BUILD = ROOT / "notebooks" / "build"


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
