"""The registration benchmark of ``register``: what a user with two scans gets, against ICP and Open3D.

    python benchmarks/registration.py --pairs 100 --out results/register [--checkpoint PATH]

Pairs: unseen SynthShapes40 shapes (test split, categories 20-39, never trained on), their meshes
regenerated from the dataset's seeds; source and target are 2048 points each, sampled
*independently* from the mesh (no shared points), in the unit sphere x 10. Pose: Euler angles about
x, y, z each uniform in [-45, 45] degrees (either sign), translation uniform in [-5, 5]^3; the
``-any`` conditions turn the same pairs by a rotation uniform over SO(3) instead.
Conditions (the paper's strengths): clean; G.D. (Gaussian drift, std 0.05, both clouds); D.I.
(each cloud keeps the 75 % of its points nearest to a random point of its own); P.O. (148
outliers, 7.2 % of 2048, added to each cloud, uniform in its bounding box). Every pair is seeded by its index.

Methods, all on the same pairs:
- ``network``: one application of the model and a robust Kabsch fit (``register(rigid=True,
  refine='none', iterations=1)``);
- ``network + iterations``: the same iterated to convergence (at most 8);
- ``register``: the default, ``register(rigid=True)`` with no network: the search over 60
  rotation hypotheses and the principal-axes alignments (screened by batched ICP), then the
  point-to-plane polish from the centroids, the identity and the three best hypotheses;
- ``register --network``: the same with the tool model's network iterated first, its result one
  more start of the polish and the reference for ties;
- ``register --network, flow zeroed``: that call with the network's flow replaced by zeros
  (:class:`ZeroFlow`; everything else identical, the forward passes included): "the same
  pipeline without the network" in the strictest sense;
- ``ICP``: the project's point-to-point ICP from the identity (:func:`metareg.core.baselines.icp`,
  50 iterations), what the paper's tables use;
- ``Open3D``: FPFH features + RANSAC + point-to-plane ICP (Open3D's global registration
  pipeline with its tutorial's settings scaled to the cloud size), when ``open3d`` is installed.

Reported per condition and method: rotation error (geodesic, degrees: median, mean, share under
1, 2 and 5 degrees), translation error (median) and wall-clock time per pair, and for the pairs
off by 5 degrees or more, how many were "as good as the truth": the found motion's truncated
quadratic cost (:attr:`metareg.refine.AlignmentQuality.robust_cost`, threshold 5 % of the source's
robust radius, as ``register`` uses) is at most 1.05 times the true motion's. Those are the
symmetric shapes (a vase, a table) whose surfaces fit as well in another pose: no method that only
sees the two clouds can tell them apart.

Studies on pairs of the *training* categories (never the test pairs), for choosing register's
settings: ``--margin-study`` (the tie margin and the number of polish starts) and
``--iterations-study`` (at most how many network applications, their tolerance, and the ICP
tolerances of the polish); ``--start-study`` (how far the kept start is from the best start an
oracle would pick); ``--judge-study`` (other judges of the polished starts than the
truncated-quadratic cost: a symmetric cost, free-space terms).
"""

from __future__ import annotations

import argparse
import json
import os
import time
import warnings
from pathlib import Path

import numpy as np
import torch
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from metareg.core.baselines import icp as torch_icp
from metareg.data.modelnet import euler_to_matrix
from metareg.data.synthshapes import make_mesh
from metareg.engine.checkpoint import load_model
from metareg.engine.provenance import cpu_name, provenance_line
from metareg.engine.provenance import provenance as metareg_provenance
from metareg.refine import alignment_quality, rotation_angle_deg
from metareg.register import DEFAULT_CHECKPOINT, default_inlier_threshold, register
from metareg.reproduce.runner import shown_path

CONDITIONS = ("clean", "gd", "di", "po")
#: Partial views at three overlaps: the shape's 2048 points split into two disjoint halves (source
#: and target), each keeping this share of its points around a random point of its own.
PARTIAL = {"part90": 0.9, "part75": 0.75, "part50": 0.5}
#: The same pairs turned by uniformly random rotations of all of SO(3) instead of +-45 degrees.
ANY_CONDITIONS = tuple(f"{c}-any" for c in CONDITIONS + tuple(PARTIAL))
OPEN3D = "Open3D FPFH+RANSAC+ICP"
#: Open3D's k-th run (from 0) of pair i draws from the random stream i + OPEN3D_STREAM * k.
OPEN3D_STREAM = 1_000_003
# A found motion is "as good as the truth" when its robust cost is at most this times the true motion's.
AS_GOOD = 1.05
SCALE = 10.0


def make_pair(index: int, condition: str, num_points: int = 2048, seed: int = 0, split: str = "test"):
    """(source, target, R, t) of benchmark pair ``index``: target = R source + t before noise.

    ``split='test'``: the unseen categories 20-39 (what is reported); ``'train'``: categories
    0-19 with shapes of another seed, for choosing register's settings without the test pairs.
    A condition ending in ``-any`` (``'clean-any'``, ...) is the same pair, shapes, samplings,
    translation and noise, with the rotation drawn uniformly from all of SO(3) instead.
    """
    import trimesh

    condition, any_rotation = condition.removesuffix("-any"), condition.endswith("-any")

    label = (20 if split == "test" else 0) + index % 20  # in turn
    item = index // 20  # the item-th test shape of that category
    mesh_seed = [seed, 1, label, item] if split == "test" else [seed, 97, label, item]
    mesh = make_mesh(label, np.random.default_rng(mesh_seed))  # test: the dataset's own seed
    g = np.random.default_rng([seed, 11, index])
    dense = trimesh.sample.sample_surface(mesh, 8192, seed=g)[0]
    c = dense.mean(0)
    r = np.linalg.norm(dense - c, axis=1).max()
    src = (trimesh.sample.sample_surface(mesh, num_points, seed=g)[0] - c) / r * SCALE
    tgt = (trimesh.sample.sample_surface(mesh, num_points, seed=g)[0] - c) / r * SCALE
    R = euler_to_matrix(*np.deg2rad(g.uniform(-45.0, 45.0, 3)))
    t = g.uniform(-0.5, 0.5, 3) * SCALE
    if any_rotation:
        R = uniform_rotation(np.random.default_rng([seed, 13, index]))
    tgt = tgt @ R.T + t
    if condition == "gd":
        src = src + g.normal(0, 0.05, src.shape)
        tgt = tgt + g.normal(0, 0.05, tgt.shape)
    elif condition == "di":
        src, tgt = _crop(src, g), _crop(tgt, g)
    elif condition == "po":
        src, tgt = _outliers(src, g), _outliers(tgt, g)
    elif condition in PARTIAL:
        # Two independent samplings of num_points / 2 each: one sampling of num_points split in two.
        half = num_points // 2
        src, tgt = _crop(src[:half], g, PARTIAL[condition]), _crop(tgt[:half], g, PARTIAL[condition])
    return src, tgt, R, t


