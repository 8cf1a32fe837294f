"""Recipe studies: readings of the paper and remedies for ours, measured on validation pairs.

``--study shapes`` (the default): each variant is the `long` preset's seed-0 model of ours as it
was before this study (SynthShapes40, one-to-one pairs, 6000 steps) with one reading of the paper
changed:

    theta2_all   theta_2 over every learner layer (g3 with feature propagation and the head)
    alignment    the unsupervised alignment loss Chamfer(S + v, G) at weight 1
    kl_0.3       the VAE's KL term weighted by 0.3 (the paper's lambda) instead of 1e-3

Its reference, ``reference``, is that configuration itself: the run ``meta_v128_one_to_one`` of
``results/long/runs/synthshapes40`` (its logs are committed there, so it is not retrained here), and
its seeds 1 and 2 give the seed-to-seed spread.

``--study scenes``: each variant is the `long` preset's shipped scene model of ours (FlyingShapes3D's
2000-scene set, as the long preset trains on it, 4500 steps; theta_2 in the set convs, flow
embedding and set up-convs, held small by the penalty ``loss.theta_weight`` 1, which the paper does
not have) with the penalty replaced by a remedy that keeps one pair's theta_2 from taking over the
batch norms, or with the shape study's adopted recipe:

    pair_scale   no penalty; each pair's activations divided by their RMS before every batch norm
    group_norm   no penalty; group norms (each pair's own statistics) in the meta-learned layers
    warmup       no penalty; theta_2 off for 750 steps, then scaled up linearly until step 1500
    shape_recipe the penalty kept; theta_2 over every layer and KL 0.3, as the shapes adopted
    warmup_recipe no penalty; the warm-up with theta_2 over every layer and KL 0.3

Its reference is the shipped ``meta_v128`` of ``metareg/pretrained/long/flyingshapes3d`` and the
bar to clear is the shipped F3D beside it (their logs are shipped, so neither is retrained here).

Every run validates on the held-out pairs of the *training* data as ``reproduce`` does (the shapes
every 500 steps, the scenes every 375); the test split is never read.

    python benchmarks/recipe_study.py run --root runs/recipe --data-root data [names...]
    python benchmarks/recipe_study.py report --root runs/recipe --out results/study/recipe
    python benchmarks/recipe_study.py run --study scenes --root runs/scene_study --data-root data
    python benchmarks/recipe_study.py report --study scenes --root runs/scene_study --out results/study/scenes

``run`` trains the named variants (default: all), two at a time with one thread each, resuming a
run whose checkpoint exists. ``report`` copies each run's logs to ``<out>/runs/<name>/``, draws the
validation curves and writes ``<study>.json`` and ``<study>.md`` (``recipe.*`` for the shapes).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import NamedTuple

import yaml

REPOSITORY = Path(__file__).resolve().parents[1]


class Study(NamedTuple):
    """One study: its reference run's logs, the runs beside it, and the variants of that run."""

    dataset: str
    reference: Path  # the reference run's folder (config.yaml, val.csv) or shipped path stem
    #: runs shown beside the reference: name -> val.csv (the reference's other seeds, a baseline)
    beside: dict[str, Path]
    #: which of ``beside`` are the reference's other seeds (their spread is the study's yardstick)
    seeds: tuple[str, ...]
    #: name -> (overrides of the reference configuration, what it reads)
    variants: dict[str, tuple[dict, str]]
    #: the variants whose reading the long preset (and the defaults) adopted after this study
    adopted: tuple[str, ...]
    reference_what: str  # what the reference is, in the report's table
    held_out: str  # the validation pairs, in the curves' axis label
    title: str
    file: str  # <file>.json / .md / _curves.png

    def reference_files(self) -> tuple[Path, Path]:
        """The reference's (config, val.csv)."""
        if self.reference.is_dir():
            return self.reference / "config.yaml", self.reference / "val.csv"
        return self.reference.with_suffix(".yaml"), self.reference.with_suffix(".val.csv")


SHAPES_RUNS = REPOSITORY / "results" / "long" / "runs" / "synthshapes40"
SCENES_SHIPPED = REPOSITORY / "metareg" / "pretrained" / "long" / "flyingshapes3d"
#: theta_2's remedies replace the penalty; the scene reference keeps it at 1
_NO_PENALTY = {"loss": {"theta_weight": 0.0}}

