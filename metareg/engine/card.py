"""Model cards: a Markdown page beside every shipped model saying what made it and what it scores.

``<name>.md`` beside ``<name>.pt`` is written from the files themselves, never by hand: the
checkpoint (configuration, steps, and where it came from: the commit, command, date and CPU that
:mod:`metareg.engine.provenance` recorded when its training started), the logs beside it
(``<name>.train.csv``, ``<name>.val.csv``) and its evaluations (``<name>.eval_*.json``, each
written by ``python -m metareg evaluate --json``), with the command that gives each number back.

    python -m metareg.engine.card metareg/pretrained        # (re)write every card

Weights trained before provenance was recorded carry none; their card says so and names the
commit that added the weights to the repository instead (from git, where the tree is a checkout).
"""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

from ..core.config import config_from_dict
from .provenance import REPOSITORY, config_digest, shown_path

__all__ = ["model_card", "write_cards"]

_DATA = {
    "synthshapes40": "SynthShapes40 (the embedded ModelNet40 stand-in): trained on the training split "
    "of categories 0-19, every 10th training item held out for validation; tested on categories "
    "20-39 (unseen)",
    "synthshapes40_posed": "SynthShapes40's categories 0-19 in users' poses (metareg.data.posed), every "
    "10th training item held out for validation",
    "flyingshapes3d": "FlyingShapes3D (the embedded FlyingThings3D stand-in): training scenes with "
    "every 10th held out for validation; the 50 test scenes",
}


def _rows(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    with path.open() as f:
        return list(csv.DictReader(f))


def _added_by(path: Path) -> str | None:
    """The last commit that changed ``path`` in this checkout (short hash, date), or None: for weights
    whose stored metadata was amended later, that amendment, not their training."""
    try:
        out = subprocess.run(
            ["git", "-C", str(REPOSITORY), "log", "-1", "--format=%h %ad", "--date=short", "--", str(path)],
            capture_output=True,
            text=True,
            timeout=30,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return out or None


def _eval_command(pt: str, record: dict) -> str:
    cmd = f"python -m metareg evaluate --checkpoint {pt} --dataset {record.get('dataset', '?')}"
    cmd += " --data-root data"
    if record.get("noise"):
        cmd += f" --noise {record['noise']}"
    if record.get("pairing") and record["pairing"] != "one_to_one":
        cmd += f" --pairing {record['pairing']}"
    return cmd


def _dataset(pt: Path) -> str:
    """The dataset a shipped model was trained on: its folder's name, or for the register tool's
    model (``tool_<...>.pt`` at the top of metareg/pretrained) the shapes in users' poses."""
    return "synthshapes40_posed" if pt.name.startswith("tool_") else pt.parent.name


def model_card(pt: str | Path, dataset: str | None = None) -> str:
    """The Markdown card of the shipped model ``pt`` (see the module docstring); ``dataset``
    defaults to the one its place in metareg/pretrained says."""
    from .checkpoint import load_checkpoint

    pt = Path(pt)
    state = load_checkpoint(pt)
    config = config_from_dict(state["config"])
    name, shown = pt.stem, shown_path(pt)
    dataset = dataset or _dataset(pt)
    kind = (
        f"ours (meta-learner on, v = {config.meta.latent_dim}, "
        f"theta_2 in {', '.join(config.meta.meta_layers)})"
        if config.meta.enabled
        else {
            "early_mixture": "FlowNet3D's early-mixture ablation (EM)",
            "late_mixture": "FlowNet3D's late-mixture ablation (LM)",
        }.get(config.learner.architecture, "F3D (the same learner, no theta_2)")
    )
    t = config.train
    lines = [
        f"# `{name}`: {kind}",
        "",
        f"- weights: `{shown}` ({pt.stat().st_size / 2**20:.1f} MB); "
        f"configuration `{shown_path(pt.with_suffix('.yaml'))}` "
        f"(preset `{config.preset}`, digest {config_digest(config)})",
        f"- data: {_DATA.get(dataset, dataset)}",
        f"- training: {state['step']} steps of batch {t.batch_size}, {t.num_points} points per cloud, "
        f"pairing `{t.pairing}`, seed {t.seed}, Adam lr {t.lr:g} x{t.lr_decay:g} every "
        f"{t.lr_decay_steps} steps; "
        f"loss weights flow {config.loss.flow_weight:g}, cycle {config.loss.cycle_weight:g}, alignment "
        f"{config.loss.chamfer_weight:g}, reconstruction {config.loss.recon_weight:g}, "
        f"KL {config.loss.kl_weight:g}, "
        f"theta_2 penalty {config.loss.theta_weight:g}",
    ]
    if dataset == "flyingshapes3d":
        lines[-1] += " (a scene's frames have no point correspondence, so the pairing changes nothing)"
    train_rows, val_rows = _rows(pt.with_suffix(".train.csv")), _rows(pt.with_suffix(".val.csv"))
    if train_rows:
        hours = float(train_rows[-1]["seconds"]) / 3600
        lines.append(
            f"- training log `{shown_path(pt.with_suffix('.train.csv'))}` ({len(train_rows)} rows, "
            f"{hours:.2f} h as logged)"
        )
    if val_rows:
        last = val_rows[-1]
        lines.append(
            f"- validation curve `{shown_path(pt.with_suffix('.val.csv'))}`: "
            f"EPE {float(last['epe']):.4f} at step "
            f"{last['step']} ({last.get('num_samples', '?')} held-out pairs)"
        )
    prov = (state.get("provenance") or {}).get("started")
    lines += ["", "## Where it came from", ""]
    if prov:
        lines.append(
            f"Trained by `{prov['command']}`, started at commit {prov['commit']}"
            + ("" if prov.get("tree_clean") else " with uncommitted changes")
            + f", {prov['date']}, {prov['cpu']}, torch {prov['torch']}."
        )
        processes = (state.get("provenance") or {}).get("processes", [])
        if len(processes) > 1:
            lines.append(
                "Resumed: "
                + "; ".join(f"from step {p['step']} at commit {p['commit']}" for p in processes[1:])
                + "."
            )
    else:
        added = _added_by(pt)
        lines.append(
            "The weights predate the provenance record, so they do not name the commit their training "
            "started from"
            + (f"; the file was last committed to the repository in {added}" if added else "")
            + ". Their configuration above is the one they were trained with."
        )
    evals = sorted(pt.parent.glob(f"{name}.eval_*.json"))
    if evals:
        lines += [
            "",
            "## Test numbers",
            "",
            "| file | dataset | noise | pairing | pairs | EPE | command |",
            "|---|---|---|---|---|---|---|",
        ]
        for path in evals:
            record = json.loads(path.read_text())
            m = record["metrics"]
            lines.append(
                f"| `{path.name}` | {record.get('dataset')} | {record.get('noise') or '-'} | "
                f"{record.get('pairing', 'one_to_one')} | {m.get('num_samples')} | {m['epe']:.4f} | "
                f"`{_eval_command(shown, record)} --json {path.name}` |"
            )
    return "\n".join(lines) + "\n"


def write_cards(root: str | Path) -> list[Path]:
    """Write ``<name>.md`` beside every ``<name>.pt`` under ``root``; returns the cards written."""
    out = []
    for pt in sorted(Path(root).rglob("*.pt")):
        card = pt.with_suffix(".md")
        card.write_text(model_card(pt))
        out.append(card)
    return out


if __name__ == "__main__":
    for card in write_cards(sys.argv[1] if len(sys.argv) > 1 else REPOSITORY / "metareg" / "pretrained"):
        print(f"wrote {shown_path(card)}")
