"""The first steps of a long-preset scene run, with the length of the predicted flow at every step.

    python results/long/scene_diagnosis/early_flow/early_flow.py f3d|ours_paperbn_theta1 STEPS OUT_DIR
        [--data-root /work/data]

Trains exactly as `reproduce table4 --preset long` would (same configuration, same seed-0
batches, so the train.csv rows match those runs' first rows), but for STEPS steps, and writes
flow_length.csv: per step, the mean length of the predicted flow on the batch, the mean length
of the true flow (the zero flow's loss) and the flow loss. Question asked: does ours fall onto
the zero flow in its first steps, while F3D, from the same learner weights and batches, does not?
"""

import argparse
import csv
import dataclasses
from pathlib import Path

import torch

from metareg.engine.train import Trainer, keep_freed_memory
from metareg.reproduce.runner import Reproduction

parser = argparse.ArgumentParser()
parser.add_argument("model", choices=["f3d", "ours_paperbn_theta1"])
parser.add_argument("steps", type=int)
parser.add_argument("out", type=Path)
parser.add_argument("--data-root", default="/work/data")
args = parser.parse_args()

keep_freed_memory()
torch.set_num_threads(1)
r = Reproduction("long", data_root=args.data_root, runs=args.out / "unused", progress=False, jobs=1)
# ours_paperbn_theta1 is the preset's ours (paper batch norms, loss.theta_weight 1)
cfg = r.config(meta=args.model != "f3d", latent_dim=128, task="scenes")
cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, steps=args.steps)).validate()
train, _, _ = r.data(r.p.scenes, cfg)
trainer = Trainer(cfg, train, args.out / args.model, val_every=0, ckpt_every=args.steps, progress=False)

rows = []
inner = trainer.step_module


def recording_step(batch):
    loss, terms, out = inner(batch)
    with torch.no_grad():
        mask = batch.get("mask")
        pred = out["flow"].norm(dim=-1)
        true = batch["flow"].norm(dim=-1)
        if mask is not None:
            pred, true = pred[mask], true[mask]
        rows.append(
            {
                "step": trainer.step + 1,
                "predicted_length": pred.mean().item(),
                "true_length": true.mean().item(),
                "flow_loss": terms["flow"].item(),
            }
        )
    return loss, terms, out


trainer.step_module = recording_step
trainer.fit()
with open(args.out / f"{args.model}_flow_length.csv", "w", newline="") as f:
    w = csv.DictWriter(f, fieldnames=list(rows[0]))
    w.writeheader()
    w.writerows(rows)
print(f"wrote {args.out / f'{args.model}_flow_length.csv'} ({len(rows)} steps)")
