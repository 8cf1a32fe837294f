"""``python -m metareg register SOURCE TARGET ...``: the command line of :func:`metareg.register.register`.

Reads both files through :mod:`metareg.io`, registers, prints what it did and how good the result
is, and writes the moved source (and on request the flow, the 4 x 4 transform and a picture).
Exit status 0, or 3 when ``--min-inliers`` is given and fewer source points than that landed on
the target; bad input raises ValueError / FileNotFoundError with one sentence
(:func:`metareg.cli.main` prints it and exits with 2).
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

import numpy as np

from .register import (
    DEFAULT_CHECKPOINT,
    INLIER_SHARE,
    PAPER_CHECKPOINT,
    register,
    resolve_checkpoint,
    uses_network,
)

__all__ = ["add_parser", "run", "EXIT_POOR"]

#: Exit status when --min-inliers is not met.
EXIT_POOR = 3


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add the ``register`` subcommand to an ``argparse`` subparsers object; returns its parser."""
    from .io import DEFAULT_MESH_POINTS, MESH_EXTENSIONS, POINT_EXTENSIONS

    p = subparsers.add_parser(
        "register",
        help="register a source point cloud or mesh onto a target",
        description="Move SOURCE onto TARGET with a trained model and write the moved source, in the "
        f"input's own units. Point clouds: {', '.join(POINT_EXTENSIONS)}; meshes (sampled to points): "
        f"{', '.join(MESH_EXTENSIONS)} and .ply with faces.",
    )
    p.add_argument("source", help="the cloud or mesh to move")
    p.add_argument("target", help="the cloud or mesh to move it onto")
    p.add_argument(
        "--checkpoint",
        help=f"a trained model (default: the tool model {DEFAULT_CHECKPOINT.name}; the paper-protocol "
        f"model is {PAPER_CHECKPOINT.relative_to(DEFAULT_CHECKPOINT.parent)} beside it)",
    )
    p.add_argument(
        "--out",
        help="the moved source; default SOURCE_STEM.warped.EXT in the current folder, in the source's "
        "format (.ply for a mesh source)",
    )
    p.add_argument("--flow", help="write the per-point flow as an (N, 3) float32 .npy")
    p.add_argument(
        "--rigid",
        action="store_true",
        help="fit a rigid motion, in any pose: a search over rotation hypotheses covering SO(3) and poses "
        "from matched local descriptors, then a point-to-plane ICP polish (--refine; --network adds the "
        "network's starts)",
    )
    p.add_argument(
        "--refine",
        choices=["icp", "none"],
        default="icp",
        help="rigid mode: icp (default) searches rotation hypotheses and polishes by point-to-plane ICP; "
        "none keeps the network's result (only for poses within its trained range, 45 degrees per axis)",
    )
    p.add_argument(
        "--network",
        action="store_true",
        help="rigid mode: iterate the network (the --checkpoint model) first and add its result to the "
        "polish's starts (implied by --checkpoint and --refine none; on the registration benchmark the "
        "shipped tool model adds no accuracy and doubles the time)",
    )
    p.add_argument(
        "--no-matching",
        action="store_true",
        help="rigid mode: search the rotation hypotheses alone, without the global stage (FPFH "
        "descriptors matched between the clouds and RANSAC among the matches, whose poses need no start)",
    )
    p.add_argument("--iterations", type=int, default=8, help="rigid mode: network applications at most (8)")
    p.add_argument(
        "--tolerance-deg",
        type=float,
        default=1.0,
        help="rigid mode: stop iterating when an update rotates less than this, in degrees (1.0)",
    )
    p.add_argument("--transform", help="write the rigid 4 x 4 transform here (np.savetxt; implies --rigid)")
    p.add_argument(
        "--inlier-threshold",
        type=float,
        help=f"distance, in the input's units, within which a moved source point counts as on the target "
        f"(default {100 * INLIER_SHARE:g} %% of the source's robust radius)",
    )
    p.add_argument(
        "--min-inliers",
        type=float,
        help=f"exit with status {EXIT_POOR} when fewer than this share (0-1) of source points are inliers",
    )
    p.add_argument("--render", help="draw source, target and moved source into this picture (.png)")
    p.add_argument(
        "--mesh-points",
        type=int,
        default=DEFAULT_MESH_POINTS,
        help=f"points sampled from a mesh (default {DEFAULT_MESH_POINTS})",
    )
    p.add_argument(
        "--samplings", type=int, default=None, help="flow mode: samplings to average (default: automatic)"
    )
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
    """Run the ``register`` subcommand; returns the exit status."""
    from .engine.checkpoint import load_model
    from .io import MESH_EXTENSIONS, POINT_EXTENSIONS, read_points, write_points
    from .refine import rotation_angle_deg

    rigid = args.rigid or args.transform is not None
    out = Path(args.out) if args.out else None
    if out is not None and out.suffix.lower() not in POINT_EXTENSIONS:
        what = "a mesh format" if out.suffix.lower() in MESH_EXTENSIONS else "not a point-cloud format"
        raise ValueError(
            f"--out {out}: '{out.suffix}' is {what}; the moved source is points, so use one of "
            f"{', '.join(POINT_EXTENSIONS)}."
        )
    if args.min_inliers is not None and not 0 <= args.min_inliers <= 1:
        raise ValueError(f"--min-inliers must be a share between 0 and 1, got {args.min_inliers}.")
    network = uses_network(args.network or None, rigid, args.refine, args.checkpoint is not None)
    # fail before reading large files
    checkpoint = resolve_checkpoint(args.checkpoint) if network else None
    src = read_points(args.source, args.mesh_points, args.seed, args.drop_nonfinite)
    tgt = read_points(args.target, args.mesh_points, args.seed + 1, args.drop_nonfinite)
    for name, path, d in (("source", args.source, src), ("target", args.target, tgt)):
        extra = f", array '{d['key']}'" if "key" in d else ""
        sampled = " sampled from a mesh" if d["kind"] == "mesh" else ""
        print(f"{name}: {path}: {len(d['points'])} points{sampled}{extra}")
    model = load_model(checkpoint, device=args.device)[0] if network else None
    feats = {}
    channels = model.config.learner.in_features if model is not None else 0
    if channels:
        if channels != 3 or "colors" not in src or "colors" not in tgt:
            raise ValueError(
                f"Checkpoint {checkpoint} takes {channels} feature channels per point; only colours (3) "
                f"can be given from files, and both {args.source} and {args.target} must have them."
            )
        feats = {"source_features": src["colors"], "target_features": tgt["colors"]}

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = register(
            src["points"],
            tgt["points"],
            model=model,
            rigid=rigid,
            refine=args.refine,
            iterations=args.iterations,
            tolerance_deg=args.tolerance_deg,
            inlier_threshold=args.inlier_threshold,
            seed=args.seed,
            samplings=args.samplings,
            progress=False if args.no_progress else None,
            network=network,
            matching=not args.no_matching,
            **feats,
        )
    used = "no network" if model is None else f"model: {checkpoint} ({result.num_points} points per cloud)"
    print(
        f"{used}; normalised with centre {np.array2string(result.center, precision=4)} "
        f"and scale {result.scale:.6g}"
    )
    if rigid:
        net_angle = rotation_angle_deg(result.network_R)
        final_angle = rotation_angle_deg(result.R)
        steps = ", ".join(f"{a:.2f}" for a in result.history)
        state = "converged" if result.converged else "not converged"
        if model is not None:
            print(
                f"network: {result.iterations} application(s) ({state}; update angles {steps} deg), "
                f"rotation {net_angle:.2f} deg"
            )
        if result.refine == "icp":
            print(
                f"polish: point-to-plane ICP, {result.icp_iterations} iteration(s) from the "
                f"{result.start} start; final rotation {final_angle:.2f} deg"
            )
        print("rigid transform (x -> R x + t):")
        print(_format_matrix(result.transform))
    else:
        magnitude = np.linalg.norm(result.flow, axis=1)
        print(f"flow: mean |v| {magnitude.mean():.6g}, max |v| {magnitude.max():.6g}")
    q = result.quality
    print(
        f"quality: RMS distance to the target {q.rms:.6g}; inliers {100 * q.inlier_fraction:.1f} % "
        f"(within {q.threshold:.4g}), their RMS {q.inlier_rms:.6g} (to the target's surface "
        f"{q.inlier_plane_rms:.4g}); measured on {q.evaluated} source points; "
        f"{result.seconds:.2f} s"
    )
    for w in caught:
        print(f"warning: {w.message}")

    out = out or _default_out(Path(args.source), src["kind"])
    warped = result.warped.astype(src["points"].dtype)
    write_points(out, warped, src.get("colors"), binary=not args.ascii)
    print(f"wrote moved source: {out}")
    if args.flow:
        flow_path = Path(args.flow)
        if flow_path.suffix.lower() != ".npy":
            flow_path = flow_path.with_name(flow_path.name + ".npy")  # what np.save would do silently
        flow_path.parent.mkdir(parents=True, exist_ok=True)
        np.save(flow_path, result.flow.astype(np.float32))
        print(f"wrote flow: {flow_path}")
    if rigid and args.transform:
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
        from .viz import render_registration

        path = render_registration(src["points"], tgt["points"], result.warped, args.render)
        print(f"wrote picture: {path}")
    if args.min_inliers is not None and q.inlier_fraction < args.min_inliers:
        print(
            f"error: {100 * q.inlier_fraction:.1f} % of the source points are inliers, fewer than "
            f"--min-inliers {100 * args.min_inliers:g} %",
            file=sys.stderr,
        )
        return EXIT_POOR
    return 0
