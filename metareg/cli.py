"""Command line: ``python -m metareg <command>``. Each command is a thin client of the package."""

from __future__ import annotations

import argparse
import json
import sys

__all__ = ["main", "build_parser"]


def _config_from_args(args):
    from .core.config import load_config, preset

    if getattr(args, "config", None):
        return load_config(args.config)
    return preset(args.preset).validate()


def _describe(args) -> int:
    from .core.summary import format_summary, model_summary

    summary = model_summary(_config_from_args(args), batch=args.batch)
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(format_summary(summary))
    return 0


def _train(args) -> int:
    import dataclasses

    from .data.named import splits
    from .engine.train import Trainer

    config = _config_from_args(args)
    if args.steps is not None:
        config = dataclasses.replace(
            config, train=dataclasses.replace(config.train, steps=args.steps)
        ).validate()
    if args.f3d:
        config = dataclasses.replace(config, meta=dataclasses.replace(config.meta, enabled=False)).validate()
    if args.pairing is not None:
        config = dataclasses.replace(
            config, train=dataclasses.replace(config.train, pairing=args.pairing)
        ).validate()
    sizes = None
    if args.sizes is not None:
        from .data.named import DATASETS

        if not DATASETS.get(args.dataset, (None, None, False))[2]:
            raise ValueError(f"--sizes applies to the embedded stand-ins, not to {args.dataset}.")
        sizes = tuple(args.sizes)
    train, val, _ = splits(args.dataset, args.data_root, num_points=config.train.num_points, sizes=sizes)
    if train is None:
        raise ValueError(f"{args.dataset} is an evaluation-only dataset; train on another one.")
    trainer = Trainer(
        config,
        train,
        args.out,
        val_set=val,
        val_every=args.val_every,
        ckpt_every=args.ckpt_every,
        device=args.device,
        amp=args.amp,
        num_workers=args.workers,
        resume=args.resume,
        val_limit=args.val_limit,
    )
    last = trainer.fit()
    print(json.dumps({k: v for k, v in last.items()}, indent=2, default=float))
    print(f"checkpoint: {trainer.checkpoint_path}")
    return 0


def _evaluate(args) -> int:
    from .data.named import splits
    from .engine.checkpoint import load_model
    from .engine.evaluate import evaluate, format_table, model_predictor, write_json
    from .engine.provenance import provenance, shown_path
    from .reproduce import kitti_config

    model, state = load_model(args.checkpoint, args.device)
    config = model.config
    if args.num_points is not None and args.num_points != config.train.num_points:
        from .core.meta import MetaRegistration

        config = kitti_config(config, args.num_points)
        scaled = MetaRegistration(config)
        scaled.load_state_dict(model.state_dict())
        model = scaled.to(args.device)
    _, _, test = splits(args.dataset, args.data_root, noise=args.noise, num_points=config.train.num_points)
    summary = evaluate(
        model_predictor(model),
        test,
        config,
        batch_size=args.batch or config.train.batch_size,
        device=args.device,
        limit=args.limit,
        progress=True,
        pairing=args.pairing,
    )
    name = f"{model_name(config)} ({args.checkpoint})"
    print(format_table({name: summary}))
    if args.json:
        write_json(
            args.json,
            {
                "checkpoint": shown_path(args.checkpoint),
                "dataset": args.dataset,
                "noise": args.noise,
                "pairing": args.pairing,
                "metrics": summary,
                # the run of this evaluation; the model's own training is in the checkpoint
                "provenance": provenance(config),
                "trained": (state.get("provenance") or {}).get("started"),
            },
        )
        print(f"wrote {args.json}")
    return 0


def model_name(config) -> str:
    """The name a checkpoint's row gets in a table: 'ours', 'F3D', 'FlowNet3D EM' or 'FlowNet3D LM'."""
    if config.meta.enabled:
        return "ours"
    names = {"early_mixture": "FlowNet3D EM", "late_mixture": "FlowNet3D LM"}
    return names.get(config.learner.architecture, "F3D")


