"""Register your own clouds: a trained model's flow for any pair, in the input's own units.

    result = register(source (N, 3), target (M, 3), checkpoint="model.pt", rigid=True)
    result.flow (N, 3), result.warped (N, 3) = source + flow, result.R (3, 3), result.t (3,)

What happens between the user's arrays and the model:

1. Normalise. Both clouds are moved by ONE similarity transform x -> (x - c) * s, with c the
   source centroid and s = 10 / (the source's largest distance from c), so the flow means the same
   thing in both clouds and the source sits exactly where training put it (see ``normalisation``).
2. Sample. The model was trained on ``config.train.num_points`` points per cloud; that many are drawn
   from each cloud (without repetition when there are enough, with repetition and a warning when not).
3. Predict and carry back. The flow predicted on the sampled source points is interpolated to every
   source point by inverse-distance weighting of its 3 nearest sampled points
   (:func:`metareg.ops.three_interpolate`); large clouds average a few independent samplings.
4. Return to the user's units: flow / s. With ``rigid=True``, R and t are fitted to
   (source, source + flow) over all points by :func:`metareg.metrics.fit_rigid`.

The CLI (``python -m metareg register``) reads and writes files through :mod:`metareg.io`.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

__all__ = [
    "DEFAULT_CHECKPOINT",
    "RegistrationResult",
    "register",
    "normalisation",
    "resolve_checkpoint",
    "render_registration",
    "add_parser",
    "run",
]

#: The model ``register`` uses when no checkpoint is given, once one is shipped.
DEFAULT_CHECKPOINT = Path(__file__).resolve().parent / "pretrained" / "cpu_synthshapes.pt"

#: Paper colours: source red, target green, warped source blue.
COLORS = {"source": (0.85, 0.1, 0.1), "target": (0.1, 0.65, 0.1), "warped": (0.1, 0.25, 0.9)}

#: Model-space radius of the source: training clouds are unit-sphere shapes scaled by 10.
MODEL_RADIUS = 10.0


@dataclass
class RegistrationResult:
    """What :func:`register` returns; every array is float64 in the input's units.

    Attributes:
        flow: (N, 3) displacement of every source point.
        warped: (N, 3) source + flow.
        center: (3,) and scale: the normalisation x -> (x - center) * scale that was applied to both
            clouds before the model saw them.
        num_points: points per cloud fed to the model; samplings: how many samplings were averaged.
        warped_rms: RMS distance from each warped point to its nearest target point.
        R (3, 3), t (3,), transform (4, 4): with ``rigid``, the rigid fit x -> R x + t of the flow.
        residual: with ``rigid``, RMS of |R x + t - warped x| over the source points (how rigid the
            predicted flow is).
        rigid_rms: with ``rigid``, RMS distance from each rigidly moved source point to its nearest
            target point (how well the rigid fit registers the clouds).
    """

    flow: np.ndarray
    warped: np.ndarray
    center: np.ndarray
    scale: float
    num_points: int
    samplings: int
    warped_rms: float
    R: np.ndarray | None = None
    t: np.ndarray | None = None
    transform: np.ndarray | None = None
    residual: float | None = None
    rigid_rms: float | None = None


# --------------------------------------------------------------------------------------------------
# Checks and helpers
# --------------------------------------------------------------------------------------------------
def _as_cloud(x, name: str) -> np.ndarray:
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


def normalisation(source: np.ndarray) -> tuple[np.ndarray, float]:
    """The similarity transform x -> (x - center) * scale applied to BOTH clouds.

    Training pairs (``metareg.data.RigidPairs``) centre the *source* shape at the origin with its
    farthest point at radius 10, and the target is that shape rotated and shifted by up to 5 per
    axis. Taking the centre and scale from the source alone reproduces that exactly; a joint
    centroid would put the source off-centre by half the displacement, and a joint radius would
    shrink it whenever the target is shifted, partial or carries outliers - inputs the model never
    saw. Both clouds share the one transform, so a flow in model space is flow / scale in user units.

    Args:
        source: (N, 3).
    Returns:
        center (3,) float64 and scale (float, model units per user unit).
    """
    center = source.mean(axis=0)
    radius = float(np.linalg.norm(source - center, axis=1).max())
    if not radius > 0:
        raise ValueError("source is degenerate: all of its points coincide, so it has no size to normalise.")
    return center, MODEL_RADIUS / radius


def _sample_indices(n: int, k: int, rng: np.random.Generator) -> np.ndarray:
    """k indices into n points: distinct when n >= k, otherwise every point once plus random repeats."""
    if n >= k:
        return rng.choice(n, k, replace=False)
    return rng.permutation(np.concatenate([np.arange(n), rng.choice(n, k - n, replace=True)]))


def _nn_rms(query: np.ndarray, points: np.ndarray) -> float:
    """RMS distance from each query point to its nearest point (k-d tree: fine for millions)."""
    from scipy.spatial import cKDTree

    d, _ = cKDTree(points).query(query, k=1)
    return float(np.sqrt(np.mean(d**2)))


def resolve_checkpoint(checkpoint: str | os.PathLike | None = None) -> Path:
    """The checkpoint to use: the one given, else the shipped default, else a clear error."""
    if checkpoint is not None:
        path = Path(checkpoint)
        if not path.is_file():
            raise FileNotFoundError(f"Checkpoint {path} does not exist.")
        return path
    if DEFAULT_CHECKPOINT.is_file():
        return DEFAULT_CHECKPOINT
    raise FileNotFoundError(
        f"No checkpoint was given (--checkpoint / checkpoint=) and none is shipped yet "
        f"({DEFAULT_CHECKPOINT} does not exist); train a model or pass a checkpoint file."
    )


def _features(x, n: int, channels: int, name: str) -> np.ndarray:
    f = np.asarray(x, dtype=np.float32)
    if f.shape != (n, channels):
        raise ValueError(f"{name} must have shape ({n}, {channels}), got {f.shape}.")
    return f


# --------------------------------------------------------------------------------------------------
# The function
# --------------------------------------------------------------------------------------------------
def register(
    source,
    target,
    model=None,
    checkpoint: str | os.PathLike | None = None,
    rigid: bool = False,
    device: str | torch.device = "cpu",
    seed: int = 0,
    samplings: int | None = None,
    source_features=None,
    target_features=None,
    progress: bool | None = None,
) -> RegistrationResult:
    """Predict the flow that moves ``source`` onto ``target``; everything in the input's units.

    Args:
        source: (N, 3) array (numpy, tensor or nested lists), any units and position.
        target: (M, 3) array; M may differ from N.
        model: a :class:`metareg.meta.MetaRegistration`; if None it is loaded from ``checkpoint``
            (or the shipped default, see :func:`resolve_checkpoint`) onto ``device``. A given model
            runs where its parameters are.
        rigid: also fit a rigid transform to the flow (``R``, ``t``, ``transform``, residuals).
        seed: seed of the point sampling; the same seed gives the same result.
        samplings: independent samplings to average; default 1 when the source fits the model's
            input, else ceil(N / num_points) capped at 4.
        source_features, target_features: (N, C) / (M, C) per-point features (e.g. colours in
            [0, 1]), required exactly when the model was trained with C = learner.in_features > 0.
        progress: True: always show a progress bar; False: never; None (default): show it once the
            work has taken more than 2 seconds.
    Returns:
        :class:`RegistrationResult`.
    """
    from .ops import three_interpolate

    source = _as_cloud(source, "source")
    target = _as_cloud(target, "target")
    if model is None:
        from .checkpoint import load_model

        model, _ = load_model(resolve_checkpoint(checkpoint), device=device)
    run_device = next(model.parameters()).device
    k = int(model.config.train.num_points)
    N, M = len(source), len(target)
    channels = int(model.config.learner.in_features)
    if channels > 0 and (source_features is None or target_features is None):
        raise ValueError(
            f"The model takes {channels} feature channels per point: "
            "pass both source_features and target_features."
        )
    if channels == 0 and (source_features is not None or target_features is not None):
        raise ValueError("The model was trained without per-point features; do not pass any.")
    if channels > 0:
        source_features = _features(source_features, N, channels, "source_features")
        target_features = _features(target_features, M, channels, "target_features")

    if samplings is None:
        samplings = 1 if N <= k else min(4, math.ceil(N / k))
    if int(samplings) < 1:
        raise ValueError(f"samplings must be at least 1, got {samplings}.")
    samplings = int(samplings)
    # 1. One similarity transform for both clouds (float64 first: user coordinates can be large).
    center, scale = normalisation(source)
    for name, n in (("source", N), ("target", M)):
        if n < k:
            warnings.warn(
                f"{name} has {n} points, fewer than the {k} the model takes; points are repeated to fill it.",
                stacklevel=2,
            )

    src_n = ((source - center) * scale).astype(np.float32)  # (N, 3), model space
    tgt_n = ((target - center) * scale).astype(np.float32)  # (M, 3)
    # The carry-back searches in float64: float32 squared distances |a|^2 - 2ab + |b|^2 at radius 10
    # are off by ~1e-5, which would blur the exact flow of sampled points with their neighbours'.
    src_all = torch.from_numpy(src_n).to(run_device, torch.float64)[None]  # (1, N, 3)

    # 2-3. Sample, predict, carry the flow to every source point; average the samplings.
    rng = np.random.default_rng(seed)
    flow_n = torch.zeros(1, N, 3, dtype=torch.float64, device=run_device)
    was_training = model.training
    model.eval()  # deterministic VAE codes; batch norm in the hypernetwork needs eval for one pair
    try:
        from tqdm import tqdm

        bar = tqdm(
            total=samplings,
            desc="register",
            unit="sampling",
            disable=progress is False,
            delay=0 if progress else 2.0,  # appears only once the work turns out to be slow
        )
        with torch.no_grad(), bar:
            for _ in range(samplings):
                si, ti = _sample_indices(N, k, rng), _sample_indices(M, k, rng)
                s = torch.from_numpy(src_n[si]).to(run_device)[None]  # (1, k, 3)
                t = torch.from_numpy(tgt_n[ti]).to(run_device)[None]  # (1, k, 3)
                feats = {}
                if channels > 0:
                    feats = {
                        "source_features": torch.from_numpy(source_features[si]).to(run_device)[None],
                        "target_features": torch.from_numpy(target_features[ti]).to(run_device)[None],
                    }
                flow = model(s, t, **feats)["flow"]  # (1, k, 3)
                # Inverse-distance 3-NN from the sampled points; the sampled points keep their own flow.
                carried = three_interpolate(
                    src_all, s.double(), flow.double(), chunk_bytes=model.config.chunk_bytes
                )  # (1, N, 3)
                carried[0, torch.from_numpy(si).to(run_device)] = flow[0].double()
                flow_n += carried
                bar.update(1)
    finally:
        model.train(was_training)

    # 4. Back to the user's units: a displacement scales by 1 / scale and ignores the centre.
    flow = (flow_n[0] / samplings).cpu().numpy() / scale  # (N, 3)
    warped = source + flow
    result = RegistrationResult(
        flow=flow,
        warped=warped,
        center=center,
        scale=scale,
        num_points=k,
        samplings=samplings,
        warped_rms=_nn_rms(warped, target),
    )
    if rigid:
        from .metrics import fit_rigid

        R, t = fit_rigid(torch.from_numpy(source)[None], torch.from_numpy(warped)[None])
        R, t = R[0].numpy(), t[0].numpy()
        moved = source @ R.T + t  # (N, 3)
        transform = np.eye(4)
        transform[:3, :3], transform[:3, 3] = R, t
        result.R, result.t, result.transform = R, t, transform
        result.residual = float(np.sqrt(np.mean(np.sum((moved - warped) ** 2, axis=1))))
        result.rigid_rms = _nn_rms(moved, target)
    return result


# --------------------------------------------------------------------------------------------------
# Picture
# --------------------------------------------------------------------------------------------------
def _subsample(x: np.ndarray, max_points: int, rng: np.random.Generator) -> np.ndarray:
    return x if len(x) <= max_points else x[rng.choice(len(x), max_points, replace=False)]


def render_registration(
    source,
    target,
    warped,
    path: str | os.PathLike,
    max_points: int = 20000,
    backend: str = "auto",
    title: str | None = None,
) -> Path:
    """Draw the registration in the paper's colours and save it as an image; returns the path.

    Two panels share one fixed camera: before (source red, target green) and after (warped source
    blue, target green). pyvista renders off-screen; where it cannot (no pyvista, no OpenGL), the
    same picture is drawn with matplotlib.

    Args:
        source (N, 3), target (M, 3), warped (N, 3): clouds in any units.
        max_points: points drawn per cloud (a seeded random subset beyond that).
        backend: 'auto' (pyvista, falling back to matplotlib), 'pyvista' or 'matplotlib'.
    """
    source, target, warped = (
        _as_cloud(x, n) for x, n in ((source, "source"), (target, "target"), (warped, "warped"))
    )
    if backend not in ("auto", "pyvista", "matplotlib"):
        raise ValueError(f"backend must be 'auto', 'pyvista' or 'matplotlib', got {backend!r}.")
    rng = np.random.default_rng(0)
    source, target, warped = (_subsample(x, max_points, rng) for x in (source, target, warped))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if backend in ("auto", "pyvista"):
        try:
            _render_pyvista(source, target, warped, path, title)
            return path
        except Exception as err:  # no pyvista, no OpenGL context, ...: any of them means "fall back"
            if backend == "pyvista":
                raise
            warnings.warn(f"pyvista could not render ({err}); drawing {path} with matplotlib.", stacklevel=2)
    _render_matplotlib(source, target, warped, path, title)
    return path


def _camera(clouds) -> tuple[np.ndarray, float]:
    """Centre of the clouds' bounding box and the radius of the ball around it that holds them all."""
    allpts = np.concatenate(clouds)
    center = (allpts.min(0) + allpts.max(0)) / 2
    return center, float(np.linalg.norm(allpts - center, axis=1).max()) or 1.0