STUDIES: dict[str, Study] = {
    "shapes": Study(
        dataset="synthshapes40",
        reference=SHAPES_RUNS / "meta_v128_one_to_one",
        beside={
            "reference_seed1": SHAPES_RUNS / "meta_v128_seed1_one_to_one" / "val.csv",
            "reference_seed2": SHAPES_RUNS / "meta_v128_seed2_one_to_one" / "val.csv",
        },
        seeds=("reference_seed1", "reference_seed2"),
        variants={
            "theta2_all": (
                {"meta": {"meta_layers": ["*"]}},
                "theta_2 over every layer: g1, g2 and all of g3 (feature propagation and head included)",
            ),
            "alignment": (
                {"loss": {"chamfer_weight": 1.0}},
                "the unsupervised alignment loss Chamfer(S + v, G) on, weight 1 (as the reconstruction's)",
            ),
            "kl_0.3": ({"loss": {"kl_weight": 0.3}}, "KL weight 0.3 (the paper's lambda) instead of 1e-3"),
        },
        adopted=("theta2_all", "kl_0.3"),
        reference_what="the recipe before this study",
        held_out="200 pairs of the training categories",
        title="Readings of the paper, long preset's ours, seed 0, one-to-one pairs",
        file="recipe",
    ),
    "scenes": Study(
        dataset="flyingshapes3d",
        reference=SCENES_SHIPPED / "meta_v128",
        # F3D's seed 1 validated on all 200 held-out scenes, as the variants do (the shipped seed 0
        # and the reference on the first 20 of them)
        beside={"f3d": SCENES_SHIPPED / "f3d.val.csv", "f3d_seed1": SCENES_SHIPPED / "f3d_seed1.val.csv"},
        seeds=(),
        variants={
            "pair_scale": (
                {**_NO_PENALTY, "meta": {"pair_scale": True}},
                "no theta_2 penalty; each pair's activations divided by their RMS before every batch norm",
            ),
            "group_norm": (
                {**_NO_PENALTY, "meta": {"norm": "group"}},
                "no theta_2 penalty; group norms, each pair's own statistics, in the meta-learned layers",
            ),
            # F3D's validation EPE fell from the zero flow's to 0.47 in its first 750 steps: theta_2
            # joins a learner that has started, at full size by a third of the run.
            "warmup": (
                {**_NO_PENALTY, "meta": {"theta2_warmup": 750}},
                "no theta_2 penalty; theta_2 off for 750 steps, then scaled up linearly until step 1500",
            ),
            "shape_recipe": (
                {"meta": {"meta_layers": ["*"]}, "loss": {"kl_weight": 0.3}},
                "the penalty kept; theta_2 over every layer and KL 0.3, the recipe the shapes adopted",
            ),
            # the one remedy that beat F3D, with the shapes' reading of theta_2's layers and KL
            "warmup_recipe": (
                {
                    "meta": {"theta2_warmup": 750, "meta_layers": ["*"]},
                    "loss": {"theta_weight": 0.0, "kl_weight": 0.3},
                },
                "no theta_2 penalty; the warm-up, theta_2 over every layer and KL 0.3 (the shapes' recipe)",
            ),
        },
        adopted=(),
        reference_what="the shipped scene model of ours (theta_2 penalty 1)",
        held_out="held-out training scenes",
        title="Remedies for theta_2 on scenes, long preset's ours, seed 0",
        file="scenes",
    ),
}


def _merge(a: dict, b: dict) -> dict:
    out = dict(a)
    for k, v in b.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def base_config(study: str = "shapes") -> dict:
    """The reference run's configuration, read from its committed YAML (so that a later change of
    the preset, such as adopting a reading measured here, cannot change a variant's configuration
    under a run that resumes)."""
    from metareg.core.config import load_config

    return load_config(STUDIES[study].reference_files()[0]).validate().to_dict()


def data_sizes(study: str = "shapes") -> tuple[int, int] | None:
    """The sizes of the embedded set the long preset, and with it the reference, trained on where
    they are not the set's default (the scenes: 2000 training scenes); None for the default."""
    from metareg.reproduce import REPRO_PRESETS

    return (REPRO_PRESETS["long"].sizes or {}).get(STUDIES[study].dataset)


