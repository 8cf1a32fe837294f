"""What is timed: the three model variants, the synthetic pair they run on, and one training step.

Synthetic input (timing does not depend on content beyond point density): the source is uniform
in a 4 m cube, the target the source rotated by 5 degrees, shifted by 0.1 m and jittered.
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib.util
import math
import sys
from pathlib import Path

import torch

from ..core.config import Config
from ..core.losses import registration_loss
from ..core.meta import MetaRegistration

VARIANTS = ("f3d", "meta", "naive")


def _load_naive():
    """benchmarks/naive.py from the repository (not part of the installed package), loaded once:
    its layers look its ops up in that one module, which is where the profiler labels go."""
    if "metareg_naive_baseline" in sys.modules:
        return sys.modules["metareg_naive_baseline"]
    path = Path(__file__).resolve().parents[2] / "benchmarks" / "naive.py"
    if not path.is_file():
        raise FileNotFoundError(f"The naive baseline {path} is missing (it lives in the repository only).")
    spec = importlib.util.spec_from_file_location("metareg_naive_baseline", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    sys.modules["metareg_naive_baseline"] = module
    return module


def build_model(config: Config, variant: str, device: torch.device, seed: int = 0) -> MetaRegistration:
    """'f3d' (no meta-learner), 'meta' (the paper's model) or 'naive' (F3D, naive ops and layers)."""
    if variant not in VARIANTS:
        raise ValueError(f"variant must be one of {', '.join(VARIANTS)}, got '{variant}'.")
    meta = dataclasses.replace(config.meta, enabled=variant == "meta")
    torch.manual_seed(seed)
    model = MetaRegistration(dataclasses.replace(config, meta=meta))
    if variant == "naive":
        _load_naive().make_naive(model)
    return model.to(device)


def synthetic_pair(batch: int, points: int, device: torch.device, seed: int = 0):
    """source, target, flow (B, N, 3): a 4 m cube of points, rotated 5 degrees, shifted, jittered."""
    g = torch.Generator().manual_seed(seed)
    source = torch.rand(batch, points, 3, generator=g) * 4 - 2
    a = math.radians(5.0)
    rot = torch.tensor([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0.0, 0.0, 1.0]])
    target = source @ rot.T + 0.1 + 0.01 * torch.randn(batch, points, 3, generator=g)
    return source.to(device), target.to(device), (target - source).to(device)


def _autocast(device: torch.device, bf16: bool):
    if not bf16:
        return contextlib.nullcontext()
    return torch.autocast(device_type=device.type, dtype=torch.bfloat16)


def _train_step(model, optimizer, source, target, flow, bf16: bool = False) -> None:
    """One optimisation step: the full loss (forward, cycle pass, VAE terms), backward, Adam."""
    with _autocast(source.device, bf16):
        loss, _, _ = registration_loss(model, source, target, flow)
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    optimizer.step()
