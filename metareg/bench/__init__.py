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

Files, one measurement each: ``machine`` (the device and its floor), ``workload`` (the model
variants, the synthetic pair, one training step), ``timing`` (the clock), ``steps`` (step times
and FLOPs), ``shares`` (the profiler's shares of a step), ``kitti`` (the KITTI-scale child
process); ``benchmark`` runs them all into the result dict (the JSON's keys), ``report`` prints
it as a table and ``cli`` is the ``bench`` command.
"""

from .benchmark import run_benchmark
from .cli import add_parser, run
from .kitti import KITTI_LEARNER, KITTI_POINTS, kitti_config, kitti_inference
from .machine import describe_device, machine_floor, matmul_rate
from .report import format_report
from .shares import step_shares
from .steps import count_flops, time_inference, time_train_steps
from .workload import VARIANTS, build_model, synthetic_pair

__all__ = [
    "KITTI_LEARNER",
    "KITTI_POINTS",
    "VARIANTS",
    "add_parser",
    "build_model",
    "count_flops",
    "describe_device",
    "format_report",
    "kitti_config",
    "kitti_inference",
    "machine_floor",
    "matmul_rate",
    "run",
    "run_benchmark",
    "step_shares",
    "synthetic_pair",
    "time_inference",
    "time_train_steps",
]
