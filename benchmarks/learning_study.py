"""The learning study: what limits learning on SynthShapes40 within a CPU budget.

Each variant is one training (``python -m metareg train``) that changes one thing against the
``base`` run (the ``cpu`` preset, F3D unless it says "meta", batch 16, constant lr 1e-3), with
validation on held-out *training* shapes every ``--val-every`` steps (never the test split).

    python benchmarks/learning_study.py run --root runs/study --data-root data --jobs 2 [names...]
    python benchmarks/learning_study.py report --root runs/study --out results/study

``run`` trains the named variants (default: all), ``jobs`` at a time with one thread each, and
resumes a run whose checkpoint exists. ``report`` draws the validation EPE against training
pairs seen and against wall-clock seconds and writes a table (``results/study/README.md`` is
written by hand from it, with the conclusions).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import yaml

from metareg.core.config import load_config
from metareg.engine.train import training_seconds

# name -> (configuration overrides on the cpu preset, extra train arguments, what it tests)
BASE = {"train": {"lr_decay": 1.0, "steps": 2000}}
# the long preset's rigid-shape learner and loss (metareg.reproduce.presets.LONG_SHAPES)
PAIRS = {"learner": {"fe_nsample": 64}, "loss": {"cycle_weight": 0.0}}
VARIANTS: dict[str, tuple[dict, list[str], str]] = {
    "base": ({}, ["--f3d"], "cpu preset, F3D, batch 16, lr 1e-3 constant"),
    "meta": ({}, [], "the same with the meta-learner (ours)"),
    # How a 2048-point pair is reduced to the 512 input points: the default keeps it one-to-one
    # (the target is the moved image of the kept source, the paper's G = R S + t); the
    # `_independent` variants draw source and target separately, as every run before the
    # one-to-one pairs did. All four with the long preset's shape models' learner and loss (flow
    # embedding over all 64 centres, no cycle term) for 2000 steps.
    "f3d_pairs": (PAIRS, ["--f3d"], "long preset's F3D, one-to-one pairs"),
    "f3d_pairs_independent": (
        PAIRS,
        ["--f3d", "--pairing", "independent"],
        "long preset's F3D, source and target sub-sampled independently",
    ),
    "meta_pairs": (PAIRS, [], "long preset's ours, one-to-one pairs"),
    "meta_pairs_independent": (
        PAIRS,
        ["--pairing", "independent"],
        "long preset's ours, source and target sub-sampled independently",
    ),
    "fe_k64": ({"learner": {"fe_nsample": 64}}, ["--f3d"], "flow embedding sees all 64 target centres"),
    # The flow embedding's resolution: target centres at set conv 2 are an independent farthest
    # point sampling, 64 of them ~2.5 apart on a radius-10 object, so a matched centre is off by
    # up to half that unless the network interpolates. 256 centres there (the paper has 256 of
    # 2048 points), with a kNN of 64 (a quarter of them, as the paper's 64 of 256).
    "fe256": (
        {"learner": {"npoint": [256, 256, 64, 16], "fe_nsample": 64}},
        ["--f3d"],
        "256 centres at set conv 2 (all of set conv 1's), flow-embedding kNN 64",
    ),
    "fe128": (
        {"learner": {"npoint": [256, 128, 32, 8], "fe_nsample": 64}},
        ["--f3d"],
        "128 centres at set conv 2, flow-embedding kNN 64 (half of them)",
    ),
    # Batch norm on a batch of 16 pairs: a 2000-step base model has validation EPE 1.61 with its
    # running statistics, 2.05 with the statistics of a batch of 16 (3.34 of 4, 1.52 of 64).
    "bn_freeze": (
        {"train": {"bn_freeze_step": 500}},
        ["--f3d"],
        "batch norm on running statistics after 500 steps",
    ),
    "lr_decay": (
        {"train": {"lr_decay": 0.7, "lr_decay_steps": 300}},
        ["--f3d"],
        "lr x0.7 every 300 steps",
    ),
    "lr_3e-3": ({"train": {"lr": 3e-3}}, ["--f3d"], "lr 3e-3 constant"),
    "batch8": ({"train": {"batch_size": 8, "steps": 4000}}, ["--f3d"], "batch 8, twice the steps"),
    "batch32": ({"train": {"batch_size": 32, "steps": 1000}}, ["--f3d"], "batch 32, half the steps"),
    "no_cycle": ({"loss": {"cycle_weight": 0.0}}, ["--f3d"], "no cycle-consistency term"),
    "points1024": (
        {
            "learner": {"npoint": [512, 128, 32, 8], "radius": [0.7, 1.4, 2.8, 5.6]},
            "train": {"num_points": 1024},
        },
        ["--f3d"],
        "1024 points, twice the centres, radii / sqrt(2)",
    ),
    "wide": (
        {
            "learner": {
                "sa_widths": [[32, 32, 64], [64, 64, 128], [128, 128, 256], [256, 256, 512]],
                "fe_widths": [128, 128, 128],
                "up_mlp": [[], [128, 128, 256], [128, 128, 256]],
                "up_mlp2": [[256, 256], [256], [256]],
                "fp_widths": [256, 256],
                "head_widths": [128, 3],
            }
        },
        ["--f3d"],
        "paper widths (2x the cpu preset)",
    ),
    "bf16": ({}, ["--f3d", "--amp", "bf16"], "base under CPU bfloat16 autocast"),
    # Training shapes per category (SHAPES_PER_CATEGORY below: each trains on a set of its own
    # size, so its validation pairs are every 10th of *its* training items, 60 for 30 per category).
    "shapes30": ({}, ["--f3d"], "30 training shapes per category instead of 100"),
    "shapes300": ({}, ["--f3d"], "300 training shapes per category instead of 100"),
    # Scene flow (FlyingShapes3D): the quick preset's 512 points per frame against the paper's 2048
    # (at 512 the point spacing, 0.47 m, equals the median flow, 0.45 m).
    "scene512": ({"train": {"steps": 1500}}, ["--f3d", "--dataset", "flyingshapes3d"], "scenes, 512 points"),
    "scene2048": (
        {
            "learner": {"npoint": [512, 128, 32, 8], "radius": [0.5, 1.0, 2.0, 4.0]},
            "train": {"num_points": 2048, "steps": 1500},
        },
        ["--f3d", "--dataset", "flyingshapes3d"],
        "scenes, 2048 points (the paper's), centres x2, the paper's radii",
    ),
}


#: Variants trained on a SynthShapes40 set of another size than the embedded 100 shapes per
#: category: name -> training shapes per category. The set is generated (once) under
#: ``<data root>/shapes<N>``; every shape depends on (seed, split, label, index) only, so a larger
#: set holds the smaller one's shapes (in another file order).
SHAPES_PER_CATEGORY = {"shapes30": 30, "shapes300": 300}


def _data_root(name: str, data_root: str) -> str:
    """The data root variant ``name`` trains on: ``data_root`` itself, or for a variant of
    :data:`SHAPES_PER_CATEGORY` a folder in it holding a set of that size (generated if missing)."""
    if name not in SHAPES_PER_CATEGORY:
        return data_root
    from metareg.data.named import EMBEDDED_SIZES, generate_once

    n = SHAPES_PER_CATEGORY[name]
    sizes = (n, EMBEDDED_SIZES["synthshapes40"][1])
    root = Path(data_root) / f"shapes{n}"
    print(f"{time.strftime('%H:%M:%S')} {name}: SynthShapes40, {n} training shapes per category, in {root}")
    # in root/synthshapes40, where the train command (which asks for no sizes) looks; a set of
    # other sizes there is refused
    generate_once("synthshapes40", root / "synthshapes40", sizes)
    return str(root)


def _merge(a: dict, b: dict) -> dict:
    out = dict(a)
    for k, v in b.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _command(name: str, root: Path, data_root: str, val_every: int) -> list[str]:
    overrides, extra, _ = VARIANTS[name]
    run = root / name
    run.mkdir(parents=True, exist_ok=True)
    config = run / "study.yaml"
    config.write_text(yaml.safe_dump({"preset": "cpu", **_merge(BASE, overrides)}, sort_keys=False))
    cmd = [
        sys.executable,
        "-m",
        "metareg",
        "train",
        "--config",
        str(config),
        "--dataset",
        "synthshapes40",
        "--data-root",
        _data_root(name, data_root),
        "--out",
        str(run),
        "--val-every",
        str(val_every),
        "--ckpt-every",
        "250",
        *extra,  # a --dataset here overrides the one above (argparse keeps the last)
    ]
    if (run / "checkpoint.pt").exists():
        cmd.append("--resume")
    return cmd


def run(names: list[str], root: Path, jobs: int, data_root: str, val_every: int) -> None:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    pending, active = list(names), []
    while pending or active:
        while pending and len(active) < jobs:
            name = pending.pop(0)
            log = open(root / f"{name}.log", "a")
            print(f"{time.strftime('%H:%M:%S')} start {name}", flush=True)
            active.append(
                (
                    name,
                    subprocess.Popen(
                        _command(name, root, data_root, val_every),
                        env=env,
                        stdout=log,
                        stderr=subprocess.STDOUT,
                    ),
                )
            )
        time.sleep(5)
        for item in list(active):
            if item[1].poll() is not None:
                print(f"{time.strftime('%H:%M:%S')} done {item[0]} rc={item[1].returncode}", flush=True)
                active.remove(item)


def _rows(path: Path) -> list[dict]:
    if not path.exists():
        return []
    with open(path, newline="") as f:
        return [{k: float(v) for k, v in r.items()} for r in csv.DictReader(f)]


def _folder(run: Path, out: Path, name: str) -> Path:
    """A run's logs: its run folder, else the copy a report kept in ``out/runs/name`` (the run
    folders live outside the work tree and another machine may not have them)."""
    return run if (run / "val.csv").exists() else out / "runs" / name


def _keep_logs(folder: Path, out: Path, name: str) -> None:
    """Copy a run's train.csv, val.csv and configuration into ``out/runs/name`` (kilobytes, committed)."""
    dest = out / "runs" / name
    if folder.resolve() == dest.resolve():
        return
    dest.mkdir(parents=True, exist_ok=True)
    for f in ("train.csv", "val.csv", "study.yaml", "config.yaml"):
        if (folder / f).exists():
            shutil.copyfile(folder / f, dest / f)


