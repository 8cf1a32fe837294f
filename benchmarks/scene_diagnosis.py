"""Why a scene-flow run sits at the zero flow: two checks on the `long` preset's scene models.

    python benchmarks/scene_diagnosis.py fit --data-root /work/data [--steps 150]
    python benchmarks/scene_diagnosis.py predict --data-root /work/data \
        --checkpoint /work/runs/long/long/flyingshapes3d/f3d/checkpoint.pt

``fit``: a fresh F3D of the `long` scene configuration trained on four fixed *training* scenes
(the trainer's loss, Adam at lr 1e-3, one thread). If its EPE on them does not fall far below
the zero flow, the loss, the mask or the flow head is broken; if it does, the pipeline can
represent scene flow and a plateau at the zero flow in a real run is a matter of learning.

``predict``: a trained checkpoint on eight *validation* scenes: the mean length of its predicted
flow against the true one, the cosine between the two, and its EPE beside the zero flow's and
the project's ICP's. A model that learned nothing predicts a flow of near zero length.
"""

from __future__ import annotations

import argparse
import time

import torch
import torch.nn.functional as F

from metareg.core.baselines import icp
from metareg.core.meta import MetaRegistration
from metareg.core.metrics import flow_metrics
from metareg.engine.batching import collate_pairs
from metareg.engine.checkpoint import load_model
from metareg.engine.train import TrainingStep, make_optimizer
from metareg.reproduce.runner import Reproduction


def _batch(dataset, count: int) -> dict:
    return collate_pairs([dataset[i] for i in range(count)])


def _epe(flow, batch) -> float:
    return float(flow_metrics(flow, batch["flow"], batch.get("mask"))["epe"].mean())


def fit(data_root: str, steps: int) -> None:
    r = Reproduction("long", data_root=data_root, runs="/nonexistent", jobs=1)
    config = r.config(meta=False, task="scenes")
    train, _, _ = r.data(r.p.scenes, config)
    batch = _batch(train, 4)
    torch.manual_seed(0)
    model = MetaRegistration(config)
    step, optimizer = TrainingStep(model), make_optimizer(model, 1e-3)
    print(f"4 training scenes, zero-flow EPE {_epe(torch.zeros_like(batch['flow']), batch):.4f}")
    start = time.perf_counter()
    for i in range(steps + 1):
        model.train()
        loss, _, out = step(batch)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        if i % 10 == 0:
            print(
                f"step {i}: loss {loss.item():.4f}, EPE {_epe(out['flow'].detach(), batch):.4f}, "
                f"{time.perf_counter() - start:.0f} s",
                flush=True,
            )


@torch.no_grad()
def predict(data_root: str, checkpoint: str) -> None:
    model, _ = load_model(checkpoint)
    model.eval()
    r = Reproduction("long", data_root=data_root, runs="/nonexistent", jobs=1)
    _, val, _ = r.data(r.p.scenes, model.config)
    b = _batch(val, 8)
    flow = model(b["source"], b["target"])["flow"]
    icp_flow = icp(b["source"], b["target"], 50)[0]
    valid = b["mask"].bool()
    print(
        f"8 validation scenes: predicted |flow| {flow.norm(dim=-1)[valid].mean():.4f}, "
        f"true {b['flow'].norm(dim=-1)[valid].mean():.4f}; "
        f"cosine(predicted, true) {F.cosine_similarity(flow, b['flow'], dim=-1)[valid].mean():.3f}"
    )
    print(
        f"EPE: model {_epe(flow, b):.4f}, zero flow {_epe(torch.zeros_like(flow), b):.4f}, "
        f"ICP {_epe(icp_flow, b):.4f}"
    )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("check", choices=["fit", "predict"])
    p.add_argument("--data-root", default="data")
    p.add_argument("--steps", type=int, default=150, help="fit: training steps (150)")
    p.add_argument("--checkpoint", help="predict: the scene model's checkpoint")
    a = p.parse_args()
    torch.set_num_threads(1)
    if a.check == "fit":
        fit(a.data_root, a.steps)
    elif not a.checkpoint:
        p.error("predict needs --checkpoint")
    else:
        predict(a.data_root, a.checkpoint)


if __name__ == "__main__":
    main()
