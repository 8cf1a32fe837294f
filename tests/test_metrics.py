"""Tests for metareg.core.metrics: hand-computed flow metrics, aggregation and rigid-transform recovery."""

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from metareg.core.metrics import (
    FLOW_METRIC_KEYS,
    MetricAccumulator,
    euler_angles_xyz,
    fit_rigid,
    flow_metrics,
    rigid_metrics,
    rotation_error_deg,
    summarize,
    translation_error,
)

F64 = torch.float64


def _rot(axis: str, deg: float, dtype=F64) -> torch.Tensor:
    """Right-handed rotation matrix about one coordinate axis."""
    a = math.radians(deg)
    c, s = math.cos(a), math.sin(a)
    m = {
        "x": [[1, 0, 0], [0, c, -s], [0, s, c]],
        "y": [[c, 0, s], [0, 1, 0], [-s, 0, c]],
        "z": [[c, -s, 0], [s, c, 0], [0, 0, 1]],
    }[axis]
    return torch.tensor(m, dtype=dtype)


def _rot_zyx(ax: float, ay: float, az: float, dtype=F64) -> torch.Tensor:
    """R = Rz @ Ry @ Rx (extrinsic x, then y, then z), angles in degrees."""
    return _rot("z", az, dtype) @ _rot("y", ay, dtype) @ _rot("x", ax, dtype)


def _random_rotations(b: int, gen: torch.Generator, dtype=F64) -> torch.Tensor:
    """Random proper rotations (B, 3, 3) via QR with sign fixes."""
    q, r = torch.linalg.qr(torch.randn(b, 3, 3, generator=gen, dtype=F64))
    q = q * torch.sign(torch.diagonal(r, dim1=1, dim2=2)).unsqueeze(1)
    q[torch.linalg.det(q) < 0, :, 0] *= -1
    return q.to(dtype)


# ----------------------------------------------------------------------------------------------------
# flow metrics, worked out by hand
# ----------------------------------------------------------------------------------------------------
def _v(xyz) -> torch.Tensor:
    # float64 from the start: torch.tensor's default float32 would round 0.05 before the copy.
    return torch.tensor(xyz, dtype=F64)


def _hand_batch():
    """Three samples of 5 points each (float64, all values exactly representable where it matters).

    Sample 0 (all valid):
      p0 gt 0,        pred (0.05,0,0): err 0.05 exactly  -> acc_0.05 yes (<=), strict no (<), outlier (rel)
      p1 gt (10,0,0), pred (10.4,0,0): err 0.4 = 4% |gt|  -> relative criterion passes everywhere, outlier
      p2 gt 0,        pred (0,0.2,0):  err 0.2, |gt| = 0  -> nothing passes, outlier, must not be NaN
      p3 gt (1,0,0),  pred = gt:       err 0              -> everything passes, not an outlier
      p4 gt (0,0,1),  pred (0,0,1.08): err 0.08 = 8%      -> only the 0.1 criteria pass
    Sample 1: only p0 (err 0) and p1 (err 0.3, rel 0.15) valid; huge errors on the masked-out points.
    Sample 2: empty mask.
    """
    gt = torch.zeros(3, 5, 3, dtype=F64)
    pred = torch.zeros(3, 5, 3, dtype=F64)
    pred[0, 0] = _v([0.05, 0, 0])
    gt[0, 1], pred[0, 1] = _v([10.0, 0, 0]), _v([10.4, 0, 0])
    pred[0, 2] = _v([0, 0.2, 0])
    gt[0, 3], pred[0, 3] = _v([1.0, 0, 0]), _v([1.0, 0, 0])
    gt[0, 4], pred[0, 4] = _v([0, 0, 1.0]), _v([0, 0, 1.08])

    gt[1, 0], pred[1, 0] = _v([0, 1.0, 0]), _v([0, 1.0, 0])
    gt[1, 1], pred[1, 1] = _v([2.0, 0, 0]), _v([2.0, 0.3, 0])
    pred[1, 2:] = 1e6
    pred[2] = 1e6

    mask = torch.zeros(3, 5, dtype=torch.bool)
    mask[0] = True
    mask[1, :2] = True
    return pred, gt, mask


