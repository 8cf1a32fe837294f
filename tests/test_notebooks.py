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
