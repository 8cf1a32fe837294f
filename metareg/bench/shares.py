"""Where a training step's time goes: sampling, neighbour search and grouping, by ``torch.profiler``."""

from __future__ import annotations

import contextlib

import torch

from ..core import ops
from ..core.config import Config
from ..engine.train import make_optimizer
from .timing import _timed
from .workload import _load_naive, _train_step, build_model, synthetic_pair

#: The ops whose share of a step is reported, by category (naive names in benchmarks/naive.py).
_CATEGORIES = {
    "sampling": ("farthest_point_sample",),
    "neighbour_search": ("ball_query", "knn"),
    "grouping": ("group",),
}

#: Backward nodes of the gathers (index_select in metareg.core.ops, gather in the naive port).
_GROUP_BACKWARD = ("IndexSelectBackward0", "GatherBackward0")


@contextlib.contextmanager
def _labelled_ops(module):
    """Wrap the point ops of ``module`` in profiler labels 'bench::<category>'."""
    saved = {}
    for category, names in _CATEGORIES.items():
        for name in names:
            fn = getattr(module, name)
            saved[name] = fn

            def labelled(*args, _fn=fn, _label=f"bench::{category}", **kwargs):
                with torch.profiler.record_function(_label):
                    return _fn(*args, **kwargs)

            setattr(module, name, labelled)
    try:
        yield
    finally:
        for name, fn in saved.items():
            setattr(module, name, fn)


def step_shares(config: Config, variant: str, device: torch.device) -> dict:
    """Fractions of one (profiled) training step spent in sampling, neighbour search and grouping.

    Point ops are labelled and timed by ``torch.profiler`` (inclusive CPU time; on CUDA the same
    host-side view, so prefer the CPU numbers). Grouping adds the backward of the gathers. Nested
    calls cannot double count: no labelled op calls another labelled one (3-NN calls kNN, but
    3-NN itself is not labelled).
    """
    from torch.profiler import ProfilerActivity, profile

    model = build_model(config, variant, device).train()
    opt = make_optimizer(model, config.train.lr)
    source, target, flow = synthetic_pair(config.train.batch_size, config.train.num_points, device)
    _train_step(model, opt, source, target, flow)  # warm-up
    target_module = _load_naive() if variant == "naive" else ops
    with _labelled_ops(target_module), profile(activities=[ProfilerActivity.CPU]) as prof:
        total = _timed(lambda: _train_step(model, opt, source, target, flow), device)
    seconds = dict.fromkeys(_CATEGORIES, 0.0)
    for event in prof.events():
        if event.name.startswith("bench::"):
            seconds[event.name[len("bench::") :]] += event.cpu_time_total / 1e6
        elif event.name.startswith("autograd::engine") and event.name.endswith(_GROUP_BACKWARD):
            seconds["grouping"] += event.cpu_time_total / 1e6
    shares = {k: v / total for k, v in seconds.items()}
    shares["step_s_profiled"] = total
    return shares
