"""Every other system in the paper's tables, plus a training-free reference.

Learned baselines (trained by the same :class:`metareg.engine.train.Trainer`, chosen by
``learner.architecture``; the F3D baseline is the learner itself with ``meta.enabled: false``):

* ``EarlyMixture`` (FlowNet3D EM, Table 4): both clouds in one set, a one-hot feature telling
  which frame a point comes from, a PointNet++ segmentation network that regresses a flow for
  the source points.
* ``LateMixture`` (FlowNet3D LM, Table 4): each cloud encoded on its own down to a global
  feature; the two global features are concatenated and decoded, with the source's own
  per-point features, into a flow.

Both reuse FlowNet3D's widths (set conv 1..4, the up-convs, the head) and take their radii
and centre counts from the same :class:`LearnerConfig`, so that only the mixing differs.

Training-free predictors (a batch dict -> (B, N, 3) flow):

* :func:`zero_flow_predictor` the flow 0 everywhere: the floor any scene-flow model must clear
  (its EPE is the mean length of the true flow).
* :func:`icp` point-to-point ICP from the identity; flow = T(x) - x.
* :func:`neural_prior` a Neural-Scene-Flow-Prior-style per-pair optimisation: a small MLP
  fitted to each pair by Chamfer(S + f(S), G) plus a backward MLP and cycle term; no training
  data.
"""

from __future__ import annotations

import torch
from torch import nn

from . import ops
from .config import LearnerConfig
from .layers import FeaturePropagation, SetConv, SetUpConv, SharedMLP, Theta2
from .losses import chamfer_distance
from .metrics import fit_rigid

__all__ = [
    "EarlyMixture",
    "LateMixture",
    "zero_flow_predictor",
    "icp",
    "icp_predictor",
    "neural_prior",
    "neural_prior_predictor",
]


class _MixtureBase(nn.Module):
    def __init__(self, config: LearnerConfig, chunk_bytes: int | None):
        super().__init__()
        config.validate()
        self.config, self.chunk_bytes = config, chunk_bytes

    def meta_layer_shapes(self, patterns):  # pragma: no cover - guarded by Config.validate
        raise ValueError("The EM and LM baselines have no meta-learned layers (set meta.enabled: false).")


class EarlyMixture(_MixtureBase):
    """FlowNet3D EM: one PointNet++ over the union of both clouds, flow decoded at source points."""

    def __init__(self, config: LearnerConfig | None = None, chunk_bytes: int | None = None):
        c = config or LearnerConfig()
        super().__init__(c, chunk_bytes)
        f = c.in_features + 2  # + one-hot frame indicator
        self.sa1 = SetConv(2 * c.npoint[0], c.radius[0], c.nsample[0], f, c.sa_widths[0])
        self.sa2 = SetConv(2 * c.npoint[1], c.radius[1], c.nsample[1], self.sa1.out_channels, c.sa_widths[1])
        self.sa3 = SetConv(c.npoint[2], c.radius[2], c.nsample[2], self.sa2.out_channels, c.sa_widths[2])
        self.sa4 = SetConv(c.npoint[3], c.radius[3], c.nsample[3], self.sa3.out_channels, c.sa_widths[3])
        self.su1 = SetUpConv(
            c.up_nsample, self.sa4.out_channels, self.sa3.out_channels, c.up_mlp[0], c.up_mlp2[0]
        )
        self.su2 = SetUpConv(
            c.up_nsample, self.su1.out_channels, self.sa2.out_channels, c.up_mlp[1], c.up_mlp2[1]
        )
        self.su3 = SetUpConv(
            c.up_nsample, self.su2.out_channels, self.sa1.out_channels, c.up_mlp[2], c.up_mlp2[2]
        )
        self.fp = FeaturePropagation(self.su3.out_channels, f, c.fp_widths)
        self.head = SharedMLP(self.fp.out_channels, c.head_widths, last_is_output=True)

    def forward(
        self, source, target, theta_2: Theta2 | None = None, source_features=None, target_features=None
    ):
        """source (B, N, 3), target (B, M, 3) -> flow (B, N, 3)."""
        B, N, _ = source.shape
        M = target.shape[1]
        one_hot_s = source.new_tensor([1.0, 0.0]).expand(B, N, 2)
        one_hot_t = source.new_tensor([0.0, 1.0]).expand(B, M, 2)
        fs = one_hot_s if source_features is None else torch.cat([one_hot_s, source_features], -1)
        ft = one_hot_t if target_features is None else torch.cat([one_hot_t, target_features], -1)
        xyz, feat = torch.cat([source, target], 1), torch.cat([fs, ft], 1)  # (B, N + M, .)
        cb = self.chunk_bytes
        l1_xyz, l1_f = self.sa1(xyz, feat, None, cb)
        l2_xyz, l2_f = self.sa2(l1_xyz, l1_f, None, cb)
        l3_xyz, l3_f = self.sa3(l2_xyz, l2_f, None, cb)
        l4_xyz, l4_f = self.sa4(l3_xyz, l3_f, None, cb)
        u3 = self.su1(l3_xyz, l4_xyz, l3_f, l4_f, None, cb)
        u2 = self.su2(l2_xyz, l3_xyz, l2_f, u3, None, cb)
        u1 = self.su3(l1_xyz, l2_xyz, l1_f, u2, None, cb)
        u0 = self.fp(source, l1_xyz, fs, u1, None, cb)  # decode at the source points only
        return self.head(u0)


