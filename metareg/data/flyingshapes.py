"""FlyingShapes3D: a small FlyingThings3D-like scene-flow set, written in FlowNet3D's npz format.

A scene is a floor, a back wall and a few large background boxes (static), plus 3-6 SynthShapes40 objects
(random category, size, orientation), each with its own rigid motion between the frames; the camera
moves too. Each frame is seen by a pinhole camera (x right, y down, z forward, as FlyingThings3D's camera
coordinates): points are ray-cast hits at random pixel positions (so occlusion happens), with depth
z < 35 m, 8192 per frame; frame 2 uses its own random pixels, so there is no point correspondence.

GT flow of a frame-1 point x on object k: A_k x - x with A_k = E^-1 M_k (M_k the object's motion in
camera-1 coordinates, identity for the background; E the camera-2 pose), i.e. its position in camera-2
coordinates minus x. valid_mask1 is False where x + flow leaves camera 2's view (outside the image or
beyond 35 m) or is hidden in frame 2 (a ray from camera 2 to it hits something first).

Colours (in [0, 1]) are a per-object base colour with a checker texture fixed to the object's surface,
so a surface point has the same colour in both frames.

Files: root/TRAIN_00000.npz ... / TEST_00000.npz ... with points1, points2, color1, color2 (8192, 3)
float32, flow (8192, 3) float32, valid_mask1 (8192,) bool.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from .raycast import RayScene
from .synthshapes import GENERATORS, MODELNET40_CATEGORIES


def random_rotation(rng: np.random.Generator, max_angle: float | None = None) -> np.ndarray:
    """(3, 3) rotation: uniform over SO(3) if max_angle is None, else a random axis and angle <= max_angle."""
    if max_angle is None:
        q, r = np.linalg.qr(rng.normal(size=(3, 3)))
        q = q * np.sign(np.diag(r))
        return q if np.linalg.det(q) > 0 else -q
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    a = rng.uniform(-max_angle, max_angle)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * K @ K


def rigid(R: np.ndarray, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def apply(T: np.ndarray, p: np.ndarray) -> np.ndarray:
    return p @ T[:3, :3].T + T[:3, 3]


def quad(p0, p1, p2, p3):
    """Two-triangle part (vertices, faces) of the quadrilateral p0 p1 p2 p3."""
    return np.array([p0, p1, p2, p3], float), np.array([[0, 1, 2], [0, 2, 3]])


def box_part(lo, hi, T: np.ndarray | None = None):
    """Axis-aligned box [lo, hi] (then moved by T) as a (vertices, faces) part."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    v = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    f = np.array(
        [
            [0, 1, 3],
            [0, 3, 2],
            [4, 6, 7],
            [4, 7, 5],
            [0, 4, 5],
            [0, 5, 1],
            [2, 3, 7],
            [2, 7, 6],
            [0, 2, 6],
            [0, 6, 4],
            [1, 5, 7],
            [1, 7, 3],
        ]
    )
    return (apply(T, v) if T is not None else v), f


def synth_object_parts(rng: np.random.Generator, size: float, label: int | None = None):
    """Parts (list of (vertices, faces)) of a random SynthShapes40 object centred at 0, max radius `size`."""
    label = int(rng.integers(40)) if label is None else label
    meshes = GENERATORS[MODELNET40_CATEGORIES[label]](rng)
    allv = np.concatenate([m.vertices for m in meshes])
    c = (allv.min(0) + allv.max(0)) / 2
    s = size / np.linalg.norm(allv - c, axis=1).max()
    return [((m.vertices - c) * s, m.faces) for m in meshes], label


def checker(p: np.ndarray, cell: float) -> np.ndarray:
    """(N,) in {0, 1}: a 3-D checker pattern of the given cell size."""
    return (np.floor(p / cell).astype(np.int64).sum(1) % 2).astype(np.float32)


