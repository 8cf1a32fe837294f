"""Timing of training and inference steps, and the FLOPs of their matrix multiplies."""

from __future__ import annotations

import torch

from ..core.config import Config
from ..engine.train import make_optimizer
from .timing import _summary, _timed
from .workload import _autocast, _train_step, build_model, synthetic_pair


def count_flops(fn) -> int:
    """FLOPs of the matrix multiplies ``fn()`` runs (forward and backward), counted by torch."""
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        fn()
    return int(counter.get_total_flops())


def time_train_steps(
    config: Config,
    variants: tuple[str, ...],
    device: torch.device,
    reps: int = 3,
    bf16: bool = False,
    compile_mlps: bool = False,
) -> dict:
    """Training step time of every variant, interleaved; the warm-up step counts the FLOPs.

    Returns {variant: {'median', 'min', 'all', 'flops'}}.
    """
    B, N = config.train.batch_size, config.train.num_points
    source, target, flow = synthetic_pair(B, N, device)
    runs = {}
    for v in variants:
        model = build_model(config, v, device).train()
        if compile_mlps:
            _compile_mlps(model)
        opt = make_optimizer(model, config.train.lr)
        step = lambda m=model, o=opt: _train_step(m, o, source, target, flow, bf16)  # noqa: E731
        runs[v] = {"step": step, "flops": count_flops(step), "times": []}  # also the warm-up
    for _ in range(reps):
        for v in variants:
            runs[v]["times"].append(_timed(runs[v]["step"], device))
    return {v: {**_summary(r["times"]), "flops": r["flops"]} for v, r in runs.items()}


def _compile_mlps(model) -> None:
    """torch.compile every shared MLP of the learner (the dense part; point ops stay eager)."""
    from ..core.layers import SharedMLP

    for module in model.learner.modules():
        if isinstance(module, SharedMLP):
            module.after_first_linear = torch.compile(module.after_first_linear)


def time_inference(model, source, target, reps: int = 5, bf16: bool = False) -> dict:
    """Latency of one forward pass (eval mode, no gradients); includes FLOPs of one pass."""
    device = source.device
    model.eval()

    def forward():
        with torch.no_grad(), _autocast(device, bf16):
            model(source, target)

    flops = count_flops(forward)  # also the warm-up
    return {**_summary([_timed(forward, device) for _ in range(reps)]), "flops": flops}
