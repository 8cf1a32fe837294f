"""Losses of the paper (Sec. 3.4): flow + cycle consistency, VAE reconstruction + KL, and the
unsupervised alignment Chamfer loss.

Every function returns per-sample values of shape (B,) unless it says otherwise, so that callers
choose how to reduce them; :func:`registration_loss` reduces by the batch mean.
"""

from __future__ import annotations

import contextlib

import torch
from torch import nn

from . import ops
from .config import LossConfig
from .layers import reuse_neighbourhoods

__all__ = ["chamfer_distance", "flow_loss", "kl_divergence", "registration_loss"]


def _masked_mean(values: torch.Tensor, weights: torch.Tensor | None) -> torch.Tensor:
    """(B, N) values, (B, N) weights or None -> (B,) weighted means (0 where all weights are 0)."""
    if weights is None:
        return values.mean(-1)
    w = weights.to(values.dtype)
    return (values * w).sum(-1) / w.sum(-1).clamp_min(1.0)


def chamfer_distance(
    a: torch.Tensor,
    b: torch.Tensor,
    mask_a: torch.Tensor | None = None,
    mask_b: torch.Tensor | None = None,
    reduction: str = "mean",
    chunk_bytes: int | None = None,
) -> torch.Tensor:
    """Symmetric Chamfer distance with squared Euclidean nearest-neighbour distances.

        CD(a, b) = red_{x in a} min_{y in b} |x - y|^2 + red_{y in b} min_{x in a} |x - y|^2

    where red is the mean (default) or the sum (the paper's formula) over points. Differentiable
    in both clouds; memory-bounded through :func:`metareg.core.ops.nearest_neighbor`.

    Args:
        a: (B, N, 3); b: (B, M, 3).
        mask_a, mask_b: optional (B, N) / (B, M) bool: points left out as queries (they are
            still candidates as nearest neighbours).
        reduction: 'mean' or 'sum' over points.
    Returns:
        (B,) per-sample distances.
    """
    if reduction not in ("mean", "sum"):
        raise ValueError(f"reduction must be 'mean' or 'sum', got '{reduction}'.")
    d_ab, _ = ops.nearest_neighbor(a, b, chunk_bytes)  # (B, N)
    d_ba, _ = ops.nearest_neighbor(b, a, chunk_bytes)  # (B, M)
    if reduction == "sum":
        fa = d_ab if mask_a is None else d_ab * mask_a
        fb = d_ba if mask_b is None else d_ba * mask_b
        return fa.sum(-1) + fb.sum(-1)
    return _masked_mean(d_ab, mask_a) + _masked_mean(d_ba, mask_b)


def flow_loss(
    flow: torch.Tensor,
    flow_gt: torch.Tensor,
    mask: torch.Tensor | None = None,
    cycle_flow: torch.Tensor | None = None,
    cycle_weight: float = 0.3,
) -> torch.Tensor:
    """The paper's supervised loss: mean over x of |v_x - v*_x| + lambda |v_x + v'_x|.

    Args:
        flow: (B, N, 3) predicted v.
        flow_gt: (B, N, 3) ground truth v*.
        mask: (B, N) bool, points with ground truth; the flow term averages over them only.
            The cycle term needs no ground truth and averages over every point.
        cycle_flow: (B, N, 3) v', the flow predicted for (S + v, S); None skips the term.
        cycle_weight: lambda (0.3 in the paper).
    Returns:
        (B,) per-sample losses.
    """
    loss = _masked_mean((flow - flow_gt).norm(dim=-1), mask)
    if cycle_flow is not None and cycle_weight > 0:
        loss = loss + cycle_weight * (flow + cycle_flow).norm(dim=-1).mean(-1)
    return loss


def kl_divergence(mean: torch.Tensor, log_std: torch.Tensor) -> torch.Tensor:
    """KL(N(mean, std^2) || N(0, I)) summed over the v latent dimensions: (B, v) -> (B,)."""
    return 0.5 * (mean.pow(2) + (2 * log_std).exp() - 1.0 - 2 * log_std).sum(-1)