class TwoFrameScene:
    """Objects in sensor-1 coordinates with per-object motions M_k and a sensor-2 pose E (sensor-2 -> 1)."""

    def __init__(self, E: np.ndarray):
        self.E = E
        self.E_inv = np.linalg.inv(E)
        self.parts, self.motions, self.colors, self.cells = [], [], [], []

    def add(self, parts, motion: np.ndarray, color, cell: float) -> None:
        self.parts.append(parts)
        self.motions.append(motion)
        self.colors.append(np.asarray(color, np.float32))
        self.cells.append(cell)

    def frame(self, k: int) -> RayScene:
        """Ray scene of frame k (1: sensor-1 coordinates, 2: everything moved, in sensor-2 coordinates)."""
        scene = RayScene()
        for parts, M in zip(self.parts, self.motions):
            T = np.eye(4) if k == 1 else self.E_inv @ M
            scene.add([(apply(T, v), f) for v, f in parts])
        return scene

    def to_frame2(self, obj: np.ndarray, p: np.ndarray) -> np.ndarray:
        """Positions in sensor-2 coordinates (N, 3) of frame-1 points p (N, 3) on objects obj (N,)."""
        out = np.empty_like(p)
        for k in np.unique(obj):
            m = obj == k
            out[m] = apply(self.E_inv @ self.motions[k], p[m])
        return out

    def colour(self, obj: np.ndarray, tex: np.ndarray) -> np.ndarray:
        """(N, 3) colours of points with texture coordinates tex (their frame-1 positions)."""
        base = np.stack(self.colors)[obj]
        cells = np.asarray(self.cells)[obj]
        chk = (np.floor(tex / cells[:, None]).astype(np.int64).sum(1) % 2).astype(np.float32)
        return np.clip(base * (0.75 + 0.25 * chk[:, None]), 0, 1).astype(np.float32)


def render_two_frames(
    scene: TwoFrameScene,
    rays: Callable[[np.random.Generator, int], np.ndarray],
    keep: Callable[[np.ndarray, np.ndarray], np.ndarray],
    in_view: Callable[[np.ndarray], np.ndarray],
    num_points: int | None,
    rng: np.random.Generator,
    max_range: float,
    n_rays: int,
):
    """Cast both frames and compute flow and validity.

    rays(rng, n) -> (n, 3) unit directions in sensor coordinates; keep(points, obj) -> (n,) bool filter
    (depth cap, ground removal); in_view(points in sensor-2 coords) -> (n,) bool. num_points None keeps
    every kept hit (LiDAR), else exactly num_points per frame (sampled with replacement if too few).
    Returns p1, obj1, p2, obj2, tex2, flow, valid.
    """
    out = []
    for k in (1, 2):
        rs = scene.frame(k)
        pts, objs = [], []
        total = 0
        for _ in range(6):  # cast more rays until enough points pass the filters
            d = rays(rng, n_rays)
            t, o = rs.cast(np.zeros(3), d, max_range)
            hit = np.isfinite(t)
            p = d[hit] * t[hit, None]
            ok = keep(p, o[hit])
            pts.append(p[ok])
            objs.append(o[hit][ok])
            total += ok.sum()
            if num_points is None or total >= num_points:
                break
        p, o = np.concatenate(pts), np.concatenate(objs)
        if len(p) == 0:
            raise RuntimeError("the sensor sees nothing in this scene")
        if num_points is not None:
            idx = (
                rng.permutation(len(p))[:num_points]
                if len(p) >= num_points
                else rng.choice(len(p), num_points)
            )
            p, o = p[idx], o[idx]
        out.append((p, o, rs))
    (p1, o1, _), (p2, o2, rs2) = out
    q = scene.to_frame2(o1, p1)
    flow = q - p1
    # texture coordinates of frame-2 points: their frame-1 positions
    tex2 = np.empty_like(p2)
    for k in np.unique(o2):
        m = o2 == k
        tex2[m] = apply(np.linalg.inv(scene.E_inv @ scene.motions[k]), p2[m])
    valid = in_view(q)
    dist = np.linalg.norm(q, axis=1)
    idx = np.flatnonzero(valid)
    if len(idx):
        t, _ = rs2.cast(np.zeros(3), q[idx] / dist[idx, None], np.inf)
        eps = np.maximum(0.03, 0.003 * dist[idx])  # the surface itself is hit at ~dist
        valid[idx] = ~(t < dist[idx] - eps)
    return p1, o1, p2, o2, tex2, flow, valid


