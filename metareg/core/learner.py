"""The 3D registration learner g_(theta_1, theta_2): FlowNet3D (paper Sec. 3.2, FACTS.md §1).

Layer table of the ``paper`` preset (FlyingThings3D setting, N = 2048 per frame):

    set conv 1   both frames, shared   1024 centres, r 0.5, 16 nbrs   MLP 32, 32, 64
    set conv 2   both frames, shared    256 centres, r 1.0, 16 nbrs   MLP 64, 64, 128
    flow embed   frame 1 <- frame 2     kNN 64 in frame 2             MLP 128, 128, 128
    set conv 3   frame 1                 64 centres, r 2.0, 8 nbrs    MLP 128, 128, 256
    set conv 4   frame 1                 16 centres, r 4.0, 8 nbrs    MLP 256, 256, 512
    up-conv 1    l4 -> l3               kNN 8                         mlp2 256, 256
    up-conv 2    l3 -> l2               kNN 8, skip [l2, embedding]   mlp 128, 128, 256; mlp2 256
    up-conv 3    l2 -> l1               kNN 8, skip l1                mlp 128, 128, 256; mlp2 256
    feat. prop.  l1 -> l0               3-NN inverse distance         MLP 256, 256
    head         per point                                            FC 128, FC 3 (no BN/ReLU)

Set conv 3 takes the flow embedding alone as its input features, as FlowNet3D's code does (and
as FACTS.md's weight count of 65,920 for it implies); the up-conv 2 skip concatenates set conv 2's
features with the embedding.
"""

from __future__ import annotations

import warnings

import torch
from torch import nn

from .config import LearnerConfig, meta_layer_selected
from .layers import FeaturePropagation, FlowEmbedding, MetaLinear, SetConv, SetUpConv, SharedMLP, Theta2

__all__ = ["RegistrationLearner", "check_pair"]


def _layer_key(module_name: str) -> str:
    """'sa1.mlp.layers.0' -> 'sa1.0'; 'su2.mlp2.layers.0' -> 'su2.mlp2.0'; 'head.layers.1' -> 'head.1'."""
    parts = [p for p in module_name.split(".") if p != "layers"]
    if len(parts) == 3 and parts[1] == "mlp" and not parts[0].startswith("su"):
        parts = [parts[0], parts[2]]
    return ".".join(parts)


def _check_input(x: torch.Tensor, name: str, channels: int) -> None:
    if not isinstance(x, torch.Tensor):
        raise ValueError(f"{name} must be a torch.Tensor, got {type(x).__name__}.")
    if x.dim() != 3 or x.shape[-1] != channels:
        raise ValueError(f"{name} must have shape (B, N, {channels}), got {tuple(x.shape)}.")
    if not x.is_floating_point():
        raise ValueError(f"{name} must be a floating-point tensor, got {x.dtype}.")


def check_pair(source: torch.Tensor, target: torch.Tensor) -> None:
    """One clear ValueError for a source/target pair that no model can take."""
    _check_input(source, "source", 3)
    _check_input(target, "target", 3)
    if source.shape[0] != target.shape[0]:
        raise ValueError(f"source and target batch sizes differ: {source.shape[0]} vs {target.shape[0]}.")
    for name, x in (("source", source), ("target", target)):
        if x.shape[1] == 0:
            raise ValueError(f"{name} is an empty cloud (shape {tuple(x.shape)}).")
        if not torch.isfinite(x).all():
            bad = int((~torch.isfinite(x)).any(-1).sum())
            raise ValueError(f"{name} has {bad} points with NaN or Inf coordinates.")