class LateMixture(_MixtureBase):
    """FlowNet3D LM: per-cloud encoders to global features, mixed only by concatenation."""

    def __init__(self, config: LearnerConfig | None = None, chunk_bytes: int | None = None):
        c = config or LearnerConfig()
        super().__init__(c, chunk_bytes)
        f = c.in_features
        self.sa1 = SetConv(c.npoint[0], c.radius[0], c.nsample[0], f, c.sa_widths[0])
        self.sa2 = SetConv(c.npoint[1], c.radius[1], c.nsample[1], self.sa1.out_channels, c.sa_widths[1])
        self.sa3 = SetConv(c.npoint[2], c.radius[2], c.nsample[2], self.sa2.out_channels, c.sa_widths[2])
        self.sa4 = SetConv(c.npoint[3], c.radius[3], c.nsample[3], self.sa3.out_channels, c.sa_widths[3])
        g = self.sa4.out_channels
        # The source's per-point features come back up from set conv 2; the global codes of
        # both clouds are appended to them before the head.
        self.su3 = SetUpConv(
            c.up_nsample, self.sa2.out_channels, self.sa1.out_channels, c.up_mlp[2], c.up_mlp2[2]
        )
        self.fp = FeaturePropagation(self.su3.out_channels, f, c.fp_widths)
        self.head = SharedMLP(self.fp.out_channels + 2 * g, c.head_widths, last_is_output=True)

    def _encode(self, xyz, feat):
        cb = self.chunk_bytes
        l1_xyz, l1_f = self.sa1(xyz, feat, None, cb)
        l2_xyz, l2_f = self.sa2(l1_xyz, l1_f, None, cb)
        l3_xyz, l3_f = self.sa3(l2_xyz, l2_f, None, cb)
        _, l4_f = self.sa4(l3_xyz, l3_f, None, cb)
        return (l1_xyz, l1_f, l2_xyz, l2_f), l4_f.amax(dim=1)  # global feature (B, G)

    def forward(
        self, source, target, theta_2: Theta2 | None = None, source_features=None, target_features=None
    ):
        """source (B, N, 3), target (B, M, 3) -> flow (B, N, 3)."""
        (l1_xyz, l1_f, l2_xyz, l2_f), g_s = self._encode(source, source_features)
        _, g_t = self._encode(target, target_features)
        u1 = self.su3(l1_xyz, l2_xyz, l1_f, l2_f, None, self.chunk_bytes)
        u0 = self.fp(source, l1_xyz, source_features, u1, None, self.chunk_bytes)  # (B, N, C)
        glob = torch.cat([g_s, g_t], -1).unsqueeze(1).expand(-1, u0.shape[1], -1)  # (B, N, 2G)
        return self.head(torch.cat([u0, glob], -1))


