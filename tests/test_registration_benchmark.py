"""The registration benchmark's pairs and its settings study (``benchmarks/registration.py``).

The benchmark's tables are only as good as its pairs: seeded, the stated pose, independent
samplings. The iterations study varies ``register``'s module constants and must put them back.
"""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
registration = pytest.importorskip("registration")

import metareg.register as reg  # noqa: E402
from metareg.refine import rotation_angle_deg  # noqa: E402


def test_pairs_are_seeded_posed_and_sampled_independently():
    s, t, R, tr = registration.make_pair(3, "clean")
    s2, t2, R2, _ = registration.make_pair(3, "clean")
    np.testing.assert_array_equal(s, s2)
    np.testing.assert_array_equal(t, t2)
    assert s.shape == t.shape == (2048, 3)
    assert np.allclose(R.T @ R, np.eye(3)) and np.linalg.det(R) > 0 and 0 < rotation_angle_deg(R) < 80
    # Independent samplings: no target point is a moved source point.
    nearest = np.linalg.norm((s[:200] @ R.T + tr)[:, None] - t[None], axis=-1).min(axis=1)
    assert nearest.min() > 1e-6
    # Training-category pairs are other shapes than the test pairs.
    assert not np.allclose(registration.make_pair(3, "clean", split="train")[0], s)
    # Crops keep 75 % of each cloud; P.O. adds 148 outliers (7.2 % of 2048) to each.
    assert len(registration.make_pair(3, "di")[0]) == 1536
    assert len(registration.make_pair(3, "po")[0]) == 2048 + 148


def test_any_rotation_pairs_are_the_same_pairs_turned_anywhere():
    s, t, R, tr = registration.make_pair(3, "di")
    s2, t2, R2, tr2 = registration.make_pair(3, "di-any")
    np.testing.assert_array_equal(s, s2)  # the same shape, samplings, crop and translation ...
    np.testing.assert_allclose(t2, (t - tr) @ R @ R2.T + tr, atol=1e-9)  # ... another rotation
    assert np.allclose(R2.T @ R2, np.eye(3)) and np.linalg.det(R2) > 0
    angles = [rotation_angle_deg(registration.make_pair(i, "clean-any")[2]) for i in range(12)]
    assert max(angles) > 100  # uniform over SO(3): most rotations are large (median about 126)


def test_partial_views_are_disjoint_halves_cropped_around_their_own_centres():
    for cond, keep in registration.PARTIAL.items():
        s, t, R, tr = registration.make_pair(5, cond)
        assert len(s) == len(t) == round(keep * 1024)
        # the same shape, pose and samplings as the clean pair: each half of it, cropped
        clean_s, clean_t, R_clean, tr_clean = registration.make_pair(5, "clean")
        np.testing.assert_array_equal(R, R_clean)
        assert np.isin(s, clean_s[:1024]).all(axis=1).all()
        assert np.linalg.norm(t[:, None] - clean_t[None, :1024], axis=2).min(axis=1).max() < 1e-9
    # independent centres: the two views of the 50 % pair cover different parts of the shape
    s, t, R, tr = registration.make_pair(5, "part50")
    assert np.linalg.norm(s.mean(0) - ((t - tr) @ R).mean(0)) > 0.5
    s2, t2, R2, tr2 = registration.make_pair(5, "part50-any")
    np.testing.assert_array_equal(s, s2)
    np.testing.assert_allclose(t2, (t - tr) @ R @ R2.T + tr, atol=1e-9)


def test_iterations_study_reports_each_setting_and_restores_the_polish(tiny_model):
    kept = reg.SELECT_TOLERANCE, reg.POLISH_TOLERANCE
    text = registration.iterations_study(
        1, tiny_model, ["clean"], settings=((2, 1.0, 1e-2, 1e-3), (1, 1.0, 1e-6, 1e-6))
    )
    rows = [line for line in text.splitlines() if line.startswith("| clean")]
    assert len(rows) == 2 and "| 0.01 / 0.001 |" in rows[0] and "| 1e-06 / 1e-06 |" in rows[1]
    assert float(rows[1].split("|")[7]) == 1.0  # at most one network application
    assert (reg.SELECT_TOLERANCE, reg.POLISH_TOLERANCE) == kept


def test_start_study_oracles_bound_the_kept_start(tiny_model):
    """The kept start is one of the three register chooses from, and those are among the seven:
    each oracle can only do as well or better, under 2 and under 5 degrees."""
    text = registration.start_study(2, tiny_model, ["clean"])
    [row] = [line for line in text.splitlines() if line.startswith("| clean")]
    shares = [[float(v) for v in cell.strip(" %").split(" / ")] for cell in row.split("|")[2:6]]
    _, kept, three, seven = shares
    assert all(k <= a <= b for k, a, b in zip(kept, three, seven))
    assert all(0 <= v <= 100 for cell in shares for v in cell)


@pytest.fixture
def tiny_model(tmp_path):
    import torch

    from metareg.core.config import preset
    from metareg.core.meta import MetaRegistration
    from metareg.engine.checkpoint import save_checkpoint

    torch.manual_seed(0)
    model = MetaRegistration(preset("tiny"))
    path = tmp_path / "tiny.pt"
    save_checkpoint(path, {"config": model.config.to_dict(), "model": model.state_dict(), "step": 0})
    return path


def test_a_result_records_the_command_as_typed_without_the_machines_path(tmp_path, monkeypatch):
    script = str(Path(registration.__file__).resolve())
    out = tmp_path / "part75-any"
    argv = [script, "--judge-study", "--pairs", "5", "--conditions", "part75-any", "--out", str(out)]
    monkeypatch.setattr(sys, "argv", argv)
    line = registration.provenance()
    typed = "--judge-study --pairs 5 --conditions part75-any --out .../part75-any"
    assert f"`python benchmarks/registration.py {typed}`" in line
    assert str(tmp_path) not in line
    inside = Path(script).parents[1] / "results" / "register"
    monkeypatch.setattr(sys, "argv", [script, "--real", "3", "--out", str(inside)])
    assert "--real 3 --out results/register`" in registration.provenance()


def test_threads_hold_every_thread_of_the_benchmark_to_that_many_cores():
    """``--threads 1`` must bound Open3D's and numpy's own thread pools too, not torch's alone:
    every thread there is, and every thread started later, runs on the one core kept."""
    import os
    import subprocess

    if len(os.sched_getaffinity(0)) < 2:
        pytest.skip("one core: nothing to hold back")
    code = (
        "import os, sys, threading\n"
        f"sys.path.insert(0, {str(Path(registration.__file__).parent)!r})\n"
        "import registration\n"
        "kept = registration.pin_to_cores(1)\n"
        "seen = []\n"
        "t = threading.Thread(target=lambda: seen.append(os.sched_getaffinity(0)))\n"
        "t.start(); t.join()\n"
        "tasks = [os.sched_getaffinity(int(tid)) for tid in os.listdir('/proc/self/task')]\n"
        "print(len(kept), len(seen[0]), max(len(c) for c in tasks))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["1", "1", "1"]
