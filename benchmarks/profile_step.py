"""Where a training step's time goes: by operation and by layer.

    python benchmarks/profile_step.py --preset cpu --threads 2 [--meta] [--json out.json]

One training step = the paper's loss (forward, cycle pass, VAE terms for the meta model),
backward and Adam, on a synthetic batch of the preset's size. After warm-up steps, ``--steps``
steps run under ``torch.profiler``; reported per step:

- by operation: self CPU time of every aten op (top ``--top``), forward and backward together;
- by layer: the forward time of each learner layer (set convs, flow embedding, up-convs,
  feature propagation, head), the task encoder and the hypernetwork, measured with
  ``record_function`` scopes around each module's forward (the cycle pass included). The
  backward of a layer runs on autograd's engine outside those scopes, so the backward appears
  as one line ("backward + optimiser", the rest of the step).
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace

import torch
from torch.profiler import ProfilerActivity, profile, record_function

from metareg.core.config import preset
from metareg.core.losses import registration_loss
from metareg.core.meta import MetaRegistration
from metareg.engine.train import keep_freed_memory, make_optimizer

LAYERS = ("sa1", "sa2", "fe", "sa3", "sa4", "su1", "su2", "su3", "fp", "head")


def _scoped(module: torch.nn.Module, name: str) -> None:
    """Wrap module.forward in a record_function scope called ``name``."""
    forward = module.forward

    def wrapped(*args, **kwargs):
        with record_function(f"layer::{name}"):
            return forward(*args, **kwargs)

    module.forward = wrapped


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", default="cpu")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--meta", action="store_true", help="the meta model (default: F3D)")
    p.add_argument("--steps", type=int, default=5)
    p.add_argument("--top", type=int, default=15)
    p.add_argument("--json", help="write the numbers here")
    a = p.parse_args()
    keep_freed_memory()
    torch.set_num_threads(a.threads)
    config = preset(a.preset)
    config = replace(config, meta=replace(config.meta, enabled=a.meta))
    torch.manual_seed(0)
    model = MetaRegistration(config).train()
    for name in LAYERS:
        _scoped(getattr(model.learner, name), name)
    if a.meta:
        _scoped(model.encoder, "task encoder")
        _scoped(model.hyper, "hypernetwork")
    opt = make_optimizer(model, 1e-3)
    B, N = config.train.batch_size, config.train.num_points
    g = torch.Generator().manual_seed(0)
    source = torch.rand(B, N, 3, generator=g) * 20 - 10
    angle = torch.tensor(0.6)
    R = torch.tensor([[angle.cos(), -angle.sin(), 0], [angle.sin(), angle.cos(), 0], [0, 0, 1.0]])
    target = source @ R.T + 0.5
    flow = target - source

    def step():
        with record_function("step::forward+loss"):
            loss, _, _ = registration_loss(model, source, target, flow, None)
        with record_function("step::backward+optimiser"):
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()

    for _ in range(3):
        step()
    wall = []
    for _ in range(a.steps):
        t = time.perf_counter()
        step()
        wall.append(time.perf_counter() - t)
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(a.steps):
            step()
    events = prof.key_averages()
    per_step = {e.key: e.cpu_time_total / 1e6 / a.steps for e in events}
    self_per_step = {e.key: e.self_cpu_time_total / 1e6 / a.steps for e in events}
    total = per_step.get("step::forward+loss", 0) + per_step.get("step::backward+optimiser", 0)
    layers = {k.split("::", 1)[1]: v for k, v in per_step.items() if k.startswith("layer::")}
    ops = sorted(((k, v) for k, v in self_per_step.items() if k.startswith("aten::")), key=lambda kv: -kv[1])[
        : a.top
    ]
    wall.sort()
    out = {
        "preset": a.preset,
        "model": "meta" if a.meta else "f3d",
        "threads": a.threads,
        "batch": B,
        "points": N,
        "step_s_median_unprofiled": wall[len(wall) // 2],
        "step_s_profiled": total,
        "forward_loss_s": per_step.get("step::forward+loss", 0),
        "backward_optimiser_s": per_step.get("step::backward+optimiser", 0),
        "forward_by_layer_s": layers,
        "top_ops_self_s": dict(ops),
    }
    print(
        f"{a.preset} preset, {out['model']}, batch {B} x {N} points, {a.threads} thread(s): "
        f"step {out['step_s_median_unprofiled']:.3f} s (median of {a.steps}, unprofiled); profiled "
        f"{total:.3f} s = forward+loss {out['forward_loss_s']:.3f} + backward+Adam "
        f"{out['backward_optimiser_s']:.3f}"
    )
    print("\nforward by layer (both passes; s per step, share of the profiled step)")
    for k, v in sorted(layers.items(), key=lambda kv: -kv[1]):
        print(f"  {k:16s} {v:.3f}  {100 * v / total:5.1f} %")
    print("\nby operation, self time (forward and backward; s per step, share)")
    for k, v in ops:
        print(f"  {k:40s} {v:.3f}  {100 * v / total:5.1f} %")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
