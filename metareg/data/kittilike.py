"""KITTI-like: street scenes seen by a rotating multi-beam LiDAR, written as FlowNet3D's kitti_rm_ground npz.

Sensor coordinates as in the public KITTI scene-flow npz: x right, y up, z forward; the sensor is
1.73 m above the road (KITTI's Velodyne height). A scene is a road plane, buildings along both sides,
parked cars, trees / poles (static) and moving cars (each with its own velocity and yaw), while the
ego vehicle drives forward between the two frames (10 Hz). The LiDAR has `beams` lasers spread
over +2 .. -24.8 degrees elevation (HDL-64E) sweeping the front 90 degrees (the camera's field of view,
as in KITTI's scene-flow annotation). Ground hits are removed (exactly, by object, as a perfect
"rm_ground"), depth is capped at 35 m, and gt is the flow of every frame-1 point (all valid: KITTI's
npz has no mask). Two constructions of frame 2 (:data:`CONSTRUCTIONS`):

- ``"flow"`` (the default; the ``kittilike`` dataset): frame 2 is frame 1's points moved by their true
  flow, point for point, as in FlowNet3D's KITTI files, which take both frames from frame 1's pixels
  (frame 1's disparity, and frame 2's disparity warped to frame 1 by the optical flow), so that there
  pos2 = pos1 + gt for every point. A point stays in both frames or in neither: it is dropped where
  it lies on the ground or at 35 m or more in either frame. Occlusion in frame 2 removes nothing
  (KITTI's ground truth covers occluded pixels too). Only the loader's sampling, independent per
  frame, breaks the correspondence.
- ``"sweeps"`` (the ``kittilike_sweeps`` dataset, harder than the paper's data): frame 2 is a second
  sweep from the moved sensor with its own random azimuth offset, so the two frames share no points
  and their counts differ, as two raw lidar scans would.

Frame 1 is the same sweep in both (the same seed gives the same scene and the same frame 1).

Files: root/000000.npz ... with pos1 (N1, 3), pos2 (N2, 3), gt (N1, 3) float32 (N varies per scene;
N2 = N1 in the flow construction). Default 200 'train' + 50 'test' scenes go to root/train and root/test.
"""

from __future__ import annotations

import os

import numpy as np

from .flyingshapes import (
    TwoFrameScene,
    apply,
    box_part,
    quad,
    render_two_frames,
    rigid,
    run_jobs,
    synth_object_parts,
)
from .synthshapes import MODELNET40_CATEGORIES

SENSOR_HEIGHT = 1.73


