"""metareg.data.posed: the register tool's pairs (users' poses) and their frame."""

import numpy as np
import pytest
import torch

from metareg.core.metrics import rotation_error_deg
from metareg.data.posed import FRAME_RADIUS, PosedPairs, register_frame


def _clouds(n=6, points=400, seed=0):
    g = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        p = g.normal(size=(points, 3)) * [1.0, 0.6, 0.3]
        out.append(torch.from_numpy((p / np.linalg.norm(p, axis=1).max()).astype(np.float32)))
    return out


def _check(item):
    s, g, f, m = item["source"], item["target"], item["flow"], item["mask"]
    R, t = item["rotation"], item["translation"]
    # Ground truth: every kept source point moves by the rigid motion; outliers have flow 0.
    torch.testing.assert_close(f[m], s[m] @ R.T + t - s[m], atol=1e-4, rtol=0)
    assert (f[~m] == 0).all()
    return s, g, R


def test_halves_are_disjoint_and_the_frame_is_register_s():
    pairs = PosedPairs(_clouds(), train=False, noise="clean")
    item = pairs[0]
    s, g, R = _check(item)
    assert s.shape == g.shape == (200, 3)
    # Undo the motion: no target point coincides with a source point (independent samplings).
    back = (g - item["translation"]) @ R
    d = torch.cdist(s.double(), back.double()).min(1).values
    assert d.min() > 1e-4
    c, scale = register_frame(s.numpy())
    np.testing.assert_allclose(c, 0, atol=1e-5)
    assert scale == pytest.approx(1.0, rel=1e-5)
    r = np.linalg.norm(s.numpy(), axis=1)
    assert np.quantile(r, 0.9) / 0.82 == pytest.approx(FRAME_RADIUS, rel=1e-5)


def test_evaluation_pairs_are_fixed_and_training_pairs_are_not():
    clouds = _clouds()
    a, b = PosedPairs(clouds, train=False, noise="po"), PosedPairs(clouds, train=False, noise="po")
    torch.testing.assert_close(a[2]["source"], b[2]["source"])
    t = PosedPairs(clouds, train=True)
    assert not torch.equal(t[2]["rotation"], t[2]["rotation"])


@pytest.mark.parametrize("noise", ["clean", "gd", "di", "po"])
def test_conditions(noise):
    item = PosedPairs(_clouds(), train=False, noise=noise)[1]
    s, g, _ = _check(item)
    n_out = int((~item["mask"]).sum())
    if noise == "di":
        assert len(s) == len(g) == 150  # 0.75 of each half
    elif noise == "po":
        assert n_out == round(148 / 2048 * 200) and len(g) == 200 + n_out
    else:
        assert len(s) == 200 and n_out == 0


def test_rotations_of_either_sign_and_residuals():
    clouds = _clouds(n=1)
    pairs = PosedPairs(clouds * 400, train=True, residual_fraction=0.25, residual_angle=5.0)
    torch.manual_seed(0)
    R = torch.stack([pairs[i]["rotation"] for i in range(400)])
    angles = rotation_error_deg(torch.eye(3).expand_as(R), R)
    # Off-diagonal signs vary: rotations are not all in one octant as in the paper's protocol.
    assert (R[:, 0, 1] > 0).float().mean().item() == pytest.approx(0.5, abs=0.1)
    small = (angles <= 5.0 * np.sqrt(3) + 1e-4).float().mean().item()
    assert 0.2 < small < 0.4  # the residual quarter, plus a few small draws of the full range
    assert angles.max() > 45


def test_bad_arguments():
    with pytest.raises(ValueError, match="noise must be None or one of clean, gd, di, po"):
        PosedPairs(_clouds(), train=False, noise="fog")
    with pytest.raises(ValueError, match="at least 2 points"):
        PosedPairs([torch.zeros(1, 3)], train=False)[0]
    with pytest.raises(ValueError, match="source is degenerate"):
        register_frame(np.zeros((10, 3)))


def test_named_posed_sets_follow_the_unseen_category_protocol(tmp_path):
    from metareg.data import generate_synthshapes40
    from metareg.data.named import splits

    generate_synthshapes40(tmp_path / "synthshapes40", n_train=2, n_test=1, workers=1)
    (tmp_path / "synthshapes40" / ".complete").write_text("2 1\n")
    train, val, test = splits("synthshapes40_posed", tmp_path)
    assert len(train) + len(val) == 40 and len(test) == 20  # labels 0-19 train, 20-39 test
    assert {int(test[i]["label"]) for i in range(len(test))} == set(range(20, 40))
    assert test.noise == "clean" and train.dataset.noise is None  # the training mixture
    _, _, po = splits("synthshapes40_posed", tmp_path, noise="po")
    assert (~po[0]["mask"]).sum() > 0
