"""Speed and memory benchmark (``python -m metareg bench``): measured, never asserted.

One run on the machine at hand measures, side by side:

- the machine's floor: float32 matrix-multiply throughput (GFLOP/s) and memory bandwidth (GB/s);
  with ``--bf16`` also the bfloat16 matmul rate, which is then the floor;
- the FLOPs of a training step and an inference step, counted with
  :class:`torch.utils.flop_counter.FlopCounterMode` (matrix multiplies; elementwise work is not
  counted), and the FLOP floor = counted FLOPs / the best measured matmul throughput (sampled
  before and after the training steps; the ratio at the median rate is reported too);
- training step time (forward, cycle-consistency pass, VAE terms, backward, Adam step) of the
  F3D baseline, the meta model and the naive implementation of ``benchmarks/naive.py`` (the
  same network and weights, with the ops a straightforward port would write);
- the time share of sampling (FPS), neighbour search (ball query, kNN, 3-NN) and grouping
  (gathers and their backward scatter) inside one training step, from ``torch.profiler``;
- inference latency per pair at the preset's size (batch 1), and at KITTI scale (16384 points,
  batch 1) with its peak memory, measured in a fresh child process.

Timings on a shared machine are noisy: every number is the median of the repetitions (the
minimum is reported next to it), and the models are timed interleaved, so that a load change
hits all of them alike and their ratios stay meaningful.

Synthetic input (timing does not depend on content beyond point density): the source is uniform
in a 4 m cube, the target the source rotated by 5 degrees, shifted by 0.1 m and jittered.
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib.util
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

import torch

from ..core import ops
from ..core.config import Config, preset
from ..core.losses import registration_loss
from ..core.meta import MetaRegistration
from ..engine.train import make_optimizer

__all__ = [
    "KITTI_LEARNER",
    "matmul_rate",
    "machine_floor",
    "build_model",
    "synthetic_pair",
    "count_flops",
    "time_train_steps",
    "step_shares",
    "time_inference",
    "kitti_inference",
    "run_benchmark",
    "format_report",
    "add_parser",
    "run",
]

#: KITTI-scale geometry (16384 points, batch 1): FlowNet3D's KITTI npoint with nsample
#: (32, 32, 16, 16); the flow-embedding and up-conv k stay at the paper's 64 and 8. FlowNet3D's
#: own KITTI evaluation used larger balls and k (FACTS.md §1); pass ``--kitti-nsample`` to try them.
KITTI_LEARNER = {"npoint": (8192, 2048, 512, 256), "nsample": (32, 32, 16, 16)}
KITTI_POINTS = 16384

VARIANTS = ("f3d", "meta", "naive")


# ---------------------------------------------------------------- helpers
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


# ---------------------------------------------------------------- the machine's floor
def _matmul_size(device: torch.device) -> int:
    """Side of the square matmuls that measure the rate: large enough to reach the peak."""
    return 2048 if device.type == "cpu" else 8192


def matmul_rate(device: torch.device, dtype: torch.dtype = torch.float32, reps: int = 10) -> list[float]:
    """Square-matmul throughput in GFLOP/s, one sample per repetition."""
    n = _matmul_size(device)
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
    return {
        "matmul_samples": matmul_rate(device, torch.float32, reps),
        "membw_gbs": 2 * src.numel() * 4 / statistics.median(cp) / 1e9,
        "membw_gbs_best": 2 * src.numel() * 4 / min(cp) / 1e9,
        "matmul_size": _matmul_size(device),
    }


def _rates(samples: list[float]) -> tuple[float, float]:
    return statistics.median(samples), max(samples)


# ---------------------------------------------------------------- models and data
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


def count_flops(fn) -> int:
    """FLOPs of the matrix multiplies ``fn()`` runs (forward and backward), counted by torch."""
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        fn()
    return int(counter.get_total_flops())


# ---------------------------------------------------------------- measurements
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


def time_inference(model, source, target, reps: int = 5, bf16: bool = False) -> dict:
    """Latency of one forward pass (eval mode, no gradients); includes FLOPs of one pass."""
    device = source.device
    model.eval()

    def forward():
        with torch.no_grad(), _autocast(device, bf16):
            model(source, target)

    flops = count_flops(forward)  # also the warm-up
    return {**_summary([_timed(forward, device) for _ in range(reps)]), "flops": flops}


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
        "import json, sys; from metareg.bench.benchmark import _kitti_child; "
        "print('RESULT' + json.dumps(_kitti_child(json.loads(sys.argv[1]))))"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code, json.dumps(spec)], capture_output=True, text=True, check=False
    )
    for line in proc.stdout.splitlines():
        if line.startswith("RESULT"):
            return json.loads(line[len("RESULT") :])
    raise RuntimeError(f"KITTI-scale child process failed:\n{proc.stderr[-2000:]}")


# ---------------------------------------------------------------- the whole benchmark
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
    """Every measurement of the module docstring; returns the JSON-able result."""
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
        result["matmul_samples_bf16"] = matmul_rate(dev, torch.bfloat16, floor_reps)

    log(f"[bench] training steps at '{preset_name}' ({N} points, batch {B}): {', '.join(variants)}")
    train = time_train_steps(config, variants, dev, reps=reps, bf16=bf16, compile_mlps=compile_mlps)
    # Matmul samples before and after the training steps. On a shared machine single samples
    # vary 4x (68-313 GFLOP/s seen within a minute on 2 vCPUs), so the floor is the best rate
    # seen, what the hardware does when nothing interferes; the median is reported next to it.
    log("[bench] machine floor again (matmul)")
    result["matmul_samples"] += matmul_rate(dev, torch.float32, floor_reps)
    result["matmul_gflops"], result["matmul_gflops_best"] = _rates(result["matmul_samples"])
    if bf16:
        result["matmul_samples_bf16"] += matmul_rate(dev, torch.bfloat16, floor_reps)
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
        }
    return result


def format_report(r: dict) -> str:
    """A plain-text table of the main numbers."""
    lines = [
        f"device: {r['device']}",
        f"preset {r['preset']}: {r['points']} points, batch {r['batch']}, {r['reps']} reps "
        f"(median, min); load average at start {r.get('load_average')}",
        f"matmul fp32: best {r['matmul_gflops_best']:.0f} GFLOP/s (median {r['matmul_gflops']:.0f} "
        f"of {len(r['matmul_samples'])} samples); "
        f"memory copy: {r['membw_gbs']:.1f} GB/s (best {r['membw_gbs_best']:.1f})",
    ]
    if r.get("bf16"):
        lines.append(
            f"matmul bf16: best {r['matmul_gflops_bf16_best']:.0f} GFLOP/s (median "
            f"{r['matmul_gflops_bf16']:.0f}), the floor of this bf16-autocast run"
        )
    lines += [
        "",
        f"{'training step':<14}{'median s':>10}{'min s':>9}{'GFLOP':>9}{'floor s':>9}{'x floor':>9}"
        f"{'x at median':>13}",
    ]
    for v, t in r["train_step_s"].items():
        lines.append(
            f"{v:<14}{t:>10.2f}{r['train_step_min_s'][v]:>9.2f}{r['train_flops'][v] / 1e9:>9.1f}"
            f"{r['train_floor_s'][v]:>9.2f}{r['train_floor_ratio'][v]:>9.2f}"
            f"{r['train_floor_ratio_at_median_rate'][v]:>13.2f}"
        )
    lines.append(f"meta / f3d: {r['meta_over_f3d']:.2f}")
    if "naive_over_f3d" in r:
        lines.append(f"naive / f3d: {r['naive_over_f3d']:.2f}")
    lines.append("")
    lines.append(f"{'step shares':<14}{'sampling':>10}{'search':>9}{'grouping':>10}{'profiled s':>12}")
    for v, s in r["step_shares"].items():
        lines.append(
            f"{v:<14}{s['sampling']:>10.1%}{s['neighbour_search']:>9.1%}{s['grouping']:>10.1%}"
            f"{s['step_s_profiled']:>12.2f}"
        )
    lines.append("")
    key = f"infer_{r['points']}_by_model_s"
    lines.append(
        f"inference at {r['points']} points, batch 1: "
        + ", ".join(f"{v} {t * 1000:.0f} ms" for v, t in r[key].items())
    )
    if r.get("infer_16384_s") is not None:
        lines.append(
            f"inference at 16384 points (KITTI geometry {r['kitti_geometry']}), meta: "
            f"{r['infer_16384_s']:.2f} s, peak memory {r['infer_16384_peak_mb']:.0f} MB "
            f"(before the forward {r['infer_16384_rss_before_mb']:.0f} MB), "
            f"{r['infer_16384_flops'] / 1e9:.1f} GFLOP"
        )
    lines.append(
        "FLOPs per step (train / infer, GFLOP): "
        + ", ".join(
            f"{p} {f['train'] / 1e9:.2f} / {f['infer'] / 1e9:.2f}" for p, f in r["preset_flops"].items()
        )
    )
    if "throughput" in r:
        tp = r["throughput"]
        lines.append(
            f"training throughput at '{tp['preset']}' (batch {tp['batch']}): "
            + ", ".join(f"{v} {x:.1f} pairs/s" for v, x in tp["pairs_per_s"].items())
        )
    return "\n".join(lines)


# ---------------------------------------------------------------- command line
def add_parser(subparsers) -> None:
    """Register the ``bench`` subcommand on an argparse subparsers object."""
    p = subparsers.add_parser(
        "bench",
        help="measure training and inference speed, FLOP floors and peak memory on this machine",
    )
    p.add_argument("--preset", default="paper", help="paper, cpu or tiny (default: paper)")
    p.add_argument("--batch", type=int, default=None, help="pairs per training batch (default: the preset's)")
    p.add_argument("--device", default="cpu", help="cpu or cuda (default: cpu)")
    p.add_argument("--reps", type=int, default=3, help="timed repetitions per measurement (default 3)")
    p.add_argument("--quick", action="store_true", help="1 repetition, no naive baseline, no throughput")
    p.add_argument("--no-naive", action="store_true", help="skip the naive baseline")
    p.add_argument("--no-kitti", action="store_true", help="skip the 16384-point inference")
    p.add_argument(
        "--kitti-nsample",
        type=int,
        nargs=4,
        default=None,
        help="nsample of the four set convs at KITTI scale",
    )
    p.add_argument(
        "--throughput-preset",
        default="cpu",
        help="preset whose training throughput (pairs/s) is reported; 'none' to skip (default: cpu)",
    )
    p.add_argument("--bf16", action="store_true", help="bfloat16 autocast for forward and loss")
    p.add_argument("--compile", action="store_true", help="torch.compile the shared MLPs")
    p.add_argument("--threads", type=int, default=None, help="torch intra-op threads (default: torch's)")
    p.add_argument("--json", metavar="PATH", help="write every number to PATH as JSON")
    p.set_defaults(func=run)


def run(args) -> int:
    """Run the benchmark for parsed ``args``; prints the table (and the JSON path)."""
    if args.threads:
        torch.set_num_threads(args.threads)
    quick = getattr(args, "quick", False)
    throughput = None if quick or args.throughput_preset in (None, "none") else args.throughput_preset
    result = run_benchmark(
        preset_name=args.preset,
        device=args.device,
        reps=1 if quick else args.reps,
        naive=not (quick or args.no_naive),
        kitti=not args.no_kitti,
        throughput_preset=throughput,
        bf16=args.bf16,
        compile_mlps=args.compile,
        batch=args.batch,
        kitti_nsample=args.kitti_nsample,
        log=lambda msg: print(msg, file=sys.stderr, flush=True),
    )
    print(format_report(result))
    print(json.dumps(result, indent=2))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2))
        print(f"wrote {args.json}", file=sys.stderr)
    return 0
