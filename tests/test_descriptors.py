"""metareg.descriptors: FPFH against a plain-loop reference, matching, RANSAC, and the global stage
of register recovering a partial view in any pose."""

import math
import warnings

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import metareg.register as reg
from metareg import descriptors as D
from metareg.refine import rotation_angle_deg

pytestmark = pytest.mark.usefixtures("one_thread")


def _slow_angles(p, n, q, m):
    """(alpha, phi, theta) of one pair, written out with the Darboux frame of Rusu et al."""
    d = [q[i] - p[i] for i in range(3)]
    length = math.sqrt(sum(x * x for x in d))
    d = [x / length for x in d]
    dot = lambda a, b: sum(a[i] * b[i] for i in range(3))  # noqa: E731
    cross = lambda a, b: [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]  # noqa: E731
    if abs(dot(n, d)) >= abs(dot(m, d)):
        u, other = list(n), list(m)
    else:  # the frame at q, looking back at p
        u, other, d = list(m), list(n), [-x for x in d]
    v = cross(u, d)
    norm = math.sqrt(dot(v, v))
    v = [x / norm for x in v]
    w = cross(u, v)
    return dot(v, other), dot(u, d), math.atan2(dot(w, other), dot(u, other))


def _slow_fpfh(points, normals, radius):
    """FPFH by loops: every neighbour inside the radius (the tiny cloud has fewer than 100)."""
    N, B = len(points), D.BINS
    neighbours = [
        [(j, float(np.linalg.norm(points[j] - points[i]))) for j in range(N)
         if j != i and np.linalg.norm(points[j] - points[i]) < radius]
        for i in range(N)
    ]  # fmt: skip
    spfh = np.zeros((N, 3 * B))
    for i in range(N):
        for j, _ in neighbours[i]:
            alpha, phi, theta = _slow_angles(points[i], normals[i], points[j], normals[j])
            for c, (value, lo, hi) in enumerate(((alpha, -1, 1), (phi, -1, 1), (theta, -math.pi, math.pi))):
                b = min(max(int((value - lo) / (hi - lo) * B), 0), B - 1)
                spfh[i, c * B + b] += 1
        spfh[i] /= max(len(neighbours[i]), 1)
    out = spfh.copy()
    for i in range(N):
        for j, dist in neighbours[i]:
            out[i] += spfh[j] / dist / len(neighbours[i])
        for c in range(3):
            block = out[i, c * B : (c + 1) * B]
            if block.sum() > 0:
                out[i, c * B : (c + 1) * B] = 100 * block / block.sum()
    return out


def _tiny_cloud(n=40, seed=0):
    """Points on a bumpy sphere of radius about 3, with their oriented PCA normals."""
    g = np.random.default_rng(seed)
    x = g.normal(size=(n, 3))
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    x *= 3.0 + 0.3 * np.sin(3 * x[:, :1])
    return x, D.oriented_normals(x, k=8)


def test_fpfh_matches_the_plain_loop_reference():
    points, normals = _tiny_cloud()
    fast = D.fpfh(points, normals, radius=3.0)
    slow = _slow_fpfh(points, normals, radius=3.0)
    assert fast.shape == (40, 3 * D.BINS)
    np.testing.assert_allclose(fast, slow, atol=1e-9)
    np.testing.assert_allclose(fast.reshape(40, 3, -1).sum(axis=2), 100.0)