def _reproduce(args) -> int:
    from .engine.provenance import shown_command
    from .reproduce import reproduce

    reproduce(
        args.table,
        args.preset,
        data_root=args.data_root,
        runs=args.runs,
        results=args.results,
        device=args.device,
        progress=not args.no_progress,
        jobs=args.jobs,
        retrain=args.retrain,
        ship=args.ship,
        command=shown_command(),
    )
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m metareg",
        description="3D Meta-Registration: a FlowNet3D learner whose weights are "
        "meta-learned per source/target pair.",
    )
    sub = parser.add_subparsers(dest="command", metavar="command")
    sub.required = True

    p = sub.add_parser(
        "describe",
        help="parameter counts, meta-learned weight count and estimated training memory of a preset",
    )
    p.add_argument("--preset", default="paper", help="paper, cpu or tiny (default: paper)")
    p.add_argument("--config", help="a YAML configuration file (overrides --preset)")
    p.add_argument("--batch", type=int, default=None, help="pairs per batch (default: the config's)")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.set_defaults(func=_describe)

    datasets = "synthshapes40, modelnet40, flyingshapes3d, flyingthings3d, kittilike, kittilike_sweeps, kitti"
    p = sub.add_parser("train", help="train a model (ours, or F3D with --f3d) on a dataset")
    p.add_argument("--preset", default="cpu", help="paper, cpu or tiny (default: cpu)")
    p.add_argument("--config", help="a YAML configuration file (overrides --preset)")
    p.add_argument("--dataset", default="synthshapes40", help=f"one of {datasets} (default: synthshapes40)")
    p.add_argument("--data-root", default="data", help="folder of the datasets (default: data)")
    p.add_argument(
        "--sizes",
        type=int,
        nargs=2,
        metavar=("TRAIN", "TEST"),
        help="an embedded stand-in of these sizes (scenes, or shapes per category), in a folder of its "
        "own under --data-root, generated first if not there, as reproduce's presets use them (the long "
        "preset's FlyingShapes3D: 2000 50); default: the stand-in's default folder",
    )
    p.add_argument("--out", required=True, help="run folder: checkpoint.pt, config.yaml, train.csv, val.csv")
    p.add_argument("--steps", type=int, help="total steps (default: the configuration's)")
    p.add_argument("--f3d", action="store_true", help="train the F3D baseline (meta-learner off)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its checkpoint")
    p.add_argument("--device", default="cpu")
    p.add_argument(
        "--amp",
        choices=["bf16", "fp16"],
        help="mixed precision autocast: bf16 (CPU or CUDA) or fp16 (CUDA only)",
    )
    p.add_argument("--workers", type=int, default=0, help="DataLoader worker processes")
    p.add_argument("--val-every", type=int, default=500, help="validate every N steps (0: never)")
    p.add_argument("--val-limit", type=int, default=None, help="validation pairs per check (default: all)")
    p.add_argument("--ckpt-every", type=int, default=500, help="checkpoint every N steps")
    p.add_argument(
        "--pairing",
        choices=["one_to_one", "independent"],
        help="how training pairs are reduced to the input size: one_to_one keeps a ModelNet-style "
        "pair's target the moved image of the kept source (the paper's G = R S + t); independent "
        "sub-samples source and target separately (default: the configuration's train.pairing, "
        "one_to_one unless set); recorded in the run's configuration",
    )
    p.set_defaults(func=_train)

    p = sub.add_parser("evaluate", help="the paper's metrics of a checkpoint on a test split")
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--dataset", default="synthshapes40", help=f"one of {datasets}")
    p.add_argument("--data-root", default="data")
    p.add_argument(
        "--noise",
        choices=["gd", "di", "di2", "po"],
        help="the paper's noise variants (Table 3); di crops around one centre and its moved "
        "position, di2 around two independent centres",
    )
    p.add_argument(
        "--pairing",
        choices=["one_to_one", "independent"],
        default="one_to_one",
        help="how test pairs are reduced to the input size: one_to_one (the paper's protocol) or "
        "independent, each cloud sub-sampled by its own draw (default: one_to_one)",
    )
    p.add_argument("--num-points", type=int, help="points per cloud (e.g. 16384 for KITTI; centres scale)")
    p.add_argument("--batch", type=int, help="pairs per batch (default: the training batch)")
    p.add_argument("--limit", type=int, help="evaluate the first N pairs only")
    p.add_argument("--json", help="also write the metrics to this JSON file")
    p.add_argument("--device", default="cpu")
    p.set_defaults(func=_evaluate)

    p = sub.add_parser(
        "reproduce", help="train, evaluate and write results/<table>.md for a table of the paper"
    )
    p.add_argument("table", choices=["table1", "table2", "table3", "table4", "table5", "all"])
    p.add_argument("--preset", default="quick", choices=["quick", "long", "paper", "tiny"])
    p.add_argument("--data-root", default="data")
    p.add_argument("--runs", default="runs", help="where trained models are kept and reused")
    p.add_argument("--results", default="results")
    p.add_argument("--device", default="cpu")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument(
        "--jobs",
        type=int,
        default=None,
        help="trainings run side by side on CPU (default: the number of CPU cores; 1 on a GPU)",
    )
    p.add_argument(
        "--retrain",
        action="store_true",
        help="train runs that the preset ships pretrained instead of reusing the shipped weights",
    )
    p.add_argument(
        "--ship",
        action="store_true",
        help="copy the table's seed-0 runs (weights only, configuration, logs) into metareg/pretrained",
    )
    p.set_defaults(func=_reproduce)

    from . import bench
    from .register_cli import add_parser as add_register_parser

    add_register_parser(sub)
    bench.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from .engine.train import keep_freed_memory

    keep_freed_memory()  # see its docstring: halves a paper-width training step on a CPU
    try:
        return args.func(args)
    except (ValueError, FileNotFoundError, ImportError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