def _render_pyvista(source, target, warped, path: Path, title: str | None) -> None:
    # Off-screen without X: the EGL window avoids VTK's "bad X server connection" noise.
    os.environ.setdefault("PYVISTA_OFF_SCREEN", "true")
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    import pyvista as pv

    center, radius = _camera((source, target, warped))
    # A fixed three-quarter view from +x, +y, +z; VTK's 30 degree view angle sees a ball of radius r
    # whole from r / sin(15 deg).
    direction = np.array([1.1, 0.8, 1.4])
    eye = center + radius / np.sin(np.deg2rad(15)) * direction / np.linalg.norm(direction)
    panels = (
        ("before: source (red), target (green)", (("target", target), ("source", source))),
        ("after: warped source (blue), target (green)", (("target", target), ("warped", warped))),
    )
    plotter = pv.Plotter(off_screen=True, shape=(1, 2), window_size=(1600, 800), border=False)
    try:
        plotter.set_background("white")
        for col, (label, clouds) in enumerate(panels):
            plotter.subplot(0, col)
            for name, pts in clouds:
                plotter.add_points(
                    pv.PolyData(np.ascontiguousarray(pts, dtype=np.float32)),
                    color=COLORS[name],
                    point_size=6,
                    render_points_as_spheres=True,
                )
            plotter.add_text(
                label if title is None or col else f"{title}\n{label}", font_size=11, color="black"
            )
            plotter.camera_position = [tuple(eye), tuple(center), (0.0, 1.0, 0.0)]
        plotter.screenshot(str(path))
    finally:
        plotter.close()