def test_pair_features_match_the_reference_and_do_not_depend_on_which_point_asks():
    g = np.random.default_rng(1)
    p, q = g.normal(size=(50, 3)), g.normal(size=(50, 3))
    n, m = g.normal(size=(50, 3)), g.normal(size=(50, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    m /= np.linalg.norm(m, axis=1, keepdims=True)
    fast = D.pair_features(p, n, q, m)
    slow = np.array([_slow_angles(*row) for row in zip(p, n, q, m)])
    np.testing.assert_allclose(fast, slow, atol=1e-12)
    np.testing.assert_allclose(D.pair_features(q, m, p, n), fast, atol=1e-12)


def test_descriptors_turn_with_the_cloud():
    points, normals = _tiny_cloud(200, seed=2)
    R = Rotation.from_rotvec([0.4, -2.2, 1.1]).as_matrix()
    turned = points @ R.T + np.array([5.0, -3.0, 2.0])
    a = D.fpfh(points, normals, 2.0)
    b = D.fpfh(turned, D.oriented_normals(turned, k=8), 2.0)
    # the same histograms, but for a pair's angle falling the other side of a bin edge by rounding
    assert np.abs(a - b).max(axis=1).mean() < 0.5


def test_downsample_keeps_one_centroid_per_cube():
    pts = np.array([[0.1, 0.1, 0.1], [0.3, 0.2, 0.1], [1.5, 0.1, 0.1], [1.6, 0.3, 0.2], [0.2, 0.4, 0.3]])
    out = D.downsample(pts, 1.0)
    np.testing.assert_allclose(out, [[0.2, 0.7 / 3, 0.5 / 3], [1.55, 0.2, 0.15]])
    with pytest.raises(ValueError, match="voxel must be positive"):
        D.downsample(pts, 0.0)
    with pytest.raises(ValueError, match="radius must be positive"):
        D.fpfh(pts, pts, -1.0)
    with pytest.raises(ValueError, match="points and normals must both be"):
        D.fpfh(pts, pts[:3], 1.0)
    with pytest.raises(ValueError, match="the same C"):
        D.match(np.zeros((4, 33)), np.zeros((5, 32)))


def test_match_keeps_mutual_nearest_descriptors_only():
    fs = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]])
    ft = np.array([[0.1, 0.0], [9.0, 0.0], [0.2, 0.1]])  # target 2 is near source 0 but 0 is nearer
    np.testing.assert_array_equal(D.match(fs, ft), [[0, 0], [1, 1]])
    assert len(D.match(fs, ft, mutual=False)) == 3


def test_ransac_finds_the_motion_among_mostly_wrong_matches():
    g = np.random.default_rng(3)
    R = Rotation.from_rotvec([2.0, 1.0, -0.5]).as_matrix()
    t = np.array([1.0, 2.0, 3.0])
    src = g.uniform(-10, 10, (200, 3))
    dst = src @ R.T + t + g.normal(0, 0.05, src.shape)
    wrong = g.random(200) < 0.8  # four matches in five are wrong
    dst[wrong] = g.uniform(-10, 10, (wrong.sum(), 3))
    found = D.ransac(src, dst, 0.5, np.random.default_rng(0))
    R_hat, t_hat, inliers = found[0]
    assert rotation_angle_deg(R_hat.T @ R) < 1.0 and np.linalg.norm(t_hat - t) < 0.3
    assert inliers >= 0.9 * (~wrong).sum()
    again = D.ransac(src, dst, 0.5, np.random.default_rng(0))
    np.testing.assert_array_equal(again[0][0], R_hat)  # a seeded generator: the same motions
    assert D.ransac(src[:2], dst[:2], 0.5, np.random.default_rng(0)) == []
    # matches that no motion brings together: no hypothesis, rather than one fitted to nothing
    scattered = D.ransac(src[:20], g.uniform(-1e3, 1e3, (20, 3)), 0.5, np.random.default_rng(0))
    assert all(np.isfinite(R_).all() and n >= 3 for R_, _, n in scattered)


def _partial_pair(R, keep=0.85, seed=0):
    """Two independent samplings of the lopsided block, each cropped around a point of its own."""
    from test_register_pose import LOPSIDED, _boxes

    g = np.random.default_rng(seed)
    t = np.array([120.0, -40.0, 75.0])
    clouds = []
    for n in (900, 1100):
        x = _boxes(n, g, LOPSIDED)
        d = np.linalg.norm(x - x[g.integers(n)], axis=1)
        clouds.append(x[np.argsort(d)[: int(keep * n)]])
    return clouds[0], clouds[1] @ R.T + t, t


def test_matched_hypotheses_recover_a_partial_view_in_any_pose():
    R = Rotation.from_rotvec([-1.9, 0.8, 1.7]).as_matrix()  # 152 degrees
    src, tgt, t = _partial_pair(R)
    center, scale = reg.normalisation(src)
    found = reg.matched_hypotheses((src - center) * scale, (tgt - center) * scale, np.random.default_rng(0))
    # a start inside the polish's reach, found without any start
    assert min(rotation_angle_deg(Rh.T @ R) for Rh, _ in found) < 10.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = reg.register(src, tgt, rigid=True)
        again = reg.register(src, tgt, rigid=True)
        alone = reg.register(src, tgt, rigid=True, matching=False)
    assert rotation_angle_deg(r.R.T @ R) < 1.0 and np.linalg.norm(r.t - t) < 1.0
    np.testing.assert_array_equal(r.R, again.R)  # deterministic for a seed
    assert any(c["start"].startswith("matched") for c in r.candidates)
    assert not any(c["start"].startswith("matched") for c in alone.candidates)
