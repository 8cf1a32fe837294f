"""Rigid geometry for ``register``: a robust Kabsch fit, ICP polish, normals and alignment quality.

Everything here works on numpy float64 arrays of one pair, (N, 3) points, in any units, and
uses scipy's k-d tree for nearest neighbours (exact, fast on millions of points, no distance
matrix). The batched torch ICP of :mod:`metareg.core.baselines` is the paper's baseline for the
tables; this module is the tool's.

    R, t, w = robust_kabsch(points, points + flow)           # flow -> rigid motion
    R, t, its = icp(source, target, R, t)                     # local polish
    quality = alignment_quality(source @ R.T + t, target, threshold)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial import cKDTree

__all__ = [
    "as_cloud",
    "kabsch",
    "robust_kabsch",
    "estimate_normals",
    "icp",
    "alignment_quality",
    "AlignmentQuality",
    "principal_axes_starts",
    "rotation_angle_deg",
    "compose",
    "rotation_grid",
    "icp_batch",
]


def as_cloud(x, name: str) -> np.ndarray:
    """(N, 3) float64 from any array-like, or a one-sentence ValueError naming the argument."""
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    try:
        x = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be an (N, 3) array of numbers.") from None
    if x.ndim != 2 or x.shape[1] != 3:
        raise ValueError(f"{name} must be an (N, 3) array of points, got shape {x.shape}.")
    if len(x) == 0:
        raise ValueError(f"{name} is an empty cloud (0 points).")
    bad = ~np.isfinite(x).all(axis=1)
    if bad.any():
        raise ValueError(
            f"{name} has {int(bad.sum())} points with NaN or infinite coordinates "
            f"(the first at row {int(np.flatnonzero(bad)[0])})."
        )
    return x


def kabsch(
    src: np.ndarray, dst: np.ndarray, weights: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Weighted least-squares rigid motion (R proper, t) with dst ~ src @ R.T + t.

    Args:
        src, dst: (N, 3) corresponding points; weights: (N,) non-negative, not all zero.
    Returns:
        R (3, 3), t (3,).
    """
    w = np.ones(len(src)) if weights is None else np.asarray(weights, dtype=np.float64)
    total = w.sum()
    if not total > 0:
        raise ValueError("cannot fit a rigid motion: every correspondence has weight zero.")
    w = w / total
    ms, md = w @ src, w @ dst
    H = (src - ms).T @ ((dst - md) * w[:, None])  # (3, 3) cross-covariance
    U, _, Vt = np.linalg.svd(H)
    # V U^T can be a reflection for noisy, near-planar data: flip the weakest axis (Umeyama).
    d = np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    return R, md - R @ ms


