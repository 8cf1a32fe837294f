"""A scene run of the `long` preset's recipe for more steps, the learning-rate schedule unchanged.

    python results/long/scene_diagnosis/steps/steps_run.py f3d|ours STEPS

The preset's scene runs stopped at 2000 steps (LONG_SCENE_STEPS; 3000 since this experiment of
2026-12-18) while still falling steeply. Every batch is a function of (seed, step), so the first
2000 steps of this run repeated the then shipped runs' and the steps after them say what more
steps add. `Reproduction.model` trains it as `reproduce` would (validation every 250 steps at 3000
or more), in /work/runs/long/long/flyingshapes3d/<f3d|meta_v128>_s<STEPS>; started again, it
resumes from its checkpoint.
"""

import dataclasses
import sys

import torch

from metareg.reproduce.runner import Reproduction

torch.set_num_threads(1)
model, steps = sys.argv[1], int(sys.argv[2])
r = Reproduction("long", data_root="/work/data", runs="/work/runs/long")
c = r.config(meta=model == "ours", task="scenes")
c = dataclasses.replace(c, train=dataclasses.replace(c.train, steps=steps)).validate()
name = ("f3d" if model == "f3d" else "meta_v128") + f"_s{steps}"
r.model(name, "flyingshapes3d", c)
print("done", name, r.trained)