def _yaw(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _car_parts(rng, length):
    """A SynthShapes car (built z-up, x forward) turned to this frame: y up, z forward, length `length`."""
    parts, _ = synth_object_parts(rng, 1.0, label=MODELNET40_CATEGORIES.index("car"))
    # z-up x-forward -> y-up z-forward: (x, y, z) -> (-y, z, x)
    R = np.array([[0.0, -1, 0], [0, 0, 1], [1, 0, 0]])
    parts = [(v @ R.T, f) for v, f in parts]
    allv = np.concatenate([v for v, _ in parts])
    s = length / (allv[:, 2].max() - allv[:, 2].min())
    lo = allv.min(0)
    return [((v - [0, lo[1], 0]) * s, f) for v, f in parts]  # wheels on y = 0


#: How frame 2 is built: from frame 1's points and their flow, or by a second lidar sweep.
CONSTRUCTIONS = ("flow", "sweeps")


def _street_scene(rng: np.random.Generator) -> TwoFrameScene:
    """A random street with its ego motion and the motions of its cars, in sensor-1 coordinates."""
    ego = rng.uniform(0.0, 1.4)  # metres driven between sweeps
    E = rigid(_yaw(rng.uniform(-0.02, 0.02)), (rng.normal(0, 0.03), 0.0, ego))
    scene = TwoFrameScene(E)
    I4 = np.eye(4)
    g = -SENSOR_HEIGHT
    scene.add(
        [quad((-60, g, -10), (60, g, -10), (60, g, 90), (-60, g, 90))], I4, (0.3, 0.3, 0.3), 1.0
    )  # road
    road_w = rng.uniform(6, 10)
    for side in (-1, 1):  # building fronts
        z = -5.0
        while z < 70:
            L, D, Hb = rng.uniform(6, 20), rng.uniform(5, 12), rng.uniform(4, 15)
            x0 = side * (road_w + rng.uniform(2, 5))
            lo = (min(x0, x0 + side * D), g, z)
            hi = (max(x0, x0 + side * D), g + Hb, z + L)
            scene.add([box_part(lo, hi)], I4, (0.5, 0.5, 0.5), 1.0)
            z += L + rng.uniform(0, 6)
        for z in np.sort(rng.uniform(0, 60, rng.integers(2, 7))):  # trees and poles on the pavement
            x = side * (road_w + rng.uniform(0.5, 1.5))
            hgt = rng.uniform(3, 7)
            parts = [box_part((x - 0.15, g, z - 0.15), (x + 0.15, g + hgt, z + 0.15))]
            if rng.random() < 0.6:
                r = rng.uniform(1, 2.2)
                parts.append(box_part((x - r, g + hgt, z - r), (x + r, g + hgt + 1.5 * r, z + r)))  # crown
            scene.add(parts, I4, (0.4, 0.5, 0.3), 1.0)
        for z in rng.uniform(2, 45, rng.integers(0, 5)):  # parked cars
            parts = _car_parts(rng, rng.uniform(3.8, 4.8))
            T = rigid(_yaw(rng.normal(0, 0.05)), (side * (road_w - 1.2), g, z))
            scene.add([(apply(T, v), f) for v, f in parts], I4, (0.6, 0.2, 0.2), 1.0)
    lanes = [-road_w / 2, -road_w / 4, road_w / 4, road_w / 2 - 0.8]
    for _ in range(rng.integers(1, 6)):  # moving cars
        x = rng.choice(lanes) + rng.normal(0, 0.3)
        z = rng.uniform(3, 40)
        if abs(x) < 1.5 and z < 8:
            z += 8  # keep clear of the ego vehicle
        heading = np.pi if x < 0 and rng.random() < 0.7 else 0.0  # oncoming traffic on the left
        parts = _car_parts(rng, rng.uniform(3.8, 4.8))
        T = rigid(_yaw(heading + rng.normal(0, 0.05)), (x, g, z))
        parts = [(apply(T, v), f) for v, f in parts]
        speed = rng.uniform(0.0, 1.8)  # metres per 0.1 s
        dyaw = rng.normal(0, 0.03)
        fwd = T[:3, :3] @ np.array([0, 0, 1.0])
        c = np.array([x, g, z])
        M = rigid(np.eye(3), c + speed * fwd) @ rigid(_yaw(dyaw), np.zeros(3)) @ rigid(np.eye(3), -c)
        scene.add(parts, M, (0.2, 0.3, 0.7), 1.0)
    return scene


def make_kittilike_scene(
    rng: np.random.Generator,
    beams: int = 64,
    azimuth_step_deg: float = 0.17,
    max_depth: float = 35.0,
    construction: str = "flow",
) -> dict:
    """One KITTI-like frame pair: {'pos1': (N1, 3), 'pos2': (N2, 3), 'gt': (N1, 3)} float32.

    construction: 'flow' (frame 2 = frame 1's points moved by gt, N2 = N1) or 'sweeps' (frame 2 a
    second sweep, sharing no point with frame 1); see the module docstring.
    """
    if construction not in CONSTRUCTIONS:
        raise ValueError(f"construction must be one of {', '.join(CONSTRUCTIONS)}, got {construction!r}.")
    scene = _street_scene(rng)
    elev = np.deg2rad(np.linspace(2.0, -24.8, beams))

    def rays(r, n):
        az = np.deg2rad(np.arange(-45.0, 45.0, azimuth_step_deg) + r.uniform(0, azimuth_step_deg))
        A, El = np.meshgrid(az, elev + np.deg2rad(r.normal(0, 0.02, beams)))
        return np.stack([np.cos(El) * np.sin(A), np.sin(El), np.cos(El) * np.cos(A)], -1).reshape(-1, 3)

    def keep(p, o):
        return (o != 0) & (p[:, 2] < max_depth)  # object 0 is the road: remove the ground

    max_range = max_depth * 1.5
    if construction == "flow":
        d = rays(rng, 0)  # the same draws as the first sweep of the 'sweeps' construction
        t, o = scene.frame(1).cast(np.zeros(3), d, max_range)
        hit = np.isfinite(t)
        p1, o1 = d[hit] * t[hit, None], o[hit]
        ok = keep(p1, o1)
        p1, o1 = p1[ok], o1[ok]
        p2 = scene.to_frame2(o1, p1)
        near = p2[:, 2] < max_depth  # the depth cap holds for both frames of every kept point
        p1, p2 = p1[near], p2[near]
        if len(p1) == 0:
            raise RuntimeError("the sensor sees nothing in this scene")
        flow = p2 - p1
    else:

        def in_view(q):
            return np.ones(len(q), bool)

        # rays() ignores its count (a sweep is the full beam x azimuth pattern); num_points None keeps
        # every hit
        p1, _, p2, _, _, flow, _ = render_two_frames(
            scene, rays, keep, in_view, None, rng, max_range=max_range, n_rays=0
        )
    # pos2 is written as float32 pos1 + float32 gt, so that the file's pos2 = pos1 + gt holds exactly
    pos1, gt = p1.astype(np.float32), flow.astype(np.float32)
    pos2 = pos1 + gt if construction == "flow" else p2.astype(np.float32)
    return {"pos1": pos1, "pos2": pos2, "gt": gt}


def _write_scene(args):
    path, seed_seq, beams, construction = args
    rng = np.random.default_rng(seed_seq)
    np.savez(path, **make_kittilike_scene(rng, beams=beams, construction=construction))
    return path


def generate_kittilike(
    root,
    n_train: int = 200,
    n_test: int = 50,
    seed: int = 0,
    beams: int = 64,
    workers: int | None = None,
    construction: str = "flow",
) -> str:
    """Write KITTI-like scenes (frame 2 by ``construction``, see :data:`CONSTRUCTIONS`) to
    root/train/*.npz and root/test/*.npz; returns `root`. Scene i of a split depends only on
    (seed, split, i): both constructions of a seed hold the same scenes and the same frame 1."""
    if construction not in CONSTRUCTIONS:
        raise ValueError(f"construction must be one of {', '.join(CONSTRUCTIONS)}, got {construction!r}.")
    jobs = []
    for sid, (split, n) in enumerate((("train", n_train), ("test", n_test))):
        os.makedirs(os.path.join(root, split), exist_ok=True)
        jobs += [
            (os.path.join(root, split, f"{i:06d}.npz"), [seed, sid, i], beams, construction) for i in range(n)
        ]
    run_jobs(_write_scene, jobs, workers)
    return str(root)
