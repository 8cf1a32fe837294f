"""The 3D registration meta-learner (paper Sec. 3.3) and the full model.

``TaskEncoder`` (f1) is a VAE that summarises each cloud of a pair as a latent task code;
``HyperNetwork`` (f2) maps the pair's codes [L_S, L_G] to theta_2, the per-pair deltas added to
the learner's weights theta_1 in the layers ``meta.meta_layers`` selects (by default every layer,
as in the paper); ``MetaRegistration`` wires both to the learner.

Parameter arithmetic of f2 that the paper leaves out: its last FC maps the 2048-wide hidden layer
to all w meta-learned weights. With every layer of the paper's learner meta-learned, w = 1,219,232,
so that one FC has ~2.5 billion parameters (9.3 GiB in float32, ~37 GiB with gradients and Adam's
two moments; ``python -m metareg describe --preset paper`` prints the counts). ``mode='full'``
builds it literally and refuses beyond ``meta.full_max_params``. ``mode='factorized'`` (the
default) constrains the same FC to rank r: theta_2 = B (A h) + b with A (r x H) and B (w x r). Any
factorized f2 is a full f2 with last weight B A, so the model class is the literal one restricted
to a rank-r last layer.
"""

from __future__ import annotations

import torch
from torch import nn

from .config import Config, MetaConfig
from .layers import PairGroupNorm, SharedMLP, Theta2
from .learner import RegistrationLearner, check_pair

__all__ = ["TaskEncoder", "HyperNetwork", "MetaRegistration", "hypernetwork_parameter_count"]


