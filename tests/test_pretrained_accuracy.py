"""The shipped models still score what they scored: a checkpoint that regressed fails here.

Each check runs the model on a few fixed pairs (seconds on a CPU) and compares with the value
measured when the reference below was recorded; the tolerance allows for float differences
between CPUs and BLAS builds, far below what a change of weights or of the pipeline gives.
"""

from pathlib import Path

import numpy as np
import pytest
import torch

from metareg.data import UNSEEN_LABELS, RigidPairs, synth_shape
from metareg.engine.checkpoint import load_model
from metareg.engine.evaluate import evaluate, model_predictor
from metareg.refine import rotation_angle_deg

ROOT = Path(__file__).resolve().parents[1]
LONG = ROOT / "metareg" / "pretrained" / "long" / "synthshapes40"

#: Ten unseen-category test shapes: shape 0 of categories 20, 22, ..., 38 of SynthShapes40's
#: test split (data seed 0; ``synth_shape(label, [0, 1, label, 0])`` is what the generator
#: writes), as the paper's pairs (RigidPairs, seed 0: angles in [0, 45] degrees) reduced to
#: 512 points one-to-one.
LABELS = tuple(range(20, 40, 2))
#: Mean EPE on those pairs, measured with the shipped weights (the whole unseen test set of 500
#: pairs gives F3D 1.0824, ours 1.0240: metareg/pretrained/long/synthshapes40/*.eval_unseen.json).
#: Ten pairs are too few to order the two models: on these ours is the higher, within their
#: pair-to-pair spread, so only each model's own value is checked.
EPE = {"f3d": 1.0594, "meta_v128": 1.0934}
EPE_TOLERANCE = 0.01


@pytest.fixture(scope="module")
def unseen_pairs():
    assert set(LABELS) <= set(UNSEEN_LABELS)
    return RigidPairs([synth_shape(label, [0, 1, label, 0])[0] for label in LABELS], train=False, seed=0)


@pytest.fixture(scope="module")
def long_epe(unseen_pairs):
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # small batches: threads cost more than they gain
    try:
        out = {}
        for name in EPE:
            model, _ = load_model(LONG / f"{name}.pt")
            result = evaluate(
                model_predictor(model),
                unseen_pairs,
                model.config,
                batch_size=len(LABELS),
                pairing="one_to_one",
            )
            assert result["num_samples"] == len(LABELS)
            out[name] = result["epe"]
        return out
    finally:
        torch.set_num_threads(threads)


@pytest.mark.parametrize("name", list(EPE))
def test_long_shape_models_reproduce_their_epe_on_fixed_unseen_pairs(long_epe, name):
    assert long_epe[name] == pytest.approx(EPE[name], abs=EPE_TOLERANCE)


#: The README's example (its register section), rotation error (degrees) and translation error
#: (mm) against the true motion: the default pipeline 0.268 / 0.56, with the tool model's network
#: 0.199 / 0.57. The bounds add 0.05 degrees and 0.2 mm.
EXAMPLE_ERRORS = {"default": (0.268, 0.56), "network": (0.199, 0.57)}


@pytest.mark.parametrize("mode", list(EXAMPLE_ERRORS))
def test_register_on_the_readme_example(tmp_path, mode):
    from metareg.cli import main

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        # The README's command, with its outputs written here instead of into examples/.
        argv = [
            "register",
            str(ROOT / "examples" / "toilet_mesh.stl"),
            str(ROOT / "examples" / "toilet_scan.ply"),
        ]
        argv += ["--rigid", "--no-progress", "--out", str(tmp_path / "w.ply")]
        argv += ["--network"] if mode == "network" else []
        assert main([*argv, "--transform", str(tmp_path / "T.txt")]) == 0
    finally:
        torch.set_num_threads(threads)
    T, truth = np.loadtxt(tmp_path / "T.txt"), np.loadtxt(ROOT / "examples" / "toilet_true_transform.txt")
    rotation, shift = EXAMPLE_ERRORS[mode]
    assert rotation_angle_deg(T[:3, :3].T @ truth[:3, :3]) < rotation + 0.05
    assert np.linalg.norm(T[:3, 3] - truth[:3, 3]) < shift + 0.2