def uniform_rotation(g: np.random.Generator) -> np.ndarray:
    """A rotation drawn uniformly from SO(3): a normalised Gaussian quaternion (w, x, y, z)."""
    w, x, y, z = (q := g.normal(size=4)) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def real_meshes() -> dict:
    """Meshes that no one here made, from installed packages: VTK's example models that pyvista
    ships (an airplane CAD model, an ant, a nut), and pybullet's data models when pybullet is
    installed (optional). name -> trimesh.Trimesh."""
    import os

    import trimesh

    found = {}
    import pyvista

    folder = os.path.dirname(pyvista.examples.__file__)
    for name in ("airplane", "ant", "nut"):
        found[f"vtk {name}"] = trimesh.load(os.path.join(folder, f"{name}.ply"), force="mesh")
    try:
        import pybullet_data

        root = pybullet_data.getDataPath()
        # the scanned Stanford bunny, toys, a mug, robot and vehicle CAD parts
        for rel in (
            "bunny.obj",
            "duck.obj",
            "teddy_vhacd.obj",
            "objects/mug.obj",
            "kuka_iiwa/meshes/link_2.stl",
            "laikago/chassis.stl",
            "bicycle/files/frame_scaled.stl",
            "husky/meshes/base_link.stl",
            "differential/diff_carrier.stl",
        ):
            path = os.path.join(root, rel)
            if os.path.exists(path):
                found[f"pybullet {rel}"] = trimesh.load(path, force="mesh")
    except ImportError:
        pass
    return found


def real_pair(mesh, index: int, num_points: int = 2048, any_rotation: bool = False):
    """(source, target, R, t) on a real mesh: independent samplings, the benchmark's pose range
    (with ``any_rotation``, the same pair turned by a uniformly random rotation instead)."""
    import trimesh

    g = np.random.default_rng([21, index])
    src = trimesh.sample.sample_surface(mesh, num_points, seed=g)[0]
    tgt = trimesh.sample.sample_surface(mesh, num_points, seed=g)[0]
    size = np.linalg.norm(src - src.mean(0), axis=1).max()
    R = euler_to_matrix(*np.deg2rad(g.uniform(-45.0, 45.0, 3)))
    t = g.uniform(-0.5, 0.5, 3) * size
    if any_rotation:
        R = uniform_rotation(np.random.default_rng([21, 13, index]))
    return src, tgt @ R.T + t, R, t


def _quiet_register(src, tgt, model, **kwargs):
    """``register(rigid=True)`` with its warnings silenced (the studies score the result themselves)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return register(src, tgt, model=model, rigid=True, **kwargs)


def _kept_candidate(r) -> int:
    """Index in ``r.candidates`` of the start ``register`` kept."""
    return next(i for i, c in enumerate(r.candidates) if c["start"] == r.start)


def real_benchmark(poses: int, checkpoint: Path, any_rotation: bool = False) -> dict:
    model, _ = load_model(checkpoint)
    zero = ZeroFlow(model)
    try:
        import open3d as o3d

        o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
        open3d_run = _open3d_pipeline(o3d)
    except ImportError:
        o3d = open3d_run = None
    out = {}
    for name, mesh in real_meshes().items():
        rows = []
        for i in range(poses):
            src, tgt, R, t = real_pair(mesh, i, any_rotation=any_rotation)
            r = _quiet_register(src, tgt, model)
            without = _quiet_register(src, tgt, zero)
            net = _quiet_register(src, tgt, model, refine="none")
            R_icp, _ = _icp(src, tgt)
            cost = _robust_cost(src, tgt)
            row = {
                "angle_deg": rotation_angle_deg(R),
                "as_good_as_true": cost(r.R, r.t) <= AS_GOOD * cost(R, t),
                "register_deg": rotation_angle_deg(r.R.T @ R),
                "without_network_deg": rotation_angle_deg(without.R.T @ R),
                "network_iterations_deg": rotation_angle_deg(net.R.T @ R),
                "icp_deg": rotation_angle_deg(R_icp.T @ R),
                "start": r.start,
                "inliers": r.quality.inlier_fraction,
                "poor": r.poor,
                "seconds": r.seconds,
            }
            if open3d_run is not None:
                o3d.utility.random.seed(i)
                row["open3d_deg"] = rotation_angle_deg(open3d_run(src, tgt)[0].T @ R)
            rows.append(row)
        out[name] = rows
        worst = max(x["register_deg"] for x in rows)
        print(
            f"{name}: {mesh.vertices.shape[0]} vertices; register worst {worst:.2f} deg over {poses} poses; "
            f"ICP worst {max(x['icp_deg'] for x in rows):.2f}",
            flush=True,
        )
    return out


def format_real(result: dict) -> str:
    lines = [
        "| mesh | poses | register: worst (deg) | median | under 2 deg | of the rest, as good as the truth "
        "| of the rest, warned | without the network: under 2 deg | network + iterations: median "
        "| ICP: median | ICP under 2 deg | Open3D under 2 deg |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, rows in result.items():
        reg = np.array([r["register_deg"] for r in rows])
        net = np.array([r["network_iterations_deg"] for r in rows])
        icp_ = np.array([r["icp_deg"] for r in rows])
        as_true = sum(r["as_good_as_true"] for r in rows if r["register_deg"] >= 2)
        warned = sum(bool(r.get("poor")) for r in rows if r["register_deg"] >= 2)
        without = [r["without_network_deg"] for r in rows if "without_network_deg" in r]
        o3d_ = [r["open3d_deg"] for r in rows if "open3d_deg" in r]
        lines.append(
            f"| {name} | {len(rows)} | {reg.max():.2f} | {np.median(reg):.2f} | "
            f"{100 * (reg < 2).mean():.0f} % | {as_true} "
            f"of {int((reg >= 2).sum())} | {warned} | {_share(without)} | {np.median(net):.2f} | "
            f"{np.median(icp_):.2f} | {100 * (icp_ < 2).mean():.0f} % | {_share(o3d_)} |"
        )
    return "\n".join(lines) + "\n"


def picture(path: Path, condition: str = "clean-any", among: int = 10) -> str:
    """Draw ``register`` on the benchmark pair of ``condition`` with the largest rotation among
    its first ``among`` pairs (chosen by the rotation alone, whatever the result); returns a
    one-line summary, also the picture's title."""
    from metareg.viz import render_registration

    pairs = [make_pair(i, condition) for i in range(among)]
    i = int(np.argmax([rotation_angle_deg(R) for *_, R, _ in pairs]))
    src, tgt, R, t = pairs[i]
    r = _quiet_register(src, tgt, None)  # the default: no network
    summary = (
        f"{LABEL[condition]} pair {i}: turned by {rotation_angle_deg(R):.1f} deg; register's error "
        f"{rotation_angle_deg(r.R.T @ R):.2f} deg, {100 * r.quality.inlier_fraction:.0f} % inliers"
    )
    render_registration(src, tgt, r.warped, path, title=summary)
    return summary


def _share(errors) -> str:
    """'NN %' of errors under 2 degrees, or '' when there are none (a column not measured)."""
    return f"{100 * (np.array(errors) < 2).mean():.0f} %" if len(errors) else ""


