"""Global registration from local geometry: FPFH descriptors, matches and a RANSAC consensus.

``register(rigid=True)`` searches rotations by ICP from starts spread over SO(3); a start
converges only where the overlapping parts dominate the nearest-neighbour matches, which two
partial views of an object break. This module finds poses that need no start: it describes the
surface around every point of each cloud, matches the descriptions across the clouds and fits
rigid motions to random triples of matches, keeping those most matches agree with.

    src_d, tgt_d = downsample(src, voxel), downsample(tgt, voxel)       # (S, 3), (T, 3)
    fs = fpfh(src_d, orient_normals(src_d, estimate_normals(src_d)), radius)   # (S, 33)
    pairs = match(fs, ft)                                               # (K, 2) mutual nearest
    hypotheses = ransac(src_d[pairs[:, 0]], tgt_d[pairs[:, 1]], threshold, rng)

The descriptor is the Fast Point Feature Histogram of Rusu, Blodow and Beetz (ICRA 2009): for a
point p with normal n and every neighbour q (normal m) within ``radius``, the Darboux frame
u = n, v = u x (q - p) / |q - p|, w = u x v gives three angles, alpha = v . m,
phi = u . (q - p) / |q - p| and theta = atan2(w . m, u . m), each binned into 11 bins (the
"simplified" histogram, SPFH); the FPFH of p adds to its own SPFH the SPFHs of its neighbours
weighted by the inverse distance. Of each pair, the point whose normal makes the smaller angle
with the line joining them is the frame's origin, so the pair's angles do not depend on which
point was asked.

Normals by PCA have arbitrary signs, and FPFH depends on them: here they point away from the
cloud's centroid (:func:`orient_normals`), which turns with the cloud, so the descriptors of a
turned cloud are the same.

Everything is numpy on one pair, (N, 3) float64, with scipy's k-d tree for the neighbours in
space (as :mod:`metareg.refine`) and an exhaustive search for the nearest descriptor (33
dimensions, where a tree prunes little); RANSAC draws from the generator it is given
(deterministic for a seed).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .refine import estimate_normals

__all__ = [
    "BINS",
    "downsample",
    "orient_normals",
    "oriented_normals",
    "pair_features",
    "fpfh",
    "match",
    "ransac",
]

#: Bins per angle of the histogram (three angles: 3 x BINS channels).
BINS = 11


def downsample(points: np.ndarray, voxel: float) -> np.ndarray:
    """The centroid of the points in each occupied cube of side ``voxel``, (V, 3), in the order of
    the cubes' first points: an even density whatever the scan's, so that histograms of two scans
    count comparable neighbourhoods."""
    if not voxel > 0:
        raise ValueError(f"voxel must be positive, got {voxel}.")
    keys = np.floor((points - points.min(axis=0)) / voxel).astype(np.int64)
    _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    sums = np.zeros((len(first), 3))
    np.add.at(sums, inverse, points)
    centroids = sums / np.bincount(inverse, minlength=len(first))[:, None]
    return centroids[np.argsort(first, kind="stable")]


def orient_normals(points: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """The normals (N, 3) with signs flipped to point away from the points' centroid."""
    outward = np.einsum("ni,ni->n", points - points.mean(axis=0), normals)
    return normals * np.where(outward < 0, -1.0, 1.0)[:, None]


def pair_features(p: np.ndarray, n: np.ndarray, q: np.ndarray, m: np.ndarray) -> np.ndarray:
    """The three angles (alpha, phi, theta) of V point pairs, (V, 3), from points p, q and unit
    normals n, m (each (V, 3)); the frame sits at the point whose normal is closer to the line
    joining them (see the module docstring). Coincident points give zeros."""
    d = q - p
    dist = np.sqrt(np.einsum("vi,vi->v", d, d))
    d = d / np.maximum(dist, 1e-12)[:, None]
    nd, md = np.einsum("vi,vi->v", n, d), np.einsum("vi,vi->v", m, d)
    # The origin is the point whose normal makes the smaller angle with the line through both;
    # seen from q, the line points the other way.
    swap = (np.abs(nd) < np.abs(md))[:, None]
    u, other = np.where(swap, m, n), np.where(swap, n, m)
    d = np.where(swap, -d, d)
    phi = np.where(swap[:, 0], -md, nd)  # u . d
    # v = u x d / |u x d|, w = u x v; alpha = v . m', theta = atan2(w . m', u . m')
    v = np.cross(u, d)
    v /= np.maximum(np.sqrt(np.einsum("vi,vi->v", v, v)), 1e-12)[:, None]
    w = np.cross(u, v)
    alpha = np.einsum("vi,vi->v", v, other)
    theta = np.arctan2(np.einsum("vi,vi->v", w, other), np.einsum("vi,vi->v", u, other))
    out = np.stack([alpha, phi, theta], axis=1)
    out[dist <= 1e-12] = 0.0
    return out


