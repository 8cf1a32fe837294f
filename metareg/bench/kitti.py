"""KITTI-scale inference (16384 points, batch 1) and its peak memory, in a fresh child process."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import torch

from ..core.config import Config, preset
from .steps import time_inference
from .workload import build_model, synthetic_pair

#: KITTI-scale geometry (16384 points, batch 1): FlowNet3D's KITTI npoint with nsample
#: (32, 32, 16, 16); the flow-embedding and up-conv k stay at the paper's 64 and 8. FlowNet3D's
#: own KITTI evaluation used larger balls and k (FACTS.md §1); pass ``--kitti-nsample`` to try them.
KITTI_LEARNER = {"npoint": (8192, 2048, 512, 256), "nsample": (32, 32, 16, 16)}

KITTI_POINTS = 16384


def kitti_config(base: Config, nsample: tuple[int, ...] | None = None) -> Config:
    learner = dataclasses.replace(
        base.learner, npoint=KITTI_LEARNER["npoint"], nsample=tuple(nsample or KITTI_LEARNER["nsample"])
    )
    train = dataclasses.replace(base.train, num_points=KITTI_POINTS, batch_size=1)
    return dataclasses.replace(base, learner=learner, train=train).validate()


def _peak_rss_mb() -> float:
    """This process's peak resident memory (MiB). VmHWM, not getrusage's ru_maxrss: the latter
    survives fork + exec, so a child would report its parent's peak."""
    with contextlib.suppress(OSError):
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # Linux: KiB; macOS: bytes


def _kitti_child(spec: dict) -> dict:
    """In a fresh process: one KITTI-scale inference; its latency and the process's peak memory."""
    device = torch.device(spec["device"])
    config = kitti_config(preset(spec["preset"]), spec.get("nsample"))
    model = build_model(config, spec["variant"], device).eval()
    source, target, _ = synthetic_pair(1, KITTI_POINTS, device, seed=1)
    before = _peak_rss_mb()
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    result = time_inference(model, source, target, reps=spec["reps"], bf16=spec["bf16"])
    peak = _peak_rss_mb()
    out = {"latency": result, "peak_rss_mb": peak, "rss_before_mb": before}
    if device.type == "cuda":
        out["peak_cuda_mb"] = torch.cuda.max_memory_allocated(device) / 2**20
    return out


def kitti_inference(
    preset_name: str,
    variant: str,
    device: torch.device,
    reps: int = 3,
    bf16: bool = False,
    nsample=None,
) -> dict:
    """KITTI-scale inference (16384 points, batch 1) in a child process, so that its peak RSS is
    this one inference's (plus the model and the interpreter), not the benchmark's."""
    spec = {
        "preset": preset_name,
        "variant": variant,
        "device": str(device),
        "reps": reps,
        "bf16": bf16,
        "nsample": list(nsample) if nsample else None,
    }
    code = (
        "import json, sys; from metareg.bench.kitti import _kitti_child; "
        "print('RESULT' + json.dumps(_kitti_child(json.loads(sys.argv[1]))))"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code, json.dumps(spec)], capture_output=True, text=True, check=False
    )
    for line in proc.stdout.splitlines():
        if line.startswith("RESULT"):
            return json.loads(line[len("RESULT") :])
    raise RuntimeError(f"KITTI-scale child process failed:\n{proc.stderr[-2000:]}")