SAMPLE0 = {
    "epe": (0.05 + 0.4 + 0.2 + 0 + 0.08) / 5,
    "acc_0.05": 3 / 5,  # p0, p1, p3
    "acc_0.1": 4 / 5,  # p0, p1, p3, p4
    "epe3d": (0.05 + 0.4 + 0.2 + 0 + 0.08) / 5,
    "acc3d_strict": 2 / 5,  # p1, p3 (p0 sits exactly on the strict boundary)
    "acc3d_relax": 4 / 5,  # p0, p1, p3, p4
    "outliers3d": 3 / 5,  # p0 (rel huge), p1 (err > 0.3), p2
}
SAMPLE1 = {
    "epe": 0.15,
    "acc_0.05": 0.5,
    "acc_0.1": 0.5,
    "epe3d": 0.15,
    "acc3d_strict": 0.5,
    "acc3d_relax": 0.5,
    "outliers3d": 0.5,
}


def test_flow_metrics_hand_computed():
    pred, gt, mask = _hand_batch()
    # Precondition: the boundary point really has err == 0.05 in float64.
    assert torch.linalg.norm(pred[0, 0] - gt[0, 0]).item() == 0.05
    out = flow_metrics(pred, gt, mask)
    assert set(out) == set(FLOW_METRIC_KEYS)
    for key in FLOW_METRIC_KEYS:
        assert out[key].shape == (3,)
        assert out[key].dtype == F64
        assert out[key][0].item() == pytest.approx(SAMPLE0[key], abs=1e-12), key
        assert out[key][1].item() == pytest.approx(SAMPLE1[key], abs=1e-12), key
        assert math.isnan(out[key][2].item()), key


def test_exact_boundary_inclusive_vs_strict():
    gt = torch.zeros(1, 1, 3, dtype=F64)
    pred = torch.tensor([[[0.05, 0.0, 0.0]]], dtype=F64)
    out = flow_metrics(pred, gt)
    assert out["acc_0.05"].item() == 1.0  # FlowNet3D: err <= 0.05
    assert out["acc3d_strict"].item() == 0.0  # HPLFlowNet: err < 0.05
    pred = torch.tensor([[[0.1, 0.0, 0.0]]], dtype=F64)
    out = flow_metrics(pred, gt)
    assert out["acc_0.1"].item() == 1.0
    assert out["acc3d_relax"].item() == 0.0


def test_relative_criterion_counts_for_large_flow():
    gt = torch.tensor([[[0.0, 20.0, 0.0]]], dtype=F64)
    pred = gt + torch.tensor([0.0, 0.0, 0.8], dtype=F64)  # err 0.8 = 4% of ||gt||, far above 0.05
    out = flow_metrics(pred, gt)
    for key in ("acc_0.05", "acc_0.1", "acc3d_strict", "acc3d_relax"):
        assert out[key].item() == 1.0, key
    assert out["outliers3d"].item() == 1.0  # err > 0.3 still makes it an outlier


def test_zero_gt_norm_gives_no_nan():
    gt = torch.zeros(1, 2, 3)
    pred = torch.tensor([[[0.0, 0.0, 0.0], [0.0, 0.5, 0.0]]])  # err 0 and err 0.5 with ||gt|| = 0
    out = flow_metrics(pred, gt)
    for key, v in out.items():
        assert torch.isfinite(v).all(), key
    assert out["acc_0.05"].item() == 0.5
    assert out["acc_0.1"].item() == 0.5
    assert out["epe"].item() == pytest.approx(0.25)


def test_masked_points_ignored_even_if_nan():
    gt = torch.zeros(1, 3, 3)
    pred = torch.tensor([[[0.01, 0.0, 0.0], [float("nan"), 0.0, 0.0], [1e9, 1e9, 1e9]]])
    mask = torch.tensor([[True, False, False]])
    out = flow_metrics(pred, gt, mask)
    assert out["epe"].item() == pytest.approx(0.01)
    assert out["acc_0.05"].item() == 1.0
    assert out["outliers3d"].item() == 1.0  # rel = 0.01 / 1e-4 > 0.1


def test_float32_works():
    pred, gt, mask = _hand_batch()
    out = flow_metrics(pred.float(), gt.float(), mask)
    assert out["epe"].dtype == torch.float32
    assert out["epe"][1].item() == pytest.approx(0.15, rel=1e-6)


def test_summarize_per_sample_then_average_ignores_empty():
    pred, gt, mask = _hand_batch()
    summary = summarize(flow_metrics(pred, gt, mask))
    assert summary["num_samples"] == 3
    assert summary["num_ignored"] == 1
    for key in FLOW_METRIC_KEYS:
        assert summary[key] == pytest.approx((SAMPLE0[key] + SAMPLE1[key]) / 2, abs=1e-12), key
    # Pooling all valid points would weigh sample 0 (5 points) more than sample 1 (2 points).
    pooled_epe = (0.73 + 0.3) / 7
    assert abs(summary["epe"] - pooled_epe) > 5e-4  # 0.148 vs 0.1471
    assert summary["epe"] == pytest.approx(0.148, abs=1e-12)


