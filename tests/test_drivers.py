"""The drivers of benchmarks/long_studies.py: each subcommand runs end to end at the tiny preset."""

import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
studies = pytest.importorskip("long_studies")


def test_every_subcommand_has_help(capsys):
    for sub in ("seeds", "icp", "reapply", "longer"):
        with pytest.raises(SystemExit) as e:
            studies.main([sub, "--help"])
        assert e.value.code == 0
        assert "--data-root" in capsys.readouterr().out


@pytest.mark.slow  # trains tiny models
def test_seeds_reapply_icp_and_longer_on_the_tiny_preset(tmp_path):
    common = ["--preset", "tiny", "--data-root", str(tmp_path / "data"), "--runs", str(tmp_path / "runs")]
    out = tmp_path / "seeds.json"
    rows = studies.main(["seeds", "--latent", "16", "--seeds", "1", "--out", str(out), *common])
    written = json.loads(out.read_text())
    assert set(written) == {"seed 1", "provenance"} and set(rows) == {"seed 1"}
    assert written["provenance"]["command"].startswith("python benchmarks/long_studies.py seeds")
    assert rows["seed 1"]["num_samples"] > 0
    ckpt = tmp_path / "runs" / "tiny" / "synthshapes40" / "meta_v16_seed1" / "checkpoint.pt"
    assert ckpt.is_file()

    found = studies.main(["reapply", str(ckpt), "--pairs", "2", "--applications", "2", *common])
    errors = found[str(ckpt)]
    assert errors.shape == (3, 2)
    # before any application the error is the true rotation's angle, which is not zero
    assert (errors[0] > 0).all()

    rows = studies.main(["icp", "--out", str(tmp_path / "icp.md"), *common])
    assert set(rows) == {"ICP", "zero flow"}
    assert rows["zero flow"]["epe"] > rows["ICP"]["epe"]
    assert "| ICP |" in (tmp_path / "icp.md").read_text()

    row = studies.main(
        ["longer", "--model", "f3d", "--steps", "4", "--out", str(tmp_path / "l.json"), *common]
    )
    assert json.loads((tmp_path / "l.json").read_text())["steps"] == 4
    assert row["epe"] > 0


def test_bad_arguments_are_refused_with_a_sentence(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        studies.main(["reapply", str(tmp_path / "none.pt"), "--preset", "tiny", "--data-root", str(tmp_path)])
    with pytest.raises(ValueError, match="--steps"):
        studies.main(["longer", "--model", "ours", "--steps", "0", "--preset", "tiny"])