def _command(name: str, root: Path, data_root: str, study: str = "shapes") -> list[str]:
    from metareg.core.config import config_from_dict

    spec = STUDIES[study]
    run = root / name
    run.mkdir(parents=True, exist_ok=True)
    config = config_from_dict(_merge(base_config(study), spec.variants[name][0])).validate()
    path = run / "study.yaml"
    path.write_text(yaml.safe_dump(config.to_dict(), sort_keys=False))
    steps = config.train.steps
    cmd = [sys.executable, "-m", "metareg", "train", "--config", str(path), "--dataset", spec.dataset]
    cmd += ["--data-root", data_root, "--out", str(run), "--pairing", config.train.pairing]
    sizes = data_sizes(study)
    if sizes is not None:  # the reference's training data, not the set's default size
        cmd += ["--sizes", *map(str, sizes)]
    # the validation and checkpoint cadence of reproduce's runs (Reproduction.model)
    cmd += ["--val-every", str(steps // 12), "--val-limit", "200", "--ckpt-every", str(steps // 20)]
    if (run / "checkpoint.pt").exists():
        cmd.append("--resume")
    return cmd


def run(names: list[str], root: Path, jobs: int, data_root: str, study: str = "shapes") -> None:
    from metareg.data.named import EMBEDDED_SIZES, ensure_embedded

    dataset = STUDIES[study].dataset
    ensure_embedded(dataset, data_root, data_sizes(study) or EMBEDDED_SIZES[dataset])  # once, before the jobs
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    pending, active, failed = list(names), [], []
    root.mkdir(parents=True, exist_ok=True)
    while pending or active:
        while pending and len(active) < jobs:
            name = pending.pop(0)
            log = open(root / f"{name}.log", "a")
            print(f"{time.strftime('%H:%M:%S')} start {name}", flush=True)
            cmd = _command(name, root, data_root, study)
            active.append((name, subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT)))
        time.sleep(5)
        for name, proc in list(active):
            if proc.poll() is not None:
                print(f"{time.strftime('%H:%M:%S')} done {name} rc={proc.returncode}", flush=True)
                active.remove((name, proc))
                if proc.returncode:
                    failed.append(name)
    if failed:
        sys.exit(f"variant(s) {', '.join(failed)} failed; see their .log files in {root}")


def _val(path: Path) -> list[dict]:
    import csv

    with path.open() as f:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]


def _summary(rows: list[dict]) -> dict:
    """Final validation EPE, the mean of the last three checks (one check moves by up to 0.13)."""
    last = rows[-3:]
    return {
        "steps": int(rows[-1]["step"]),
        "val_epe_final": round(rows[-1]["epe"], 4),
        "val_epe_last3": round(sum(r["epe"] for r in last) / len(last), 4),
        "val_epe_best": round(min(r["epe"] for r in rows), 4),
        "val_pairs": int(rows[-1]["num_samples"]),
    }


def _weights(name: str, root: Path, refs: dict[str, Path]) -> Path | None:
    """The final weights of a run of the study: a variant's checkpoint (or its kept weights) in
    ``root``, the reference's and the shipped baselines' files beside their validation logs."""
    if name in refs:
        log = refs[name]
        found = (
            [log.with_name(log.name.removesuffix(".val.csv") + ".pt")]
            if log.name.endswith(".val.csv")
            else []
        )
    else:
        found = [root / name / "checkpoint.pt", root / name / "weights.pt"]
    return next((p for p in found if p.exists()), None)


def final_on_same_pairs(paths: dict[str, Path], study: str, data_root: str) -> dict[str, dict]:
    """Validation EPE of each run's final weights on the same held-out pairs (the first 200, as the
    runs validate): the shipped scene models' own logs validated on the first 20 only, so their
    curves and the variants' are not on the same pairs. name -> {'epe', 'pairs', 'step'}."""
    from metareg.data.named import splits
    from metareg.engine.checkpoint import load_model
    from metareg.engine.evaluate import evaluate, model_predictor

    out, held_out = {}, {}  # the held-out pairs, read once per points per cloud
    for name, path in paths.items():
        model, state = load_model(path)
        config = model.config
        n = config.train.num_points
        if n not in held_out:
            held_out[n] = splits(STUDIES[study].dataset, data_root, num_points=n, sizes=data_sizes(study))[1]
        val = held_out[n]
        s = evaluate(model_predictor(model), val, config, batch_size=config.train.batch_size, limit=200)
        out[name] = {
            "epe": round(float(s["epe"]), 4),
            "pairs": int(s["num_samples"]),
            "step": int(state["step"]),
        }
        print(
            f"[{name}] final weights (step {state['step']}) on {s['num_samples']} held-out pairs: "
            f"EPE {s['epe']:.4f}",
            flush=True,
        )
    return out