def test_summarize_all_nan_key_and_bad_input():
    s = summarize({"epe": torch.tensor([float("nan")])})
    assert math.isnan(s["epe"]) and s["num_samples"] == 1 and s["num_ignored"] == 1
    with pytest.raises(ValueError, match="same length"):
        summarize({"a": torch.zeros(2), "b": torch.zeros(3)})
    with pytest.raises(ValueError, match=r"shape \(B,\)"):
        summarize({"a": torch.zeros(2, 3)})


def test_accumulator_matches_summarize_on_concatenation():
    gen = torch.Generator().manual_seed(0)
    acc = MetricAccumulator()
    chunks = []
    for b in (4, 1, 7, 3):
        gt = torch.randn(b, 16, 3, generator=gen)
        pred = gt + 0.1 * torch.randn(b, 16, 3, generator=gen)
        mask = torch.rand(b, 16, generator=gen) > 0.3
        mask[0] = False  # one empty sample per batch
        per = flow_metrics(pred, gt, mask)
        acc.update(per)
        chunks.append(per)
    concat = {k: torch.cat([c[k] for c in chunks]) for k in chunks[0]}
    expected = summarize(concat)
    got = acc.compute()
    assert got["num_samples"] == expected["num_samples"] == 15
    assert got["num_ignored"] == expected["num_ignored"] == 4
    for key in FLOW_METRIC_KEYS:
        assert got[key] == pytest.approx(expected[key], rel=1e-12, abs=1e-12), key
    # State stays O(#keys): plain numbers, no per-sample storage.
    assert all(isinstance(v, float) for v in acc._sums.values())
    assert all(isinstance(v, int) for v in acc._counts.values())
    with pytest.raises(ValueError, match="same metric keys"):
        acc.update({"epe": torch.zeros(2)})
    acc.reset()
    assert acc.compute() == {"num_samples": 0, "num_ignored": 0}


@pytest.mark.parametrize(
    "pred_shape, gt_shape, match",
    [
        ((2, 5, 2), (2, 5, 2), r"pred must have shape \(B, N, 3\)"),
        ((5, 3), (5, 3), r"pred must have shape \(B, N, 3\)"),
        ((2, 5, 3), (2, 4, 3), "same shape"),
    ],
)
def test_flow_metrics_shape_errors(pred_shape, gt_shape, match):
    with pytest.raises(ValueError, match=match):
        flow_metrics(torch.zeros(pred_shape), torch.zeros(gt_shape))


def test_flow_metrics_mask_errors():
    x = torch.zeros(2, 5, 3)
    with pytest.raises(ValueError, match="dtype torch.bool"):
        flow_metrics(x, x, torch.ones(2, 5))
    with pytest.raises(ValueError, match=r"mask must have shape \(B, N\)"):
        flow_metrics(x, x, torch.ones(2, 4, dtype=torch.bool))
    with pytest.raises(ValueError, match="floating-point"):
        flow_metrics(torch.zeros(2, 5, 3, dtype=torch.long), x)


# ----------------------------------------------------------------------------------------------------
# rigid transforms
# ----------------------------------------------------------------------------------------------------
def test_fit_rigid_recovers_transform_float64():
    gen = torch.Generator().manual_seed(1)
    R = _random_rotations(4, gen)
    t = torch.rand(4, 3, generator=gen, dtype=F64) - 0.5
    src = torch.randn(4, 50, 3, generator=gen, dtype=F64)
    moved = src @ R.transpose(1, 2) + t[:, None]
    R_fit, t_fit = fit_rigid(src, moved)
    assert R_fit.shape == (4, 3, 3) and t_fit.shape == (4, 3) and R_fit.dtype == F64
    torch.testing.assert_close(R_fit, R, atol=1e-8, rtol=0)
    torch.testing.assert_close(t_fit, t, atol=1e-8, rtol=0)


