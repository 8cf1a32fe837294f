"""The learning study's variants (``benchmarks/learning_study.py``): each trains what it says."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
study = pytest.importorskip("learning_study")

import metareg.data.named as named  # noqa: E402
from metareg.core.config import load_config  # noqa: E402


def _arg(cmd: list[str], flag: str) -> str:
    return cmd[len(cmd) - 1 - cmd[::-1].index(flag) + 1]  # the last one, as argparse keeps it


def test_every_variant_writes_a_valid_configuration_with_its_change(tmp_path):
    # a misspelt override would fail here (load_config validates), not an hour into the study
    for name in study.VARIANTS:
        if name in study.SHAPES_PER_CATEGORY:
            continue  # these generate a dataset: the next test
        cmd = study._command(name, tmp_path, str(tmp_path / "data"), 250)
        load_config(Path(_arg(cmd, "--config")))
        assert _arg(cmd, "--data-root") == str(tmp_path / "data")
    wide = load_config(tmp_path / "wide" / "study.yaml")
    base = load_config(tmp_path / "base" / "study.yaml")
    assert wide.learner.sa_widths[0][-1] == 2 * base.learner.sa_widths[0][-1]
    assert load_config(tmp_path / "no_cycle" / "study.yaml").loss.cycle_weight == 0


def test_a_shapes_per_category_variant_trains_on_a_set_of_its_own_size(tmp_path, monkeypatch):
    asked = []

    def generate(name, folder, n_train, n_test):  # what generate_embedded leaves, without the shapes
        asked.append((name, folder, n_train, n_test))
        folder.mkdir(parents=True)
        named.mark_complete(folder, n_train, n_test)

    monkeypatch.setattr(named, "generate_embedded", generate)
    cmd = study._command("shapes30", tmp_path, str(tmp_path / "data"), 250)
    # the set lies where the train command, which asks for no sizes, looks: <its data root>/synthshapes40
    assert _arg(cmd, "--data-root") == str(tmp_path / "data" / "shapes30")
    n_test = named.EMBEDDED_SIZES["synthshapes40"][1]
    assert asked == [("synthshapes40", tmp_path / "data" / "shapes30" / "synthshapes40", 30, n_test)]
    study._command("shapes30", tmp_path, str(tmp_path / "data"), 250)
    assert len(asked) == 1  # generated once
    # the configuration is the base run's: only the data differ
    assert (tmp_path / "shapes30" / "study.yaml").read_text() == _base_yaml(tmp_path)


def _base_yaml(tmp_path: Path) -> str:
    study._command("base", tmp_path, str(tmp_path / "data"), 250)
    return (tmp_path / "base" / "study.yaml").read_text()