def big_scan(folder: Path, source_points: int = 1_000_000, target_points: int = 800_000):
    """A 1,000,000-point source against an 800,000-point target: `register --rigid` (the default,
    no network) from the shell.

    The example toilet mesh (millimetres) sampled twice independently, the target moved by a
    known motion, both written as binary PLY; the command runs in a fresh process whose wall time
    and peak memory (maximum resident set) are measured, reading and writing files included.
    """
    import resource
    import subprocess
    import sys

    import trimesh

    from metareg.io import write_points

    folder.mkdir(parents=True, exist_ok=True)
    mesh = trimesh.load(Path(__file__).resolve().parents[1] / "examples" / "toilet_mesh.stl", force="mesh")
    g = np.random.default_rng(5)
    src = trimesh.sample.sample_surface(mesh, source_points, seed=g)[0]
    tgt = trimesh.sample.sample_surface(mesh, target_points, seed=g)[0]
    R = euler_to_matrix(*np.deg2rad([30.0, -25.0, 40.0]))
    t = np.array([40.0, -25.0, 60.0])
    write_points(folder / "source.ply", src.astype(np.float32))
    write_points(folder / "target.ply", (tgt @ R.T + t).astype(np.float32))
    cmd = [
        sys.executable,
        "-m",
        "metareg",
        "register",
        str(folder / "source.ply"),
        str(folder / "target.ply"),
        "--rigid",
        "--out",
        str(folder / "moved.ply"),
        "--transform",
        str(folder / "T.txt"),
        "--no-progress",
    ]
    start = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True)
    seconds = time.perf_counter() - start
    if done.returncode != 0:
        raise RuntimeError(f"register failed: {done.stderr[-2000:]}")
    peak_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    T = np.loadtxt(folder / "T.txt")
    moved = src @ T[:3, :3].T + T[:3, 3]
    true = src @ R.T + t
    out = {
        "source_points": source_points,
        "target_points": target_points,
        "seconds": seconds,
        "peak_rss_mb": peak_mb,
        "rotation_error_deg": rotation_angle_deg(T[:3, :3].T @ R),
        "translation_error_mm": float(np.linalg.norm(T[:3, 3] - t)),
        "rms_to_true_position_mm": float(np.sqrt(((moved - true) ** 2).sum(1).mean())),
        "object_size_mm": float(np.ptp(src, axis=0).max()),
        "printed": done.stdout,
    }
    return out


def margin_study(pairs: int, checkpoint: Path, conditions, margins=(0.0, 0.02, 0.05, 0.1, 0.2)) -> str:
    """How ``register``'s tie margin (:data:`metareg.register.TIE_MARGIN`) would choose among its
    polished starts, on pairs of the *training* categories (never the test pairs): for each
    margin among all its starts (network, centroids, identity and the screened hypotheses), and
    for the rules among the first three only (the largest inlier share, and margin 0.1), the
    share of pairs whose kept start is under 2 and 5 degrees (the brief polish's rotation,
    before the final polish)."""
    import metareg.register as reg

    model, _ = load_model(checkpoint)
    lines = ["| condition | rule | < 2 deg | < 5 deg |", "|---|---|---|---|"]
    for cond in conditions:
        errors = {m: [] for m in margins}
        three = []  # the earlier rule: network, centroids, identity; the largest inlier share
        three_tied = []  # the same three starts, register's tie rule (at its TIE_MARGIN, 0.1)
        for i in range(pairs):
            src, tgt, R, t = make_pair(i, cond, split="train")
            r = _quiet_register(src, tgt, model)
            for m in margins:
                chosen = reg._choose(r.candidates, r.network_R, margin=m)
                errors[m].append(rotation_angle_deg(chosen["R"].T @ R))
            first = max(r.candidates[:3], key=lambda c: c["inlier_fraction"])  # ties: the first
            three.append(rotation_angle_deg(first["R"].T @ R))
            three_tied.append(rotation_angle_deg(reg._choose(r.candidates[:3], r.network_R)["R"].T @ R))
        rules = [("three starts, largest inlier share", three), ("three starts, margin 0.1", three_tied)]
        rules += [(f"all starts, margin {m:g}", errors[m]) for m in margins]
        for name, e in rules:
            e = np.array(e)
            lines.append(
                f"| {LABEL[cond]} | {name} | {100 * (e < 2).mean():.0f} % | {100 * (e < 5).mean():.0f} % |"
            )
        print("\n".join(lines[-len(rules) :]), flush=True)
    return "\n".join(lines) + "\n"


def start_study(pairs: int, checkpoint: Path, conditions) -> str:
    """Where register's misses come from, on pairs of the *training* categories (never the test
    pairs): the share under 2 and 5 degrees of the network's own estimate, of the kept start
    (before the final polish, ``register``'s rule) and of the best of the starts had one known
    the truth (an oracle: among the three starts register chooses from, and among all seven).
    A gap between the kept start and the oracle is the choice rule's; what the oracle misses no
    rule among these starts can reach (the polish did not converge to the truth from any of them)."""
    model, _ = load_model(checkpoint)
    lines = [
        "| condition | network + iterations: < 2 / < 5 deg | kept start | oracle, 3 starts "
        "| oracle, 7 starts |",
        "|---|---|---|---|---|",
    ]
    for cond in conditions:
        err = {"net": [], "kept": [], "three": [], "seven": []}
        for i in range(pairs):
            src, tgt, R, t = make_pair(i, cond, split="train")
            r = _quiet_register(src, tgt, model)
            per_start = [rotation_angle_deg(c["R"].T @ R) for c in r.candidates]
            err["net"].append(rotation_angle_deg(r.network_R.T @ R))
            err["kept"].append(per_start[_kept_candidate(r)])
            err["three"].append(min(per_start[:3]))
            err["seven"].append(min(per_start))
        cells = [
            f"{100 * (np.array(e) < 2).mean():.0f} / {100 * (np.array(e) < 5).mean():.0f} %"
            for e in err.values()
        ]
        lines.append(f"| {LABEL[cond]} | " + " | ".join(cells) + " |")
        print(lines[-1], flush=True)
    return "\n".join(lines) + "\n"


