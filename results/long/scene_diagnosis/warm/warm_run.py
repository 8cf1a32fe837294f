"""Ours on the scenes, started from the shipped 3000-step F3D instead of from scratch.

    python results/long/scene_diagnosis/warm/warm_run.py ours|f3d STEPS [SCENES]

Ours is F3D's learner plus per-pair deltas theta_2 whose last hypernetwork layer starts at zero,
so ours with F3D's learner weights starts exactly where the F3D run ended (validation EPE 0.3067 at
step 3000); from scratch, ours took 3000 steps to reach 0.4887. This asks whether the meta-learner
adds anything once the shared weights already register. `f3d` is the control: the same F3D
trained on for the same steps at the same learning rate, without theta_2, so that what more
training alone does is measured beside it. Both continue the preset's schedule where F3D's 3000
steps left it (lr 1e-3 x 0.7^6, then x0.7 every 500 steps) and are validated every 250 steps on the
preset's 20 validation scenes. Run folder /work/runs/long/warm/<ours|f3d>_s<STEPS>; started again,
it resumes from its checkpoint (the F3D weights are loaded only at step 0).

With SCENES (e.g. 2000), it trains on the first SCENES-minus-every-10th training scenes of the
larger set in /work/data_big (made as in ../scenes/scenes_run.py; it holds the embedded set's
scenes, and its first 20 held-out scenes are the 20 validation scenes above, the only ones
validated on), in /work/runs/long/warm/<ours|f3d>_s<STEPS>_n<SCENES>: do more scenes help once
the shared weights have left the zero flow on the 180? (From scratch, 1800 scenes kept F3D at the
zero flow for 2100 steps.)
"""

import dataclasses
import sys

import torch

from metareg.engine.checkpoint import load_checkpoint
from metareg.engine.train import Trainer
from metareg.reproduce.runner import Reproduction

torch.set_num_threads(1)
model, steps = sys.argv[1], int(sys.argv[2])
scenes = int(sys.argv[3]) if len(sys.argv) > 3 else None
data_root = "/work/data" if scenes is None else "/work/data_big"
r = Reproduction("long", data_root=data_root, runs="/work/runs/long")
if scenes is not None:
    r.p = dataclasses.replace(r.p, sizes={"flyingshapes3d": (scenes, 50)})
c = r.config(meta=model == "ours", task="scenes")
# the learning rate F3D's schedule had reached at its last step (the preset's scene steps)
lr = c.train.lr * c.train.lr_decay ** (r.p.scene_steps // c.train.lr_decay_steps)
# another seed than the F3D run's 0, so that the batches are not the ones its first steps saw again
c = dataclasses.replace(c, train=dataclasses.replace(c.train, lr=lr, steps=steps, seed=1)).validate()
out = r.runs.parent / "warm" / (f"{model}_s{steps}" + ("" if scenes is None else f"_n{scenes}"))
train, val, _ = r.data("flyingshapes3d", c)
resume = (out / "checkpoint.pt").exists()
trainer = Trainer(
    c, train, out, val_set=val, val_every=250, ckpt_every=250, resume=resume, progress=True, val_limit=20
)
if not resume:
    f3d = load_checkpoint(r.shipped / "flyingshapes3d" / "f3d.pt")
    assert f3d["step"] == r.p.scene_steps, f3d["step"]
    missing, unexpected = trainer.model.load_state_dict(f3d["model"], strict=False)
    # everything F3D has is the learner; what is left over is ours's task encoder and hypernetwork
    assert not unexpected and all(not k.startswith("learner.") for k in missing), (missing, unexpected)
print("done", out, trainer.fit())
