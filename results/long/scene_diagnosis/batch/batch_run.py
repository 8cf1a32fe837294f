"""A scene run of the `long` preset's recipe with another batch size, steps and decay period.

    python results/long/scene_diagnosis/batch/batch_run.py f3d|ours BATCH STEPS DECAY_STEPS

The sixth session of 2026-12-17 ran `f3d 8 4000 1000` and `ours 8 4000 1000` side by side, one
thread each: the same 32,000 scenes and the same learning-rate schedule per scene as the preset's
2000 steps at batch 16 (decay every 500). The run folder is /work/runs/long/long/flyingshapes3d/
f3d_b8 or meta_v128_b8; started again, it resumes from its checkpoint.
"""

import dataclasses
import sys

import torch

from metareg.reproduce.runner import Reproduction

torch.set_num_threads(1)
model, batch, steps, decay = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
r = Reproduction("long", data_root="/work/data", runs="/work/runs/long")
c = r.config(meta=model == "ours", task="scenes")
train = dataclasses.replace(c.train, batch_size=batch, steps=steps, lr_decay_steps=decay)
c = dataclasses.replace(c, train=train).validate()
name = ("f3d" if model == "f3d" else "meta_v128") + f"_b{batch}"
r.model(name, "flyingshapes3d", c)
print("done", name, r.trained)