def iterations_study(
    pairs: int,
    checkpoint: Path,
    conditions,
    settings=((8, 0.1, 1e-6, 1e-6), (8, 1.0, 1e-6, 1e-6), (8, 1.0, 1e-3, 1e-4)),
) -> str:
    """What ``register``'s iterations buy, on pairs of the *training* categories: for each
    (network iterations at most, their tolerance_deg, the ICP tolerance of the polish starts, of
    the final polish), the share of pairs under 2 and 5 degrees after the polish, the network
    applications and ICP iterations used (all starts and the final polish together) and the
    seconds per pair (relative only when the machine is shared)."""
    import metareg.register as module

    model, _ = load_model(checkpoint)
    lines = [
        "| condition | iterations (at most) | tolerance (deg) | ICP tolerance: starts / final | < 2 deg "
        "| < 5 deg | applications used | ICP iterations | s / pair |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    kept = module.SELECT_TOLERANCE, module.POLISH_TOLERANCE
    try:
        for cond in conditions:
            made = [make_pair(i, cond, split="train") for i in range(pairs)]
            for iterations, tolerance, select_tol, polish_tol in settings:
                module.SELECT_TOLERANCE, module.POLISH_TOLERANCE = select_tol, polish_tol
                errors, used, icp_used, seconds = [], [], [], []
                for src, tgt, R, _ in made:
                    start = time.perf_counter()
                    r = _quiet_register(src, tgt, model, iterations=iterations, tolerance_deg=tolerance)
                    seconds.append(time.perf_counter() - start)
                    errors.append(rotation_angle_deg(r.R.T @ R))
                    used.append(r.iterations)
                    # The kept start's count includes its brief polish, already among the candidates'.
                    kept_brief = r.candidates[_kept_candidate(r)]["icp_iterations"]
                    brief = sum(c["icp_iterations"] for c in r.candidates)
                    icp_used.append(brief + r.icp_iterations - kept_brief)
                e = np.array(errors)
                lines.append(
                    f"| {LABEL[cond]} | {iterations} | {tolerance:g} | {select_tol:g} / {polish_tol:g} | "
                    f"{100 * (e < 2).mean():.0f} % | {100 * (e < 5).mean():.0f} % | {np.mean(used):.1f} | "
                    f"{np.mean(icp_used):.0f} | {np.mean(seconds):.3f} |"
                )
                print(lines[-1], flush=True)
    finally:
        module.SELECT_TOLERANCE, module.POLISH_TOLERANCE = kept
    return "\n".join(lines) + "\n"


def network_study(pairs: int, checkpoint: Path, conditions, starts=(0, 3)) -> str:
    """What the network adds to the search over SO(3), on pairs of the *training* categories:
    ``register`` with the network also iterated from the best ``n`` screened hypotheses
    (:data:`metareg.register.NETWORK_STARTS` = n, one batch per application) for each n in
    ``starts``, and the same pipeline without the network (its flow zeroed). Shares under 2 and
    5 degrees, under 2 or as good as the truth, and seconds per pair (relative only when the
    machine is shared)."""
    import metareg.register as module

    model, _ = load_model(checkpoint)
    lines = [
        "| condition | pipeline | < 2 deg | < 5 deg | < 2 deg or as good as the truth | s / pair |",
        "|---|---|---|---|---|---|",
    ]
    kept = module.NETWORK_STARTS
    variants = [(f"network also from the best {n} hypotheses", model, n) for n in starts]
    variants.append(("without the network", ZeroFlow(model), 0))
    try:
        for cond in conditions:
            made = [make_pair(i, cond, split="train") for i in range(pairs)]
            for name, m, n in variants:
                module.NETWORK_STARTS = n
                errors, right, seconds = [], [], []
                for src, tgt, R, t in made:
                    start = time.perf_counter()
                    r = _quiet_register(src, tgt, m)
                    seconds.append(time.perf_counter() - start)
                    cost = _robust_cost(src, tgt)
                    errors.append(rotation_angle_deg(r.R.T @ R))
                    right.append(errors[-1] < 2 or cost(r.R, r.t) <= AS_GOOD * cost(R, t))
                e = np.array(errors)
                lines.append(
                    f"| {LABEL[cond]} | {name} | {100 * (e < 2).mean():.0f} % | "
                    f"{100 * (e < 5).mean():.0f} % | {100 * np.mean(right):.0f} % | {np.mean(seconds):.3f} |"
                )
                print(lines[-1], flush=True)
    finally:
        module.NETWORK_STARTS = kept
    return "\n".join(lines) + "\n"


def truth_study(pairs: int, checkpoint: Path, conditions) -> str:
    """How far the search is from the best its own choice could do, on pairs of the *training*
    categories: ``register`` as it is, and with the true motion added to its hypotheses and every
    hypothesis polished (not only the screen's best three). What the second misses, no search can
    give ``register``: there another pose fits the clouds as well or better, by the robust cost its
    choice ranks by (within its tie margin), than the true one after its polish. Shares under 2
    degrees and under 2 degrees or as good as the truth. No model is used (``checkpoint`` is
    ignored)."""
    import metareg.register as module

    lines = ["| condition | register | < 2 deg | < 2 deg or as good as the truth |", "|---|---|---|---|"]
    found, keep = module.matched_hypotheses, module.SCREEN_KEEP
    variants = ("as it is", "the truth added, every hypothesis polished")
    try:
        for cond in conditions:
            rows = {v: ([], []) for v in variants}
            for i in range(pairs):
                src, tgt, R, t = make_pair(i, cond, split="train")
                center, scale = module.normalisation(src)
                truth = (R, (R @ center + t - center) * scale)  # the true motion in register's frame
                cost = _robust_cost(src, tgt)
                for v in variants:
                    if v != "as it is":
                        module.matched_hypotheses = lambda *a, truth=truth: [truth] + found(*a)
                        module.SCREEN_KEEP = 1000
                    r = _quiet_register(src, tgt, None)
                    module.matched_hypotheses, module.SCREEN_KEEP = found, keep
                    e = rotation_angle_deg(r.R.T @ R)
                    rows[v][0].append(e < 2)
                    rows[v][1].append(e < 2 or cost(r.R, r.t) <= AS_GOOD * cost(R, t))
            for v, (under, right) in rows.items():
                lines.append(
                    f"| {LABEL[cond]} | {v} | {100 * np.mean(under):.0f} % | {100 * np.mean(right):.0f} % |"
                )
            print("\n".join(lines[-len(variants) :]), flush=True)
    finally:
        module.matched_hypotheses, module.SCREEN_KEEP = found, keep
    return "\n".join(lines) + "\n"


def _judge_scores(src_n, tgt_n, threshold_n, R, t, band: float = 4.0) -> dict:
    """What the judges of :func:`judge_study` read from one pose (R, t) of the source (N, 3) on
    the target (M, 3), both in register's model frame: the truncated-quadratic costs both ways
    ('st', 'ts', means over the points), and the points of either cloud that *hover* over the
    other's surface: no partner within ``threshold_n``, but within ``band`` times it, their offset
    from the nearest point of the other cloud within 45 degrees of that point's normal
    ('hover': their count; 'unmatched': the points without a partner; 'points': N + M).

    Where two views are aligned, a point without a partner lies beyond the other view's edge
    (its offset from the nearest point runs along the surface); where a wrong pose fits part of
    the clouds, the unmatched parts hover over the other cloud's surface."""
    from metareg.refine import estimate_normals

    moved = src_n @ R.T + t
    out = {"hover": 0, "unmatched": 0, "points": len(src_n) + len(tgt_n)}
    for name, a, b in (("st", moved, tgt_n), ("ts", tgt_n, moved)):
        tree = cKDTree(b)
        d, j = tree.query(a, k=1)
        normals = estimate_normals(b, tree=tree)
        along = np.abs(np.einsum("ni,ni->n", a - b[j], normals[j]))
        out[name] = float(np.mean(np.minimum(d / threshold_n, 1.0) ** 2))
        out["hover"] += int(np.sum((d > threshold_n) & (d < band * threshold_n) & (along > np.sqrt(0.5) * d)))
        out["unmatched"] += int(np.sum(d > threshold_n))
    return out


#: The judges of register's polished starts that judge_study compares, each a score (lower is
#: better) of _judge_scores' readings, and the tie margin it is used with (register's rule: of the
#: scores within the margin of the lowest, the pose nearest to the identity).
JUDGES = {
    "truncated quadratic, source to target (register)": (None, None),
    "the same, no tie margin": (None, 0.0),
    "symmetric truncated quadratic": (lambda s: (s["st"] + s["ts"]) / 2, None),
    "free space: + 2 x hovering share of all points": (
        lambda s: s["st"] + 2 * s["hover"] / s["points"],
        None,
    ),
    "free space: x (1 + hovering share of the unmatched)": (
        lambda s: s["st"] * (1 + s["hover"] / max(s["unmatched"], 1)),
        None,
    ),
}


def _judged_choice(original, score, margin, clouds):
    """register's ``_choose`` with the starts scored by ``score`` of :func:`_judge_scores` on
    ``clouds`` = (source, target, threshold) in the model frame (None: by their robust cost) and
    the tie margin ``margin`` (None: register's)."""
    import metareg.register as module

    margin = module.TIE_MARGIN if margin is None else margin

    def choose(cands, reference, _margin=None):
        if score is None:
            return original(cands, reference, margin)
        scored = [c | {"robust_cost": score(_judge_scores(*clouds, c["R"], c["t"]))} for c in cands]
        pick = original(scored, reference, margin)
        return cands[next(k for k, c in enumerate(scored) if c is pick)]

    return choose


def judge_study(pairs: int, checkpoint: Path, conditions, judges=None, first: int = 0) -> str:
    """Other judges of register's polished starts, on pairs of the *training* categories: the
    default ``register`` with its choice (``metareg.register._choose``) replaced by each of
    :data:`JUDGES` (the same starts, the same tie rule and margin unless the judge names one,
    the same final polish of the kept start). Each judge scores the starts on at most 1000
    seeded points of each cloud (all of a partial view's). Shares under 2 degrees and under 2
    degrees or as good as the truth. No model is used (``checkpoint`` is ignored). ``first``: the
    index of the first pair (pairs first, ..., first + pairs - 1; later ones than a study chose a
    setting on are fresh pairs to check it on)."""
    import metareg.register as module

    judges = judges or JUDGES
    original = module._choose
    lines = [
        "| condition | judge | < 2 deg | < 2 deg or as good as the truth "
        "| pairs changed from register's choice |",
        "|---|---|---|---|---|",
    ]
    try:
        for cond in conditions:
            rows = {j: ([], [], []) for j in judges}
            for i in range(first, first + pairs):
                src, tgt, R, t = make_pair(i, cond, split="train")
                cost = _robust_cost(src, tgt)
                true_cost = cost(R, t)
                center, scale = module.normalisation(src)
                g = np.random.default_rng([5, i])
                src_n = ((src - center) * scale)[g.permutation(len(src))[:1000]]
                tgt_n = ((tgt - center) * scale)[g.permutation(len(tgt))[:1000]]
                threshold_n = module.FRAME_RADIUS * module.INLIER_SHARE
                kept = None
                for name, (score, margin) in judges.items():
                    module._choose = _judged_choice(original, score, margin, (src_n, tgt_n, threshold_n))
                    r = _quiet_register(src, tgt, None)
                    module._choose = original
                    e = rotation_angle_deg(r.R.T @ R)
                    kept = r.start if kept is None else kept
                    rows[name][0].append(e < 2)
                    rows[name][1].append(e < 2 or cost(r.R, r.t) <= AS_GOOD * true_cost)
                    rows[name][2].append(r.start != kept)
            for name, (under, right, changed) in rows.items():
                lines.append(
                    f"| {LABEL[cond]} | {name} | {100 * np.mean(under):.0f} % | {100 * np.mean(right):.0f} % "
                    f"| {int(np.sum(changed))} |"
                )
            print("\n".join(lines[-len(judges) :]), flush=True)
    finally:
        module._choose = original
    return "\n".join(lines) + "\n"


def overlap_study(pairs: int, checkpoint: Path, conditions, turns=(0.0, 5.0, 15.0, 40.0)) -> str:
    """How far inliers lie from the target's surface in the true pose and in wrong ones, on
    one-sided views of pairs of the *training* categories: each cloud keeps the half in front of
    a plane through its centroid, the two planes' normals 60 degrees apart. For each turn of the
    source about its centroid away from the true pose, the inlier share and
    :attr:`metareg.refine.AlignmentQuality.inlier_plane_rms` as a share of the inlier threshold
    (median and range over the pairs): what :data:`metareg.register.PLANE_RMS_SHARE` is chosen
    from. No model is used (``checkpoint`` is ignored)."""
    from metareg.refine import alignment_quality as quality

    lines = [
        "| condition | turned away from the truth (deg) | inliers: median | to the surface / threshold: "
        "median | min-max |",
        "|---|---|---|---|---|",
    ]
    for cond in conditions:
        rows = {turn: ([], []) for turn in turns}
        for i in range(pairs):
            src, tgt, R, t = make_pair(i, cond, split="train")
            g = np.random.default_rng([7, i])
            view = g.normal(size=3)
            view /= np.linalg.norm(view)
            axis = np.cross(view, g.normal(size=3))
            other = _axis_angle(axis, 60.0) @ view
            cs = src.mean(0)
            s_view = src[(src - cs) @ view > 0]
            t_view = tgt[((tgt - t) @ R - cs) @ other > 0]
            threshold = default_inlier_threshold(s_view)
            for turn in turns:
                c = s_view.mean(0)
                turned = (s_view - c) @ _axis_angle(g.normal(size=3), turn).T + c
                q = quality(turned @ R.T + t, t_view, threshold, plane=True)
                rows[turn][0].append(q.inlier_fraction)
                rows[turn][1].append(q.inlier_plane_rms / threshold)
        for turn, (inl, plane) in rows.items():
            lines.append(
                f"| {LABEL[cond]} | {turn:g} | {100 * np.median(inl):.0f} % | {np.nanmedian(plane):.2f} | "
                f"{np.nanmin(plane):.2f}-{np.nanmax(plane):.2f} |"
            )
        print("\n".join(lines[-len(turns) :]), flush=True)
    return "\n".join(lines) + "\n"


def _axis_angle(axis, degrees: float) -> np.ndarray:
    """The rotation by ``degrees`` about ``axis``."""
    k = np.asarray(axis, dtype=float)
    return Rotation.from_rotvec(np.radians(degrees) * k / np.linalg.norm(k)).as_matrix()


def _robust_cost(src: np.ndarray, tgt: np.ndarray):
    """(R, t) -> the truncated-quadratic cost of src moved by it against tgt, at register's
    default inlier threshold (one k-d tree per pair, shared by every motion scored)."""
    tree, threshold = cKDTree(tgt), default_inlier_threshold(src)

    def cost(R, t) -> float:
        return alignment_quality(src @ R.T + t, None, threshold, target_tree=tree).robust_cost

    return cost


def _crop(x, g, keep=0.75):
    k = int(round(keep * len(x)))
    d = ((x - x[g.integers(len(x))]) ** 2).sum(1)
    return x[np.sort(np.argpartition(d, k - 1)[:k])]


def _outliers(x, g, fraction=148 / 2048):
    lo, hi = x.min(0), x.max(0)
    extra = g.uniform(lo, hi, (int(round(fraction * len(x))), 3))
    return g.permutation(np.vstack([x, extra]))


def _open3d_pipeline(o3d, icp_cubes: float = 1.5, diagonal: bool = False, oriented: bool = False):
    """Open3D's global registration (FPFH + RANSAC) then point-to-plane ICP, sizes from the cloud:
    its tutorial's settings with the cube 5 % of the source's radius, the ICP within the RANSAC's
    inlier distance (``icp_cubes`` = 1.5 cubes) instead of the tutorial's 0.4 cubes (meant for
    dense scans). For :func:`open3d_study`: ``diagonal``, the cube 2.5 % of the source's
    bounding-box diagonal instead; ``oriented``, every normal turned away from its cloud's
    centroid before the features (Open3D leaves their signs arbitrary). ``run.last_ransac`` keeps
    the RANSAC's motion (4, 4) of the last pair, before the ICP."""

    def run(src, tgt):
        if diagonal:
            voxel = 0.025 * np.linalg.norm(src.max(0) - src.min(0))
        else:
            voxel = 0.05 * np.linalg.norm(src - src.mean(0), axis=1).max()  # the tutorial's 5 cm on a metre

        def prepare(x):
            pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(x))
            down = pcd.voxel_down_sample(voxel)
            down.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * voxel, max_nn=30))
            if oriented:
                p, n = np.asarray(down.points), np.asarray(down.normals)
                n *= np.where(np.einsum("ni,ni->n", p - p.mean(0), n) < 0, -1.0, 1.0)[:, None]
                down.normals = o3d.utility.Vector3dVector(n)
            fpfh = o3d.pipelines.registration.compute_fpfh_feature(
                down, o3d.geometry.KDTreeSearchParamHybrid(radius=5 * voxel, max_nn=100)
            )
            return pcd, down, fpfh

        ps, ds, fs = prepare(src)
        pt, dt, ft = prepare(tgt)
        reg = o3d.pipelines.registration
        dist = 1.5 * voxel
        ransac = reg.registration_ransac_based_on_feature_matching(
            ds,
            dt,
            fs,
            ft,
            True,
            dist,
            reg.TransformationEstimationPointToPoint(False),
            3,
            [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(dist)],
            reg.RANSACConvergenceCriteria(100000, 0.999),
        )
        pt.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * voxel, max_nn=30))
        # The tutorial refines within 0.4 cubes on its dense scans; on these clouds that is below the
        # spacing of two independent samplings (median nearest distance in the true pose 0.23 on
        # 2048 points, 0.35-0.57 on the partial views, against 0.4 x 0.34-0.50), so ICP could not
        # move a RANSAC pose a few degrees off; the RANSAC's own inlier distance can (see
        # results/register/README.md, "Open3D's numbers").
        point_to_plane = reg.TransformationEstimationPointToPlane()
        fine = reg.registration_icp(ps, pt, icp_cubes * voxel, ransac.transformation, point_to_plane)
        run.last_ransac = np.asarray(ransac.transformation)
        T = np.asarray(fine.transformation)
        return T[:3, :3], T[:3, 3]

    return run


