"""The recipe studies (`benchmarks/recipe_study.py`): each variant is the reference, one reading changed."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
study = pytest.importorskip("recipe_study")

from metareg.core.config import config_from_dict, load_config  # noqa: E402
from metareg.reproduce import Reproduction  # noqa: E402


def _flat(d, prefix=""):
    for k, v in d.items():
        if isinstance(v, dict):
            yield from _flat(v, f"{prefix}{k}.")
        else:
            yield f"{prefix}{k}", v


def test_the_long_preset_is_the_reference_with_the_adopted_readings():
    """The reference is the long preset's seed-0 ours on one-to-one pairs as it was before the
    study; the preset today is that configuration with exactly the adopted variants' knobs."""
    base = study.base_config()
    shapes = study.STUDIES["shapes"]
    for name in shapes.adopted:
        base = study._merge(base, shapes.variants[name][0])
    preset = Reproduction("long", progress=False).config(meta=True, seed=0)
    assert config_from_dict(base).validate() == preset
    assert preset.train.pairing == "one_to_one" and preset.meta.enabled


@pytest.mark.parametrize(
    ("name", "field", "value"),
    [
        ("theta2_all", "meta.meta_layers", ["*"]),
        ("alignment", "loss.chamfer_weight", 1.0),
        ("kl_0.3", "loss.kl_weight", 0.3),
    ],
)
def test_each_variant_changes_exactly_its_reading(tmp_path, name, field, value):
    cmd = study._command(name, tmp_path, str(tmp_path / "data"))
    variant = load_config(Path(cmd[cmd.index("--config") + 1]))
    base, changed = dict(_flat(study.base_config())), dict(_flat(variant.to_dict()))
    differ = {k: changed[k] for k in base if base[k] != changed[k]}
    assert differ == {field: tuple(value) if isinstance(value, list) else value}
    assert "--resume" not in cmd and cmd[cmd.index("--pairing") + 1] == "one_to_one"
    assert "--sizes" not in cmd  # the shapes' long preset trains on the default set
    # theta_2 over every layer reaches the feature propagation and the head, which the reference leaves out
    if name == "theta2_all":
        from metareg.core.learner import RegistrationLearner

        learner = RegistrationLearner(variant.learner)
        keys = learner.meta_layer_shapes(tuple(variant.meta.meta_layers))
        reference = learner.meta_layer_shapes(tuple(config_from_dict(study.base_config()).meta.meta_layers))
        assert {k for k in keys if k.startswith(("fp", "head"))} and not any(
            k.startswith(("fp", "head")) for k in reference
        )


@pytest.mark.parametrize(
    ("name", "changed"),
    [
        ("pair_scale", {"loss.theta_weight": 0.0, "meta.pair_scale": True}),
        ("group_norm", {"loss.theta_weight": 0.0, "meta.norm": "group"}),
        ("warmup", {"loss.theta_weight": 0.0, "meta.theta2_warmup": 750}),
        ("shape_recipe", {"meta.meta_layers": ("*",), "loss.kl_weight": 0.3}),
        (
            "warmup_recipe",
            {
                "loss.theta_weight": 0.0,
                "meta.theta2_warmup": 750,
                "meta.meta_layers": ("*",),
                "loss.kl_weight": 0.3,
            },
        ),
    ],
)
def test_each_scene_variant_changes_exactly_its_remedy(tmp_path, name, changed):
    """The scene study's reference is the shipped scene model of ours, which is what the long
    preset trains today; each remedy replaces its theta_2 penalty (the shape recipe keeps it)."""
    reference = config_from_dict(study.base_config("scenes")).validate()
    assert reference == Reproduction("long", progress=False).config(meta=True, task="scenes")
    assert reference.loss.theta_weight == 1.0
    cmd = study._command(name, tmp_path, str(tmp_path / "data"), "scenes")
    assert cmd[cmd.index("--dataset") + 1] == "flyingshapes3d"
    variant = load_config(Path(cmd[cmd.index("--config") + 1]))
    base, new = dict(_flat(reference.to_dict())), dict(_flat(variant.to_dict()))
    assert {k: new[k] for k in base if base[k] != new[k]} == changed
    # the scene runs validate as reproduce's do: every twelfth of the 4500 steps
    assert cmd[cmd.index("--val-every") + 1] == "375"
    # ... and train on the reference's data: the long preset's 2000-scene set, not the default 200
    assert cmd[cmd.index("--sizes") + 1 :][:2] == ["2000", "50"]


def test_the_report_finds_every_runs_final_weights(tmp_path):
    """The report evaluates final weights on the same held-out pairs: the shipped reference's and
    F3D's files beside their logs, a variant's checkpoint in the runs folder (else its kept weights)."""
    spec = study.STUDIES["scenes"]
    refs = {"reference": spec.reference_files()[1], **spec.beside}
    assert study._weights("reference", tmp_path, refs) == study.SCENES_SHIPPED / "meta_v128.pt"
    assert study._weights("f3d", tmp_path, refs) == study.SCENES_SHIPPED / "f3d.pt"
    assert study._weights("warmup", tmp_path, refs) is None
    (tmp_path / "warmup").mkdir()
    (tmp_path / "warmup" / "weights.pt").write_bytes(b"")
    assert study._weights("warmup", tmp_path, refs) == tmp_path / "warmup" / "weights.pt"
    (tmp_path / "warmup" / "checkpoint.pt").write_bytes(b"")
    assert study._weights("warmup", tmp_path, refs) == tmp_path / "warmup" / "checkpoint.pt"
    # the shape study's reference is a run folder of logs alone
    shapes = study.STUDIES["shapes"]
    shape_refs = {"reference": shapes.reference_files()[1], **shapes.beside}
    assert study._weights("reference", tmp_path, shape_refs) is None
