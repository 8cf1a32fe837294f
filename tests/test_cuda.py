"""The same code on CUDA: point ops, the model and a mixed-precision training step against the CPU.

Skipped where no GPU is visible (CI has none); ``benchmarks/gpu_check.sh`` runs them on a GPU
machine before the GPU benchmark, with tests/test_ops.py (whose autocast test also runs on CUDA).
"""

import dataclasses

import pytest
import torch

from metareg.core import ops
from metareg.core.config import preset
from metareg.core.losses import registration_loss
from metareg.core.meta import MetaRegistration

pytestmark = pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device visible")

CUDA = torch.device("cuda")


@pytest.fixture(autouse=True)
def exact_float32_matmuls():
    # TF32 would round the distance matmuls to 10 mantissa bits; the library never asks for it.
    saved = torch.backends.cuda.matmul.allow_tf32
    torch.backends.cuda.matmul.allow_tf32 = False
    yield
    torch.backends.cuda.matmul.allow_tf32 = saved


def _cloud(B, N, seed, scale=2.0):
    g = torch.Generator().manual_seed(seed)
    return (torch.rand(B, N, 3, generator=g) * 2 - 1) * scale


def _mismatch(a: torch.Tensor, b: torch.Tensor) -> float:
    return (a.cpu() != b.cpu()).float().mean().item()


def test_point_ops_match_the_cpu():
    points = _cloud(2, 2048, seed=0)
    query = points[:, :512]
    gpu_points, gpu_query = points.to(CUDA), query.to(CUDA)
    # FPS is elementwise arithmetic: the same choices, step by step.
    fps = ops.farthest_point_sample
    assert torch.equal(fps(gpu_points, 256).cpu(), fps(points, 256))
    # Searches rest on a float32 matmul whose rounding may differ in the last bit between CPU and
    # GPU: a point within an ulp of a ball's surface, or a near tie, may flip.
    balls = ops.ball_query(gpu_query, gpu_points, 0.3, 16)
    assert _mismatch(balls, ops.ball_query(query, points, 0.3, 16)) < 1e-3
    assert _mismatch(ops.knn(gpu_query, gpu_points, 8), ops.knn(query, points, 8)) < 1e-3
    values = torch.randn(2, 2048, 5)
    torch.testing.assert_close(
        ops.three_interpolate(gpu_query, gpu_points, values.to(CUDA)).cpu(),
        ops.three_interpolate(query, points, values),
        atol=1e-4,
        rtol=1e-4,
    )


def test_model_gives_the_cpu_flow_on_cuda():
    torch.manual_seed(0)
    model = MetaRegistration(preset("tiny")).eval()
    source, target = _cloud(2, 256, seed=2), _cloud(2, 256, seed=3)
    with torch.no_grad():
        cpu_flow = model(source, target)["flow"]
        gpu_flow = model.to(CUDA)(source.to(CUDA), target.to(CUDA))["flow"].cpu()
    torch.testing.assert_close(gpu_flow, cpu_flow, atol=1e-3, rtol=1e-3)


@pytest.mark.parametrize("bf16", [False, True])
def test_training_step_on_cuda(bf16):
    cfg = preset("tiny")
    cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, batch_size=4))
    model = MetaRegistration(cfg).to(CUDA).train()
    source = _cloud(4, 256, seed=4).to(CUDA)
    target = source + 0.1
    before = [p.detach().clone() for p in model.parameters()]
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    with torch.autocast("cuda", dtype=torch.bfloat16, enabled=bf16):
        loss, terms, _ = registration_loss(model, source, target, target - source)
    assert torch.isfinite(loss)
    loss.backward()
    optimizer.step()
    assert all(p.dtype == torch.float32 for p in model.parameters())
    assert any(not torch.equal(a, p) for a, p in zip(before, model.parameters()))