#: Open3D's pipeline as open3d_study runs it: name -> _open3d_pipeline's keywords.
OPEN3D_VARIANTS = {
    "ICP within 0.4 cubes (the tutorial's; this benchmark before 0f5b183)": {"icp_cubes": 0.4},
    "ICP within 1.5 cubes (the RANSAC's distance; this benchmark)": {},
    "cube 2.5 % of the diagonal, ICP within 0.4 cubes": {"diagonal": True, "icp_cubes": 0.4},
    "cube 2.5 % of the diagonal, ICP within 1.5 cubes": {"diagonal": True},
    "ICP within 1.5 cubes, normals turned away from the centroid": {"oriented": True},
}


def open3d_study(pairs: int, conditions, split: str = "test") -> str:
    """Which of Open3D's settings its shares on these pairs depend on: each of
    :data:`OPEN3D_VARIANTS` on the same pairs, each pair's random stream its index (run 1 of the
    benchmark). Shares of the RANSAC's motion alone and after the ICP under 2, 5 and 10 degrees;
    and the median over the pairs of the median distance from each moved source point to its
    nearest target point in the true pose (the clouds' spacing, which the ICP's distance must
    exceed), beside the median cube."""
    import open3d as o3d

    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    lines = [
        "| condition | Open3D | RANSAC: < 2 / < 10 deg | after ICP: < 2 / < 5 deg |",
        "|---|---|---|---|",
    ]
    for cond in conditions:
        made = [make_pair(i, cond, split=split) for i in range(pairs)]
        spacing = np.median([np.median(cKDTree(tgt).query(src @ R.T + t)[0]) for src, tgt, R, t in made])
        cube = np.median([0.05 * np.linalg.norm(s - s.mean(0), axis=1).max() for s, *_ in made])
        for name, kwargs in OPEN3D_VARIANTS.items():
            run = _open3d_pipeline(o3d, **kwargs)
            coarse, fine = [], []
            for i, (src, tgt, R, _) in enumerate(made):
                o3d.utility.random.seed(i)
                R_hat, _ = run(src, tgt)
                coarse.append(rotation_angle_deg(run.last_ransac[:3, :3].T @ R))
                fine.append(rotation_angle_deg(R_hat.T @ R))
            c, f = np.array(coarse), np.array(fine)
            lines.append(
                f"| {LABEL[cond]} | {name} | {100 * (c < 2).mean():.0f} / {100 * (c < 10).mean():.0f} % "
                f"| {100 * (f < 2).mean():.0f} / {100 * (f < 5).mean():.0f} % |"
            )
            print(lines[-1], flush=True)
        lines.append(f"| {LABEL[cond]} | spacing in the true pose {spacing:.2f}, cube {cube:.2f} | | |")
    return "\n".join(lines) + "\n"