def _render_matplotlib(source, target, warped, path: Path, title: str | None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    center, radius = _camera((source, target, warped))
    fig = plt.figure(figsize=(12, 6))
    panels = (
        ("before: source (red), target (green)", (("target", target), ("source", source))),
        ("after: warped source (blue), target (green)", (("target", target), ("warped", warped))),
    )
    for col, (label, clouds) in enumerate(panels):
        ax = fig.add_subplot(1, 2, col + 1, projection="3d")
        for name, pts in clouds:
            ax.scatter(pts[:, 0], pts[:, 2], pts[:, 1], s=2, color=COLORS[name], label=name, depthshade=False)
        for setlim, i in ((ax.set_xlim, 0), (ax.set_ylim, 2), (ax.set_zlim, 1)):
            setlim(center[i] - radius, center[i] + radius)
        ax.view_init(elev=25, azim=-60)
        ax.set_title(label, fontsize=10)
        ax.legend(loc="upper right", markerscale=4)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


# --------------------------------------------------------------------------------------------------
# Command line: python -m metareg register SOURCE TARGET ...
# --------------------------------------------------------------------------------------------------
def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add the ``register`` subcommand to an ``argparse`` subparsers object; returns its parser."""
    from .io import DEFAULT_MESH_POINTS, MESH_EXTENSIONS, POINT_EXTENSIONS

    p = subparsers.add_parser(
        "register",
        help="register a source point cloud or mesh onto a target with a trained model",
        description="Predict the flow that moves SOURCE onto TARGET and write the warped source, in the "
        f"input's own units. Point clouds: {', '.join(POINT_EXTENSIONS)}; meshes (sampled to points): "
        f"{', '.join(MESH_EXTENSIONS)} and .ply with faces.",
    )
    p.add_argument("source", help="the cloud or mesh to move")
    p.add_argument("target", help="the cloud or mesh to move it onto")
    p.add_argument("--checkpoint", help=f"a trained model (default: {DEFAULT_CHECKPOINT.name}, once shipped)")
    p.add_argument(
        "--out",
        help="the warped source; default SOURCE_STEM.warped.EXT in the current folder, in the source's "
        "format (.ply for a mesh source)",
    )
    p.add_argument("--flow", help="write the per-point flow as an (N, 3) float32 .npy")
    p.add_argument(
        "--rigid", action="store_true", help="fit and print a rigid 4 x 4 transform and its residual"
    )
    p.add_argument("--transform", help="write the rigid 4 x 4 transform here (np.savetxt; implies --rigid)")
    p.add_argument("--render", help="draw source, target and warped source into this picture (.png)")
    p.add_argument(
        "--mesh-points",
        type=int,
        default=DEFAULT_MESH_POINTS,
        help=f"points sampled from a mesh (default {DEFAULT_MESH_POINTS})",
    )
    p.add_argument("--samplings", type=int, default=None, help="samplings to average (default: automatic)")
    p.add_argument("--seed", type=int, default=0, help="seed of mesh and model-input sampling (default 0)")
    p.add_argument("--device", default="cpu", help="torch device (default cpu)")
    p.add_argument("--drop-nonfinite", action="store_true", help="drop points with NaN/Inf coordinates")
    p.add_argument("--ascii", action="store_true", help="write .ply output as ASCII instead of binary")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)
    return p


def _default_out(source: Path, kind: str) -> Path:
    ext = ".ply" if kind == "mesh" else source.suffix.lower()
    return Path.cwd() / f"{source.stem}.warped{ext}"


def _format_matrix(m: np.ndarray) -> str:
    return "\n".join("  " + " ".join(f"{v: .6g}".rjust(14) for v in row) for row in m)


def run(args: argparse.Namespace) -> int:
    """Run the ``register`` subcommand; returns the exit status. Bad input raises ValueError or
    FileNotFoundError with one sentence (``metareg.cli.main`` prints it and exits with 2)."""
    from .checkpoint import load_model
    from .io import MESH_EXTENSIONS, POINT_EXTENSIONS, read_points, write_points

    rigid = args.rigid or args.transform is not None
    out = Path(args.out) if args.out else None
    if out is not None and out.suffix.lower() not in POINT_EXTENSIONS:
        what = "a mesh format" if out.suffix.lower() in MESH_EXTENSIONS else "not a point-cloud format"
        raise ValueError(
            f"--out {out}: '{out.suffix}' is {what}; the warped source is points, so use one of "
            f"{', '.join(POINT_EXTENSIONS)}."
        )
    checkpoint = resolve_checkpoint(args.checkpoint)  # fail before reading large files
    src = read_points(args.source, args.mesh_points, args.seed, args.drop_nonfinite)
    tgt = read_points(args.target, args.mesh_points, args.seed + 1, args.drop_nonfinite)
    for name, path, d in (("source", args.source, src), ("target", args.target, tgt)):
        extra = f", array '{d['key']}'" if "key" in d else ""
        sampled = " sampled from a mesh" if d["kind"] == "mesh" else ""
        print(f"{name}: {path}: {len(d['points'])} points{sampled}{extra}")
    model, _ = load_model(checkpoint, device=args.device)
    feats = {}
    channels = model.config.learner.in_features
    if channels:
        if channels != 3 or "colors" not in src or "colors" not in tgt:
            raise ValueError(
                f"Checkpoint {checkpoint} takes {channels} feature channels per point; only colours (3) "
                f"can be given from files, and both {args.source} and {args.target} must have them."
            )
        feats = {"source_features": src["colors"], "target_features": tgt["colors"]}

    result = register(
        src["points"],
        tgt["points"],
        model=model,
        rigid=rigid,
        seed=args.seed,
        samplings=args.samplings,
        progress=False if args.no_progress else None,
        **feats,
    )
    print(
        f"model: {checkpoint} ({result.num_points} points per cloud, {result.samplings} sampling(s)); "
        f"normalised with centre {np.array2string(result.center, precision=4)} and scale {result.scale:.6g}"
    )
    magnitude = np.linalg.norm(result.flow, axis=1)
    print(f"flow: mean |v| {magnitude.mean():.6g}, max |v| {magnitude.max():.6g}")
    print(f"warped source to target: RMS nearest-neighbour distance {result.warped_rms:.6g}")

    out = out or _default_out(Path(args.source), src["kind"])
    warped = result.warped.astype(src["points"].dtype)
    write_points(out, warped, src.get("colors"), binary=not args.ascii)
    print(f"wrote warped source: {out}")
    if args.flow:
        flow_path = Path(args.flow)
        if flow_path.suffix.lower() != ".npy":
            flow_path = flow_path.with_name(flow_path.name + ".npy")  # what np.save would do silently
        flow_path.parent.mkdir(parents=True, exist_ok=True)
        np.save(flow_path, result.flow.astype(np.float32))
        print(f"wrote flow: {flow_path}")
    if rigid:
        print("rigid transform (x -> R x + t):")
        print(_format_matrix(result.transform))
        print(f"rigid residual: RMS |R x + t - warped x| = {result.residual:.6g}")
        print(f"rigidly moved source to target: RMS nearest-neighbour distance {result.rigid_rms:.6g}")
        if args.transform:
            tpath = Path(args.transform)
            tpath.parent.mkdir(parents=True, exist_ok=True)
            np.savetxt(
                tpath,
                result.transform,
                fmt="%.12g",
                header="metareg register: 4x4 rigid transform, source -> target",
            )
            print(f"wrote transform: {tpath}")
    if args.render:
        path = render_registration(src["points"], tgt["points"], result.warped, args.render)
        print(f"wrote picture: {path}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m metareg.register SOURCE TARGET ...``: the same as ``python -m metareg register``."""
    from .cli import main as cli_main

    return cli_main(["register", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