class TaskEncoder(nn.Module):
    """VAE f1: PointNet (32, 32, 64) + max-pool -> FC mean / FC log-std (v); decoder FC v -> n x 3.

    The paper writes the std; predicting its logarithm keeps it positive without a constraint.
    """

    def __init__(self, config: MetaConfig | None = None):
        super().__init__()
        c = config or MetaConfig()
        self.pointnet = SharedMLP(3, c.encoder_widths)
        width = self.pointnet.out_channels
        self.mean = nn.Linear(width, c.latent_dim)
        self.log_std = nn.Linear(width, c.latent_dim)
        self.decoder = nn.Linear(c.latent_dim, c.recon_points * 3)
        self.recon_points = c.recon_points

    def encode(self, cloud: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """cloud (B, N, 3) -> mean (B, v), log-std (B, v)."""
        g = self.pointnet(cloud, pool_dim=1)  # (B, C): max-pool over points
        return self.mean(g), self.log_std(g)

    def sample(self, mean: torch.Tensor, log_std: torch.Tensor) -> torch.Tensor:
        """Reparameterised sample L = mean + std * eps while training; the mean in eval mode, so
        that evaluation is deterministic."""
        if not self.training:
            return mean
        return mean + log_std.exp() * torch.randn_like(mean)

    def decode(self, latent: torch.Tensor) -> torch.Tensor:
        """latent (B, v) -> reconstructed cloud (B, n, 3)."""
        return self.decoder(latent).view(latent.shape[0], self.recon_points, 3)

    def forward(self, cloud: torch.Tensor) -> dict[str, torch.Tensor]:
        """cloud (B, N, 3) -> {'mean', 'log_std', 'latent': (B, v), 'recon': (B, n, 3)}."""
        mean, log_std = self.encode(cloud)
        latent = self.sample(mean, log_std)
        return {"mean": mean, "log_std": log_std, "latent": latent, "recon": self.decode(latent)}


def hypernetwork_parameter_count(config: MetaConfig, num_weights: int, mode: str | None = None) -> int:
    """Parameters of f2 for ``num_weights`` (w) meta-learned weights, without building it."""
    mode = mode or config.mode
    dims = [2 * config.latent_dim, *config.hyper_widths]
    trunk = sum(a * b + b for a, b in zip(dims[:-1], dims[1:]))  # FC weights and biases
    hidden = dims[-1]
    if mode == "full":
        return trunk + hidden * num_weights + num_weights
    return trunk + hidden * config.rank + config.rank + config.rank * num_weights + num_weights


class HyperNetwork(nn.Module):
    """f2: [L_S, L_G] (2v) -> FC 128 -> FC 2048 -> FC 2048 -> theta_2 (w weights).

    Args:
        config: widths, output mode and rank (:class:`MetaConfig`).
        layer_shapes: meta-learned learner layers, key -> (out, in), in the order their weights
            are laid out in the flat output.

    The output layer starts at zero, so theta_2 = 0 and training starts from exactly the
    baseline learner's behaviour (with ``meta.pair_scale``, up to each pair's overall activation
    scale before every batch norm). In 'factorized' mode only B starts at zero (A is random), else
    neither factor would receive a gradient.
    """

    def __init__(self, config: MetaConfig, layer_shapes: dict[str, tuple[int, int]]):
        super().__init__()
        self.config = config
        self.layer_shapes = dict(layer_shapes)
        self.num_weights = sum(o * i for o, i in self.layer_shapes.values())
        self.mode = config.mode
        if self.mode == "full":
            need = hypernetwork_parameter_count(config, self.num_weights, "full")
            if need > config.full_max_params:
                factored = hypernetwork_parameter_count(config, self.num_weights, "factorized")
                raise ValueError(
                    f"meta.mode 'full' needs {need:,} hypernetwork parameters for w = "
                    f"{self.num_weights:,} meta-learned weights ({need * 4 / 2**30:.1f} GiB in float32, "
                    f"{need * 16 / 2**30:.1f} GiB with gradients and Adam state), above "
                    f"meta.full_max_params = {config.full_max_params:,}; use meta.mode 'factorized' "
                    f"({factored:,} parameters at rank {config.rank}), fewer meta_layers, or raise the limit."
                )
        # No batch norm here, unlike the learner: with it, a pair's theta_2 depended on the other
        # pairs of its batch in training and on running statistics in evaluation, and the learner
        # amplified the difference layer by layer (cpu preset, 120 steps: validation EPE 6.46
        # with f2 in training mode, 56592 in eval mode). Without it theta_2 is a function of the
        # pair alone, the same in training and evaluation.
        layers: list[nn.Module] = []
        c = 2 * config.latent_dim
        for w in config.hyper_widths:
            layers += [nn.Linear(c, w), nn.ReLU()]
            c = w
        self.trunk = nn.Sequential(*layers)
        if self.mode == "full":
            self.out = nn.Linear(c, self.num_weights)
            nn.init.zeros_(self.out.weight)
            nn.init.zeros_(self.out.bias)
        else:
            self.coeff = nn.Linear(c, config.rank)  # A (and its bias)
            self.basis = nn.Parameter(torch.zeros(config.rank, self.num_weights))  # B^T
            self.bias = nn.Parameter(torch.zeros(self.num_weights))  # b

    def flat(self, latent_source: torch.Tensor, latent_target: torch.Tensor) -> torch.Tensor:
        """L_S, L_G (B, v) -> all meta-learned weights as one (B, w) tensor."""
        h = self.trunk(torch.cat([latent_source, latent_target], dim=-1))  # (B, H)
        if self.mode == "full":
            return self.out(h)
        return torch.addmm(self.bias, self.coeff(h), self.basis)  # (B, r) @ (r, w) + b

    def unflatten(self, flat: torch.Tensor) -> Theta2:
        """(B, w) -> {layer key: (B, out, in)}, in ``layer_shapes`` order."""
        shapes = self.layer_shapes
        # One split rather than a slice per layer: a slice's backward writes a zero-filled
        # (B, w) gradient for every layer (half of a cpu-preset step's time went to those fills),
        # the split's backward concatenates the layer gradients once.
        parts = torch.split(flat, [o * i for o, i in shapes.values()], dim=1)
        return {key: part.view(-1, o, i) for (key, (o, i)), part in zip(shapes.items(), parts)}

    def forward(self, latent_source: torch.Tensor, latent_target: torch.Tensor) -> Theta2:
        """L_S, L_G (B, v) -> theta_2 {layer key: (B, out, in)}."""
        return self.unflatten(self.flat(latent_source, latent_target))

    def as_full_weights(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The literal last FC (w x H weight, w bias) that this f2 is equivalent to."""
        if self.mode == "full":
            return self.out.weight, self.out.bias
        a, a_b = self.coeff.weight, self.coeff.bias  # (r, H), (r,)
        return self.basis.t() @ a, self.basis.t() @ a_b + self.bias


class MetaRegistration(nn.Module):
    """Learner + task encoder + hypernetwork: the paper's model.

    With ``config.meta.enabled`` False it is exactly the paper's F3D baseline: the same learner
    and no theta_2. ``config.learner.architecture`` swaps the learner for FlowNet3D's EM or LM
    ablation (:mod:`metareg.core.baselines`), so that every learned system trains the same way.
    """

    def __init__(self, config: Config | None = None):
        super().__init__()
        config = (config or Config()).validate()
        self.config = config
        if config.learner.architecture == "flownet3d":
            self.learner = RegistrationLearner(config.learner, chunk_bytes=config.chunk_bytes)
        else:
            from .baselines import EarlyMixture, LateMixture

            cls = EarlyMixture if config.learner.architecture == "early_mixture" else LateMixture
            self.learner = cls(config.learner, chunk_bytes=config.chunk_bytes)
        self.meta_enabled = config.meta.enabled
        if self.meta_enabled:
            self.encoder = TaskEncoder(config.meta)
            self.hyper = HyperNetwork(config.meta, self.learner.meta_layer_shapes(config.meta.meta_layers))
            meta_keys = set(self.hyper.layer_shapes)
            for module in self.learner.modules():
                if isinstance(module, SharedMLP):
                    module.pair_scale = config.meta.pair_scale
                    if config.meta.norm == "group":
                        _group_norms(module, meta_keys)
        # The factor on theta_2: 1 but during a warm-up (meta.theta2_warmup), where the trainer
        # sets it step by step.
        self.theta2_scale = 1.0

    def encode_task(self, source: torch.Tensor, target: torch.Tensor) -> dict[str, torch.Tensor]:
        """VAE outputs of both clouds (keys suffixed _s / _g) and theta_2 for the pair."""
        es, eg = self.encoder(source), self.encoder(target)
        out = {f"{k}_s": v for k, v in es.items()} | {f"{k}_g": v for k, v in eg.items()}
        theta_2 = self.hyper(es["latent"], eg["latent"])
        if self.theta2_scale != 1.0:
            theta_2 = {key: self.theta2_scale * delta for key, delta in theta_2.items()}
        out["theta_2"] = theta_2
        return out

    def forward(
        self,
        source: torch.Tensor,
        target: torch.Tensor,
        source_features: torch.Tensor | None = None,
        target_features: torch.Tensor | None = None,
    ) -> dict:
        """source (B, N, 3), target (B, M, 3) -> {'flow': (B, N, 3)} plus, with the meta-learner,
        the VAE outputs ('mean_s', 'log_std_s', 'latent_s', 'recon_s', the same with _g) and
        'theta_2' (layer key -> (B, out, in))."""
        check_pair(source, target)
        out = self.encode_task(source, target) if self.meta_enabled else {}
        out["flow"] = self.learner(source, target, out.get("theta_2"), source_features, target_features)
        return out

    def parameter_groups(self) -> dict[str, int]:
        """Parameter counts of the learner (theta_1), the encoder (sigma_1) and f2 (sigma_2)."""
        count = {"learner": sum(p.numel() for p in self.learner.parameters())}
        if self.meta_enabled:
            count["task_encoder"] = sum(p.numel() for p in self.encoder.parameters())
            count["hypernetwork"] = sum(p.numel() for p in self.hyper.parameters())
        return count


def _group_norms(mlp: SharedMLP, keys: set[str]) -> None:
    """Replace the batch norms after ``mlp``'s meta-learned layers (``keys``) by group norms."""
    for i, (layer, norm) in enumerate(zip(mlp.layers, mlp.norms)):
        if layer.key in keys and isinstance(norm, nn.BatchNorm1d):
            c = norm.num_features
            mlp.norms[i] = PairGroupNorm(c, PairGroupNorm.groups_for(c))