def robust_kabsch(
    src: np.ndarray, dst: np.ndarray, iterations: int = 5, weights: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rigid motion from correspondences, down-weighting those that disagree with the fit.

    Iteratively reweighted least squares with Cauchy weights w = 1 / (1 + (r / (2 sigma))^2),
    r the residual |R src + t - dst| of the current fit and sigma = 1.4826 x median(r) (a
    scale that ignores up to half the points being wrong). A network's flow is mostly right
    with a minority of points (outliers, a part it misread) far off: those stop pulling.

    Args:
        src, dst: (N, 3); iterations: reweighting rounds after the plain fit;
        weights: (N,) prior weights (e.g. 0 for points that must not count), default all ones.
    Returns:
        R (3, 3), t (3,), final weights (N,) in [0, 1] (times the prior).
    """
    prior = np.ones(len(src)) if weights is None else np.asarray(weights, dtype=np.float64)
    w = prior.copy()
    R, t = kabsch(src, dst, w)
    for _ in range(iterations):
        r = np.linalg.norm(src @ R.T + t - dst, axis=1)
        sigma = 1.4826 * np.median(r[prior > 0])
        if not sigma > 1e-12:  # an exact fit: nothing to reweight
            break
        w = prior / (1.0 + (r / (2.0 * sigma)) ** 2)
        R, t = kabsch(src, dst, w)
    return R, t, w


def rotation_angle_deg(R: np.ndarray) -> float:
    """Angle of a rotation matrix (geodesic distance from the identity), in degrees."""
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0))))


def compose(R2: np.ndarray, t2: np.ndarray, R1: np.ndarray, t1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The motion x -> R2 (R1 x + t1) + t2."""
    return R2 @ R1, R2 @ t1 + t2


def estimate_normals(points: np.ndarray, k: int = 16, tree: cKDTree | None = None) -> np.ndarray:
    """Unit normals (N, 3) by PCA of every point's k nearest neighbours (signs arbitrary).

    Point-to-plane ICP needs only the normal's line, not its orientation, so no sign is fixed.
    """
    tree = tree or cKDTree(points)
    k = min(k, len(points))
    _, idx = tree.query(points, k=k)
    nb = points[idx] - points[idx].mean(axis=1, keepdims=True)  # (N, k, 3)
    cov = np.einsum("nki,nkj->nij", nb, nb)
    _, vecs = np.linalg.eigh(cov)  # ascending eigenvalues: the first vector is the normal
    return vecs[:, :, 0]


def _point_to_plane_step(p: np.ndarray, q: np.ndarray, n: np.ndarray, w: np.ndarray):
    """One linearised point-to-plane update (small rotation w x, translation) for p -> q with normals n."""
    A = np.hstack([np.cross(p, n), n])  # (N, 6): d/d(omega, t) of (R p + t - q) . n at R = I
    b = -np.einsum("ij,ij->i", p - q, n)
    Aw = A * w[:, None]
    H = A.T @ Aw + 1e-9 * np.eye(6)
    x = np.linalg.solve(H, Aw.T @ b)
    omega, dt = x[:3], x[3:]
    theta = np.linalg.norm(omega)
    if theta < 1e-15:
        dR = np.eye(3)
    else:  # Rodrigues: the exact rotation of the linearised angle-axis step
        kx = np.array([[0, -omega[2], omega[1]], [omega[2], 0, -omega[0]], [-omega[1], omega[0], 0]]) / theta
        dR = np.eye(3) + np.sin(theta) * kx + (1 - np.cos(theta)) * kx @ kx
    return dR, dt


def icp(
    source: np.ndarray,
    target: np.ndarray,
    R: np.ndarray | None = None,
    t: np.ndarray | None = None,
    method: str = "point_to_plane",
    max_iterations: int = 40,
    tolerance: float = 1e-6,
    trim: float = 2.5,
    min_distance: float = 0.0,
    target_tree: cKDTree | None = None,
    target_normals: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, int]:
    """Local ICP polish from (R, t), robust to partial overlap and outliers.

    Every iteration matches each moved source point to its nearest target point and keeps the
    matches closer than max(trim x their median distance, min_distance): points with no
    counterpart (outside the overlap, outliers) are left out rather than dragging the fit. The
    update is a Kabsch fit (point-to-point) or a linearised point-to-plane step with target
    normals (estimated by PCA when not given), which converges in far fewer iterations on
    surfaces. Stops when the motion's update falls below ``tolerance`` (radians and units of
    the clouds' size, relative to the source's radius).

    Args:
        source (N, 3), target (M, 3): any units; R (3, 3), t (3,): the start (identity if None).
        method: 'point_to_plane' or 'point_to_point'.
    Returns:
        R, t, iterations used.
    """
    if method not in ("point_to_plane", "point_to_point"):
        raise ValueError(f"method must be 'point_to_plane' or 'point_to_point', got {method!r}.")
    R = np.eye(3) if R is None else np.asarray(R, dtype=np.float64)
    t = np.zeros(3) if t is None else np.asarray(t, dtype=np.float64)
    tree = target_tree or cKDTree(target)
    if method == "point_to_plane" and target_normals is None:
        target_normals = estimate_normals(target, tree=tree)
    size = float(np.linalg.norm(source - source.mean(0), axis=1).max()) or 1.0
    it = 0
    for it in range(1, max_iterations + 1):  # noqa: B007 (the count is returned)
        moved = source @ R.T + t
        d, j = tree.query(moved, k=1)
        keep = d <= max(trim * np.median(d), min_distance)
        if keep.sum() < 6:
            break
        if method == "point_to_point":
            dR, dt = kabsch(moved[keep], target[j[keep]])
        else:
            dR, dt = _point_to_plane_step(
                moved[keep], target[j[keep]], target_normals[j[keep]], np.ones(keep.sum())
            )
        R, t = compose(dR, dt, R, t)
        if np.radians(rotation_angle_deg(dR)) < tolerance and np.linalg.norm(dt) / size < tolerance:
            break
    return R, t, it


@dataclass
class AlignmentQuality:
    """How well a moved source lies on the target.

    Attributes:
        rms: RMS distance from every (evaluated) moved source point to its nearest target point.
        inlier_fraction: share of those points within ``threshold`` of the target.
        inlier_rms: RMS of the inliers' distances (the fit where the clouds overlap).
        threshold: the inlier distance, in the clouds' units.
        evaluated: how many source points were measured (a seeded subset for huge clouds).
        robust_cost: mean of min(d, threshold)^2 / threshold^2, in [0, 1]: 0 when every point
            lies on the target, 1 when none is within the threshold (the truncated quadratic
            that RANSAC-style methods score hypotheses by; unlike the inlier share it also
            prefers the tighter of two fits with the same inliers).
        inlier_plane_rms: RMS distance of the inliers to the target's surface (the plane through
            their nearest target point's 10 nearest neighbours), NaN unless asked for. Where two
            surfaces lie on each other it is well below the threshold; where they only cross (a
            wrong pose) near-uniform distances give about 0.45 of it, however small the overlap
            (one-sided views of training shapes, 2048 points a cloud: a median of 0.26-0.31 of
            the threshold in the true pose, 0.43-0.45 at 15 degrees off;
            ``benchmarks/registration.py --overlap-study``).
    """

    rms: float
    inlier_fraction: float
    inlier_rms: float
    threshold: float
    evaluated: int
    robust_cost: float
    inlier_plane_rms: float = float("nan")


def alignment_quality(
    moved: np.ndarray,
    target: np.ndarray | None,
    threshold: float,
    target_tree: cKDTree | None = None,
    plane: bool = False,
) -> AlignmentQuality:
    """Distances of a moved source (N, 3) to a target (M, 3): RMS, inlier share and inlier RMS
    (with ``plane``, also the inliers' distance to the target's surface)."""
    tree = target_tree or cKDTree(target)
    d, j = tree.query(moved, k=1)
    inl = d <= threshold
    plane_rms = float("nan")
    if plane and inl.sum() >= 3 and tree.n >= 3:
        target = tree.data
        _, nb = tree.query(target[j[inl]], k=min(10, tree.n))
        local = target[nb] - target[nb].mean(axis=1, keepdims=True)  # (I, 10, 3)
        normal = np.linalg.eigh(np.einsum("nki,nkj->nij", local, local))[1][:, :, 0]
        off = np.einsum("ni,ni->n", moved[inl] - target[j[inl]], normal)
        plane_rms = float(np.sqrt(np.mean(off**2)))
    return AlignmentQuality(
        rms=float(np.sqrt(np.mean(d**2))),
        inlier_fraction=float(inl.mean()),
        inlier_rms=float(np.sqrt(np.mean(d[inl] ** 2))) if inl.any() else float("nan"),
        threshold=float(threshold),
        evaluated=len(moved),
        robust_cost=float(np.mean(np.minimum(d / threshold, 1.0) ** 2)),
        inlier_plane_rms=plane_rms,
    )


def principal_axes_starts(source: np.ndarray, target: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """The four proper rotations that put the source's principal axes on the target's, each with
    the translation that puts the centroids together: (R, t) candidates that need no model.

    The axes are the eigenvectors of each cloud's covariance, ordered by variance; their signs are
    arbitrary, so every sign choice with det +1 is a candidate. Good starts for complete clouds of
    elongated shapes, meaningless for round ones or for small overlaps (the polish sorts them out).
    """
    cs, ct = source.mean(0), target.mean(0)
    _, vs = np.linalg.eigh(np.cov((source - cs).T))
    _, vt = np.linalg.eigh(np.cov((target - ct).T))
    out = []
    for signs in ((1, 1, 1), (1, -1, -1), (-1, 1, -1), (-1, -1, 1)):
        # det(vt D vs^T) = det(vt) det(vs) det(D): flip the last axis when the bases' handedness differs
        D = np.diag(signs).astype(float)
        R = vt @ D @ vs.T
        if np.linalg.det(R) < 0:
            D[2, 2] *= -1
            R = vt @ D @ vs.T
        out.append((R, ct - R @ cs))
    return out


def rotation_grid(turned: bool = False) -> np.ndarray:
    """(60, 3, 3) rotations spread evenly over all of SO(3): the icosahedron's rotation group,
    the identity first.

    Every rotation lies within 44.3 degrees of one of them (31 at the median, measured on
    20,000 random rotations): within the reach of the network, trained on motions of up to 45
    degrees per axis, and of a local polish from most of them. With ``turned``, the group turned
    so that its rotations sit in the first group's deepest holes (used together: 120 rotations,
    every rotation within 40 degrees, 25 at the median).
    """
    from scipy.spatial.transform import Rotation

    group = Rotation.create_group("I").as_matrix()
    first = int(np.argmax(np.trace(group, axis1=1, axis2=2)))
    group = np.concatenate([group[first : first + 1], np.delete(group, first, axis=0)])
    if turned:
        hole = Rotation.from_rotvec([-0.42838441, -1.11705029, -2.90425147]).as_matrix()
        group = group @ hole
    return group


def _rodrigues(omega: np.ndarray) -> np.ndarray:
    """(H, 3, 3) rotations of (H, 3) angle-axis vectors."""
    theta = np.linalg.norm(omega, axis=1)
    k = omega / np.maximum(theta, 1e-15)[:, None]
    K = np.zeros((len(omega), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    K = K - K.transpose(0, 2, 1)
    s, c = np.sin(theta)[:, None, None], np.cos(theta)[:, None, None]
    return np.eye(3)[None] + s * K + (1 - c) * K @ K


def icp_batch(
    source: np.ndarray,
    R: np.ndarray,
    t: np.ndarray,
    target_tree: cKDTree,
    target_normals: np.ndarray,
    iterations: int = 10,
    trim: float = 2.5,
    min_distance: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Point-to-plane ICP from H starts at once: the same rule as :func:`icp`, vectorised.

    Every iteration queries the target's k-d tree once for all H moved copies of the source and
    solves H 6 x 6 systems together, so a few dozen starts cost about as much as a few single
    ones. A fixed number of iterations (no tolerance): it screens starts, it does not finish them.

    Args:
        source: (N, 3); R: (H, 3, 3) and t: (H, 3) the starts; target_tree: k-d tree of the
            target (M, 3) points, target_normals (M, 3) their normals.
    Returns:
        R (H, 3, 3), t (H, 3) after the iterations.
    """
    R, t = np.array(R, dtype=np.float64), np.array(t, dtype=np.float64)
    target = target_tree.data
    H, N = len(R), len(source)
    for _ in range(int(iterations)):
        # Batched matrix products rather than einsum: the same sums, several times faster here.
        moved = source @ R.transpose(0, 2, 1) + t[:, None]  # (H, N, 3)
        d, j = target_tree.query(moved.reshape(-1, 3), k=1)
        d, j = d.reshape(H, N), j.reshape(H, N)
        w = (d <= np.maximum(trim * np.median(d, axis=1, keepdims=True), min_distance)).astype(np.float64)
        q, n = target[j], target_normals[j]  # (H, N, 3)
        A = np.concatenate([np.cross(moved, n), n], axis=2)  # (H, N, 6)
        b = -((moved - q) * n).sum(axis=2)  # (H, N)
        AwT = (A * w[..., None]).transpose(0, 2, 1)  # (H, 6, N)
        system = AwT @ A + 1e-9 * np.eye(6)[None]
        rhs = (AwT @ b[..., None])[..., 0]
        try:
            x = np.linalg.solve(system, rhs[..., None])[..., 0]  # (H, 6)
        except np.linalg.LinAlgError:  # a start kept too few matches to fix a motion: it stays put
            x = np.zeros((H, 6))
            for h in range(H):
                try:
                    x[h] = np.linalg.solve(system[h], rhs[h])
                except np.linalg.LinAlgError:
                    pass
        dR = _rodrigues(x[:, :3])
        R = dR @ R
        t = (dR @ t[..., None])[..., 0] + x[:, 3:]
    return R, t
