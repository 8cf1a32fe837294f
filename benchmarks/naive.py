"""The same network written the way a straightforward PyTorch port would write it.

This is the baseline of ``python -m metareg bench``: the gain of :mod:`metareg.core.ops` and
:mod:`metareg.core.layers` is the ratio of the two, measured side by side in one run.

What "naive" means here, op by op (every choice is one that public FlowNet3D / PointNet++ ports
make):

- farthest point sampling: a Python loop over the batch elements and, inside it, over the
  ``npoint`` picks, reading every pick back to Python with ``int()``;
- ball query and kNN: the full (B, S, N) ``torch.cdist`` matrix, then ``topk`` on it (no chunking,
  so memory grows as S x N);
- grouping: ``torch.gather`` with the indices expanded over the channels;
- every layer concatenates its per-neighbour input (B, S, K, C) and runs the whole shared MLP on
  it, then max-pools; ReLU out of place.

The parameters are the real model's: :func:`make_naive` swaps the classes of an existing
:class:`metareg.core.meta.MetaRegistration`'s modules (same ``state_dict``, same theta_2 keys), so the
comparison is the same network with the same weights, and the two can be checked against each
other for equal outputs. Only the learner changes; the task encoder and hypernetwork are plain
MLPs in both.
"""

from __future__ import annotations

import torch
from torch import nn

from metareg.core.layers import FeaturePropagation, FlowEmbedding, SetConv, SetUpConv, SharedMLP, Theta2

__all__ = [
    "farthest_point_sample",
    "ball_query",
    "knn",
    "group",
    "three_interpolate",
    "make_naive",
    "NaiveSharedMLP",
    "NaiveSetConv",
    "NaiveFlowEmbedding",
    "NaiveSetUpConv",
    "NaiveFeaturePropagation",
]


# ---------------------------------------------------------------- point ops, the port's way
@torch.no_grad()
def farthest_point_sample(xyz: torch.Tensor, npoint: int) -> torch.Tensor:
    """(B, N, 3) -> (B, npoint) int64; starts at index 0, ties to the lowest index."""
    B, N, _ = xyz.shape
    out = []
    for b in range(B):
        dist = torch.full((N,), float("inf"), dtype=xyz.dtype, device=xyz.device)
        farthest, chosen = 0, []
        for _ in range(npoint):
            chosen.append(farthest)
            d = ((xyz[b] - xyz[b, farthest]) ** 2).sum(-1)
            dist = torch.minimum(dist, d)
            farthest = int(dist.argmax())
        out.append(torch.tensor(chosen, device=xyz.device))
    return torch.stack(out)


@torch.no_grad()
def ball_query(query: torch.Tensor, points: torch.Tensor, radius: float, nsample: int) -> torch.Tensor:
    """First ``nsample`` points in index order within ``radius``, padded with the first hit.

    (B, S, 3), (B, N, 3) -> (B, S, nsample). Queries must have a hit (true for set convs, whose
    centres are points of the cloud).
    """
    B, S, _ = query.shape
    N = points.shape[1]
    d2 = torch.cdist(query, points) ** 2  # (B, S, N)
    idx = torch.arange(N, device=points.device).expand(B, S, N).clone()
    idx[d2 >= radius * radius] = N
    idx = idx.topk(nsample, dim=-1, largest=False).values  # sorted: the first hits in order
    first = idx[..., :1].expand_as(idx)
    pad = idx == N
    idx[pad] = first[pad]
    return idx


@torch.no_grad()
def knn(query: torch.Tensor, points: torch.Tensor, k: int) -> torch.Tensor:
    """(B, S, 3), (B, N, 3) -> (B, S, k) indices of the nearest points, nearest first."""
    return torch.cdist(query, points).topk(k, dim=-1, largest=False).indices