class ZeroFlow(torch.nn.Module):
    """``model`` with its flow replaced by zeros: ``register`` without the network, all else the
    same (its network starts stay where they are, every update is the identity)."""

    def __init__(self, model):
        super().__init__()
        self.config, self.inner = model.config, model

    def forward(self, source, target, **_):
        return {"flow": torch.zeros_like(source)}


def benchmark(
    pairs: int,
    checkpoint: Path,
    conditions=CONDITIONS,
    open3d: bool = True,
    only=None,
    split: str = "test",
    open3d_runs: int = 1,
) -> dict:
    """Every method on the same pairs; ``only``: a list of method names to run (default: all);
    ``split='train'``: pairs of the training categories, for choosing settings (see make_pair);
    ``open3d_runs``: Open3D's pipeline this many times, each with its own random stream (its
    RANSAC stops early, so its shares move with the stream), as methods "Open3D ..., run k"."""
    model, _ = load_model(checkpoint)
    zero = ZeroFlow(model)
    methods = {
        "network": lambda s, t: _reg(register(s, t, model=model, rigid=True, refine="none", iterations=1)),
        "network + iterations": lambda s, t: _reg(register(s, t, model=model, rigid=True, refine="none")),
        "register": lambda s, t: _reg(register(s, t, rigid=True)),
        "register without matching": lambda s, t: _reg(register(s, t, rigid=True, matching=False)),
        "register --network": lambda s, t: _reg(register(s, t, model=model, rigid=True)),
        "register --network, flow zeroed": lambda s, t: _reg(register(s, t, model=zero, rigid=True)),
        "ICP": _icp,
    }
    if open3d:
        try:
            import open3d as o3d

            o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
            for k in range(open3d_runs):
                methods[OPEN3D + (f", run {k + 1}" if k else "")] = _open3d_pipeline(o3d)
        except ImportError:
            print("open3d is not installed: its row is left out")
    if only:
        unknown = set(only) - set(methods)
        if unknown:
            raise SystemExit(f"--methods: unknown {sorted(unknown)}; expected some of {list(methods)}")
        methods = {m: fn for m, fn in methods.items() if m in only}
    out = {}
    for cond in conditions:
        rows = {m: {"rot": [], "trans": [], "sec": [], "poor": [], "as_true": []} for m in methods}
        for i in range(pairs):
            src, tgt, R, t = make_pair(i, cond, split=split)
            cost = _robust_cost(src, tgt)
            true_cost = cost(R, t)
            for name, fn in methods.items():
                if name.startswith(OPEN3D):
                    run = int(name.rpartition("run ")[2]) - 1 if ", run " in name else 0
                    o3d.utility.random.seed(i + OPEN3D_STREAM * run)
                _reg.last_poor = None
                start = time.perf_counter()
                with warnings.catch_warnings():
                    # register's "alignment looks poor" warning is counted below, not printed
                    warnings.simplefilter("ignore")
                    R_hat, t_hat = fn(src, tgt)
                rows[name]["sec"].append(time.perf_counter() - start)
                rows[name]["poor"].append(_reg.last_poor)
                rows[name]["rot"].append(rotation_angle_deg(R_hat.T @ R))
                rows[name]["trans"].append(float(np.linalg.norm(t_hat - t)))
                rows[name]["as_true"].append(cost(R_hat, t_hat) <= AS_GOOD * true_cost)
        out[cond] = {m: _summary(v) for m, v in rows.items()}
        print(format_condition(cond, out[cond]), flush=True)
    return out