class RegistrationLearner(nn.Module):
    """FlowNet3D with optionally meta-learned (per pair) weight deltas theta_2.

    Args:
        config: widths, centres, radii and neighbour counts (:class:`LearnerConfig`).
        chunk_bytes: distance-memory budget of every neighbour search (see :mod:`metareg.core.ops`).
    """

    def __init__(self, config: LearnerConfig | None = None, chunk_bytes: int | None = None):
        super().__init__()
        c = config or LearnerConfig()
        c.validate()
        self.config = c
        self.chunk_bytes = chunk_bytes
        f = c.in_features
        self.sa1 = SetConv(c.npoint[0], c.radius[0], c.nsample[0], f, c.sa_widths[0])
        self.sa2 = SetConv(c.npoint[1], c.radius[1], c.nsample[1], self.sa1.out_channels, c.sa_widths[1])
        self.fe = FlowEmbedding(c.fe_nsample, self.sa2.out_channels, c.fe_widths)
        self.sa3 = SetConv(c.npoint[2], c.radius[2], c.nsample[2], self.fe.out_channels, c.sa_widths[2])
        self.sa4 = SetConv(c.npoint[3], c.radius[3], c.nsample[3], self.sa3.out_channels, c.sa_widths[3])
        self.su1 = SetUpConv(
            c.up_nsample, self.sa4.out_channels, self.sa3.out_channels, c.up_mlp[0], c.up_mlp2[0]
        )
        self.su2 = SetUpConv(
            c.up_nsample,
            self.su1.out_channels,
            self.sa2.out_channels + self.fe.out_channels,
            c.up_mlp[1],
            c.up_mlp2[1],
        )
        self.su3 = SetUpConv(
            c.up_nsample, self.su2.out_channels, self.sa1.out_channels, c.up_mlp[2], c.up_mlp2[2]
        )
        self.fp = FeaturePropagation(self.su3.out_channels, f, c.fp_widths)
        self.head = SharedMLP(self.fp.out_channels, c.head_widths, last_is_output=True)
        for name, module in self.named_modules():
            if isinstance(module, MetaLinear):
                module.key = _layer_key(name)

    def layer_shapes(self) -> dict[str, tuple[int, int]]:
        """Every MLP layer's key and weight shape (out, in), in forward order."""
        return {m.key: (m.out_channels, m.in_channels) for m in self.modules() if isinstance(m, MetaLinear)}

    def meta_layer_shapes(self, patterns: tuple[str, ...]) -> dict[str, tuple[int, int]]:
        """The layers whose keys match any of ``patterns`` (fnmatch), in forward order."""
        shapes = {k: s for k, s in self.layer_shapes().items() if meta_layer_selected(k, patterns)}
        if not shapes:
            raise ValueError(
                f"meta.meta_layers {list(patterns)} match no learner layer; layer keys are "
                f"{', '.join(self.layer_shapes())}."
            )
        return shapes

    def forward(
        self,
        source: torch.Tensor,
        target: torch.Tensor,
        theta_2: Theta2 | None = None,
        source_features: torch.Tensor | None = None,
        target_features: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Predict the flow that moves every source point towards the target.

        Args:
            source: (B, N, 3) frame 1 / source cloud S.
            target: (B, M, 3) frame 2 / target cloud G; M may differ from N.
            theta_2: per-pair weight deltas, layer key -> (B, out, in); None = theta_1 only.
            source_features, target_features: (B, N, C) / (B, M, C) per-point features such as
                colour, required exactly when ``config.in_features`` = C > 0.
        Returns:
            (B, N, 3) flow v; the warped source is S + v.

        A cloud with fewer points than set conv 1 samples (``config.npoint[0]``) is filled up by
        repeating its points, with a warning; the flow is returned for the original points.
        """
        self._check(source, target, source_features, target_features)
        n = source.shape[1]
        source, source_features = self._fill(source, source_features, "source")
        target, target_features = self._fill(target, target_features, "target")
        return self._flow(source, target, theta_2, source_features, target_features)[:, :n]

    def _fill(self, cloud, features, name):
        need, n = self.config.npoint[0], cloud.shape[1]
        if n >= need:
            return cloud, features
        warnings.warn(
            f"{name} has {n} points but set conv 1 samples {need} centres; repeating its points to {need}.",
            stacklevel=3,
        )
        idx = torch.arange(need, device=cloud.device) % n
        return cloud[:, idx], None if features is None else features[:, idx]

    def _flow(self, source, target, theta_2, source_features, target_features):
        cb = self.chunk_bytes
        # Shape descriptors of both frames with shared weights (paper g_1).
        l1_xyz1, l1_f1 = self.sa1(source, source_features, theta_2, cb)  # (B, S1, 3), (B, S1, C1)
        l1_xyz2, l1_f2 = self.sa1(target, target_features, theta_2, cb)
        l2_xyz1, l2_f1 = self.sa2(l1_xyz1, l1_f1, theta_2, cb)  # (B, S2, 3), (B, S2, C2)
        l2_xyz2, l2_f2 = self.sa2(l1_xyz2, l1_f2, theta_2, cb)
        # Relate source to target (paper g_2).
        emb = self.fe(l2_xyz1, l2_xyz2, l2_f1, l2_f2, theta_2, cb)  # (B, S2, Ce)
        # Regress the flow (paper g_3): encode the embedding further, then decode to every point.
        l3_xyz, l3_f = self.sa3(l2_xyz1, emb, theta_2, cb)  # (B, S3, C3)
        l4_xyz, l4_f = self.sa4(l3_xyz, l3_f, theta_2, cb)  # (B, S4, C4)
        u3 = self.su1(l3_xyz, l4_xyz, l3_f, l4_f, theta_2, cb)  # (B, S3, .)
        u2 = self.su2(l2_xyz1, l3_xyz, torch.cat([l2_f1, emb], dim=-1), u3, theta_2, cb)  # (B, S2, .)
        u1 = self.su3(l1_xyz1, l2_xyz1, l1_f1, u2, theta_2, cb)  # (B, S1, .)
        u0 = self.fp(source, l1_xyz1, source_features, u1, theta_2, cb)  # (B, N, .)
        return self.head(u0, theta_2)  # (B, N, 3)

    def _check(self, source, target, source_features, target_features) -> None:
        check_pair(source, target)
        c = self.config.in_features
        for name, feat, cloud in (
            ("source_features", source_features, source),
            ("target_features", target_features, target),
        ):
            if c == 0 and feat is not None:
                raise ValueError(f"{name} given, but the learner was built with in_features = 0.")
            if c > 0:
                if feat is None:
                    raise ValueError(f"The learner expects {c} per-point feature channels: pass {name}.")
                _check_input(feat, name, c)
                if feat.shape[:2] != cloud.shape[:2]:
                    raise ValueError(
                        f"{name} has shape {tuple(feat.shape)}, which does not match its cloud "
                        f"{tuple(cloud.shape)}."
                    )
