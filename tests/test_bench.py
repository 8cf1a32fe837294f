"""Smoke tests of the benchmark (``python -m metareg bench``) at the tiny preset: it runs, its JSON
has every documented key, and the naive baseline is the same network. No timing is asserted."""

import argparse
import copy
import dataclasses
import json
import platform

import pytest
import torch

from metareg import bench
from metareg.bench.workload import _load_naive
from metareg.core.config import preset
from metareg.core.meta import MetaRegistration


@pytest.fixture(autouse=True)
def one_thread():
    # No timing is asserted, and on a loaded machine every multi-threaded op can stall on a
    # descheduled thread: one thread keeps these tests fast whatever else runs.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _parse(argv):
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers(dest="command")
    bench.add_parser(sub)
    return parser.parse_args(argv)


@pytest.mark.slow  # times training steps
def test_bench_runs_at_tiny_and_writes_the_documented_json(tmp_path, capsys):
    path = tmp_path / "bench.json"
    args = _parse(
        [
            "bench",
            "--preset",
            "tiny",
            "--reps",
            "1",
            "--no-kitti",
            "--throughput-preset",
            "none",
            "--json",
            str(path),
        ]
    )
    assert args.func(args) == 0
    result = json.loads(path.read_text())
    for key in (
        "matmul_gflops",
        "membw_gbs",
        "infer_2048_s",
        "infer_16384_s",
        "infer_16384_peak_mb",
        "device",
    ):
        assert key in result
    for key in ("train_step_s", "train_flops", "train_floor_ratio"):
        assert set(result[key]) == {"f3d", "meta", "naive"}
    assert all(result["train_flops"][v] > 0 for v in ("f3d", "meta", "naive"))
    # The naive port does the per-neighbour first layers on concatenated inputs: more FLOPs.
    assert result["train_flops"]["naive"] > result["train_flops"]["f3d"]
    shares = result["step_shares"]["f3d"]
    assert set(shares) >= {"sampling", "neighbour_search", "grouping"}
    assert all(0 <= shares[k] <= 1 for k in ("sampling", "neighbour_search", "grouping"))
    assert "training step" in capsys.readouterr().out


@pytest.mark.slow  # times training steps
def test_bf16_run_takes_the_bfloat16_matmul_rate_as_its_floor(tmp_path):
    path = tmp_path / "bench.json"
    args = _parse(["bench", "--preset", "tiny", "--quick", "--bf16", "--no-kitti", "--json", str(path)])
    assert args.func(args) == 0
    r = json.loads(path.read_text())
    assert r["bf16"] and r["matmul_gflops_bf16"] > 0
    assert r["matmul_gflops_bf16_best"] == max(r["matmul_samples_bf16"])
    floor = r["train_flops"]["f3d"] / (r["matmul_gflops_bf16_best"] * 1e9)
    assert r["train_floor_s"]["f3d"] == pytest.approx(floor)


def test_kitti_config_is_valid_at_16384_points():
    config = bench.kitti_config(preset("paper"))
    assert config.train.num_points == 16384 and config.learner.npoint == (8192, 2048, 512, 256)


def _fast_and_naive(scale: float):
    """The tiny F3D and its naive port with the same weights, in float64 so that comparisons are
    about the computation, not float32 rounding (training-mode batch norm amplifies rounding
    differences between the two orders of summation); and a pair of clouds scaled by ``scale``."""
    cfg = preset("tiny")
    cfg = dataclasses.replace(cfg, meta=dataclasses.replace(cfg.meta, enabled=False))
    torch.manual_seed(0)
    fast = MetaRegistration(cfg).double().train()
    naive = _load_naive().make_naive(copy.deepcopy(fast))
    s, t, _ = bench.synthetic_pair(2, 128, torch.device("cpu"))
    return fast, naive, scale * s.double(), scale * t.double()


def test_naive_baseline_is_the_same_network():
    fast, naive, s, t = _fast_and_naive(scale=1.0)
    torch.testing.assert_close(fast(s, t)["flow"], naive(s, t)["flow"], rtol=1e-9, atol=1e-9)
    assert fast.state_dict().keys() == naive.state_dict().keys()