def _bins(features: np.ndarray) -> np.ndarray:
    """Bin indices (..., 3) of (alpha, phi, theta): alpha and phi in [-1, 1], theta in [-pi, pi]."""
    scaled = (features + np.array([1.0, 1.0, np.pi])) / np.array([2.0, 2.0, 2 * np.pi])
    return np.clip((scaled * BINS).astype(np.int64), 0, BINS - 1)


def fpfh(
    points: np.ndarray,
    normals: np.ndarray,
    radius: float,
    max_neighbours: int = 100,
    tree: cKDTree | None = None,
) -> np.ndarray:
    """Fast Point Feature Histograms (N, 3 * BINS) of a cloud (see the module docstring).

    Args:
        points: (N, 3); normals: (N, 3) unit normals, oriented (:func:`orient_normals`).
        radius: the neighbourhood of each point; max_neighbours: at most this many nearest
            neighbours inside it count.
        tree: a k-d tree of ``points``, built when not given.
    Returns:
        (N, 3 * BINS): each angle's histogram sums to 100 (a point with no neighbour: zeros).
    """
    if not radius > 0:
        raise ValueError(f"radius must be positive, got {radius}.")
    if normals.shape != points.shape or points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(
            f"points and normals must both be (N, 3) arrays, got shapes {points.shape} and {normals.shape}."
        )
    from scipy.sparse import csr_matrix

    N = len(points)
    tree = tree or cKDTree(points)
    k = min(max_neighbours + 1, N)
    dist, idx = tree.query(points, k=k, distance_upper_bound=radius)
    dist, idx = dist.reshape(N, k)[:, 1:], idx.reshape(N, k)[:, 1:]  # the nearest is the point itself
    row, slot = np.nonzero(idx < N)  # the V (point, neighbour) pairs inside the radius
    col, dist = idx[row, slot], dist[row, slot]
    feats = pair_features(points[row], normals[row], points[col], normals[col])  # (V, 3)
    cells = row[:, None] * (3 * BINS) + _bins(feats) + np.arange(3) * BINS  # (V, 3) flat histogram cells
    spfh = np.bincount(cells.reshape(-1), minlength=N * 3 * BINS).reshape(N, 3 * BINS).astype(np.float64)
    count = np.maximum(np.bincount(row, minlength=N), 1)[:, None]  # (N, 1)
    spfh /= count
    # FPFH(p) = SPFH(p) + (1 / k) sum over neighbours q of SPFH(q) / |p - q|
    weight = csr_matrix((1.0 / np.maximum(dist, 1e-12), (row, col)), shape=(N, N))
    out = (spfh + (weight @ spfh) / count).reshape(N, 3, BINS)
    total = out.sum(axis=2, keepdims=True)
    return (100.0 * out / np.where(total > 0, total, 1.0)).reshape(N, 3 * BINS)


def _nearest(queries: np.ndarray, points: np.ndarray, chunk: int = 1024) -> np.ndarray:
    """Index of the nearest of ``points`` (M, C) for every query (Q, C), by exhaustive search:
    in 33 dimensions a k-d tree prunes little, and a matrix product per chunk of queries is faster."""
    pp = np.einsum("mc,mc->m", points, points)
    out = np.empty(len(queries), dtype=np.int64)
    for s in range(0, len(queries), chunk):
        q = queries[s : s + chunk]
        out[s : s + chunk] = np.argmin(pp[None] - 2.0 * q @ points.T, axis=1)  # |q|^2 ranks nothing
    return out


