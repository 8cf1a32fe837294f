"""The recipe study: the paper's readings of the meta-learned model, measured on validation pairs.

Each variant is the `long` preset's seed-0 model of ours (SynthShapes40, one-to-one pairs, 6000
steps, ``Reproduction("long").config(meta=True)``) with one reading of the paper changed:

    theta2_all   theta_2 over every learner layer (g3 with feature propagation and the head)
    alignment    the unsupervised alignment loss Chamfer(S + v, G) at weight 1
    kl_0.3       the VAE's KL term weighted by 0.3 (the paper's lambda) instead of 1e-3

The reference, ``reference``, is that configuration itself: the run ``meta_v128_one_to_one`` of
``results/long/runs/synthshapes40`` (its logs are committed there, so it is not retrained here), and
its seeds 1 and 2 give the seed-to-seed spread. Every run validates on the same 200 held-out pairs of
the *training* categories every 500 steps, as ``reproduce`` does; the test split is never read.

    python benchmarks/recipe_study.py run --root runs/recipe --data-root data [names...]
    python benchmarks/recipe_study.py report --root runs/recipe --out results/study/recipe

``run`` trains the named variants (default: all), two at a time with one thread each, resuming a
run whose checkpoint exists. ``report`` copies each run's logs to ``<out>/runs/<name>/``, draws the
validation curves and writes ``recipe.json`` and ``recipe.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import yaml

REPOSITORY = Path(__file__).resolve().parents[1]
REFERENCE = REPOSITORY / "results" / "long" / "runs" / "synthshapes40"
#: the reference run and its other seeds, as `reproduce table2 --preset long` trained them
TRAINED = {"reference": "meta_v128_one_to_one"}
SEEDS = {"reference_seed1": "meta_v128_seed1_one_to_one", "reference_seed2": "meta_v128_seed2_one_to_one"}

# name -> (overrides of the long preset's seed-0 configuration of ours, what it reads)
VARIANTS: dict[str, tuple[dict, str]] = {
    "theta2_all": (
        {"meta": {"meta_layers": ["*"]}},
        "theta_2 over every layer: g1, g2 and all of g3 (feature propagation and head included)",
    ),
    "alignment": (
        {"loss": {"chamfer_weight": 1.0}},
        "the unsupervised alignment loss Chamfer(S + v, G) on, weight 1 (as the reconstruction's)",
    ),
    "kl_0.3": ({"loss": {"kl_weight": 0.3}}, "KL weight 0.3 (the paper's lambda) instead of 1e-3"),
}


#: the variants whose reading the long preset (and the defaults) adopted after this study
ADOPTED = ("theta2_all", "kl_0.3")


def _merge(a: dict, b: dict) -> dict:
    out = dict(a)
    for k, v in b.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def base_config() -> dict:
    """The reference run's configuration: the long preset's seed-0 ours as ``reproduce`` built it
    for that run (read from its committed config.yaml, so that a later change of the preset, such
    as adopting a reading measured here, cannot change a variant's configuration under a run
    that resumes)."""
    from metareg.core.config import load_config

    return load_config(REFERENCE / TRAINED["reference"] / "config.yaml").validate().to_dict()


def _command(name: str, root: Path, data_root: str) -> list[str]:
    from metareg.core.config import config_from_dict

    run = root / name
    run.mkdir(parents=True, exist_ok=True)
    config = config_from_dict(_merge(base_config(), VARIANTS[name][0])).validate()
    path = run / "study.yaml"
    path.write_text(yaml.safe_dump(config.to_dict(), sort_keys=False))
    steps = config.train.steps
    cmd = [sys.executable, "-m", "metareg", "train", "--config", str(path), "--dataset", "synthshapes40"]
    cmd += ["--data-root", data_root, "--out", str(run), "--pairing", "one_to_one"]
    # the validation and checkpoint cadence of reproduce's runs (Reproduction.model)
    cmd += ["--val-every", str(steps // 12), "--val-limit", "200", "--ckpt-every", str(steps // 20)]
    if (run / "checkpoint.pt").exists():
        cmd.append("--resume")
    return cmd


def run(names: list[str], root: Path, jobs: int, data_root: str) -> None:
    from metareg.data.named import EMBEDDED_SIZES, ensure_embedded

    ensure_embedded("synthshapes40", data_root, EMBEDDED_SIZES["synthshapes40"])  # once, before the jobs
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    pending, active, failed = list(names), [], []
    root.mkdir(parents=True, exist_ok=True)
    while pending or active:
        while pending and len(active) < jobs:
            name = pending.pop(0)
            log = open(root / f"{name}.log", "a")
            print(f"{time.strftime('%H:%M:%S')} start {name}", flush=True)
            cmd = _command(name, root, data_root)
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
    }


def report(root: Path, out: Path) -> None:
    import shutil

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from metareg.engine.provenance import provenance, provenance_line

    prov = provenance()  # before this report rewrites its own files, which would mark the tree changed
    runs: dict[str, Path] = {}
    for name in VARIANTS:
        dst = out / "runs" / name
        src = root / name
        if (src / "val.csv").exists():
            dst.mkdir(parents=True, exist_ok=True)
            for f in ("val.csv", "train.csv", "config.yaml"):
                if (src / f).exists():
                    shutil.copyfile(src / f, dst / f)
        if (dst / "val.csv").exists():
            runs[name] = dst / "val.csv"
    refs = {n: REFERENCE / r / "val.csv" for n, r in {**TRAINED, **SEEDS}.items()}
    summary = {n: _summary(_val(p)) for n, p in {**refs, **runs}.items()}
    seeds = [summary[n]["val_epe_last3"] for n in ("reference", *SEEDS)]
    spread = round(max(seeds) - min(seeds), 4)
    reference_rows = _val(refs["reference"])
    for name in runs:
        steps = summary[name]["steps"]
        summary[name]["complete"] = steps >= int(reference_rows[-1]["step"])
        # at equal steps: the reference's last three checks up to the variant's last one
        at = _summary([r for r in reference_rows if r["step"] <= steps])
        summary[name]["reference_last3_at_same_steps"] = at["val_epe_last3"]
        summary[name]["against_reference"] = round(summary[name]["val_epe_last3"] - at["val_epe_last3"], 4)
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for name, path in {**refs, **runs}.items():
        rows = _val(path)
        style = {"color": "0.6", "lw": 1} if name in SEEDS else {"lw": 2 if name == "reference" else 1.5}
        ax.plot([r["step"] for r in rows], [r["epe"] for r in rows], label=name, **style)
    ax.set_xlabel("step (batch 16)")
    ax.set_ylabel("validation EPE (200 pairs of the training categories)")
    ax.set_title("Readings of the paper, long preset's ours, seed 0, one-to-one pairs")
    ax.grid(alpha=0.3)
    ax.legend()
    out.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(out / "recipe_curves.png", dpi=120)
    variants = {n: v[1] for n, v in VARIANTS.items()}
    result = {"seed_spread_last3": spread, "runs": summary, "variants": variants, "provenance": prov}
    (out / "recipe.json").write_text(json.dumps(result, indent=2) + "\n")
    lines = [
        "| run | reading | steps | val EPE, last 3 checks | final | best | vs reference, same steps |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, s in summary.items():
        what = variants.get(
            name, "the recipe before this study" + (" (another seed)" if name in SEEDS else "")
        )
        if name in ADOPTED:
            what += " (adopted)"
        delta = f"{s['against_reference']:+.4f}" if "against_reference" in s else "-"
        lines.append(
            f"| {name} | {what} | {s['steps']} | {s['val_epe_last3']:.4f} | {s['val_epe_final']:.4f} "
            f"| {s['val_epe_best']:.4f} | {delta} |"
        )
    lines.append("")
    lines.append(f"Seed spread of the recipe before this study (seeds 0-2, last 3 checks): {spread:.4f}.")
    lines += ["", provenance_line(prov) + " (the report; each run's own start is in its checkpoint)"]
    (out / "recipe.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="train the variants")
    r.add_argument("names", nargs="*", help=f"variants (default: all): {', '.join(VARIANTS)}")
    r.add_argument("--root", type=Path, required=True, help="run folders, outside the work tree")
    r.add_argument("--data-root", default="data")
    r.add_argument("--jobs", type=int, default=2)
    s = sub.add_parser("report", help="curves and table from the run folders (or the copied logs)")
    s.add_argument("--root", type=Path, required=True)
    s.add_argument("--out", type=Path, default=Path("results/study/recipe"))
    a = p.parse_args()
    if a.cmd == "run":
        unknown = [n for n in a.names if n not in VARIANTS]
        if unknown:
            p.error(f"unknown variant(s) {', '.join(unknown)}; expected among {', '.join(VARIANTS)}")
        run(a.names or list(VARIANTS), a.root, a.jobs, a.data_root)
    else:
        report(a.root, a.out)


if __name__ == "__main__":
    main()
