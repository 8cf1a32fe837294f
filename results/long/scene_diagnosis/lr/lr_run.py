"""A scene run of the `long` preset's recipe with another starting learning rate, validated every
250 steps (the preset's runs: every 500).

    python results/long/scene_diagnosis/lr/lr_run.py f3d|ours LR [STEPS]

Run folder /work/runs/long/lr/<f3d|meta_v128>_lr<LR>; started again, it resumes from its checkpoint.
The learning rate decays x0.7 every 500 steps, as in the preset.
"""

import dataclasses
import sys

import torch

from metareg.engine.train import Trainer
from metareg.reproduce.runner import Reproduction

torch.set_num_threads(1)
model, lr = sys.argv[1], float(sys.argv[2])
steps = int(sys.argv[3]) if len(sys.argv) > 3 else 2000
r = Reproduction("long", data_root="/work/data", runs="/work/runs/long")
c = r.config(meta=model == "ours", task="scenes")
c = dataclasses.replace(c, train=dataclasses.replace(c.train, lr=lr, steps=steps)).validate()
out = r.runs.parent / "lr" / (("f3d" if model == "f3d" else "meta_v128") + f"_lr{sys.argv[2]}")
train, val, _ = r.data("flyingshapes3d", c)
resume = (out / "checkpoint.pt").exists()
trainer = Trainer(c, train, out, val_set=val, val_every=250, ckpt_every=250, resume=resume, progress=True)
print("done", out, trainer.fit())
