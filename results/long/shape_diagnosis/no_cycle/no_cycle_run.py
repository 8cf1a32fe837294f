"""A `long` run without the cycle-consistency term, for more steps in about the same hours:
Table 2's shape recipe (6000 steps fill the 3000-step hours), or with --scenes Table 4's scene
recipe (4500 do: a 2048-point scene step saves 35-39 % without the term, a shape step half).

    python results/long/shape_diagnosis/no_cycle/no_cycle_run.py f3d|ours|em|lm STEPS [SEED] [--scenes]

The learning study (results/study/README.md) found the cycle term, the paper's regulariser
lambda ||v + v'|| with its second forward pass, costs half of every step on the `cpu` preset
(0.81 s against 0.44 s per step) and gives nothing measurable in validation EPE at 2000 steps
(1.390 with it, 1.407 without). This asks whether the seconds it frees, spent on more steps, move
Tables 2 and 4 towards issue 13's goals. The learning rate decays so that the schedule over the
run is the preset's, stretched (x0.7 every STEPS / 6 steps; the preset has x0.7 every 500 of
3000 on the scenes and, since the twelfth session made this recipe the preset's for the shapes,
every 1000 of 6000 there). Trained by `Reproduction.model` as `reproduce` would (validated 12
times on the held-out training shapes or the 20 validation scenes, never the test split), in
/work/runs/long/long/<synthshapes40|flyingshapes3d>/<f3d|meta_v128|em|lm>_nocycle_s<STEPS>[_seed<SEED>]
(seed 0 when SEED is left out, as for the shipped models; em and lm are Table 4's FlowNet3D
ablations, with --scenes); started again, it resumes from its checkpoint.
"""

import dataclasses
import sys

import torch

from metareg.reproduce.runner import Reproduction

torch.set_num_threads(1)
scenes = "--scenes" in sys.argv
args = [a for a in sys.argv[1:] if a != "--scenes"]
model, steps = args[0], int(args[1])
seed = int(args[2]) if len(args) > 2 else 0
r = Reproduction("long", data_root="/work/data", runs="/work/runs/long")
architecture = {"em": "early_mixture", "lm": "late_mixture"}.get(model, "flownet3d")
task = "scenes" if scenes else "shapes"
c = r.config(meta=model == "ours", architecture=architecture, task=task, seed=seed)
# c.train.steps is the preset's steps for this task (6000 for shapes, 3000 for scenes today)
decay_steps = c.train.lr_decay_steps * steps // c.train.steps
c = dataclasses.replace(
    c,
    train=dataclasses.replace(c.train, steps=steps, lr_decay_steps=decay_steps),
    loss=dataclasses.replace(c.loss, cycle_weight=0.0),
).validate()
name = ("meta_v128" if model == "ours" else model) + f"_nocycle_s{steps}" + (f"_seed{seed}" if seed else "")
r.model(name, "flyingshapes3d" if scenes else "synthshapes40", c)
print("done", name, r.trained)
