"""Validation EPE of shape runs of different lengths, against the step and against the fraction
of the run's own schedule (step / total steps).

    python results/long/shape_diagnosis/no_cycle/steps_curves.py OUT.png NAME=VAL_CSV,CONFIG_YAML ...

The runs of one seed see the same batch at the same step (every batch is a function of (seed,
step)), so two lengths of one seed differ only in their learning-rate schedule (x0.7 every
steps / 6) and in how long they run. Prints each run's validation rows.
"""

import csv
import sys

import matplotlib
import yaml

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def main(out, runs):
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.6))
    for item in runs:
        name, _, files = item.partition("=")
        val_csv, config_yaml = files.split(",")
        total = yaml.safe_load(open(config_yaml))["train"]["steps"]
        with open(val_csv) as f:
            val = list(csv.DictReader(f))
        steps = [int(r["step"]) for r in val]
        epe = [float(r["epe"]) for r in val]
        (line,) = axes[0].plot(steps, epe, "o-", ms=3, label=f"{name} ({total} steps)")
        axes[1].plot([s / total for s in steps], epe, "o-", ms=3, color=line.get_color(), label=name)
        print(name, f"{total} steps:", ", ".join(f"{s} {e:.3f}" for s, e in zip(steps, epe)))
    for ax, xl in zip(axes, ("training step", "fraction of the run's schedule (step / steps)")):
        ax.set_xlabel(xl)
        ax.set_ylabel("validation EPE (held-out training shapes)")
        ax.grid(alpha=0.3)
    axes[0].set_title("validation EPE against step")
    axes[1].set_title("against the schedule (lr x0.7 every steps / 6)")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    print("wrote", out)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2:])
