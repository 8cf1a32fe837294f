"""A small vectorised ray caster for the synthetic scene-flow sets (FlyingShapes3D, KITTI-like).

Why not trimesh's ray module: without Embree it falls back to an R-tree over triangles queried with each
ray's bounding box, and a 35 m ray's box covers most of a scene, so every ray tests most triangles.
Scenes here are made of parts (boxes, cylinders, ...), each with a tight bounding box, so a two-level
box test (object, then part) followed by Moller-Trumbore on the few surviving triangles is much cheaper.
"""

from __future__ import annotations

import numpy as np

_MAX_PAIRS = 1 << 21  # rays x triangles per Moller-Trumbore chunk (bounds memory to ~100 MB)


def _slab(
    origins: np.ndarray, inv_d: np.ndarray, lo: np.ndarray, hi: np.ndarray, t_max: np.ndarray
) -> np.ndarray:
    """Boolean (R,): does each ray hit the box [lo, hi] before t_max?"""
    with np.errstate(invalid="ignore"):
        t0 = (lo - origins) * inv_d
        t1 = (hi - origins) * inv_d
    tn = np.nanmax(np.minimum(t0, t1), axis=1)
    tf = np.nanmin(np.maximum(t0, t1), axis=1)
    return (tf >= np.maximum(tn, 0.0)) & (tn <= t_max)


def _moller_trumbore(o: np.ndarray, d: np.ndarray, tri: np.ndarray, t_best: np.ndarray):
    """Nearest hits of rays (R, 3) against triangles (F, 3, 3): returns t (R,) (inf: none) and face (R,)."""
    e1 = tri[:, 1] - tri[:, 0]  # (F, 3)
    e2 = tri[:, 2] - tri[:, 0]
    t_out = np.full(len(o), np.inf)
    f_out = np.full(len(o), -1)
    step = max(1, _MAX_PAIRS // max(len(tri), 1))
    for s in range(0, len(o), step):
        oo, dd = o[s : s + step, None], d[s : s + step, None]  # (r, 1, 3)
        p = np.cross(dd, e2[None])  # (r, F, 3)
        det = (p * e1[None]).sum(-1)
        ok = np.abs(det) > 1e-12
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        tv = oo - tri[None, :, 0]
        u = (tv * p).sum(-1) * inv
        q = np.cross(tv, e1[None])
        v = (dd * q).sum(-1) * inv
        t = (q * e2[None]).sum(-1) * inv
        hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-6)
        t = np.where(hit, t, np.inf)
        j = t.argmin(1)
        tj = t[np.arange(len(t)), j]
        t_out[s : s + step] = tj
        f_out[s : s + step] = np.where(np.isfinite(tj), j, -1)
    better = t_out < t_best
    return np.where(better, t_out, np.inf), np.where(better, f_out, -1)


class RayScene:
    """A scene of objects, each a list of parts (vertices (V, 3), faces (F, 3)), in one coordinate frame."""

    def __init__(self):
        self.objects: list[list[np.ndarray]] = []  # per object: list of (F, 3, 3) triangle arrays
        self.boxes: list[tuple[np.ndarray, np.ndarray]] = []

    def add(self, parts) -> int:
        """Add an object (list of (vertices, faces) parts); returns its id."""
        tris = [np.asarray(v, float)[np.asarray(f)] for v, f in parts]
        self.objects.append(tris)
        allv = np.concatenate([t.reshape(-1, 3) for t in tris])
        self.boxes.append((allv.min(0) - 1e-6, allv.max(0) + 1e-6))
        return len(self.objects) - 1

    def cast(self, origins: np.ndarray, dirs: np.ndarray, t_max: float = np.inf):
        """Nearest hit of each ray. origins (R, 3) or (3,), dirs (R, 3) unit vectors.

        Returns t (R,) hit distance (inf: no hit within t_max) and object id (R,) (-1: no hit).
        """
        d = np.asarray(dirs, float)
        o = np.broadcast_to(np.asarray(origins, float), d.shape)
        with np.errstate(divide="ignore"):
            inv_d = 1.0 / d
        t_best = np.full(len(d), float(t_max))
        obj = np.full(len(d), -1)
        for k, tris in enumerate(self.objects):
            lo, hi = self.boxes[k]
            rays = np.flatnonzero(_slab(o, inv_d, lo, hi, t_best))
            if len(rays) == 0:
                continue
            for tri in tris:
                plo, phi = tri.reshape(-1, 3).min(0) - 1e-6, tri.reshape(-1, 3).max(0) + 1e-6
                r = rays[_slab(o[rays], inv_d[rays], plo, phi, t_best[rays])]
                if len(r) == 0:
                    continue
                t, _ = _moller_trumbore(o[r], d[r], tri, t_best[r])
                better = np.isfinite(t)
                t_best[r[better]] = t[better]
                obj[r[better]] = k
        t_best[obj < 0] = np.inf
        return t_best, obj