def report(root: Path, out: Path, study: str = "shapes", data_root: str | None = None) -> None:
    import shutil

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from metareg.engine.provenance import provenance, provenance_line

    spec = STUDIES[study]
    prov = provenance()  # before this report rewrites its own files, which would mark the tree changed
    runs: dict[str, Path] = {}
    for name in spec.variants:
        dst = out / "runs" / name
        src = root / name
        if (src / "val.csv").exists():
            dst.mkdir(parents=True, exist_ok=True)
            for f in ("val.csv", "train.csv", "config.yaml"):
                if (src / f).exists():
                    shutil.copyfile(src / f, dst / f)
        if (dst / "val.csv").exists():
            runs[name] = dst / "val.csv"
    refs = {"reference": spec.reference_files()[1], **spec.beside}
    logs = {n: _val(p) for n, p in {**refs, **runs}.items()}
    summary = {n: _summary(rows) for n, rows in logs.items()}
    spread = None
    if spec.seeds:
        seeds = [summary[n]["val_epe_last3"] for n in ("reference", *spec.seeds)]
        spread = round(max(seeds) - min(seeds), 4)
    reference_rows = logs["reference"]
    for name in runs:
        steps = summary[name]["steps"]
        summary[name]["complete"] = steps >= int(reference_rows[-1]["step"])
        # at equal steps: the reference's last three checks up to the variant's last one
        at = _summary([r for r in reference_rows if r["step"] <= steps])
        summary[name]["reference_last3_at_same_steps"] = at["val_epe_last3"]
        summary[name]["against_reference"] = round(summary[name]["val_epe_last3"] - at["val_epe_last3"], 4)
    if data_root is not None:
        weights = {n: w for n in summary if (w := _weights(n, root, refs)) is not None}
        for name, r in final_on_same_pairs(weights, study, data_root).items():
            summary[name]["final_weights_epe"] = r["epe"]
            summary[name]["final_weights_pairs"] = r["pairs"]
            summary[name]["final_weights_step"] = r["step"]
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for name, rows in logs.items():
        grey = name in spec.beside  # the reference's other seeds, or the baseline
        style = {"lw": 2 if name == "reference" else 1.5}
        if grey:  # told apart by their dashes
            style = {"color": "0.6", "lw": 1, "ls": ("-", "--", ":")[list(spec.beside).index(name) % 3]}
        ax.plot([r["step"] for r in rows], [r["epe"] for r in rows], label=name, **style)
    ax.set_xlabel("step (batch 16)")
    ax.set_ylabel(f"validation EPE ({spec.held_out})")
    ax.set_title(spec.title)
    ax.grid(alpha=0.3)
    ax.legend()
    out.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(out / f"{spec.file}_curves.png", dpi=120)
    variants = {n: v[1] for n, v in spec.variants.items()}
    result = {"seed_spread_last3": spread, "runs": summary, "variants": variants, "provenance": prov}
    if spread is None:
        del result["seed_spread_last3"]
    (out / f"{spec.file}.json").write_text(json.dumps(result, indent=2) + "\n")
    lines = [
        "| run | reading | steps | pairs | val EPE, last 3 checks | final | best | vs reference, same steps "
        "| final weights, the same held-out pairs |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, s in summary.items():
        if name in variants:
            what = variants[name]
        elif name in spec.seeds:
            what = spec.reference_what + " (another seed)"
        elif name == "reference":
            what = spec.reference_what
        else:
            what = f"the shipped {name} (no theta_2)"
        if name in spec.adopted:
            what += " (adopted)"
        delta = f"{s['against_reference']:+.4f}" if "against_reference" in s else "-"
        same = "-"
        if "final_weights_epe" in s:
            n, step = s["final_weights_pairs"], s["final_weights_step"]
            same = f"{s['final_weights_epe']:.4f} ({n} pairs, step {step})"
        lines.append(
            f"| {name} | {what} | {s['steps']} | {s['val_pairs']} | {s['val_epe_last3']:.4f} "
            f"| {s['val_epe_final']:.4f} | {s['val_epe_best']:.4f} | {delta} | {same} |"
        )
    if spread is not None:
        lines.append("")
        lines.append(f"Seed spread of the recipe before this study (seeds 0-2, last 3 checks): {spread:.4f}.")
    lines += ["", provenance_line(prov) + " (the report; each run's own start is in its checkpoint)"]
    (out / f"{spec.file}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    names = "; ".join(f"{k}: {', '.join(v.variants)}" for k, v in STUDIES.items())
    r = sub.add_parser("run", help="train the variants")
    r.add_argument("names", nargs="*", help=f"variants (default: all of the study). {names}")
    r.add_argument("--study", choices=list(STUDIES), default="shapes")
    r.add_argument("--root", type=Path, required=True, help="run folders, outside the work tree")
    r.add_argument("--data-root", default="data")
    r.add_argument("--jobs", type=int, default=2)
    s = sub.add_parser("report", help="curves and table from the run folders (or the copied logs)")
    s.add_argument("--study", choices=list(STUDIES), default="shapes")
    s.add_argument("--root", type=Path, required=True)
    s.add_argument(
        "--out", type=Path, default=None, help="default: results/study/recipe or results/study/scenes"
    )
    s.add_argument(
        "--data-root",
        default=None,
        help="evaluate every run's final weights on the same held-out pairs (read from here); "
        "default: the logs only",
    )
    a = p.parse_args()
    spec = STUDIES[a.study]
    if a.cmd == "run":
        unknown = [n for n in a.names if n not in spec.variants]
        if unknown:
            p.error(
                f"unknown variant(s) {', '.join(unknown)} of the {a.study} study; expected among "
                f"{', '.join(spec.variants)}"
            )
        run(a.names or list(spec.variants), a.root, a.jobs, a.data_root, a.study)
    else:
        report(a.root, a.out or Path("results/study") / spec.file, a.study, a.data_root)


if __name__ == "__main__":
    main()
