# Ours on the long scene configuration for a few steps: does one pair take over the batch norms?
#   python pair_scale.py STEPS {paper|pairscale|f3d}     (paper.log, pairscale.log, f3d.log)
# paper: ours with the paper's shared batch norms; pairscale: ours with meta.pair_scale; f3d: F3D.
# The logs were made before meta.pair_scale existed, with the same division patched into
# SharedMLP.after_first_linear; the flag does exactly that.
import dataclasses
import sys
import time

import torch

from metareg.core.meta import MetaRegistration
from metareg.engine.batching import collate_pairs
from metareg.engine.train import TrainingStep, make_optimizer
from metareg.reproduce.runner import Reproduction

torch.set_num_threads(1)
steps, mode = int(sys.argv[1]), sys.argv[2]
r = Reproduction("long", data_root="/work/data", runs="/nonexistent", jobs=1)
config = (
    r.config(meta=True, latent_dim=128, task="scenes")
    if mode != "f3d"
    else r.config(meta=False, task="scenes")
)
config = dataclasses.replace(config, meta=dataclasses.replace(config.meta, pair_scale=mode == "pairscale"))
train, _, _ = r.data(r.p.scenes, config)
torch.manual_seed(0)
model = MetaRegistration(config)
step, opt = TrainingStep(model), make_optimizer(model, 1e-3)
grab = []
model.learner.head.norms[0].register_forward_hook(lambda m, i, o: grab.append(i[0].detach()))
g = torch.Generator().manual_seed(0)
t0 = time.perf_counter()
for it in range(1, steps + 1):
    idx = torch.randint(len(train), (16,), generator=g).tolist()
    b = collate_pairs([train[i] for i in idx])
    grab.clear()
    model.train()
    loss, terms, out = step(b)
    opt.zero_grad()
    loss.backward()
    opt.step()
    if it % 10 == 0 or it == 1:
        s = grab[0].view(16, -1, grab[0].shape[-1]).std(1).mean(-1)
        th = (
            model.hyper.flat(*[model.encoder(b[k])["mean"] for k in ("source", "target")])
            .detach()
            .norm(dim=1)
            if mode != "f3d"
            else torch.zeros(1)
        )
        f = out["flow"].detach().norm(dim=-1).mean()
        print(
            f"{mode} step {it}: EPE {float(terms['flow']):.4f} |flow| {f:.4f} head-input std per pair "
            f"median {s.median():.4f} max/median {s.max() / s.median():8.1f}  |theta_2| median "
            f"{th.median():.2f} max {th.max():.2f}  {time.perf_counter() - t0:.0f} s",
            flush=True,
        )
