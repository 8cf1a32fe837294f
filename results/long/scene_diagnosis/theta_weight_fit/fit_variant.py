"""Ad hoc variants of `benchmarks/scene_diagnosis.py fit --resample --steps 100` (the same four
training scenes of the long preset, the trainer's loss, new random points every step, one thread).
From the repository root:

    python results/long/scene_diagnosis/theta_weight_fit/fit_variant.py theta=1e-4

'theta=W': ours (meta.pair_scale) with loss.theta_weight W, printing |theta_2| against |theta_1|
over the meta-learned layers (median over the 4 pairs of the batch);
'nobias': ours (meta.pair_scale) with the hypernetwork's output bias b frozen at zero (b is the
part of theta_2 shared by every pair, a second copy of theta_1);
'lr2': F3D with Adam at lr 2e-3 (is a larger step on the shared weights what slows ours?);
'shapes-f3d', 'shapes-ours': the control on four SynthShapes40 training pairs with the long
preset's shape configuration (ours as in Table 2), printing theta_2's size for ours.
Not part of the package: the record of the runs whose logs lie beside it."""

import sys
import time

import torch

sys.path.insert(0, "benchmarks")
from scene_diagnosis import _batch, _changed_config, _epe  # noqa: E402

from metareg.core.layers import MetaLinear  # noqa: E402
from metareg.core.meta import MetaRegistration  # noqa: E402
from metareg.engine.train import TrainingStep, make_optimizer  # noqa: E402
from metareg.reproduce.runner import Reproduction  # noqa: E402

torch.set_num_threads(1)
which = sys.argv[1]
r = Reproduction("long", data_root="/work/data", runs="/nonexistent", jobs=1)
if which.startswith("shapes-"):
    config = r.config(meta=which == "shapes-ours", task="shapes")
    train, _, _ = r.data(r.p.shapes, config)
else:
    changes = {"nobias": ["meta.enabled=true", "meta.pair_scale=true"], "lr2": []}.get(which)
    if changes is None:
        changes = ["meta.enabled=true", "meta.pair_scale=true", f"loss.theta_weight={which.split('=')[1]}"]
    config = _changed_config(r, changes)
    train, _, _ = r.data(r.p.scenes, config)
torch.manual_seed(0)
batch = _batch(train, 4)
torch.manual_seed(0)
model = MetaRegistration(config)
if which == "nobias":
    model.hyper.bias.requires_grad_(False)
step = TrainingStep(model)
trained = torch.nn.ParameterList([p for p in model.parameters() if p.requires_grad])
optimizer = make_optimizer(trained, 2e-3 if which == "lr2" else 1e-3)
print(f"{which}: 4 training pairs, zero-flow EPE {_epe(torch.zeros_like(batch['flow']), batch):.4f}")
start = time.perf_counter()
for i in range(101):
    model.train()
    batch = _batch(train, 4)
    loss, _, out = step(batch)
    optimizer.zero_grad()
    loss.backward()
    optimizer.step()
    if i % 10 == 0:
        extra = ""
        if "theta_2" in out:
            th = out["theta_2"]
            w1 = {m.key: m.weight for m in model.learner.modules() if isinstance(m, MetaLinear)}
            n1 = torch.cat([w1[k].detach().flatten() for k in th]).norm()
            n2 = torch.cat([th[k].detach().flatten(1) for k in th], 1).norm(dim=1).median()
            extra = f", |theta_2| {n2:.3f} = {n2 / n1:.3f} x |theta_1|"
        epe, seconds = _epe(out["flow"].detach(), batch), time.perf_counter() - start
        print(f"step {i}: loss {loss.item():.4f}, EPE {epe:.4f}, {seconds:.0f} s{extra}", flush=True)
