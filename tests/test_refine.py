"""metareg.refine: the rigid fits, the ICP polish, normals and the quality numbers of register."""

import numpy as np
import pytest

from metareg.data.modelnet import euler_to_matrix
from metareg.refine import (
    alignment_quality,
    estimate_normals,
    icp,
    kabsch,
    robust_kabsch,
    rotation_angle_deg,
)


def _box_surface(n, rng, size=(4.0, 2.0, 1.0)):
    """Points uniform on the surface of a box (a shape with planes and edges, unlike a blob)."""
    size = np.asarray(size)
    areas = np.array([size[1] * size[2], size[0] * size[2], size[0] * size[1]]).repeat(2)
    face = rng.choice(6, n, p=areas / areas.sum())
    p = rng.uniform(-0.5, 0.5, (n, 3)) * size
    axis = face // 2
    p[np.arange(n), axis] = np.where(face % 2, 0.5, -0.5) * size[axis]
    return p


def test_kabsch_is_exact_and_proper():
    g = np.random.default_rng(0)
    src = g.normal(size=(50, 3))
    R = euler_to_matrix(0.4, -1.0, 2.0)
    t = np.array([1.0, -2.0, 3.0])
    R_fit, t_fit = kabsch(src, src @ R.T + t)
    np.testing.assert_allclose(R_fit, R, atol=1e-10)
    np.testing.assert_allclose(t_fit, t, atol=1e-10)
    # A mirrored target: the best *proper* rotation, never a reflection.
    R_m, _ = kabsch(src, src * [1, 1, -1])
    assert np.linalg.det(R_m) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="every correspondence has weight zero"):
        kabsch(src, src, np.zeros(50))


def test_robust_kabsch_ignores_a_wrong_minority():
    g = np.random.default_rng(1)
    src = g.normal(size=(200, 3)) * 5
    R = euler_to_matrix(0.3, 0.2, -0.5)
    dst = src @ R.T + [0.5, 0, 0]
    dst[:60] += g.normal(size=(60, 3)) * 8  # 30 % of the flow is wrong, by metres
    plain, _ = kabsch(src, dst)
    robust, t, w = robust_kabsch(src, dst, iterations=10)
    assert rotation_angle_deg(plain.T @ R) > 2
    assert rotation_angle_deg(robust.T @ R) < 0.05
    np.testing.assert_allclose(t, [0.5, 0, 0], atol=0.02)
    assert w[:60].mean() < 0.05 and w[60:].mean() > 0.9


def test_rotation_angle():
    assert rotation_angle_deg(np.eye(3)) == 0.0
    assert rotation_angle_deg(euler_to_matrix(0, 0, np.radians(30))) == pytest.approx(30.0)


def test_normals_of_a_plane():
    g = np.random.default_rng(2)
    p = np.c_[g.uniform(-1, 1, (300, 2)), np.zeros(300)]
    n = estimate_normals(p, k=10)
    np.testing.assert_allclose(np.abs(n[:, 2]), 1.0, atol=1e-9)


@pytest.mark.parametrize("method", ["point_to_plane", "point_to_point"])
def test_icp_aligns_independent_samplings(method):
    g = np.random.default_rng(3)
    src, tgt0 = _box_surface(1500, g), _box_surface(1500, g)  # different points of one surface
    R = euler_to_matrix(*np.radians([8.0, -6.0, 5.0]))
    t = np.array([0.2, -0.1, 0.15])
    R_fit, t_fit, its = icp(src, tgt0 @ R.T + t, method=method, max_iterations=100)
    assert rotation_angle_deg(R_fit.T @ R) < 0.5
    np.testing.assert_allclose(t_fit, t, atol=0.03)
    assert its < 100


def test_icp_with_partial_overlap_and_outliers():
    g = np.random.default_rng(4)
    src, tgt0 = _box_surface(2000, g), _box_surface(2000, g)
    src = src[src[:, 0] < 1.0]  # the source misses a quarter of the box
    tgt0 = np.vstack([tgt0, g.uniform(-2, 2, (150, 3))])  # the target has outliers
    R = euler_to_matrix(*np.radians([5.0, 4.0, -6.0]))
    t = np.array([0.1, 0.05, -0.1])
    R_fit, t_fit, _ = icp(src, tgt0 @ R.T + t)
    assert rotation_angle_deg(R_fit.T @ R) < 0.5
    np.testing.assert_allclose(t_fit, t, atol=0.03)


def test_icp_rejects_unknown_method():
    with pytest.raises(ValueError, match="method must be 'point_to_plane' or 'point_to_point'"):
        icp(np.zeros((5, 3)), np.zeros((5, 3)), method="plane")


def test_alignment_quality_by_hand():
    target = np.array([[0.0, 0, 0], [10.0, 0, 0]])
    moved = np.array([[0.1, 0, 0], [0.0, 0.3, 0], [10.0, 0, 2.0], [5.0, 0, 0]])
    q = alignment_quality(moved, target, threshold=0.5)
    # distances 0.1, 0.3, 2, 5: two within 0.5
    assert q.inlier_fraction == 0.5 and q.evaluated == 4 and q.threshold == 0.5
    assert q.rms == pytest.approx(np.sqrt((0.01 + 0.09 + 4 + 25) / 4))
    assert q.inlier_rms == pytest.approx(np.sqrt((0.01 + 0.09) / 2))
    none = alignment_quality(moved + 100, target, threshold=0.5)
    assert none.inlier_fraction == 0.0 and np.isnan(none.inlier_rms)