def _reg(result):
    _reg.last_poor = result.poor
    return result.R, result.t


def _icp(src, tgt):
    s = torch.from_numpy(src)[None]
    g = torch.from_numpy(tgt)[None]
    _, R, t = torch_icp(s, g, max_iterations=50)
    return R[0].numpy(), t[0].numpy()


def _summary(v: dict) -> dict:
    rot, trans, sec = (np.array(v[k]) for k in ("rot", "trans", "sec"))
    flagged = [p for p in v["poor"] if p is not None]
    poor = np.array(flagged, dtype=bool)
    as_true = np.array(v["as_true"], dtype=bool)
    return {
        # register's own verdict: pairs it warned about, and how many of the pairs over 5 degrees
        "flagged_poor": int(poor.sum()) if flagged else None,
        "bad_flagged": int((poor & (rot >= 5)).sum()) if flagged else None,
        "bad": int((rot >= 5).sum()),
        # of the pairs off by >= 5 degrees, those whose found motion fits as well as the true one
        "bad_as_good_as_true": int((as_true & (rot >= 5)).sum()),
        "pairs": len(rot),
        "rot_median_deg": float(np.median(rot)),
        "rot_mean_deg": float(rot.mean()),
        "under_1deg": float((rot < 1).mean()),
        "under_2deg": float((rot < 2).mean()),
        "under_5deg": float((rot < 5).mean()),
        # a pose that fits the target as well as the true one (a symmetric shape's) counts as right
        "under_2deg_or_as_good": float(((rot < 2) | as_true).mean()),
        "trans_median": float(np.median(trans)),
        "seconds_per_pair": float(sec.mean()),
        "rot_deg": [float(x) for x in rot],
    }


LABEL = {"clean": "clean", "gd": "G.D.", "di": "D.I.", "po": "P.O."}
LABEL |= {c: f"partial {round(100 * keep)} %" for c, keep in PARTIAL.items()}
LABEL |= {f"{c}-any": f"{LABEL[c]}, any rotation" for c in CONDITIONS + tuple(PARTIAL)}