def test_fit_rigid_float32():
    gen = torch.Generator().manual_seed(2)
    R = _random_rotations(3, gen, torch.float32)
    t = torch.randn(3, 3, generator=gen)
    src = 10 * torch.randn(3, 200, 3, generator=gen)
    R_fit, t_fit = fit_rigid(src, src @ R.transpose(1, 2) + t[:, None])
    assert R_fit.dtype == torch.float32
    torch.testing.assert_close(R_fit, R, atol=1e-4, rtol=0)
    torch.testing.assert_close(t_fit, t, atol=1e-3, rtol=0)


def test_fit_rigid_reflection_gives_proper_rotation():
    # Axis-aligned symmetric set with distinct spreads; mirror z -> -z. Naive V U^T is the mirror
    # itself (det -1); the best proper rotation flips the smallest-spread axis back: the identity.
    a, b, c = 3.0, 2.0, 0.5
    pts = torch.tensor([[a, 0, 0], [-a, 0, 0], [0, b, 0], [0, -b, 0], [0, 0, c], [0, 0, -c]], dtype=F64)
    mirrored = pts * torch.tensor([1.0, 1.0, -1.0], dtype=F64)
    H = pts.T @ mirrored
    U, _, Vh = torch.linalg.svd(H)
    assert torch.linalg.det(Vh.T @ U.T).item() == pytest.approx(-1.0)  # the naive answer is a reflection
    R_fit, t_fit = fit_rigid(pts[None], mirrored[None])
    assert torch.linalg.det(R_fit[0]).item() == pytest.approx(1.0, abs=1e-12)
    torch.testing.assert_close(R_fit[0], torch.eye(3, dtype=F64), atol=1e-10, rtol=0)
    torch.testing.assert_close(t_fit[0], torch.zeros(3, dtype=F64), atol=1e-10, rtol=0)

    # Generic mirrored random clouds: result must still be a proper rotation.
    gen = torch.Generator().manual_seed(3)
    src = torch.randn(5, 30, 3, generator=gen, dtype=F64)
    R_fit, _ = fit_rigid(src, -src)
    torch.testing.assert_close(torch.linalg.det(R_fit), torch.ones(5, dtype=F64), atol=1e-10, rtol=0)
    eye = torch.eye(3, dtype=F64).expand(5, 3, 3)
    torch.testing.assert_close(R_fit.transpose(1, 2) @ R_fit, eye, atol=1e-10, rtol=0)


def test_fit_rigid_zero_weight_outliers_do_not_matter():
    gen = torch.Generator().manual_seed(4)
    R = _random_rotations(2, gen)
    t = torch.randn(2, 3, generator=gen, dtype=F64)
    src = torch.randn(2, 40, 3, generator=gen, dtype=F64)
    moved = src @ R.transpose(1, 2) + t[:, None]
    moved[:, 30:] += 100 * torch.randn(2, 10, 3, generator=gen, dtype=F64)  # gross outliers
    moved[0, 39] = float("nan")  # even NaN on a zero-weight point must not leak
    w = torch.ones(2, 40, dtype=F64)
    w[:, 30:] = 0
    w[1, :30] = 2.5  # only relative weights matter
    R_fit, t_fit = fit_rigid(src, moved, w)
    torch.testing.assert_close(R_fit, R, atol=1e-8, rtol=0)
    torch.testing.assert_close(t_fit, t, atol=1e-8, rtol=0)
    R_bool, _ = fit_rigid(src, moved, w > 0)  # a bool mask works as 0/1 weights
    torch.testing.assert_close(R_bool, R, atol=1e-8, rtol=0)
    # Without the weights the outliers do pull the fit away (so the test above can fail).
    R_all, _ = fit_rigid(src[1:], moved[1:])
    assert (R_all - R[1:]).abs().max() > 1e-3


def test_fit_rigid_errors():
    x = torch.randn(2, 5, 3)
    with pytest.raises(ValueError, match="same shape"):
        fit_rigid(x, torch.randn(2, 6, 3))
    with pytest.raises(ValueError, match=r"shape \(B, N, 3\)"):
        fit_rigid(torch.randn(5, 3), torch.randn(5, 3))
    with pytest.raises(ValueError, match=r"weights must have shape"):
        fit_rigid(x, x, torch.ones(2, 4))
    w = torch.ones(2, 5)
    w[1] = 0
    with pytest.raises(ValueError, match=r"sample\(s\) \[1\] sum to zero"):
        fit_rigid(x, x, w)
    w[1, 0] = -1
    with pytest.raises(ValueError, match="non-negative"):
        fit_rigid(x, x, w)