def group(values: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """(B, N, C) values, (B, S, K) indices -> (B, S, K, C) by ``torch.gather``."""
    B, S, K = idx.shape
    C = values.shape[-1]
    flat = idx.reshape(B, S * K, 1).expand(-1, -1, C)
    return torch.gather(values, 1, flat).view(B, S, K, C)


def three_interpolate(query: torch.Tensor, points: torch.Tensor, values: torch.Tensor) -> torch.Tensor:
    """Inverse-distance interpolation from the 3 nearest points: (B, S, 3) -> (B, S, C)."""
    d = torch.cdist(query, points)  # (B, S, N)
    dist, idx = d.topk(3, dim=-1, largest=False)
    inv = 1.0 / dist.clamp_min(1e-10)
    w = inv / inv.sum(-1, keepdim=True)
    return (group(values, idx) * w.unsqueeze(-1)).sum(2)


# ---------------------------------------------------------------- layers, the port's way
class NaiveSharedMLP(SharedMLP):
    """Linear + BN + ReLU per layer on the full input, ReLU out of place."""

    def forward(self, x: torch.Tensor, theta_2: Theta2 | None = None, pool_dim: int | None = None):
        n = len(self.layers)
        for i, (layer, norm) in enumerate(zip(self.layers, self.norms)):
            x = layer(x, theta_2)
            if not (self.last_is_output and i == n - 1):
                shape = x.shape
                x = torch.relu(norm(x.reshape(-1, shape[-1])).view(shape))
        return x if pool_dim is None else x.amax(dim=pool_dim)


class NaiveSetConv(SetConv):
    def forward(self, xyz, features, theta_2=None, chunk_bytes=None):
        centres = group(xyz, farthest_point_sample(xyz, self.npoint).unsqueeze(-1)).squeeze(2)  # (B, S, 3)
        idx = ball_query(centres, xyz, self.radius, self.nsample)  # (B, S, K)
        local = group(xyz, idx) - centres.unsqueeze(2)  # (B, S, K, 3)
        if features is not None:
            local = torch.cat([local, group(features, idx)], dim=-1)  # (B, S, K, 3 + C)
        return centres, self.mlp(local, theta_2).amax(dim=2)


class NaiveFlowEmbedding(FlowEmbedding):
    def forward(self, xyz1, xyz2, feat1, feat2, theta_2=None, chunk_bytes=None):
        k = min(self.nsample, xyz2.shape[1])
        idx = knn(xyz1, xyz2, k)  # (B, S1, K)
        offset = group(xyz2, idx) - xyz1.unsqueeze(2)  # (B, S1, K, 3)
        f1 = feat1.unsqueeze(2).expand(-1, -1, k, -1)  # (B, S1, K, C)
        x = torch.cat([group(feat2, idx), f1, offset], dim=-1)  # (B, S1, K, 2C + 3)
        return self.mlp(x, theta_2).amax(dim=2)


class NaiveSetUpConv(SetUpConv):
    def forward(self, xyz_fine, xyz_coarse, feat_fine, feat_coarse, theta_2=None, chunk_bytes=None):
        k = min(self.nsample, xyz_coarse.shape[1])
        idx = knn(xyz_fine, xyz_coarse, k)  # (B, S, K)
        offset = group(xyz_coarse, idx) - xyz_fine.unsqueeze(2)  # (B, S, K, 3)
        x = torch.cat([group(feat_coarse, idx), offset], dim=-1)  # (B, S, K, Cc + 3)
        if self.mlp is not None:
            x = self.mlp(x, theta_2)
        x = torch.cat([x.amax(dim=2), feat_fine], dim=-1)  # (B, S, C + Cs)
        return self.mlp2(x, theta_2)


class NaiveFeaturePropagation(FeaturePropagation):
    def forward(self, xyz_fine, xyz_coarse, feat_fine, feat_coarse, theta_2=None, chunk_bytes=None):
        x = three_interpolate(xyz_fine, xyz_coarse, feat_coarse)  # (B, N, Cc)
        if feat_fine is not None:
            x = torch.cat([x, feat_fine], dim=-1)
        return self.mlp(x, theta_2)


_NAIVE = {
    SharedMLP: NaiveSharedMLP,
    SetConv: NaiveSetConv,
    FlowEmbedding: NaiveFlowEmbedding,
    SetUpConv: NaiveSetUpConv,
    FeaturePropagation: NaiveFeaturePropagation,
}


def make_naive(model: nn.Module) -> nn.Module:
    """Turn the learner of ``model`` into the naive implementation, in place; returns ``model``.

    Only the classes of the learner's modules change (their forward methods); parameters,
    buffers and layer keys stay, so ``state_dict`` loads either way.
    """
    learner = getattr(model, "learner", model)
    for module in learner.modules():
        naive = _NAIVE.get(type(module))
        if naive is not None:
            module.__class__ = naive
    return model
