"""Command line: ``python -m metareg <command>``. Each command is a thin client of the package."""

from __future__ import annotations

import argparse
import json
import sys

__all__ = ["main", "build_parser"]


def _config_from_args(args):
    from .config import load_config, preset

    if getattr(args, "config", None):
        return load_config(args.config)
    return preset(args.preset).validate()


def _describe(args) -> int:
    from .summary import format_summary, model_summary

    summary = model_summary(_config_from_args(args), batch=args.batch)
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(format_summary(summary))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m metareg",
        description="3D Meta-Registration: a FlowNet3D learner whose set-convolution weights are "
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
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, FileNotFoundError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
