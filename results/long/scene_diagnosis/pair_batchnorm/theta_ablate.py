# Ours' scene model on 16 validation scenes with theta_2 as predicted, zeroed, replaced by its
# mean over the pairs, and halved.
import torch

from metareg.core.metrics import flow_metrics
from metareg.engine.batching import collate_pairs
from metareg.engine.checkpoint import load_model
from metareg.reproduce.runner import Reproduction

torch.set_num_threads(1)
r = Reproduction("long", data_root="/work/data", runs="/nonexistent", jobs=1)
model, _ = load_model("metareg/pretrained/long/flyingshapes3d/meta_v128.pt")
_, val, _ = r.data(r.p.scenes, model.config)
torch.manual_seed(0)
b = collate_pairs([val[i] for i in range(16)])


def epe(f):
    return float(flow_metrics(f, b["flow"], b["mask"])["epe"].mean())


with torch.no_grad():
    enc = model.encode_task(b["source"], b["target"])
    th = enc["theta_2"]
    for name, t in [
        ("predicted", th),
        ("zero", None),
        ("pair mean", {k: v.mean(0, keepdim=True).expand_as(v) for k, v in th.items()}),
        ("half", {k: 0.5 * v for k, v in th.items()}),
    ]:
        f = model.learner(b["source"], b["target"], t)
        print(f"theta_2 {name:10s}: |flow| {f.norm(dim=-1).mean():.4f}  EPE {epe(f):.4f}")
    print(f"zero flow EPE {epe(torch.zeros_like(b['flow'])):.4f}")
