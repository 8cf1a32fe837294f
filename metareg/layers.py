"""The learner's building blocks: a shared MLP whose weights accept a per-pair delta, and the four
FlowNet3D layers built from it (``SetConv``, ``FlowEmbedding``, ``SetUpConv``,
``FeaturePropagation``).

The paper writes every meta-learned weight as theta = theta_1 + theta_2 with theta_1 trained
as usual and theta_2 predicted per source/target pair by the hypernetwork. A ``MetaLinear``
holds theta_1 (out, in); its forward takes an optional theta_2 of shape (B, out, in).

``theta_2`` travels through every forward as a dict from layer key (``"sa1.0"``, ``"fe.2"``,
``"su2.mlp2.0"``, ...) to a (B, out, in) tensor; a layer whose key is missing uses theta_1 alone.
Keys are assigned by :meth:`metareg.learner.RegistrationLearner` from module names.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn

from . import ops

Theta2 = dict[str, torch.Tensor]


class MetaLinear(nn.Module):
    """A per-point linear map (a 1x1 convolution) with weight theta_1 + theta_2.

    Args:
        in_channels, out_channels: widths.
        bias: output layers carry a bias; layers followed by BN do not need one (BN's shift
            plays its role), which is also how FlowNet3D's weight counts come out.
    """

    def __init__(self, in_channels: int, out_channels: int, bias: bool = False):
        super().__init__()
        self.in_channels, self.out_channels = in_channels, out_channels
        self.weight = nn.Parameter(torch.empty(out_channels, in_channels))
        self.bias = nn.Parameter(torch.zeros(out_channels)) if bias else None
        nn.init.kaiming_uniform_(self.weight, a=math.sqrt(5))  # nn.Linear's default
        self.key = ""  # set by the learner: the name theta_2 is looked up under

    def forward(self, x: torch.Tensor, theta_2: Theta2 | None = None) -> torch.Tensor:
        """x: (B, ..., in) -> (B, ..., out); theta_2[self.key]: (B, out, in) if present."""
        B = x.shape[0]
        delta = None if theta_2 is None else theta_2.get(self.key)
        if delta is None:
            # Same batched-matmul path as the meta case, on a stride-0 view of theta_1: a zero
            # theta_2 then gives bit-identical outputs to no theta_2 at all.
            w = self.weight.unsqueeze(0).expand(B, -1, -1)
        else:
            if delta.shape != (B, self.out_channels, self.in_channels):
                raise ValueError(
                    f"theta_2 for layer '{self.key}' must have shape "
                    f"{(B, self.out_channels, self.in_channels)}, got {tuple(delta.shape)}."
                )
            w = self.weight + delta
        y = torch.bmm(x.reshape(B, -1, self.in_channels), w.transpose(1, 2))
        if self.bias is not None:
            y = y + self.bias
        return y.view(*x.shape[:-1], self.out_channels)

    def extra_repr(self) -> str:
        return f"{self.in_channels}, {self.out_channels}, bias={self.bias is not None}, key='{self.key}'"


class SharedMLP(nn.Module):
    """Per-point MLP: MetaLinear + BatchNorm + ReLU per layer.

    Args:
        in_channels: input width.
        widths: output width of every layer.
        last_is_output: the final layer is an output layer: no BN and no ReLU, with a bias
            (the paper: "batch normalization for every MLP layer except the last output layer").
    """

    def __init__(self, in_channels: int, widths: Sequence[int], last_is_output: bool = False):
        super().__init__()
        self.layers = nn.ModuleList()
        self.norms = nn.ModuleList()
        c = in_channels
        for i, w in enumerate(widths):
            output = last_is_output and i == len(widths) - 1
            self.layers.append(MetaLinear(c, w, bias=output))
            self.norms.append(nn.Identity() if output else nn.BatchNorm1d(w))
            c = w
        self.out_channels = c
        self.last_is_output = last_is_output

    def forward(self, x: torch.Tensor, theta_2: Theta2 | None = None) -> torch.Tensor:
        """x: (B, ..., in) -> (B, ..., out)."""
        n = len(self.layers)
        for i, (layer, norm) in enumerate(zip(self.layers, self.norms)):
            x = layer(x, theta_2)
            if not (self.last_is_output and i == n - 1):
                shape = x.shape
                # BN over every point of every pair: the (B, ..., C) -> (P, C) view is free.
                x = torch.relu(norm(x.reshape(-1, shape[-1])).view(shape))
        return x


class SetConv(nn.Module):
    """PointNet++ set abstraction as FlowNet3D uses it (the paper's g_1).

    Samples ``npoint`` centres by farthest point sampling, groups up to ``nsample`` neighbours
    within ``radius`` (first in index order), runs the shared MLP on
    [x_j - x_i, f_j] and max-pools over the neighbours.
    """

    def __init__(self, npoint: int, radius: float, nsample: int, in_channels: int, widths: Sequence[int]):
        super().__init__()
        self.npoint, self.radius, self.nsample = npoint, radius, nsample
        self.mlp = SharedMLP(in_channels + 3, widths)
        self.out_channels = self.mlp.out_channels

    def forward(
        self,
        xyz: torch.Tensor,
        features: torch.Tensor | None,
        theta_2: Theta2 | None = None,
        chunk_bytes: int | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """xyz (B, N, 3), features (B, N, C) or None -> centres (B, S, 3), features (B, S, C')."""
        centre_idx = ops.farthest_point_sample(xyz, self.npoint)  # (B, S)
        centres = ops.group(xyz, centre_idx)  # (B, S, 3)
        idx = ops.ball_query(centres, xyz, self.radius, self.nsample, chunk_bytes)  # (B, S, K)
        local = ops.group(xyz, idx) - centres.unsqueeze(2)  # (B, S, K, 3)
        if features is not None:
            local = torch.cat([local, ops.group(features, idx)], dim=-1)  # (B, S, K, 3 + C)
        return centres, self.mlp(local, theta_2).amax(dim=2)


class FlowEmbedding(nn.Module):
    """FlowNet3D's flow embedding layer (the paper's g_2): relates frame 1 to frame 2.

    For every frame-1 point, its ``nsample`` nearest frame-2 points; per neighbour the MLP sees
    [f2_j, f1_i, x2_j - x1_i] and the result is max-pooled.
    """

    def __init__(self, nsample: int, in_channels: int, widths: Sequence[int]):
        super().__init__()
        self.nsample = nsample
        self.mlp = SharedMLP(2 * in_channels + 3, widths)
        self.out_channels = self.mlp.out_channels

    def forward(
        self,
        xyz1: torch.Tensor,
        xyz2: torch.Tensor,
        feat1: torch.Tensor,
        feat2: torch.Tensor,
        theta_2: Theta2 | None = None,
        chunk_bytes: int | None = None,
    ) -> torch.Tensor:
        """xyz1 (B, S1, 3), xyz2 (B, S2, 3), feat1 (B, S1, C), feat2 (B, S2, C) -> (B, S1, C')."""
        k = min(self.nsample, xyz2.shape[1])
        idx = ops.knn(xyz1, xyz2, k, chunk_bytes)  # (B, S1, K)
        offset = ops.group(xyz2, idx) - xyz1.unsqueeze(2)  # (B, S1, K, 3)
        f1 = feat1.unsqueeze(2).expand(-1, -1, k, -1)  # (B, S1, K, C)
        x = torch.cat([ops.group(feat2, idx), f1, offset], dim=-1)  # (B, S1, K, 2C + 3)
        return self.mlp(x, theta_2).amax(dim=2)


class SetUpConv(nn.Module):
    """FlowNet3D's set up-conv: propagates features from a coarse level to a finer one.

    For every fine point, its ``nsample`` nearest coarse points; ``mlp`` runs on
    [f_coarse_j, x_coarse_j - x_fine_i] and is max-pooled; the result is concatenated with the
    fine level's own (skip) features and passed through ``mlp2``.
    """

    def __init__(
        self,
        nsample: int,
        coarse_channels: int,
        skip_channels: int,
        mlp: Sequence[int],
        mlp2: Sequence[int],
    ):
        super().__init__()
        self.nsample = nsample
        self.mlp = SharedMLP(coarse_channels + 3, mlp) if mlp else None
        pooled = self.mlp.out_channels if mlp else coarse_channels + 3
        self.mlp2 = SharedMLP(pooled + skip_channels, mlp2)
        self.out_channels = self.mlp2.out_channels

    def forward(
        self,
        xyz_fine: torch.Tensor,
        xyz_coarse: torch.Tensor,
        feat_fine: torch.Tensor,
        feat_coarse: torch.Tensor,
        theta_2: Theta2 | None = None,
        chunk_bytes: int | None = None,
    ) -> torch.Tensor:
        """xyz_fine (B, S, 3), xyz_coarse (B, T, 3), feat_fine (B, S, Cs), feat_coarse (B, T, Cc)
        -> (B, S, C')."""
        k = min(self.nsample, xyz_coarse.shape[1])
        idx = ops.knn(xyz_fine, xyz_coarse, k, chunk_bytes)  # (B, S, K)
        offset = ops.group(xyz_coarse, idx) - xyz_fine.unsqueeze(2)  # (B, S, K, 3)
        x = torch.cat([ops.group(feat_coarse, idx), offset], dim=-1)  # (B, S, K, Cc + 3)
        if self.mlp is not None:
            x = self.mlp(x, theta_2)
        x = torch.cat([x.amax(dim=2), feat_fine], dim=-1)  # (B, S, C + Cs)
        return self.mlp2(x, theta_2)


class FeaturePropagation(nn.Module):
    """PointNet++ feature propagation: 3-NN inverse-distance interpolation, skip concat, MLP."""

    def __init__(self, coarse_channels: int, skip_channels: int, widths: Sequence[int]):
        super().__init__()
        self.mlp = SharedMLP(coarse_channels + skip_channels, widths)
        self.out_channels = self.mlp.out_channels

    def forward(
        self,
        xyz_fine: torch.Tensor,
        xyz_coarse: torch.Tensor,
        feat_fine: torch.Tensor | None,
        feat_coarse: torch.Tensor,
        theta_2: Theta2 | None = None,
        chunk_bytes: int | None = None,
    ) -> torch.Tensor:
        """xyz_fine (B, N, 3), xyz_coarse (B, S, 3), feat_fine (B, N, Cs) or None,
        feat_coarse (B, S, Cc) -> (B, N, C')."""
        x = ops.three_interpolate(xyz_fine, xyz_coarse, feat_coarse, chunk_bytes)  # (B, N, Cc)
        if feat_fine is not None:
            x = torch.cat([x, feat_fine], dim=-1)
        return self.mlp(x, theta_2)