def _draw(runs: dict[str, tuple[Path, str]], out: Path, ax1, ax2, summary: dict) -> list[str]:
    """Plot each run's (name -> (folder, description)) validation EPE against the training pairs
    it has seen (ax1: step x batch, so that batch sizes compare at equal data) and seconds (ax2);
    keep its logs in ``out/runs``; fill ``summary``."""
    drawn = []
    for name, (folder, label) in runs.items():
        val, train = _rows(folder / "val.csv"), _rows(folder / "train.csv")
        if not val or not train:
            continue
        # Seconds at each validated step, from the training log (the time of earlier validations included).
        # (summed over the processes of a resumed run)
        seconds = {int(r["step"]): sec for r, sec in zip(train, training_seconds(train))}
        steps = [int(r["step"]) for r in val]
        sec = [seconds.get(s, float("nan")) for s in steps]
        epe = [r["epe"] for r in val]
        batch = load_config(folder / "config.yaml").train.batch_size
        ax1.plot([s * batch for s in steps], epe, marker=".", label=name)
        ax2.plot(sec, epe, marker=".", label=name)
        drawn.append(name)
        _keep_logs(folder, out, name)
        summary[name] = {
            "what": label,
            "steps": steps[-1],
            "seconds": sec[-1],
            "s_per_step": seconds[int(train[-1]["step"])] / train[-1]["step"],
            "val_epe": epe[-1],
            "best_val_epe": min(epe),
            "val_rot_err_deg": val[-1].get("rot_err_deg"),
            "train_epe_last_100_steps": sum(r["epe"] for r in train[-10:]) / len(train[-10:]),
            "curve": list(zip(steps, epe)),
        }
    return drawn


