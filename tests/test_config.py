"""Configuration presets, YAML round trips, strict validation, and the describe command."""

import json
import subprocess
import sys

import pytest

from metareg.cli import main
from metareg.core.config import PRESETS, config_from_dict, load_config, preset, save_config


@pytest.mark.parametrize("name", list(PRESETS))
def test_presets_validate_and_round_trip_through_yaml(name, tmp_path):
    cfg = preset(name).validate()
    path = tmp_path / "c.yaml"
    save_config(cfg, path)
    assert load_config(path) == cfg


def test_paper_preset_is_the_paper():
    cfg = preset("paper")
    assert cfg.train.num_points == 2048 and cfg.train.batch_size == 16
    assert cfg.meta.latent_dim == 128 and cfg.train.lr == 1e-3
    assert cfg.train.lr_decay == 0.7 and cfg.train.lr_decay_steps == 20000
    assert cfg.learner.sa_widths == ((32, 32, 64), (64, 64, 128), (128, 128, 256), (256, 256, 512))
    assert cfg.meta.hyper_widths == (128, 2048, 2048) and cfg.meta.encoder_widths == (32, 32, 64)
    assert cfg.loss.cycle_weight == 0.3


def test_partial_yaml_overrides_a_preset(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("preset: cpu\nmeta: {latent_dim: 64}\ntrain: {batch_size: 8}\n")
    cfg = load_config(path)
    assert cfg.meta.latent_dim == 64 and cfg.train.batch_size == 8
    assert cfg.learner == preset("cpu").learner


def test_exponent_numbers_are_numbers_although_pyyaml_reads_them_as_strings(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("preset: tiny\ntrain: {lr: 1e-4}\nloss: {theta_weight: 2.5e3}\n")
    cfg = load_config(path)
    assert cfg.train.lr == 1e-4 and cfg.loss.theta_weight == 2500.0
    with pytest.raises(ValueError, match="train.lr' must be a number"):
        config_from_dict({"train": {"lr": "0.5"}})  # a quoted number is still refused


@pytest.mark.parametrize(
    "data,message",
    [
        ({"learnr": {}}, "Unknown configuration key.*learnr"),
        ({"meta": {"latent": 3}}, "meta.latent"),
        ({"learner": {"radius": [0.5, -1.0, 2.0, 4.0]}}, "radius must be positive"),
        ({"learner": {"npoint": [4096, 256, 64, 16]}}, "exceeds train.num_points"),
        ({"meta": {"mode": "huge"}}, "meta.mode"),
        ({"train": {"batch_size": "16"}}, "train.batch_size' must be an integer"),
        ({"preset": "gpu"}, "Unknown preset"),
    ],
)
def test_bad_configurations_are_refused_with_a_clear_sentence(data, message):
    with pytest.raises(ValueError, match=message):
        config_from_dict(data)


def test_load_config_names_the_file(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("train: {stepz: 3}\n")
    with pytest.raises(ValueError, match="bad.yaml"):
        load_config(path)
    with pytest.raises(FileNotFoundError, match="missing.yaml"):
        load_config(tmp_path / "missing.yaml")


def test_describe_reports_w_and_both_modes(capsys):
    assert main(["describe", "--preset", "paper", "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    # every MLP weight of the learner, no colour: 1,055,008 in the set convs, the flow embedding and
    # the set up-convs, 164,224 in feature propagation and the head
    assert s["meta_weights"] == 1_219_232
    assert s["modes"]["full"]["refused"] and not s["modes"]["factorized"]["refused"]
    assert s["modes"]["full"]["hypernetwork_params"] > 2048 * s["meta_weights"]


def test_module_help_lists_subcommands():
    out = subprocess.run(
        [sys.executable, "-m", "metareg", "--help"], capture_output=True, text=True, check=True
    )
    assert "describe" in out.stdout


def test_cli_errors_are_one_sentence(capsys, tmp_path):
    assert main(["describe", "--config", str(tmp_path / "nope.yaml")]) == 2
    assert "nope.yaml" in capsys.readouterr().err
