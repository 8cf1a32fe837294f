"""The machine at hand: what it is, and its floor (matmul throughput, memory bandwidth).

The floor of a step is its counted FLOPs at the best matmul rate measured here (see
:mod:`metareg.bench.benchmark`).
"""

from __future__ import annotations

import contextlib
import os
import platform
import statistics
from pathlib import Path

import torch

from .timing import _timed


def describe_device(device: torch.device) -> str:
    if device.type == "cuda":
        return f"{torch.cuda.get_device_name(device)}, torch {torch.__version__}"
    cpu = platform.processor() or platform.machine()
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    return (
        f"CPU {cpu}, {os.cpu_count()} logical cores, {torch.get_num_threads()} torch threads, "
        f"torch {torch.__version__}"
    )


def _matmul_size(device: torch.device) -> int:
    """Largest side of the square matmuls that measure the rate: large enough to reach the peak."""
    return 2048 if device.type == "cpu" else 8192


#: A measuring matmul stops growing once one takes this long: at that size the rate has settled.
SETTLED_SECONDS = 0.05


def matmul_side(device: torch.device, dtype: torch.dtype = torch.float32) -> int:
    """Side of the measuring matmuls: doubled from 256 up to :func:`_matmul_size` until one matmul
    takes :data:`SETTLED_SECONDS`. Why: where a dtype has no fast kernel (bfloat16 on a CPU
    without AVX-512-BF16 or AMX runs at about 1 GFLOP/s) one 2048-side matmul takes 17 s and a
    benchmark's 20 of them several minutes, while at 512 the rate is the same within 30 %."""
    n, largest = 256, _matmul_size(device)
    while n < largest:
        a = torch.randn(n, n, device=device, dtype=dtype)
        if _timed(lambda a=a: a @ a, device) >= SETTLED_SECONDS:
            break
        n *= 2
    return n


def matmul_rate(
    device: torch.device, dtype: torch.dtype = torch.float32, reps: int = 10, side: int | None = None
) -> list[float]:
    """Square-matmul throughput in GFLOP/s, one sample per repetition (side: default
    :func:`matmul_side`)."""
    n = side or matmul_side(device, dtype)
    a = torch.randn(n, n, device=device, dtype=dtype)
    b = torch.randn(n, n, device=device, dtype=dtype)
    for _ in range(2):
        a @ b
    return [2 * n**3 / _timed(lambda: a @ b, device) / 1e9 for _ in range(reps)]


def machine_floor(device: torch.device, reps: int = 10) -> dict:
    """Measured float32 matmul throughput samples (GFLOP/s) and memory bandwidth (GB/s, copy:
    read + write)."""
    src = torch.randn(32 * 2**20, device=device)  # 128 MiB, far beyond any cache
    dst = torch.empty_like(src)
    dst.copy_(src)
    cp = [_timed(lambda: dst.copy_(src), device) for _ in range(reps)]
    side = matmul_side(device, torch.float32)
    return {
        "matmul_samples": matmul_rate(device, torch.float32, reps, side),
        "membw_gbs": 2 * src.numel() * 4 / statistics.median(cp) / 1e9,
        "membw_gbs_best": 2 * src.numel() * 4 / min(cp) / 1e9,
        "matmul_size": side,
    }


def _rates(samples: list[float]) -> tuple[float, float]:
    return statistics.median(samples), max(samples)