@contextlib.contextmanager
def frozen_batchnorm_statistics(model: nn.Module):
    """Batch norm still normalises with batch statistics, but running statistics stay as they are.

    The cycle-consistency pass runs on (S + v, S), pairs the model never sees at test time;
    letting them into the running statistics would shift what evaluation normalises with.
    """
    norms = [m for m in model.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)]
    saved = [m.momentum for m in norms]
    for m in norms:
        m.momentum = 0.0  # running = (1 - 0) * running + 0 * batch
    try:
        yield
    finally:
        for m, momentum in zip(norms, saved):
            m.momentum = momentum


def registration_loss(
    model,
    source: torch.Tensor,
    target: torch.Tensor,
    flow_gt: torch.Tensor | None = None,
    mask: torch.Tensor | None = None,
    weights: LossConfig | None = None,
    source_features: torch.Tensor | None = None,
    target_features: torch.Tensor | None = None,
) -> tuple[torch.Tensor, dict[str, torch.Tensor], dict]:
    """Run the model on a batch and compute the paper's full training loss.

    total = flow_weight * |v - v*|  +  cycle_weight * |v + v'|  +  chamfer_weight * CD(S + v, G)
            + recon_weight * (CD(S_rec, S) + CD(G_rec, G)) + kl_weight * (KL_S + KL_G)
            + theta_weight * sum ||theta_2||^2 (0 in the paper)

    v' comes from a second forward pass on the pair (S + v, S), with its own task encoding and
    theta_2, since the hypernetwork predicts weights per pair; that pass leaves batch norm's
    running statistics untouched (:func:`frozen_batchnorm_statistics`). S + v enters it as data
    (detached): with gradients through the warped coordinates, overfitting a single pair
    stalled at a flow loss of ~1.2-2.0 after 550 steps where the detached version reached 0.33
    in 200; the cycle term still reaches v directly and every weight through v'.

    The VAE terms exist only when the meta-learner is on. With flow_weight = 0 no ground truth
    is needed (unsupervised mode).

    Args:
        model: a :class:`metareg.core.meta.MetaRegistration`.
        source (B, N, 3), target (B, M, 3), flow_gt (B, N, 3) or None, mask (B, N) bool or None.
        weights: loss weights; the model's configuration by default.
    Returns:
        (total scalar, {term name: scalar, detached}, model outputs of the first pass).
    """
    w = weights or model.config.loss
    if w.flow_weight > 0 and flow_gt is None:
        raise ValueError(
            "flow_gt is required when loss.flow_weight > 0 (set it to 0 for unsupervised training)."
        )
    chunk = model.config.chunk_bytes
    # The cycle pass's target is the first pass's source: its neighbourhoods are computed once.
    with reuse_neighbourhoods(model):
        out = model(source, target, source_features, target_features)
        flow = out["flow"]
        if w.cycle_weight > 0:
            warped = source + flow.detach()
            with frozen_batchnorm_statistics(model):
                cycle = model(warped, source, source_features, source_features)["flow"]
    terms: dict[str, torch.Tensor] = {}
    if w.flow_weight > 0:
        terms["flow"] = w.flow_weight * flow_loss(flow, flow_gt, mask, cycle_weight=0.0).mean()
    if w.cycle_weight > 0:
        terms["cycle"] = w.cycle_weight * (flow + cycle).norm(dim=-1).mean()
    if w.chamfer_weight > 0:
        terms["chamfer"] = (
            w.chamfer_weight * chamfer_distance(source + flow, target, chunk_bytes=chunk).mean()
        )
    if model.meta_enabled:
        if w.recon_weight > 0:
            rec = chamfer_distance(out["recon_s"], source, chunk_bytes=chunk)
            rec = rec + chamfer_distance(out["recon_g"], target, chunk_bytes=chunk)
            terms["recon"] = w.recon_weight * rec.mean()
        if w.kl_weight > 0:
            kl = kl_divergence(out["mean_s"], out["log_std_s"]) + kl_divergence(
                out["mean_g"], out["log_std_g"]
            )
            terms["kl"] = w.kl_weight * kl.mean()
        if w.theta_weight > 0:
            size = sum(th.square().flatten(1).sum(1) for th in out["theta_2"].values())  # (B,)
            terms["theta"] = w.theta_weight * size.mean()
    total = torch.stack(list(terms.values())).sum()
    return total, {k: v.detach() for k, v in terms.items()}, out