def match(source_features: np.ndarray, target_features: np.ndarray, mutual: bool = True) -> np.ndarray:
    """Correspondences (K, 2) of source and target indices by nearest descriptors.

    Every source descriptor's nearest target descriptor; with ``mutual``, only pairs that are each
    other's nearest (fewer matches, far fewer of them wrong).
    """
    if (
        source_features.ndim != 2
        or target_features.ndim != 2
        or source_features.shape[1] != target_features.shape[1]
    ):
        raise ValueError(
            f"source_features and target_features must be (N, C) and (M, C) arrays with the same C, got "
            f"shapes {source_features.shape} and {target_features.shape}."
        )
    to_target = _nearest(source_features, target_features)
    pairs = np.stack([np.arange(len(source_features)), to_target], axis=1)
    if mutual:
        to_source = _nearest(target_features, source_features)
        pairs = pairs[to_source[to_target] == pairs[:, 0]]
    return pairs


def _kabsch_batch(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares rigid motions (H, 3, 3), (H, 3) with b ~ R a + t, from (H, k, 3) point sets."""
    ma, mb = a.mean(axis=1, keepdims=True), b.mean(axis=1, keepdims=True)
    H = np.einsum("hki,hkj->hij", a - ma, b - mb)  # (H, 3, 3) cross-covariance
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.einsum("hji,hkj->hik", Vt, U)))
    d = np.where(d == 0, 1.0, d)
    D = np.zeros_like(H)
    D[:, 0, 0], D[:, 1, 1], D[:, 2, 2] = 1.0, 1.0, d
    R = np.einsum("hji,hjk,hlk->hil", Vt, D, U)  # V D U^T
    return R, mb[:, 0] - np.einsum("hij,hj->hi", R, ma[:, 0])


def ransac(
    source: np.ndarray,
    target: np.ndarray,
    threshold: float,
    rng: np.random.Generator,
    hypotheses: int = 20000,
    keep: int = 10,
    edge_ratio: float = 0.9,
) -> list[tuple[np.ndarray, np.ndarray, int]]:
    """Rigid motions that many correspondences agree with: RANSAC on random triples.

    Triples whose three pairwise distances differ by more than ``edge_ratio`` between the clouds
    cannot be moved onto each other and are dropped before any fit; each remaining triple's
    Kabsch motion counts the correspondences it brings within ``threshold``; the ``keep`` best are
    refitted on their inliers.

    Args:
        source, target: (K, 3) matched points (row i of each is one correspondence), K >= 3.
        threshold: inlier distance; rng: the triples' generator.
        hypotheses: triples drawn.
    Returns:
        up to ``keep`` (R (3, 3), t (3,), inlier count), most inliers first; only motions that at
        least three matches agree with.
    """
    K = len(source)
    if K < 3:
        return []
    triples = rng.integers(0, K, size=(hypotheses, 3))
    a, b = source[triples], target[triples]  # (H, 3, 3)
    ea = np.linalg.norm(a - np.roll(a, 1, axis=1), axis=2)
    eb = np.linalg.norm(b - np.roll(b, 1, axis=1), axis=2)
    ok = (np.minimum(ea, eb) >= edge_ratio * np.maximum(ea, eb)).all(axis=1) & (ea > threshold).all(axis=1)
    if not ok.any():
        return []
    R, t = _kabsch_batch(a[ok], b[ok])
    out = []
    # Inlier counts in chunks: (H, K) distances at once would be large for many matches.
    counts = np.empty(len(R), dtype=np.int64)
    step = max(1, 4_000_000 // max(K, 1))
    for s in range(0, len(R), step):
        moved = np.einsum("hij,kj->hki", R[s : s + step], source) + t[s : s + step, None]
        counts[s : s + step] = (np.linalg.norm(moved - target[None], axis=2) < threshold).sum(axis=1)
    for h in np.argsort(-counts, kind="stable")[:keep]:
        if counts[h] < 3:  # a motion that not even three matches agree with is no pose to refit
            break
        inl = np.linalg.norm(source @ R[h].T + t[h] - target, axis=1) < threshold
        Rf, tf = _kabsch_batch(source[inl][None], target[inl][None])
        out.append((Rf[0], tf[0], int(counts[h])))
    return out


def oriented_normals(points: np.ndarray, tree: cKDTree | None = None, k: int = 16) -> np.ndarray:
    """PCA normals (:func:`metareg.refine.estimate_normals`) pointing away from the centroid."""
    return orient_normals(points, estimate_normals(points, k=k, tree=tree))