def test_naive_baseline_has_the_same_gradients_with_padded_balls():
    # The fast layers max-pool with `max` (gradient to one maximal neighbour), the naive port with
    # `amax` (gradient split among ties). Ties are the repeated neighbours of a padded ball query,
    # copies of one point, so every parameter must get the same gradient. The cloud is spread
    # over 40 m so that most of the tiny preset's balls (radius 3) are padded.
    fast, naive, s, t = _fast_and_naive(scale=10.0)
    from metareg.core import ops

    c = fast.config.learner
    idx = ops.ball_query(s[:, :64], s, c.radius[0], c.nsample[0])
    assert (idx[..., 1:] == idx[..., :1]).any(), "no padded ball: the test would not test ties"
    grads = []
    for model in (fast, naive):
        model.zero_grad()
        model(s, t)["flow"].square().sum().backward()
        grads.append({n: p.grad.clone() for n, p in model.named_parameters() if p.grad is not None})
    assert grads[0].keys() == grads[1].keys() and grads[0]
    for name, g in grads[0].items():
        torch.testing.assert_close(g, grads[1][name], rtol=1e-7, atol=1e-9, msg=name)


#: Frees a written 64 MB block and prints how many bytes of resident memory that gave back to the
#: system, in a process of its own so that no earlier test's heap enters it. With argv[1] ==
#: "keep" it calls keep_freed_memory first.
_RETURNED = """
import os, sys, torch
from metareg.engine.train import keep_freed_memory

if sys.argv[1] == "keep":
    assert keep_freed_memory()

def resident():
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")

for _ in range(2):
    torch.ones(16 * 2**20)  # first touches: the heap grows to hold it
block = torch.ones(16 * 2**20)  # 64 MB, written
held = resident()
del block
print(held - resident())
"""


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="glibc's malloc only")
def test_keep_freed_memory_keeps_freed_large_blocks_resident():
    # glibc unmaps a freed block above 32 MB, so the next step faults all its pages in again;
    # with the setting the freed block stays resident for reuse. (Counting the page faults of
    # reuses instead is not deterministic: depending on where small allocations land, the heap
    # may grow by a fresh block on the first few reuses before the free ones coalesce.)
    import subprocess
    import sys

    def returned(mode):
        command = [sys.executable, "-c", _RETURNED, mode]
        return int(subprocess.run(command, check=True, capture_output=True, text=True, timeout=120).stdout)

    block = 64 * 2**20
    assert returned("default") > block // 2, "glibc kept the block anyway: the test tests nothing"
    assert returned("keep") < block // 8


@pytest.mark.slow  # times training steps
def test_cpu_preset_floor_ratio_is_its_step_over_its_flops_at_the_best_rate():
    r = bench.run_benchmark(
        "tiny", reps=1, naive=False, kitti=False, throughput_preset="cpu", log=lambda *_: None
    )
    assert set(r["cpu_train_floor_ratio"]) == {"f3d", "meta"}
    floor = r["throughput"]["flops"]["f3d"] / (r["matmul_gflops_best"] * 1e9)
    assert r["cpu_train_floor_ratio"]["f3d"] == pytest.approx(r["throughput"]["step_s"]["f3d"] / floor)
    assert "cpu_train_floor_ratio" not in bench.run_benchmark(
        "tiny", reps=1, naive=False, kitti=False, throughput_preset="tiny", log=lambda *_: None
    )


def test_matmul_side_stops_growing_where_a_matmul_is_slow(monkeypatch):
    from metareg.bench import machine

    cpu = torch.device("cpu")
    seconds = {256: 0.001, 512: 0.2, 1024: 1.6, 2048: 13.0}  # a dtype without fast kernels
    monkeypatch.setattr(machine, "_timed", lambda fn, device: seconds[fn.__defaults__[0].shape[0]])
    assert machine.matmul_side(cpu) == 512
    monkeypatch.setattr(machine, "_timed", lambda fn, device: 0.0)  # fast: up to the largest side
    assert machine.matmul_side(cpu) == 2048
