"""The learner's building blocks: a shared MLP whose weights accept a per-pair delta, and the four
FlowNet3D layers built from it (``SetConv``, ``FlowEmbedding``, ``SetUpConv``,
``FeaturePropagation``).

The paper writes every meta-learned weight as theta = theta_1 + theta_2 with theta_1 trained
as usual and theta_2 predicted per source/target pair by the hypernetwork. A ``MetaLinear``
holds theta_1 (out, in); its forward takes an optional theta_2 of shape (B, out, in).

``theta_2`` travels through every forward as a dict from layer key (``"sa1.0"``, ``"fe.2"``,
``"su2.mlp2.0"``, ...) to a (B, out, in) tensor; a layer whose key is missing uses theta_1 alone.
Keys are assigned by :meth:`metareg.core.learner.RegistrationLearner` from module names.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator, Sequence

import torch
import torch.nn.functional as F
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

    def weight_for(self, batch: int, theta_2: Theta2 | None = None) -> torch.Tensor:
        """The effective weight theta_1 + theta_2 of every pair: (B, out, in)."""
        delta = None if theta_2 is None else theta_2.get(self.key)
        if delta is None:
            # Same batched-matmul path as the meta case, on a stride-0 view of theta_1: a zero
            # theta_2 then gives bit-identical outputs to no theta_2 at all.
            return self.weight.unsqueeze(0).expand(batch, -1, -1)
        if delta.shape != (batch, self.out_channels, self.in_channels):
            raise ValueError(
                f"theta_2 for layer '{self.key}' must have shape "
                f"{(batch, self.out_channels, self.in_channels)}, got {tuple(delta.shape)}."
            )
        return self.weight + delta

    def forward(self, x: torch.Tensor, theta_2: Theta2 | None = None) -> torch.Tensor:
        """x: (B, ..., in) -> (B, ..., out); theta_2[self.key]: (B, out, in) if present."""
        B = x.shape[0]
        y = torch.bmm(x.reshape(B, -1, self.in_channels), self.weight_for(B, theta_2).transpose(1, 2))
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
        # Set by MetaRegistration from meta.pair_scale: each pair's activations of a layer with a
        # theta_2 are divided by their RMS before the batch norm. Why: batch norm shares its
        # statistics over the pairs of a batch while theta_2 gives every pair its own weights, so
        # a pair whose weights scale its activations up takes over the statistics and every other
        # pair's activations are normalised towards a constant; the effect compounds layer by
        # layer. Measured on the long preset's scene model (`benchmarks/scene_diagnosis.py pairs`,
        # results/long/README.md): at the flow head, one pair of 16 had activations 2600 x the median
        # pair's, the other 15 predicted the zero flow. Dividing by the RMS removes each pair's
        # overall scale, keeps its pattern across points and channels, and depends on the pair
        # alone, so training and evaluation see the same.
        self.pair_scale = False

    def forward(
        self, x: torch.Tensor, theta_2: Theta2 | None = None, pool_dim: int | None = None
    ) -> torch.Tensor:
        """x: (B, ..., in) -> (B, ..., out), max-pooled over axis ``pool_dim`` if given."""
        return self.after_first_linear(self.layers[0](x, theta_2), theta_2, pool_dim)

    def after_first_linear(
        self, y: torch.Tensor, theta_2: Theta2 | None = None, pool_dim: int | None = None
    ) -> torch.Tensor:
        """The rest of the MLP, given the first layer's linear output y: (B, ..., widths[0]).

        The layers below compute that first linear map more cheaply than on the concatenated
        per-neighbour input (see :func:`_project`) and continue here.
        """
        n = len(self.layers)
        for i, (layer, norm) in enumerate(zip(self.layers, self.norms)):
            if i > 0:
                y = layer(y, theta_2)
            if self.last_is_output and i == n - 1:
                break
            if self.pair_scale and theta_2 is not None and layer.key in theta_2:
                y = y / pair_rms(y)
            shape = y.shape
            if isinstance(norm, PairGroupNorm):
                y = norm(y).reshape(-1, shape[-1])
            else:
                # BN over every point of every pair: the (B, ..., C) -> (P, C) view is free.
                y = norm(y.reshape(-1, shape[-1]))
            if pool_dim is not None and i == n - 1:
                # ReLU is monotonic, so max-pooling first gives the same values and gradients
                # with the last ReLU on the K-times smaller pooled tensor.
                y = torch.relu(max_pool(y.view(shape), pool_dim))
                pool_dim = None
            else:
                # In place (batch norm's backward needs its input, not its output), and on the
                # BN output itself: an in-place op on a view makes autograd clone the whole
                # gradient in the backward pass.
                y = torch.relu_(y).view(shape)
        return y if pool_dim is None else max_pool(y, pool_dim)


class PairGroupNorm(nn.Module):
    """Group norm over each pair's own points: y (B, ..., C) -> the same shape.

    The C channels fall into ``groups`` groups; every pair's values in a group, over all its
    points (and neighbours), are normalised to zero mean and unit variance, then scaled and
    shifted per channel. Unlike batch norm nothing is shared between the pairs of a batch, and
    training and evaluation compute the same (no running statistics).
    """

    def __init__(self, channels: int, groups: int, eps: float = 1e-5):
        super().__init__()
        if channels % groups:
            raise ValueError(f"{channels} channels do not split into {groups} groups.")
        self.channels, self.groups, self.eps = channels, groups, eps
        self.weight = nn.Parameter(torch.ones(channels))
        self.bias = nn.Parameter(torch.zeros(channels))

    @staticmethod
    def groups_for(channels: int, most: int = 32) -> int:
        """The largest power of two up to ``most`` that divides ``channels``."""
        g = most
        while channels % g:
            g //= 2
        return g

    def forward(self, y: torch.Tensor) -> torch.Tensor:
        # torch's fused group norm takes (B, C, P) and groups consecutive channels, as this does;
        # it is several times faster, forward and backward, than the same statistics composed of
        # reshapes and element-wise operations.
        flat = y.reshape(y.shape[0], -1, self.channels).transpose(1, 2)  # (B, C, P)
        out = F.group_norm(flat, self.groups, self.weight, self.bias, self.eps)
        return out.transpose(1, 2).reshape(y.shape)

    def extra_repr(self) -> str:
        return f"{self.channels}, groups={self.groups}"


def pair_rms(y: torch.Tensor, eps: float = 1e-12) -> torch.Tensor:
    """y (B, ..., C) -> (B, 1, ..., 1): the root mean square of each pair's values."""
    rms = y.reshape(y.shape[0], -1).square().mean(dim=1).add(eps).sqrt()
    return rms.view(-1, *([1] * (y.dim() - 1)))