def format_condition(cond: str, rows: dict) -> str:
    lines = [
        f"**{LABEL[cond]}**",
        "",
        "| method | rot. median (deg) | mean | < 1 deg | < 2 deg | < 5 deg | < 2 deg or as good as the truth "
        "| trans. median | s / pair | warned (of them >= 5 deg / all >= 5 deg) "
        "| >= 5 deg but as good as the truth |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for m, s in rows.items():
        warned = "" if s["flagged_poor"] is None else f"{s['flagged_poor']} ({s['bad_flagged']} / {s['bad']})"
        lines.append(
            f"| {m} | {s['rot_median_deg']:.2f} | {s['rot_mean_deg']:.2f} | {100 * s['under_1deg']:.0f} % | "
            f"{100 * s['under_2deg']:.0f} % | {100 * s['under_5deg']:.0f} % | "
            f"{100 * s['under_2deg_or_as_good']:.0f} % | {s['trans_median']:.3f} | "
            f"{s['seconds_per_pair']:.3f} | {warned} | {s['bad_as_good_as_true']} of {s['bad']} |"
        )
    return "\n".join(lines) + "\n"


def summary_table(folders) -> str:
    """One table of the benchmark.json files in ``folders``: a row per method, a column per
    condition; each cell the share under 2 degrees, under 5 in brackets, and after a slash the
    share under 2 degrees or as good as the truth; then the seconds per pair."""
    results = {}
    for folder in folders:
        results |= json.loads((Path(folder) / "benchmark.json").read_text())["results"]
    conds = list(results)
    methods = list(dict.fromkeys(m for c in conds for m in results[c]))
    head = "| method | " + " | ".join(LABEL[c] for c in conds) + " | s / pair |"
    lines = [head, "|---" * (len(conds) + 2) + "|"]
    for m in methods:
        cells, secs = [], []
        for c in conds:
            r = results[c].get(m)
            if r is None:
                cells.append("")
                continue
            cell = f"{100 * r['under_2deg']:.0f} % ({100 * r['under_5deg']:.0f} %)"
            if "under_2deg_or_as_good" in r:  # (tables written before it was counted lack it)
                cell += f" / {100 * r['under_2deg_or_as_good']:.0f} %"
            cells.append(cell)
            secs.append(r["seconds_per_pair"])
        lines.append(f"| {m} | " + " | ".join(cells) + f" | {min(secs):.2f}-{max(secs):.2f} |")
    return "\n".join(lines) + "\n"


def provenance() -> str:
    """The provenance line of a result (metareg.engine.provenance: date, CPU, commit, and this
    process's command line as :func:`metareg.engine.provenance.shown_command` shows it), with the
    torch threads and cores the timings ran on."""
    record = metareg_provenance()
    cores = len(os.sched_getaffinity(0))
    return (
        provenance_line(record) + f" ({record['threads']} torch thread(s), {cores} core(s) for every method)"
    )


def pin_to_cores(n: int) -> set[int]:
    """Restrict this process, every thread it has and every thread it will start, to ``n`` of the
    cores it may use. ``torch.set_num_threads`` reaches torch alone: Open3D's RANSAC and FPFH run
    on a thread pool of their own and numpy's BLAS on another, and without this they take every
    core while the timings say one thread. Call it before Open3D is first imported (``main`` does):
    a pool Open3D has already started kept a thread on another core when pinned afterwards.
    Returns the cores kept."""
    cores = set(sorted(os.sched_getaffinity(0))[:n])
    for tid in os.listdir("/proc/self/task"):
        try:
            os.sched_setaffinity(int(tid), cores)
        except (ProcessLookupError, PermissionError):  # a thread that has just ended
            pass
    return cores


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--pairs", type=int, default=100, help="pairs per condition (default 100)")
    p.add_argument("--checkpoint", type=Path, default=DEFAULT_CHECKPOINT)
    p.add_argument(
        "--conditions",
        nargs="*",
        default=list(CONDITIONS),
        choices=CONDITIONS + tuple(PARTIAL) + ANY_CONDITIONS,
    )
    p.add_argument(
        "--threads",
        type=int,
        default=None,
        help="cores for every method: torch's threads, and the process held to that many cores, "
        "which bounds Open3D's and numpy's own threads too (default: torch's threads, all cores)",
    )
    p.add_argument("--no-open3d", action="store_true")
    p.add_argument(
        "--open3d-runs",
        type=int,
        default=1,
        help="run Open3D's pipeline this many times, each with its own random stream (default 1)",
    )
    p.add_argument("--methods", nargs="*", help="run only these methods (their names as in the tables)")
    p.add_argument(
        "--split",
        choices=["test", "train"],
        default="test",
        help="test: unseen categories (what is reported); train: training categories, for choosing settings",
    )
    p.add_argument(
        "--big",
        type=Path,
        metavar="FOLDER",
        help="instead: the 1,000,000 / 800,000-point scan pair, files written into FOLDER",
    )
    p.add_argument(
        "--real",
        type=int,
        default=0,
        metavar="POSES",
        help="instead: POSES random poses of each real mesh (see real_meshes)",
    )
    p.add_argument(
        "--margin-study",
        action="store_true",
        help="instead: register's tie margin on pairs of the training categories (margin_study)",
    )
    p.add_argument(
        "--iterations-study",
        action="store_true",
        help="instead: register's network iterations and ICP tolerances on pairs of the training "
        "categories (iterations_study)",
    )
    p.add_argument(
        "--overlap-study",
        action="store_true",
        help="instead: the inliers' distance to the target's surface on one-sided views in the true "
        "and in turned poses, training categories (overlap_study)",
    )
    p.add_argument(
        "--network-study",
        action="store_true",
        help="instead: register with the network iterated from 0 or 3 screened hypotheses and without "
        "the network, on pairs of the training categories (network_study)",
    )
    p.add_argument(
        "--start-study",
        action="store_true",
        help="instead: the kept start against the best start known from the truth, on pairs of "
        "the training categories (start_study)",
    )
    p.add_argument(
        "--truth-study",
        action="store_true",
        help="instead: register as it is and with the true motion among its hypotheses, every one "
        "polished, on pairs of the training categories (truth_study)",
    )
    p.add_argument(
        "--open3d-study",
        action="store_true",
        help="instead: Open3D's pipeline with the settings its shares depend on (the ICP's distance, "
        "the cube, the normals' signs), on the pairs of --split (open3d_study)",
    )
    p.add_argument(
        "--judge-study",
        action="store_true",
        help="instead: register with other judges of its polished starts (a symmetric cost, free-space "
        "terms, no tie margin), on pairs of the training categories (judge_study)",
    )
    p.add_argument(
        "--first",
        type=int,
        default=0,
        help="with --judge-study: the index of the first pair (default 0)",
    )
    p.add_argument(
        "--summarise",
        nargs="+",
        type=Path,
        metavar="FOLDER",
        help="instead: one table of the benchmark.json files in these folders",
    )
    p.add_argument(
        "--picture",
        type=Path,
        metavar="PNG",
        help="instead: draw register on the any-rotation clean pair turned the most of the first 10",
    )
    p.add_argument(
        "--any-rotation",
        action="store_true",
        help="with --real: the poses' rotations drawn uniformly from all of SO(3)",
    )
    p.add_argument("--out", type=Path, help="folder for benchmark.md and benchmark.json")
    a = p.parse_args()
    if a.threads:
        torch.set_num_threads(a.threads)
        pin_to_cores(a.threads)
    if a.picture:
        print(picture(a.picture))
        return
    if a.summarise:
        print(summary_table(a.summarise))
        return
    if a.big:
        big = big_scan(a.big)
        print(big.pop("printed"))
        big["provenance"] = provenance()
        print(json.dumps(big, indent=1))
        if a.out:
            a.out.mkdir(parents=True, exist_ok=True)
            (a.out / "big_scan.json").write_text(json.dumps(big, indent=1))
        return
    studies = (
        ("iterations_study", iterations_study),
        ("margin_study", margin_study),
        ("start_study", start_study),
        ("network_study", network_study),
        ("overlap_study", overlap_study),
        ("truth_study", truth_study),
        ("judge_study", judge_study),
    )
    for name, study in studies:
        if getattr(a, name):
            extra = {"first": a.first} if name == "judge_study" and a.first else {}
            text = study(a.pairs, a.checkpoint, a.conditions, **extra)
            if a.out:
                a.out.mkdir(parents=True, exist_ok=True)
                stem = name + (f"_from_{a.first}" if extra else "")
                (a.out / f"{stem}.md").write_text(
                    f"{provenance()} (training categories 0-19; seconds are relative when other "
                    f"work runs)\n\n" + text
                )
            return
    if a.open3d_study:
        text = open3d_study(a.pairs, a.conditions, a.split)
        if a.out:
            a.out.mkdir(parents=True, exist_ok=True)
            version = __import__("open3d").__version__
            (a.out / f"open3d_study_{a.split}.md").write_text(
                f"{provenance()} (Open3D {version}; {a.split} pairs)\n\n" + text
            )
        return
    if a.real:
        real = real_benchmark(a.real, a.checkpoint, any_rotation=a.any_rotation)
        print(format_real(real))
        if a.out:
            a.out.mkdir(parents=True, exist_ok=True)
            stem = "real_meshes_any_rotation" if a.any_rotation else "real_meshes"
            (a.out / f"{stem}.json").write_text(json.dumps(real, indent=1))
            (a.out / f"{stem}.md").write_text(
                f"{provenance()} (checkpoint {a.checkpoint.name})\n\n" + format_real(real)
            )
        return
    result = benchmark(
        a.pairs,
        a.checkpoint,
        a.conditions,
        open3d=not a.no_open3d,
        only=a.methods,
        split=a.split,
        open3d_runs=a.open3d_runs,
    )
    if a.out:
        a.out.mkdir(parents=True, exist_ok=True)
        meta = {
            "checkpoint": shown_path(a.checkpoint),
            "pairs": a.pairs,
            "machine": f"{cpu_name()}, {os.cpu_count()} cores, torch {torch.__version__}, "
            f"{torch.get_num_threads()} threads",
            "provenance": provenance(),
        }
        (a.out / "benchmark.json").write_text(json.dumps({"meta": meta, "results": result}, indent=1))
        text = "\n".join(format_condition(c, result[c]) for c in result)
        (a.out / "benchmark.md").write_text(
            f"{meta['provenance']} (checkpoint {a.checkpoint.name}, torch {torch.__version__})\n\n" + text
        )


if __name__ == "__main__":
    main()
