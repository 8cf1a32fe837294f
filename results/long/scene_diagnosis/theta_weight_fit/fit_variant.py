"""Ad hoc variants of `benchmarks/scene_diagnosis.py fit --resample --steps 100` (the same four
training pairs, the trainer's loss, new random points every step, one thread). From the
repository root:

    python results/long/scene_diagnosis/theta_weight_fit/fit_variant.py nobias

'nobias': ours (meta.pair_scale) on the long preset's scenes with the hypernetwork's output bias b
frozen at zero (b is the part of theta_2 shared by every pair, a second copy of theta_1);
'shapes-f3d', 'shapes-ours': a control on four SynthShapes40 training pairs with the long
preset's shape configuration (ours as in Table 2).
The other logs beside this file come from scene_diagnosis.py itself:
`fit --resample --steps 100 --data-root /work/data [--lr 2e-3] [meta.enabled=true
meta.pair_scale=true loss.theta_weight=W]`. Not part of the package: the record of these runs."""

import sys

import torch

sys.path.insert(0, "benchmarks")
from scene_diagnosis import _changed_config, fit_pairs  # noqa: E402

from metareg.reproduce.runner import Reproduction  # noqa: E402

torch.set_num_threads(1)
which = sys.argv[1]
r = Reproduction("long", data_root="/work/data", runs="/nonexistent", jobs=1)
if which == "nobias":
    config = _changed_config(r, ["meta.enabled=true", "meta.pair_scale=true"])
    train, _, _ = r.data(r.p.scenes, config)
    fit_pairs(train, config, 100, True, prepare=lambda model: model.hyper.bias.requires_grad_(False))
elif which in ("shapes-f3d", "shapes-ours"):
    config = r.config(meta=which == "shapes-ours", task="shapes")
    train, _, _ = r.data(r.p.shapes, config)
    fit_pairs(train, config, 100, True)
else:
    raise SystemExit(f"fit_variant.py: unknown variant '{which}' (nobias, shapes-f3d, shapes-ours).")