def max_pool(x: torch.Tensor, dim: int) -> torch.Tensor:
    """Max over ``dim``, with the gradient routed to one maximal entry.

    Why not ``amax``: its backward converts a (..., K, C) comparison mask to floats twice, 3-4x
    the time of ``max``'s scatter. They differ only on ties, which here are the repeated
    neighbours of a padded ball query: identical copies of one point, so whichever copy takes
    the gradient, every parameter receives the same gradient.
    """
    return x.max(dim=dim).values


def _project(x: torch.Tensor, weight: torch.Tensor, start: int, stop: int) -> torch.Tensor:
    """x (B, P, stop - start) times input columns start:stop of a (B, out, in) weight -> (B, P, out).

    Why the layers use it: the first MLP layer of a set conv, flow embedding or set up-conv is
    linear in a concatenation [per-neighbour part, per-query part]. Projecting each part where
    it lives (N points or S queries) and then gathering the projections gives the same result as
    projecting the (B, S, K, C) grouped input, with K times fewer multiply-adds for the gathered
    part and no concatenated copy of it.
    """
    return torch.bmm(x, weight[:, :, start:stop].transpose(1, 2))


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
        # Clouds already sampled and grouped, while inside reuse_neighbourhoods(); None outside.
        self._memo: dict[int, tuple] | None = None

    def neighbourhoods(
        self, xyz: torch.Tensor, chunk_bytes: int | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """xyz (B, N, 3) -> centres (B, S, 3) by farthest point sampling, ball indices (B, S, K)."""
        if self._memo is not None:
            hit = self._memo.get(id(xyz))
            # The stored reference keeps the id from being reused by another tensor; the version
            # counter catches a cloud modified in place since.
            if hit is not None and hit[0] is xyz and hit[1] == xyz._version:
                return hit[2], hit[3]
        centres = ops.group(xyz, ops.farthest_point_sample(xyz, self.npoint))  # (B, S, 3)
        idx = ops.ball_query(centres, xyz, self.radius, self.nsample, chunk_bytes)  # (B, S, K)
        if self._memo is not None:
            self._memo[id(xyz)] = (xyz, xyz._version, centres, idx)
        return centres, idx

    def forward(
        self,
        xyz: torch.Tensor,
        features: torch.Tensor | None,
        theta_2: Theta2 | None = None,
        chunk_bytes: int | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """xyz (B, N, 3), features (B, N, C) or None -> centres (B, S, 3), features (B, S, C')."""
        centres, idx = self.neighbourhoods(xyz, chunk_bytes)  # (B, S, 3), (B, S, K)
        # First layer on [x_j - x_i, f_j] = W [x_j, f_j] - W_x x_i: projected per point and per
        # centre, then gathered (see _project).
        first = self.mlp.layers[0]
        w = first.weight_for(xyz.shape[0], theta_2)  # (B, C0, 3 + C)
        points = xyz if features is None else torch.cat([xyz, features], dim=-1)  # (B, N, 3 + C)
        y = ops.group(_project(points, w, 0, first.in_channels), idx)  # (B, S, K, C0)
        y = y - _project(centres, w, 0, 3).unsqueeze(2)
        if first.bias is not None:
            y = y + first.bias
        return centres, self.mlp.after_first_linear(y, theta_2, pool_dim=2)


@contextlib.contextmanager
def reuse_neighbourhoods(model: nn.Module) -> Iterator[None]:
    """Inside the block, every set conv of ``model`` samples and groups a given cloud once.

    The training loss's cycle pass runs on (S + v, S): the target S then gets, at set convs 1 and
    2, the centres and balls it got as the source of the first pass, so they are reused instead
    of recomputed (a quarter of those convs' sampling and ball queries). A cloud is recognised as
    the same tensor object, unmodified since: equal values in another tensor are not matched.
    The outputs are exactly those computed without the block.
    """
    convs = [m for m in model.modules() if isinstance(m, SetConv)]
    for m in convs:
        m._memo = {}
    try:
        yield
    finally:
        for m in convs:
            m._memo = None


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
        # First layer on [f2_j, f1_i, x2_j - x1_i]: the frame-2 part W_f2 f2_j + W_x x2_j is
        # projected at the S2 points and gathered, the frame-1 part W_f1 f1_i - W_x x1_i at the
        # S1 points and broadcast over K (see _project).
        first = self.mlp.layers[0]
        w = first.weight_for(xyz1.shape[0], theta_2)  # (B, C0, 2C + 3)
        C = feat1.shape[-1]
        frame2 = _project(feat2, w, 0, C) + _project(xyz2, w, 2 * C, 2 * C + 3)  # (B, S2, C0)
        frame1 = _project(feat1, w, C, 2 * C) - _project(xyz1, w, 2 * C, 2 * C + 3)  # (B, S1, C0)
        y = ops.group(frame2, idx) + frame1.unsqueeze(2)  # (B, S1, K, C0)
        if first.bias is not None:
            y = y + first.bias
        return self.mlp.after_first_linear(y, theta_2, pool_dim=2)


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
        if self.mlp is None:
            offset = ops.group(xyz_coarse, idx) - xyz_fine.unsqueeze(2)  # (B, S, K, 3)
            x = torch.cat([ops.group(feat_coarse, idx), offset], dim=-1)  # (B, S, K, Cc + 3)
            pooled = max_pool(x, 2)
        else:
            coarse = torch.cat([feat_coarse, xyz_coarse], dim=-1)  # (B, T, Cc + 3)
            # First layer on [f_j, x_j - x_i] = W [f_j, x_j] - W_x x_i: projected at the T coarse
            # points and the S fine ones, then gathered (see _project).
            first = self.mlp.layers[0]
            w = first.weight_for(xyz_fine.shape[0], theta_2)  # (B, C0, Cc + 3)
            c = coarse.shape[-1]
            y = ops.group(_project(coarse, w, 0, c), idx)  # (B, S, K, C0)
            y = y - _project(xyz_fine, w, c - 3, c).unsqueeze(2)
            if first.bias is not None:
                y = y + first.bias
            pooled = self.mlp.after_first_linear(y, theta_2, pool_dim=2)  # (B, S, C)
        return self.mlp2(torch.cat([pooled, feat_fine], dim=-1), theta_2)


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
