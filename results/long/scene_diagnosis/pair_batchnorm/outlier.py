import torch

from metareg.engine.batching import collate_pairs
from metareg.engine.checkpoint import load_model
from metareg.reproduce.runner import Reproduction

torch.set_num_threads(1)
r = Reproduction("long", data_root="/work/data", runs="/nonexistent", jobs=1)
model, _ = load_model("metareg/pretrained/long/flyingshapes3d/meta_v128.pt")
_, val, _ = r.data(r.p.scenes, model.config)
torch.manual_seed(0)
b = collate_pairs([val[i] for i in range(16)])
grab = {}
model.learner.head.norms[0].register_forward_hook(lambda m, i, o: grab.__setitem__("x", i[0]))
model.train()
with torch.no_grad():
    enc = model.encode_task(b["source"], b["target"])
    model.learner(b["source"], b["target"], enc["theta_2"])
    std = grab["x"].view(16, -1, grab["x"].shape[-1]).std(1).mean(-1)
    flat = model.hyper.flat(enc["latent_s"], enc["latent_g"])
    for i in range(16):
        s = b["source"][i]
        print(
            f"pair {i:2d}: head-input std {std[i]:8.4f}  |theta_2| {flat[i].norm():7.2f}  "
            f"|L_s| {enc['latent_s'][i].norm():6.2f} |L_g| {enc['latent_g'][i].norm():6.2f}  "
            f"centroid {s.mean(0).numpy().round(1)} extent {(s.amax(0) - s.amin(0)).numpy().round(1)}"
        )