def make_flyingshapes_scene(
    rng: np.random.Generator, num_points: int = 8192, image=(160, 120), max_depth: float = 35.0
) -> dict:
    """One FlyingShapes3D frame pair as a dict of numpy arrays (FlowNet3D npz keys)."""
    W, H = image
    f = 0.8 * W
    cam_t = rng.normal(size=3)
    cam_t *= rng.uniform(0, 0.6) / np.linalg.norm(cam_t)
    E = rigid(random_rotation(rng, np.deg2rad(3)), cam_t)
    scene = TwoFrameScene(E)
    I4 = np.eye(4)
    floor_y = rng.uniform(2.0, 4.0)
    scene.add(
        [quad((-80, floor_y, -5), (80, floor_y, -5), (80, floor_y, 80), (-80, floor_y, 80))],
        I4,
        rng.uniform(0.2, 0.8, 3),
        rng.uniform(1.0, 3.0),
    )
    zw = rng.uniform(22, 33)
    tilt = rng.uniform(-0.3, 0.3)
    scene.add(
        [
            quad(
                (-60, -40, zw - 60 * tilt),
                (60, -40, zw + 60 * tilt),
                (60, floor_y, zw + 60 * tilt),
                (-60, floor_y, zw - 60 * tilt),
            )
        ],
        I4,
        rng.uniform(0.2, 0.8, 3),
        rng.uniform(1.0, 3.0),
    )
    for _ in range(rng.integers(2, 5)):  # background clutter
        s = rng.uniform(2, 7, 3)
        c = np.array([rng.uniform(-15, 15), floor_y - s[1] / 2, rng.uniform(14, zw - 2)])
        T = rigid(random_rotation(rng, np.pi), c)
        scene.add([box_part(-s / 2, s / 2, T)], I4, rng.uniform(0.1, 0.9, 3), rng.uniform(0.3, 1.0))
    for _ in range(rng.integers(3, 7)):  # the flying objects
        size = rng.uniform(0.8, 2.5)
        parts, _ = synth_object_parts(rng, size)
        z = rng.uniform(4, 16)
        c = np.array([z * (W / 2) / f * rng.uniform(-0.7, 0.7), z * (H / 2) / f * rng.uniform(-0.7, 0.5), z])
        T = rigid(random_rotation(rng), c)
        parts = [(apply(T, v), fc) for v, fc in parts]
        step = rng.normal(size=3)
        step *= rng.uniform(0.1, 1.0) / np.linalg.norm(step)
        Rm = random_rotation(rng, np.deg2rad(15))
        M = (
            rigid(np.eye(3), c + step) @ rigid(Rm, np.zeros(3)) @ rigid(np.eye(3), -c)
        )  # spin about its centre
        scene.add(parts, M, rng.uniform(0.1, 1.0, 3), size * rng.uniform(0.1, 0.3))

    def rays(g, n):
        u, v = g.uniform(0, W, n), g.uniform(0, H, n)
        d = np.stack([(u - W / 2) / f, (v - H / 2) / f, np.ones(n)], 1)
        return d / np.linalg.norm(d, axis=1, keepdims=True)

    def keep(p, o):
        return p[:, 2] < max_depth

    def in_view(q):
        z = np.where(q[:, 2] > 1e-6, q[:, 2], 1e-6)
        u, v = q[:, 0] / z * f + W / 2, q[:, 1] / z * f + H / 2
        return (q[:, 2] > 1e-6) & (q[:, 2] < max_depth) & (u >= 0) & (u < W) & (v >= 0) & (v < H)

    p1, o1, p2, o2, tex2, flow, valid = render_two_frames(
        scene, rays, keep, in_view, num_points, rng, max_range=max_depth * 1.8, n_rays=int(num_points * 1.6)
    )
    return {
        "points1": p1.astype(np.float32),
        "points2": p2.astype(np.float32),
        "color1": scene.colour(o1, p1),
        "color2": scene.colour(o2, tex2),
        "flow": flow.astype(np.float32),
        "valid_mask1": valid.astype(bool),
    }


def _write_scene(args):
    path, seed_seq, num_points = args
    np.savez(path, **make_flyingshapes_scene(np.random.default_rng(seed_seq), num_points))
    return path


def run_jobs(fn, jobs: list, workers: int | None = None) -> None:
    """Run ``fn`` on every job, in a process pool when more than one worker is asked for
    (default: one per core); each job writes its own file, so order does not matter."""
    workers = workers if workers is not None else min(len(jobs), os.cpu_count() or 1)
    if workers > 1:
        with ProcessPoolExecutor(workers) as ex:
            list(ex.map(fn, jobs, chunksize=4))
    else:
        list(map(fn, jobs))


def generate_flyingshapes3d(
    root,
    n_train: int = 200,
    n_test: int = 50,
    seed: int = 0,
    num_points: int = 8192,
    workers: int | None = None,
) -> str:
    """Write FlyingShapes3D (TRAIN_*.npz, TEST_*.npz) into `root`; returns `root`.

    Scene i of a split depends only on (seed, split, i), whatever the number of workers.
    """
    os.makedirs(root, exist_ok=True)
    jobs = [
        (os.path.join(root, f"{pre}_{i:05d}.npz"), [seed, sid, i], num_points)
        for sid, (pre, n) in enumerate((("TRAIN", n_train), ("TEST", n_test)))
        for i in range(n)
    ]
    run_jobs(_write_scene, jobs, workers)
    return str(root)
