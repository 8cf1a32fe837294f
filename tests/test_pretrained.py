"""The shipped models: weights only, within the size budget, and reused by what uses them."""

import dataclasses
from pathlib import Path

import pytest

from metareg.engine.checkpoint import load_checkpoint
from metareg.register import DEFAULT_CHECKPOINT, PAPER_CHECKPOINT
from metareg.reproduce import Reproduction

PRETRAINED = Path(__file__).resolve().parents[1] / "metareg" / "pretrained"
WEIGHTS = sorted(PRETRAINED.rglob("*.pt"))


def test_shipped_weights_fit_the_budget():
    assert WEIGHTS, "no shipped model found"
    total = sum(p.stat().st_size for p in WEIGHTS)
    # every seed of Table 2 (F3D 1.3 MB, ours 13 MB with theta_2 in every layer), Table 4's four
    # scene models and the register tool's model
    assert total <= 80 * 2**20, f"shipped weights take {total / 2**20:.1f} MB, more than 80 MB"


@pytest.mark.parametrize("path", WEIGHTS, ids=lambda p: str(p.relative_to(PRETRAINED)))
def test_shipped_models_are_weights_with_their_configuration_and_logs(path):
    state = load_checkpoint(path)
    assert "optimizer" not in state and "model" in state and "config" in state
    for suffix in (".yaml", ".train.csv", ".val.csv"):
        assert path.with_suffix(suffix).is_file(), f"{path.name} has no {suffix} beside it"


def test_register_defaults_exist():
    assert DEFAULT_CHECKPOINT.is_file() and PAPER_CHECKPOINT.is_file()


def test_long_reproduction_reuses_every_shipped_model_and_refuses_another_configuration(tmp_path, capsys):
    # With an empty runs folder, reproduce --preset long takes a shipped model instead of training
    # only where its configuration equals the preset's: every seed of Table 2 (so that Tables 2 and
    # 3 come back by evaluation alone) and Table 4's scene models.
    r = Reproduction("long", runs=tmp_path / "runs", data_root=tmp_path / "data")
    for seed in range(r.p.seeds):
        suffix = "" if seed == 0 else f"_seed{seed}"
        for run, meta in (("f3d", False), ("meta_v128", True)):
            cfg = r.config(meta=meta, seed=seed)
            assert cfg.train.pairing == "one_to_one"
            assert r.shipped_model(run + suffix, r.p.shapes, cfg) is not None, run + suffix
    for run, meta in (("f3d", False), ("meta_v128", True)):
        assert r.shipped_model(run, r.p.scenes, r.config(meta=meta, task="scenes")) is not None, run
    # and Table 4's FlowNet3D ablations (EM, LM), trained for the same scene steps
    for run, architecture in (("em", "early_mixture"), ("lm", "late_mixture")):
        cfg = r.config(meta=False, architecture=architecture, task="scenes")
        assert cfg.train.steps == r.p.scene_steps
        assert r.shipped_model(run, r.p.scenes, cfg) is not None, run
    # a model of another protocol is refused, saying which field differs, and would be retrained
    f3d = r.config(meta=False)
    independent = dataclasses.replace(f3d, train=dataclasses.replace(f3d.train, pairing="independent"))
    assert r.shipped_model("f3d", r.p.shapes, independent) is None
    assert "train.pairing one_to_one, not independent" in capsys.readouterr().out


def test_long_scene_penalty_on_theta_2_applies_to_ours_only(tmp_path):
    # The long preset holds ours's theta_2 small on the scenes (loss.theta_weight); F3D, EM and LM
    # have no theta_2, and their configuration stays the one their shipped models were trained with.
    r = Reproduction("long", runs=tmp_path / "runs", data_root=tmp_path / "data")
    assert r.config(meta=True, task="scenes").loss.theta_weight == 1.0
    assert r.config(meta=True, task="shapes").loss.theta_weight == 0.0
    for architecture in ("flownet3d", "early_mixture", "late_mixture"):
        cfg = r.config(meta=False, architecture=architecture, task="scenes")
        assert cfg.loss.theta_weight == 0.0, architecture
