"""Wall-clock timing that waits for the device, and the median / minimum of repeated timings."""

from __future__ import annotations

import statistics
import time

import torch


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _timed(fn, device: torch.device) -> float:
    _sync(device)
    t0 = time.perf_counter()
    fn()
    _sync(device)
    return time.perf_counter() - t0


def _summary(times: list[float]) -> dict:
    return {"median": statistics.median(times), "min": min(times), "all": times}
