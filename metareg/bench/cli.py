"""``python -m metareg bench``: its options, and the run that prints the table and the JSON."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import torch

from .benchmark import run_benchmark
from .report import format_report


def add_parser(subparsers) -> None:
    """Register the ``bench`` subcommand on an argparse subparsers object."""
    p = subparsers.add_parser(
        "bench",
        help="measure training and inference speed, FLOP floors and peak memory on this machine",
    )
    p.add_argument("--preset", default="paper", help="paper, cpu or tiny (default: paper)")
    p.add_argument("--batch", type=int, default=None, help="pairs per training batch (default: the preset's)")
    p.add_argument("--device", default="cpu", help="cpu or cuda (default: cpu)")
    p.add_argument("--reps", type=int, default=3, help="timed repetitions per measurement (default 3)")
    p.add_argument("--quick", action="store_true", help="1 repetition, no naive baseline, no throughput")
    p.add_argument("--no-naive", action="store_true", help="skip the naive baseline")
    p.add_argument("--no-kitti", action="store_true", help="skip the 16384-point inference")
    p.add_argument(
        "--kitti-nsample",
        type=int,
        nargs=4,
        default=None,
        help="nsample of the four set convs at KITTI scale",
    )
    p.add_argument(
        "--throughput-preset",
        default="cpu",
        help="preset whose training throughput (pairs/s) is reported; 'none' to skip (default: cpu)",
    )
    p.add_argument("--bf16", action="store_true", help="bfloat16 autocast for forward and loss")
    p.add_argument("--compile", action="store_true", help="torch.compile the shared MLPs")
    p.add_argument("--threads", type=int, default=None, help="torch intra-op threads (default: torch's)")
    p.add_argument("--json", metavar="PATH", help="write every number to PATH as JSON")
    p.set_defaults(func=run)


def run(args) -> int:
    """Run the benchmark for parsed ``args``; prints the table (and the JSON path)."""
    if args.threads:
        torch.set_num_threads(args.threads)
    quick = getattr(args, "quick", False)
    throughput = None if quick or args.throughput_preset in (None, "none") else args.throughput_preset
    result = run_benchmark(
        preset_name=args.preset,
        device=args.device,
        reps=1 if quick else args.reps,
        naive=not (quick or args.no_naive),
        kitti=not args.no_kitti,
        throughput_preset=throughput,
        bf16=args.bf16,
        compile_mlps=args.compile,
        batch=args.batch,
        kitti_nsample=args.kitti_nsample,
        log=lambda msg: print(msg, file=sys.stderr, flush=True),
    )
    from ..engine.provenance import provenance

    result["provenance"] = provenance()
    print(format_report(result))
    print(json.dumps(result, indent=2))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2))
        print(f"wrote {args.json}", file=sys.stderr)
    return 0
