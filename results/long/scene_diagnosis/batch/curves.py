"""Scene runs of different batch sizes against the number of training scenes seen and the seconds.

    python results/long/scene_diagnosis/batch/curves.py OUT.png NAME=TRAIN_CSV,VAL_CSV,CONFIG_YAML ...

Left: training EPE, means over windows of 4000 scenes; middle: validation EPE (the 20 validation
scenes) against the scenes seen (step x batch size); right: validation EPE against the training
seconds (the train.csv's `seconds` at that step; runs made on different machines are not
comparable there). Prints each run's validation rows.
"""

import csv
import sys

import matplotlib
import yaml

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def at(seconds, step):
    """The logged seconds at ``step``, else at the last logged step before it (train.csv logs every
    10 steps; a validation every 333 steps falls between)."""
    before = [s for s in seconds if s <= step]
    return seconds[max(before)] if before else float("nan")


def main(out, runs):
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.8))
    for item in runs:
        name, _, files = item.partition("=")
        train_csv, val_csv, config_yaml = files.split(",")
        batch = yaml.safe_load(open(config_yaml))["train"]["batch_size"]
        train = rows(train_csv)
        steps = [int(r["step"]) for r in train]
        seconds = {int(r["step"]): float(r["seconds"]) for r in train}
        epe = [float(r["epe"]) for r in train]
        window = max(1, 4000 // (batch * (steps[1] - steps[0])))
        means = [sum(epe[i : i + window]) / window for i in range(0, len(epe) - window + 1, window)]
        x = [steps[i + window - 1] * batch for i in range(0, len(epe) - window + 1, window)]
        (line,) = axes[0].plot(x, means, label=f"{name} (batch {batch})")
        val = rows(val_csv)
        vs = [int(r["step"]) for r in val]
        ve = [float(r["epe"]) for r in val]
        axes[1].plot([s * batch for s in vs], ve, "o-", color=line.get_color(), label=name)
        axes[2].plot([at(seconds, s) for s in vs], ve, "o-", color=line.get_color(), label=name)
        print(name, f"batch {batch}:", ", ".join(f"{s} ({s * batch} scenes) {e:.4f}" for s, e in zip(vs, ve)))
    for ax, xl, t in zip(
        axes,
        ("training scenes seen", "training scenes seen", "training seconds"),
        ("training EPE (4000-scene means)", "validation EPE", "validation EPE against wall clock"),
    ):
        # the 20 validation scenes' zero flow and 50-iteration ICP, measured in results/long/README.md
        ax.axhline(0.609, color="grey", ls="--", lw=1, label="zero flow (validation)")
        ax.axhline(0.336, color="black", ls=":", lw=1, label="ICP (validation)")
        ax.set_xlabel(xl)
        ax.set_title(t)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("EPE")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    print("wrote", out)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2:])
