"""The whole benchmark: every measurement of :mod:`metareg.bench` in order, into one JSON-able dict.

The dict's keys are those of the JSON file ``--json`` writes (``results/bench/*.json``); this
function is the one place that builds it.
"""

from __future__ import annotations

import dataclasses
import os

import torch

from ..core.config import preset
from ..engine.train import make_optimizer
from .kitti import KITTI_LEARNER, KITTI_POINTS, kitti_inference
from .machine import _rates, describe_device, machine_floor, matmul_rate, matmul_side
from .shares import step_shares
from .steps import count_flops, time_inference, time_train_steps
from .workload import _train_step, build_model, synthetic_pair


def run_benchmark(
    preset_name: str = "paper",
    device: str = "cpu",
    reps: int = 3,
    naive: bool = True,
    kitti: bool = True,
    throughput_preset: str | None = "cpu",
    bf16: bool = False,
    compile_mlps: bool = False,
    batch: int | None = None,
    kitti_nsample=None,
    log=print,
) -> dict:
    """Every measurement of the package docstring; returns the JSON-able result."""
    dev = torch.device(device)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError("--device cuda was asked for, but torch.cuda.is_available() is False.")
    if compile_mlps and not hasattr(torch, "compile"):
        raise ValueError("--compile needs torch.compile (torch >= 2.0).")
    config = preset(preset_name).validate()
    if batch:
        config = dataclasses.replace(config, train=dataclasses.replace(config.train, batch_size=batch))
    variants = ("f3d", "meta", "naive") if naive else ("f3d", "meta")
    B, N = config.train.batch_size, config.train.num_points
    result: dict = {
        "device": describe_device(dev),
        "preset": preset_name,
        "batch": B,
        "points": N,
        "reps": reps,
        "bf16": bf16,
        "compile": compile_mlps,
        "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
    }
    log(f"[bench] {result['device']}")
    log("[bench] machine floor (matmul, memory bandwidth)")
    floor_reps = max(3, 3 * reps)
    result.update(machine_floor(dev, reps=floor_reps))
    if bf16:
        # Under bf16 autocast the matmuls run in bfloat16: their floor is the bfloat16 rate
        # (on a CPU with AMX about 6x the float32 one).
        result["matmul_size_bf16"] = matmul_side(dev, torch.bfloat16)
        result["matmul_samples_bf16"] = matmul_rate(
            dev, torch.bfloat16, floor_reps, result["matmul_size_bf16"]
        )

    log(f"[bench] training steps at '{preset_name}' ({N} points, batch {B}): {', '.join(variants)}")
    train = time_train_steps(config, variants, dev, reps=reps, bf16=bf16, compile_mlps=compile_mlps)
    # Matmul samples before and after the training steps. On a shared machine single samples
    # vary 4x (68-313 GFLOP/s seen within a minute on 2 vCPUs), so the floor is the best rate
    # seen, what the hardware does when nothing interferes; the median is reported next to it.
    log("[bench] machine floor again (matmul)")
    result["matmul_samples"] += matmul_rate(dev, torch.float32, floor_reps, result["matmul_size"])
    result["matmul_gflops"], result["matmul_gflops_best"] = _rates(result["matmul_samples"])
    if bf16:
        result["matmul_samples_bf16"] += matmul_rate(
            dev, torch.bfloat16, floor_reps, result["matmul_size_bf16"]
        )
        bf16_rates = _rates(result["matmul_samples_bf16"])
        result["matmul_gflops_bf16"], result["matmul_gflops_bf16_best"] = bf16_rates
    best, median = (
        (result["matmul_gflops_bf16_best"], result["matmul_gflops_bf16"])
        if bf16
        else (result["matmul_gflops_best"], result["matmul_gflops"])
    )
    result["train_step_s"] = {v: train[v]["median"] for v in variants}
    result["train_step_min_s"] = {v: train[v]["min"] for v in variants}
    result["train_step_all_s"] = {v: train[v]["all"] for v in variants}
    result["train_flops"] = {v: train[v]["flops"] for v in variants}
    result["train_floor_s"] = {v: train[v]["flops"] / (best * 1e9) for v in variants}
    result["train_floor_ratio"] = {v: train[v]["median"] / result["train_floor_s"][v] for v in variants}
    result["train_floor_ratio_at_median_rate"] = {
        v: train[v]["median"] / (train[v]["flops"] / (median * 1e9)) for v in variants
    }
    result["meta_over_f3d"] = train["meta"]["median"] / train["f3d"]["median"]
    if naive:
        result["naive_over_f3d"] = train["naive"]["median"] / train["f3d"]["median"]

    log("[bench] time shares of point ops in a training step")
    result["step_shares"] = {"f3d": step_shares(config, "f3d", dev)}
    if naive:
        result["step_shares"]["naive"] = step_shares(config, "naive", dev)

    log(f"[bench] inference latency per pair at {N} points (batch 1)")
    source, target, _ = synthetic_pair(1, N, dev, seed=2)
    infer = {}
    for v in variants:
        infer[v] = time_inference(build_model(config, v, dev), source, target, reps=2 * reps + 1, bf16=bf16)
    result[f"infer_{N}_by_model_s"] = {v: infer[v]["median"] for v in variants}
    result["infer_flops"] = {v: infer[v]["flops"] for v in variants}
    result["infer_2048_s"] = infer["meta"]["median"] if N == 2048 else None

    if kitti:
        log(f"[bench] KITTI-scale inference ({KITTI_POINTS} points, batch 1), meta model, fresh process")
        k = kitti_inference(preset_name, "meta", dev, reps=reps, bf16=bf16, nsample=kitti_nsample)
        result["kitti_geometry"] = {
            "npoint": list(KITTI_LEARNER["npoint"]),
            "nsample": list(kitti_nsample or KITTI_LEARNER["nsample"]),
            "fe_nsample": config.learner.fe_nsample,
            "up_nsample": config.learner.up_nsample,
        }
        result["infer_16384_s"] = k["latency"]["median"]
        result["infer_16384_flops"] = k["latency"]["flops"]
        result["infer_16384_peak_mb"] = k.get("peak_cuda_mb", k["peak_rss_mb"])
        result["infer_16384_rss_before_mb"] = k["rss_before_mb"]
    else:
        result["infer_16384_s"] = result["infer_16384_peak_mb"] = None

    # FLOPs of the bench preset and of every smaller one (counting a larger one means running it).
    result["preset_flops"] = {}
    sizes = ("tiny", "cpu", "paper")
    smaller = sizes[: sizes.index(preset_name) + 1] if preset_name in sizes else (preset_name,)
    for name in reversed(smaller):
        if name == preset_name:
            result["preset_flops"][name] = {"train": train["f3d"]["flops"], "infer": infer["f3d"]["flops"]}
            continue
        c = preset(name)
        m = build_model(c, "f3d", dev).train()
        s, t, f = synthetic_pair(c.train.batch_size, c.train.num_points, dev)
        opt = make_optimizer(m, 1e-3)
        tr = count_flops(lambda m=m, o=opt, s=s, t=t, f=f: _train_step(m, o, s, t, f))
        s1, t1, _ = synthetic_pair(1, c.train.num_points, dev)
        m.eval()
        with torch.no_grad():
            inf = count_flops(lambda m=m, s1=s1, t1=t1: m(s1, t1))
        result["preset_flops"][name] = {"train": tr, "infer": inf}

    if throughput_preset:
        c = preset(throughput_preset)
        log(f"[bench] training throughput at '{throughput_preset}' (batch {c.train.batch_size})")
        tp = time_train_steps(c, ("f3d", "meta"), dev, reps=max(reps, 5), bf16=bf16)
        result["throughput"] = {
            "preset": throughput_preset,
            "batch": c.train.batch_size,
            "pairs_per_s": {v: c.train.batch_size / tp[v]["median"] for v in tp},
            "step_s": {v: tp[v]["median"] for v in tp},
            "flops": {v: tp[v]["flops"] for v in tp},
        }
        if throughput_preset == "cpu":
            # The preset that trains on CPUs (quick, long, the tool model), against the same floor
            # as the main steps: its FLOPs at the best matmul rate of this run.
            result["cpu_train_floor_ratio"] = {
                v: tp[v]["median"] / (tp[v]["flops"] / (best * 1e9)) for v in tp
            }
    return result
