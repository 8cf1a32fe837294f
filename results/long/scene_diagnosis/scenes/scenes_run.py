"""A scene run of the `long` preset's recipe on more training scenes, everything else unchanged.

    python data_scripts/generate_synthetic.py --root /work/data --only flyingshapes3d \
        --scenes-train 2000 --scenes-test 50   # -> /work/data/flyingshapes3d_2000x50
    python results/long/scene_diagnosis/scenes/scenes_run.py f3d|ours|em|lm 2000 STEPS [--no-cycle]

The preset's scene runs see 180 training scenes (the embedded set's 200, every 10th held out) and
over-fit by 3000 steps (results/long/README.md, "Three thousand steps"). Scene i of a split depends
only on (seed, split, i), so the larger set holds the embedded set's 200 training scenes and its
50 test scenes unchanged, and its first 20 held-out scenes (9, 19, ..., 199) are the embedded
set's 20 validation scenes: validating on those 20 only keeps the curves comparable with the
180-scene runs. Trained by `Reproduction.model` as `reproduce` would, in
/work/runs/long_scenes/long/flyingshapes3d/<f3d|meta_v128|em|lm>_n<SCENES>_s<STEPS>[_nocycle]; started
again, it resumes from its checkpoint. em and lm are Table 4's FlowNet3D ablations (early and late
mixture), trained on the same scenes for the same recipe.

--no-cycle drops the cycle-consistency term and stretches the learning-rate decay to the steps
(x0.7 every STEPS / 6), as `results/long/shape_diagnosis/no_cycle/no_cycle_run.py --scenes` does
on the 180 scenes: there the models left the zero flow within 500 steps instead of 1000-2000, but
over-fitted (F3D's training EPE 0.185 against validation 0.395 at step 3000; with the term 0.257
and 0.307). More scenes are the plain answer to over-fitting, and with the term the 1800-scene
runs never left the zero flow.

Since the fifteenth session the `long` preset is this recipe (1800 scenes, no cycle term, 4500
steps), so without --no-cycle the script no longer gives the runs with the term; it stays as the
record of how the recipe was found. The 2000-scene set is now also the `long` preset's, in
/work/data/flyingshapes3d_2000x50 (an older /work/data_big/flyingshapes3d holds the same files).
"""

import dataclasses
import sys

import torch

from metareg.reproduce.runner import Reproduction

torch.set_num_threads(1)
no_cycle = "--no-cycle" in sys.argv
args = [a for a in sys.argv[1:] if a != "--no-cycle"]
model, scenes, steps = args[0], int(args[1]), int(args[2])
if model not in ("f3d", "ours", "em", "lm"):
    raise SystemExit(f"scenes_run.py: the model must be f3d, ours, em or lm, not '{model}'.")
r = Reproduction("long", data_root="/work/data", runs="/work/runs/long_scenes")
# the larger set's sizes, and validation on the 20 scenes the 180-scene runs were validated on
r.p = dataclasses.replace(r.p, sizes={"flyingshapes3d": (scenes, 50)}, eval_limit=20)
architecture = {"em": "early_mixture", "lm": "late_mixture"}.get(model, "flownet3d")
c = r.config(meta=model == "ours", architecture=architecture, task="scenes")
if no_cycle:
    decay_steps = c.train.lr_decay_steps * steps // c.train.steps
    c = dataclasses.replace(
        c,
        train=dataclasses.replace(c.train, steps=steps, lr_decay_steps=decay_steps),
        loss=dataclasses.replace(c.loss, cycle_weight=0.0),
    ).validate()
else:
    c = dataclasses.replace(c, train=dataclasses.replace(c.train, steps=steps)).validate()
name = {"ours": "meta_v128"}.get(model, model) + f"_n{scenes}_s{steps}" + ("_nocycle" if no_cycle else "")
r.model(name, "flyingshapes3d", c)
print("done", name, r.trained)