# ---------------------------------------------------------------------------- training-free
@torch.no_grad()
def icp(
    source: torch.Tensor,
    target: torch.Tensor,
    max_iterations: int = 50,
    tolerance: float = 1e-5,
    chunk_bytes: int | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Point-to-point ICP from the identity, batched.

    Each iteration matches every source point to its nearest target point and refits the rigid
    transform (Kabsch) from the original source to the matches. A sample stops when its mean
    match distance improves by less than ``tolerance`` (or after ``max_iterations``) and keeps
    its transform from then on, so that its result does not depend on the other samples of the
    batch (letting converged samples go on iterating while any other did made FlyingShapes3D's
    test scenes score EPE 0.323 batched against 0.315 alone).

    Args:
        source (B, N, 3), target (B, M, 3).
    Returns:
        flow (B, N, 3) = R x + t - x, R (B, 3, 3), t (B, 3).
    """
    B = source.shape[0]
    R = torch.eye(3, dtype=source.dtype, device=source.device).expand(B, 3, 3).clone()
    t = source.new_zeros(B, 3)
    moved = source
    previous = torch.full((B,), float("inf"), dtype=source.dtype, device=source.device)
    active = torch.ones(B, dtype=torch.bool, device=source.device)
    for _ in range(max_iterations):
        d2, idx = ops.nearest_neighbor(moved, target, chunk_bytes)
        error = d2.sqrt().mean(-1)
        active = active & ((previous - error) >= tolerance)
        if not bool(active.any()):
            break
        previous = torch.where(active, error, previous)
        R_new, t_new = fit_rigid(source, ops.group(target, idx))
        R = torch.where(active[:, None, None], R_new, R)
        t = torch.where(active[:, None], t_new, t)
        moved = source @ R.transpose(1, 2) + t.unsqueeze(1)
    return moved - source, R, t


def zero_flow_predictor():
    """The zero flow as a predictor for :func:`metareg.engine.evaluate.evaluate`: (B, N, 3) zeros."""
    return lambda batch: torch.zeros_like(batch["source"])


def icp_predictor(max_iterations: int = 50, tolerance: float = 1e-5):
    """ICP as a predictor for :func:`metareg.engine.evaluate.evaluate`."""
    return lambda batch: icp(batch["source"], batch["target"], max_iterations, tolerance)[0]


class _BatchedMLP(nn.Module):
    """B independent MLPs 3 -> hidden x layers -> 3 (one per pair), evaluated with bmm."""

    def __init__(self, batch: int, hidden: int, layers: int, device, dtype):
        super().__init__()
        dims = [3] + [hidden] * layers + [3]
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for a, b in zip(dims[:-1], dims[1:]):
            w = torch.empty(batch, a, b, device=device, dtype=dtype)
            for i in range(batch):
                nn.init.kaiming_uniform_(w[i].T, a=5**0.5)
            self.weights.append(nn.Parameter(w))
            self.biases.append(nn.Parameter(torch.zeros(batch, 1, b, device=device, dtype=dtype)))

    def forward(self, x):
        n = len(self.weights)
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            x = torch.baddbmm(b, x, w)
            if i < n - 1:
                x = torch.relu(x)
        return x


def neural_prior(
    source: torch.Tensor,
    target: torch.Tensor,
    iterations: int = 300,
    hidden: int = 128,
    layers: int = 8,
    lr: float = 8e-3,
    cycle_weight: float = 1.0,
    patience: int = 50,
    seed: int = 0,
    chunk_bytes: int | None = None,
) -> torch.Tensor:
    """Fit a flow MLP f (and a backward MLP g) to each pair; no training data.

    Minimises Chamfer(S + f(S), G) + cycle_weight * Chamfer(S' + g(S'), S) with S' = S + f(S),
    in the spirit of Neural Scene Flow Prior (Li et al. 2021); 8 hidden layers of 128 as there,
    fewer iterations by default so that a CPU evaluates a test set in minutes. Stops a sample's
    optimisation early when the loss has not improved for ``patience`` iterations.

    Args:
        source (B, N, 3), target (B, M, 3).
    Returns:
        (B, N, 3) flow f(S), detached.
    """
    B = source.shape[0]
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        forward = _BatchedMLP(B, hidden, layers, source.device, source.dtype)
        backward = _BatchedMLP(B, hidden, layers, source.device, source.dtype)
    opt = torch.optim.Adam([*forward.parameters(), *backward.parameters()], lr=lr)
    best = torch.full((B,), float("inf"), device=source.device)
    best_flow = torch.zeros_like(source)
    stale = torch.zeros(B, dtype=torch.long, device=source.device)
    with torch.enable_grad():
        for _ in range(iterations):
            flow = forward(source)
            warped = source + flow
            loss = chamfer_distance(warped, target, chunk_bytes=chunk_bytes)
            if cycle_weight > 0:
                back = warped + backward(warped)
                loss = loss + cycle_weight * chamfer_distance(back, source, chunk_bytes=chunk_bytes)
            with torch.no_grad():
                better = loss < best
                best = torch.where(better, loss, best)
                best_flow = torch.where(better.view(B, 1, 1), flow, best_flow)
                stale = torch.where(better, 0, stale + 1)
            if bool((stale >= patience).all()):
                break
            opt.zero_grad()
            loss.sum().backward()  # samples are independent: the sum optimises each one
            opt.step()
    return best_flow.detach()


def neural_prior_predictor(**kwargs):
    """The Neural-Scene-Flow-Prior-style optimisation as a predictor."""
    return lambda batch: neural_prior(batch["source"], batch["target"], **kwargs)