def _zero_flow_epe(root: Path, out: Path, names, data_root: str) -> dict[int, float]:
    """Validation EPE of predicting no motion, at each point count the scene runs used."""
    import torch

    from metareg.data.named import splits
    from metareg.engine.evaluate import evaluate

    out = {}
    for name in names:
        config = load_config(_folder(root / name, out, name) / "study.yaml")
        n = config.train.num_points
        if n not in out:
            _, val, _ = splits("flyingshapes3d", data_root, num_points=n)
            zero = evaluate(lambda b: torch.zeros_like(b["source"]), val, config)
            out[n] = zero["epe"]
    return out


def report(root: Path, out: Path, data_root: str = "data", extra: dict[str, Path] | None = None) -> None:
    """Figures, study.json and study_table.md of the variants' runs under ``root`` (or their logs
    kept in ``out/runs``), and of ``extra`` runs (name -> run folder, e.g. the long preset's)
    drawn in a figure of their own."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FormatStrFormatter

    out.mkdir(parents=True, exist_ok=True)
    summary = {}
    shapes = [n for n, (_, extra, _) in VARIANTS.items() if "flyingshapes3d" not in extra]
    scenes = [n for n in VARIANTS if n not in shapes]
    groups = {
        group: {n: (_folder(root / n, out, n), VARIANTS[n][2]) for n in names}
        for group, names in (("shapes", shapes), ("scenes", scenes))
    }
    if extra:
        groups["extra"] = {
            n: (_folder(f, out, n), f"outside the study: {f.parent.name}/{f.name}") for n, f in extra.items()
        }
    for group, runs in groups.items():
        fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(13, 5))
        drawn = _draw(runs, out, ax1, ax2, summary)
        if not drawn:
            plt.close(fig)
            continue
        if group == "scenes":
            for points, epe in _zero_flow_epe(root, out, drawn, data_root).items():
                for ax in (ax1, ax2):
                    ax.axhline(epe, ls="--", color="grey", lw=1)
                ax1.text(
                    ax1.get_xlim()[0], epe, f" zero flow, {points} points: {epe:.3f}", va="bottom", fontsize=8
                )
        for ax, xl in (
            (ax1, "training pairs seen (step x batch size)"),
            (ax2, "training seconds (one thread, two runs side by side)"),
        ):
            ax.set_xlabel(xl)
            ax.set_ylabel(
                "validation EPE (held-out training " + ("scenes)" if group == "scenes" else "shapes)")
            )
            # linear: a log axis over 1-3.5 left the values below 2 without a label
            ax.yaxis.set_major_formatter(FormatStrFormatter("%.2f"))
            ax.grid(True, which="both", alpha=0.3)
        ax1.legend(fontsize=8)
        title = {
            "scenes": "FlyingShapes3D, F3D",
            "shapes": "SynthShapes40, cpu preset",
            "extra": "SynthShapes40, runs outside the study (the long preset's)",
        }[group]
        fig.suptitle(f"{title}: validation EPE")
        fig.tight_layout()
        fig.savefig(out / f"learning_curves_{group}.png", dpi=110)
        plt.close(fig)
    (out / "study.json").write_text(json.dumps(summary, indent=1))
    lines = [
        "| run | what | steps | s/step | val EPE (last) | best | rot. err (deg) | train EPE (last 100 steps) "
        "|",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, s in summary.items():
        rot = "" if s["val_rot_err_deg"] is None else f"{s['val_rot_err_deg']:.1f}"
        lines.append(
            f"| {name} | {s['what']} | {s['steps']} | {s['s_per_step']:.2f} | {s['val_epe']:.3f} | "
            f"{s['best_val_epe']:.3f} | {rot} | {s['train_epe_last_100_steps']:.3f} |"
        )
    (out / "study_table.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("action", choices=["run", "report"])
    p.add_argument("names", nargs="*", help=f"variants (default: all): {', '.join(VARIANTS)}")
    p.add_argument("--root", type=Path, required=True, help="run folders (keep outside the work tree)")
    p.add_argument("--out", type=Path, default=Path("results/study"))
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--data-root", default="data")
    p.add_argument("--val-every", type=int, default=250)
    p.add_argument(
        "--extra",
        nargs="*",
        default=[],
        metavar="NAME=FOLDER",
        help="report: runs outside the study (e.g. the long preset's) drawn in a figure of their own",
    )
    a = p.parse_intermixed_args()
    unknown = [n for n in a.names if n not in VARIANTS]
    if unknown:
        p.error(f"unknown variant(s) {', '.join(unknown)}; expected among {', '.join(VARIANTS)}")
    if a.action == "run":
        run(a.names or list(VARIANTS), a.root, a.jobs, a.data_root, a.val_every)
    else:
        extra = {}
        for item in a.extra:
            name, sep, folder = item.partition("=")
            if not sep or not name or not folder:
                p.error(f"--extra expects NAME=FOLDER, got {item!r}")
            extra[name] = Path(folder)
        report(a.root, a.out, a.data_root, extra)


if __name__ == "__main__":
    main()