def test_fit_rigid_is_differentiable():
    gen = torch.Generator().manual_seed(5)
    src = torch.randn(1, 6, 3, generator=gen, dtype=F64) * torch.tensor([3.0, 2.0, 1.0], dtype=F64)
    moved = src @ _rot_zyx(10, 20, 30).T + 0.01 * torch.randn(1, 6, 3, generator=gen, dtype=F64)
    moved.requires_grad_(True)
    assert torch.autograd.gradcheck(lambda m: fit_rigid(src, m), (moved,), eps=1e-6, atol=1e-5)


def test_rotation_error_deg():
    eye = torch.eye(3, dtype=F64)[None]
    assert rotation_error_deg(eye, eye).item() == pytest.approx(0.0, abs=1e-6)
    assert rotation_error_deg(_rot("z", 90)[None], eye).item() == pytest.approx(90.0, abs=1e-9)
    assert rotation_error_deg(_rot("x", 180)[None], eye).item() == pytest.approx(180.0, abs=1e-6)
    assert rotation_error_deg(eye, _rot("y", 37)[None]).item() == pytest.approx(37.0, abs=1e-9)
    # Round-off pushing the cosine just outside [-1, 1] must be clamped, not turned into NaN.
    near_180 = torch.diag(torch.tensor([1.0, -1.0, -1.0])) * (1 + 1e-5)
    near_0 = torch.eye(3) * (1 + 1e-5)
    out = rotation_error_deg(torch.stack([near_180, near_0]), torch.eye(3).expand(2, 3, 3))
    assert torch.isfinite(out).all()
    assert out[0].item() == pytest.approx(180.0) and out[1].item() == pytest.approx(0.0, abs=1e-3)


def test_translation_error():
    out = translation_error(
        torch.tensor([[3.0, 4.0, 0.0], [1.0, 1.0, 1.0]]), torch.tensor([[0.0, 0, 0], [1, 1, 1]])
    )
    torch.testing.assert_close(out, torch.tensor([5.0, 0.0]))
    with pytest.raises(ValueError, match=r"shape \(B, 3\)"):
        translation_error(torch.zeros(2, 4), torch.zeros(2, 4))


def test_euler_angles_xyz_round_trip():
    rng = np.random.default_rng(6)
    angles = rng.uniform(0, 45, size=(8, 3))
    R = torch.stack([_rot_zyx(*a) for a in angles])
    got = euler_angles_xyz(R)
    assert got.shape == (8, 3)
    np.testing.assert_allclose(got.numpy(), angles, atol=1e-9)
    # Same convention as scipy's extrinsic "xyz".
    np.testing.assert_allclose(
        got.numpy(), Rotation.from_matrix(R.numpy()).as_euler("xyz", degrees=True), atol=1e-9
    )
    # Unbatched input works too.
    np.testing.assert_allclose(euler_angles_xyz(R[0]).numpy(), angles[0], atol=1e-9)


def test_rigid_metrics():
    gen = torch.Generator().manual_seed(7)
    R_gt = torch.stack([_rot_zyx(10, 20, 30), _rot_zyx(40, 5, 25)])
    t_gt = torch.tensor([[0.1, -0.2, 0.3], [0.5, 0.0, -0.5]], dtype=F64)
    src = torch.randn(2, 64, 3, generator=gen, dtype=F64)
    flow = src @ R_gt.transpose(1, 2) + t_gt[:, None] - src
    out = rigid_metrics(src, flow, R_gt, t_gt)
    assert set(out) == {"rot_err_deg", "trans_err"}
    assert out["rot_err_deg"].shape == (2,)
    assert out["rot_err_deg"].max().item() < 1e-5 and out["trans_err"].max().item() < 1e-10

    # A prediction that is off by 10 degrees about z and by 0.2 in x, with garbage on masked points.
    R_off = _rot("z", 10) @ R_gt
    t_off = t_gt + torch.tensor([0.2, 0.0, 0.0], dtype=F64)
    flow_off = src @ R_off.transpose(1, 2) + t_off[:, None] - src
    mask = torch.ones(2, 64, dtype=torch.bool)
    mask[:, -5:] = False
    flow_off[:, -5:] = 1e3
    out = rigid_metrics(src, flow_off, R_gt, t_gt, mask)
    torch.testing.assert_close(out["rot_err_deg"], torch.full((2,), 10.0, dtype=F64), atol=1e-8, rtol=0)
    torch.testing.assert_close(out["trans_err"], torch.full((2,), 0.2, dtype=F64), atol=1e-8, rtol=0)
