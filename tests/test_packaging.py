"""The package as pip builds it: a wheel holds the code and every shipped model."""

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_a_wheel_holds_every_shipped_model_and_declares_its_dependencies(tmp_path):
    src = tmp_path / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    shutil.copytree(ROOT / "metareg", src / "metareg", ignore=shutil.ignore_patterns("__pycache__"))
    cmd = [
        sys.executable,
        "-m",
        "pip",
        "wheel",
        "--no-deps",
        "--no-build-isolation",
        "-q",
        "-w",
        str(tmp_path),
    ]
    subprocess.run([*cmd, str(src)], check=True, capture_output=True, timeout=600)
    (wheel,) = tmp_path.glob("metareg-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    shipped = {str(p.relative_to(ROOT)) for p in (ROOT / "metareg" / "pretrained").rglob("*") if p.is_file()}
    assert shipped and shipped <= names, sorted(shipped - names)[:5]
    assert "metareg/cli.py" in names and "metareg/core/learner.py" in names
    (meta,) = [n for n in names if n.endswith(".dist-info/METADATA")]
    text = zipfile.ZipFile(wheel).read(meta).decode()
    # every module the package imports at run time, rtree included (FlyingShapes3D's ray casting)
    for dep in ("torch", "numpy", "scipy", "h5py", "trimesh", "rtree", "matplotlib", "pyyaml", "tqdm"):
        assert f"Requires-Dist: {dep}" in text, dep
    assert "Requires-Python: >=3.11" in text
