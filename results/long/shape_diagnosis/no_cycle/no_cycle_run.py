"""A Table 2 run of the `long` preset's shape recipe without the cycle-consistency term, for twice
the steps in about the same hours.

    python results/long/shape_diagnosis/no_cycle/no_cycle_run.py f3d|ours STEPS [SEED]

The learning study (results/study/README.md) found the cycle term, the paper's regulariser
lambda ||v + v'|| with its second forward pass, costs half of every step on the `cpu` preset
(0.81 s against 0.44 s per step) and gives nothing measurable in validation EPE at 2000 steps
(1.390 with it, 1.407 without). This asks whether the seconds it frees, spent on more steps, move
Table 2 towards issue 13's goals. The learning rate decays x0.7 every STEPS / 6 steps, so the
schedule over the run is the preset's (x0.7 every 500 of 3000). Trained by `Reproduction.model` as
`reproduce` would (validation every 250 steps on the held-out training shapes, never the test
split), in /work/runs/long/long/synthshapes40/<f3d|meta_v128>_nocycle_s<STEPS>[_seed<SEED>]
(seed 0 when SEED is left out, as for Table 2's first models); started again, it resumes from its
checkpoint.
"""

import dataclasses
import sys

import torch

from metareg.reproduce.runner import Reproduction

torch.set_num_threads(1)
model, steps = sys.argv[1], int(sys.argv[2])
seed = int(sys.argv[3]) if len(sys.argv) > 3 else 0
r = Reproduction("long", data_root="/work/data", runs="/work/runs/long")
c = r.config(meta=model == "ours", task="shapes", seed=seed)
decay_steps = c.train.lr_decay_steps * steps // r.p.steps
c = dataclasses.replace(
    c,
    train=dataclasses.replace(c.train, steps=steps, lr_decay_steps=decay_steps),
    loss=dataclasses.replace(c.loss, cycle_weight=0.0),
).validate()
name = ("f3d" if model == "f3d" else "meta_v128") + f"_nocycle_s{steps}" + (f"_seed{seed}" if seed else "")
r.model(name, "synthshapes40", c)
print("done", name, r.trained)
