"""Configuration: dataclasses with presets, YAML load/save, and strict validation.

Presets:
    ``paper``  the exact layer table of the paper's Sec. 4.2 (FlowNet3D's FlyingThings3D widths),
               2048 points, batch 16, v = 128, Adam lr 1e-3 x0.7 every 20000 steps.
    ``cpu``    a reduced learner (fewer points and centres, narrower MLPs, a smaller
               hypernetwork) so that a batch-16 training step runs well under a second on two
               CPU cores. Radii are doubled because the same objects are sampled half as densely.
    ``tiny``   for tests and CI: a few hundred thousand multiply-adds per point.

A configuration file holds only the keys it changes; unknown keys are an error, never ignored:

    preset: cpu
    meta: {latent_dim: 64}
    train: {batch_size: 8}
"""

from __future__ import annotations

import dataclasses
import fnmatch
import re
import typing
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path

__all__ = [
    "LearnerConfig",
    "MetaConfig",
    "LossConfig",
    "TrainConfig",
    "Config",
    "PRESETS",
    "preset",
    "load_config",
    "save_config",
    "config_from_dict",
]


ARCHITECTURES = ("flownet3d", "early_mixture", "late_mixture")


@dataclass(frozen=True)
class LearnerConfig:
    """FlowNet3D (the registration learner g). Defaults: the paper's table (FACTS.md §1)."""

    # 'flownet3d': the learner; 'early_mixture' / 'late_mixture': FlowNet3D's EM and LM
    # ablations (Table 4, see metareg.core.baselines), built from the same widths, never meta-learned.
    architecture: str = "flownet3d"
    npoint: tuple[int, ...] = (1024, 256, 64, 16)  # centres of set conv 1..4
    radius: tuple[float, ...] = (0.5, 1.0, 2.0, 4.0)  # ball radii of set conv 1..4
    nsample: tuple[int, ...] = (16, 16, 8, 8)  # neighbours per ball of set conv 1..4
    sa_widths: tuple[tuple[int, ...], ...] = ((32, 32, 64), (64, 64, 128), (128, 128, 256), (256, 256, 512))
    fe_nsample: int = 64  # kNN of the flow embedding in frame 2
    fe_widths: tuple[int, ...] = (128, 128, 128)
    up_nsample: int = 8  # kNN of every set up-conv
    up_mlp: tuple[tuple[int, ...], ...] = ((), (128, 128, 256), (128, 128, 256))  # up-conv 1..3, before pool
    up_mlp2: tuple[tuple[int, ...], ...] = ((256, 256), (256,), (256,))  # up-conv 1..3, after skip concat
    fp_widths: tuple[int, ...] = (256, 256)  # feature propagation to the input points
    head_widths: tuple[int, ...] = (128, 3)  # FC head; the last layer outputs the flow
    in_features: int = 0  # per-point input features (3 for colour), 0 for coordinates only

    def validate(self) -> None:
        if self.architecture not in ARCHITECTURES:
            raise ValueError(
                f"learner.architecture must be one of {', '.join(ARCHITECTURES)}, got '{self.architecture}'."
            )
        for name in ("npoint", "radius", "nsample", "sa_widths"):
            if len(getattr(self, name)) != 4:
                raise ValueError(
                    f"learner.{name} must have 4 entries (one per set conv), got {getattr(self, name)}."
                )
        for name in ("up_mlp", "up_mlp2"):
            if len(getattr(self, name)) != 3:
                raise ValueError(f"learner.{name} must have 3 entries (one per set up-conv).")
        if any(n < 1 for n in self.npoint) or list(self.npoint) != sorted(self.npoint, reverse=True):
            raise ValueError(f"learner.npoint must be positive and non-increasing, got {self.npoint}.")
        if any(r <= 0 for r in self.radius):
            raise ValueError(f"learner.radius must be positive, got {self.radius}.")
        if any(k < 1 for k in self.nsample) or self.fe_nsample < 1 or self.up_nsample < 1:
            raise ValueError("learner.nsample, fe_nsample and up_nsample must be at least 1.")
        widths = [*self.sa_widths, self.fe_widths, *self.up_mlp2, self.fp_widths, self.head_widths]
        if any(len(w) == 0 for w in widths):
            raise ValueError("learner MLP widths must not be empty (only up_mlp entries may be).")
        if any(c < 1 for w in [*widths, *self.up_mlp] for c in w):
            raise ValueError("learner MLP widths must be positive.")
        if self.head_widths[-1] != 3:
            raise ValueError(f"learner.head_widths must end in 3 (the flow), got {self.head_widths}.")
        if self.in_features < 0:
            raise ValueError(f"learner.in_features must be >= 0, got {self.in_features}.")


@dataclass(frozen=True)
class MetaConfig:
    """The meta-learner: VAE task encoder f1 and hypernetwork f2 (paper Sec. 3.3)."""

    enabled: bool = True  # False: the F3D baseline (the same learner, no theta_2)
    latent_dim: int = 128  # v, the task-distribution dimension (Table 1 sweeps 32..512)
    encoder_widths: tuple[int, ...] = (32, 32, 64)  # PointNet of f1, then max-pool
    recon_points: int = 2048  # n, points the decoder FC v -> n x 3 reconstructs
    hyper_widths: tuple[int, ...] = (128, 2048, 2048)  # hidden FCs of f2, then FC -> w
    # 'full': the literal paper, one FC from the last hidden layer to all w weights.
    # 'factorized': that FC constrained to rank `rank` (w x H = (w x rank)(rank x H)), see
    # metareg.core.meta.HyperNetwork. The default, since 'full' needs ~2.2e9 parameters at paper width.
    mode: str = "factorized"
    rank: int = 64
    # Which learner layers get a theta_2: fnmatch patterns over layer keys (see `describe`).
    # The paper: every layer. g1 and g2 (the set convs, the flow embedding) and g3, whose weights
    # are theta_1^3 + theta_2^3, with its set up-convs, feature propagation and head (Sec. 3.2,
    # 4.2). ("sa*", "fe.*", "su*") leaves the last two out: worse on validation by 0.039 EPE over
    # the last three checks (results/study/README.md).
    meta_layers: tuple[str, ...] = ("*",)
    full_max_params: int = 250_000_000  # 'full' refuses beyond this many f2 parameters (1 GB fp32)
    # True: before each batch norm of a meta-learned layer, divide every pair's activations by
    # their own RMS, so that no pair's theta_2 can make its activations dominate the batch's
    # statistics (see metareg.core.layers.SharedMLP). Not in the paper; False is the paper's
    # learner (and what every checkpoint written before the field existed was trained with).
    pair_scale: bool = False
    # 'group': the batch norms of the meta-learned layers become group norms (32 channel groups or
    # the largest power of two below that divides the width), whose statistics are each pair's own,
    # so no pair's theta_2 can shift another pair's normalisation. Not in the paper; 'batch' is the
    # paper's learner (and every checkpoint written before the field existed).
    norm: str = "batch"
    # Steps with theta_2 off at the start of training, followed by as many over which it is scaled
    # up linearly to its full size (0: no warm-up, the paper's). Why: the learner's batch norms
    # settle on theta_1 alone before any pair's theta_2 can move them. A training schedule, like
    # the learning rate: a model loaded from a checkpoint always uses its full theta_2.
    theta2_warmup: int = 0

    def theta2_scale(self, step: int) -> float:
        """The factor on theta_2 at training step ``step`` under ``theta2_warmup``."""
        w = self.theta2_warmup
        return 1.0 if w == 0 else min(1.0, max(0.0, (step - w) / w))

    def validate(self) -> None:
        if self.latent_dim < 1 or self.recon_points < 1 or self.rank < 1:
            raise ValueError("meta.latent_dim, meta.recon_points and meta.rank must be at least 1.")
        if self.mode not in ("full", "factorized"):
            raise ValueError(f"meta.mode must be 'full' or 'factorized', got '{self.mode}'.")
        if not self.encoder_widths or not self.hyper_widths:
            raise ValueError("meta.encoder_widths and meta.hyper_widths must not be empty.")
        if any(c < 1 for c in (*self.encoder_widths, *self.hyper_widths)):
            raise ValueError("meta widths must be positive.")
        if self.norm not in ("batch", "group"):
            raise ValueError(f"meta.norm must be 'batch' or 'group', got '{self.norm}'.")
        if self.theta2_warmup < 0:
            raise ValueError(f"meta.theta2_warmup must be >= 0 steps, got {self.theta2_warmup}.")


@dataclass(frozen=True)
class LossConfig:
    """Loss weights (paper Sec. 3.4). Unsupervised training: flow_weight 0, chamfer_weight 1."""

    flow_weight: float = 1.0  # mean ||v - v*|| over valid points
    cycle_weight: float = 0.3  # lambda: mean ||v + v'||, v' predicted for (S + v, S)
    chamfer_weight: float = 0.0  # Chamfer(S + v, G), the "unsupervised alignment loss"
    recon_weight: float = 1.0  # VAE reconstruction Chamfer (not given in the paper)
    kl_weight: float = 1e-3  # VAE KL term (not given in the paper)
    # mean over pairs of sum ||theta_2||^2 over the meta-learned layers. Not in the paper (0 is the
    # paper's loss). Batch norms make each layer blind to the scale of its weights theta_1 +
    # theta_2, and meta.pair_scale makes that hold per pair, so nothing else stops theta_2 from
    # growing, which shrinks how far each step turns those weights (results/long/README.md).
    theta_weight: float = 0.0

    def validate(self) -> None:
        for f in fields(self):
            if getattr(self, f.name) < 0:
                raise ValueError(f"loss.{f.name} must be >= 0, got {getattr(self, f.name)}.")
        if self.flow_weight == 0 and self.chamfer_weight == 0:
            raise ValueError("loss.flow_weight and loss.chamfer_weight are both 0: nothing trains the flow.")


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation (paper Sec. 4.2): Adam, lr 1e-3, x0.7 every 20000 steps, batch 16."""

    num_points: int = 2048  # points per cloud fed to the model
    batch_size: int = 16
    lr: float = 1e-3
    lr_decay: float = 0.7
    lr_decay_steps: int = 20000
    steps: int = 100_000  # not given in the paper
    seed: int = 0
    # From this step on, batch norm normalises with its running statistics while training, as at
    # test time, and stops updating them (0: never, the paper's training). Why: the rows of one
    # pair are one object, so a batch of 16 pairs gives noisy statistics; a cpu-preset F3D at
    # 2000 steps has validation EPE 1.61 with running statistics and 2.05 with those of its
    # batch of 16 (results/study/README.md), so the training loss measures a noisier network
    # than the one evaluated.
    bn_freeze_step: int = 0
    # How the loader reduces a training pair to num_points (metareg.engine.batching.PAIRINGS):
    # 'one_to_one' keeps a ModelNet-style pair's target the moved image of the kept source (the
    # paper's G = R S + t); 'independent' sub-samples source and target separately. Part of the
    # configuration so that a checkpoint of one protocol is never reused as one of the other.
    pairing: str = "one_to_one"

    def validate(self) -> None:
        if self.pairing not in ("one_to_one", "independent"):
            raise ValueError(f"train.pairing must be 'one_to_one' or 'independent', got '{self.pairing}'.")
        if self.bn_freeze_step < 0:
            raise ValueError(f"train.bn_freeze_step must be >= 0, got {self.bn_freeze_step}.")
        if self.num_points < 1 or self.batch_size < 1 or self.steps < 0 or self.lr_decay_steps < 1:
            raise ValueError("train.num_points, batch_size and lr_decay_steps must be >= 1, steps >= 0.")
        if self.lr <= 0 or not 0 < self.lr_decay <= 1:
            raise ValueError("train.lr must be > 0 and train.lr_decay in (0, 1].")


@dataclass(frozen=True)
class Config:
    """Everything that defines a model and how it trains; stored in every checkpoint."""

    preset: str = "paper"
    learner: LearnerConfig = field(default_factory=LearnerConfig)
    meta: MetaConfig = field(default_factory=MetaConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    chunk_bytes: int = 256 * 2**20  # distance memory of one neighbour search (metareg.core.ops)

    def validate(self) -> Config:
        self.learner.validate()
        self.meta.validate()
        self.loss.validate()
        self.train.validate()
        if self.learner.architecture != "flownet3d" and self.meta.enabled:
            raise ValueError(
                f"learner.architecture '{self.learner.architecture}' is a baseline without meta-learned "
                f"layers: set meta.enabled: false."
            )
        if self.meta.enabled and 2 * self.meta.theta2_warmup > self.train.steps:
            raise ValueError(
                f"meta.theta2_warmup = {self.meta.theta2_warmup} steps off and as many ramping up exceed "
                f"train.steps = {self.train.steps}: training would end before theta_2 is at full size."
            )
        if self.chunk_bytes < 1:
            raise ValueError(f"chunk_bytes must be positive, got {self.chunk_bytes}.")
        if self.learner.npoint[0] > self.train.num_points:
            raise ValueError(
                f"learner.npoint[0] = {self.learner.npoint[0]} exceeds train.num_points = "
                f"{self.train.num_points}: set conv 1 cannot sample more centres than there are points."
            )
        return self

    def to_dict(self) -> dict:
        return asdict(self)


def meta_layer_selected(key: str, patterns: tuple[str, ...]) -> bool:
    """Whether a learner layer key (e.g. 'su2.mlp2.0') matches any meta_layers pattern."""
    return any(fnmatch.fnmatchcase(key, p) for p in patterns)


_CPU = Config(
    preset="cpu",
    learner=LearnerConfig(
        npoint=(256, 64, 16, 8),
        radius=(1.0, 2.0, 4.0, 8.0),
        nsample=(16, 16, 8, 8),
        sa_widths=((16, 16, 32), (32, 32, 64), (64, 64, 128), (128, 128, 256)),
        fe_nsample=16,
        fe_widths=(64, 64, 64),
        up_nsample=8,
        up_mlp=((), (64, 64, 128), (64, 64, 128)),
        up_mlp2=((128, 128), (128,), (128,)),
        fp_widths=(128, 128),
        head_widths=(64, 3),
    ),
    meta=MetaConfig(latent_dim=128, recon_points=512, hyper_widths=(128, 256, 256), rank=8),
    train=TrainConfig(num_points=512),
)

_TINY = Config(
    preset="tiny",
    learner=LearnerConfig(
        npoint=(64, 32, 16, 8),
        radius=(3.0, 6.0, 12.0, 24.0),
        nsample=(8, 8, 4, 4),
        sa_widths=((8, 8, 16), (16, 16, 32), (32, 32, 32), (32, 32, 64)),
        fe_nsample=8,
        fe_widths=(32, 32, 32),
        up_nsample=4,
        up_mlp=((), (32, 32), (32, 32)),
        up_mlp2=((32,), (32,), (32,)),
        fp_widths=(32, 32),
        head_widths=(32, 3),
    ),
    meta=MetaConfig(
        latent_dim=16, encoder_widths=(16, 16, 32), recon_points=128, hyper_widths=(32, 64, 64), rank=4
    ),
    train=TrainConfig(num_points=128, batch_size=4, steps=200),
)

PRESETS: dict[str, Config] = {"paper": Config(), "cpu": _CPU, "tiny": _TINY}


def preset(name: str) -> Config:
    """A preset configuration by name ('paper', 'cpu', 'tiny')."""
    if name not in PRESETS:
        raise ValueError(f"Unknown preset '{name}'; expected one of {', '.join(PRESETS)}.")
    return PRESETS[name]


def _convert(value, annotation, where: str):
    """Coerce a YAML value to the annotated field type (lists become tuples)."""
    origin = typing.get_origin(annotation)
    if dataclasses.is_dataclass(annotation):
        if not isinstance(value, dict):
            raise ValueError(f"'{where}' must be a mapping, got {value!r}.")
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ValueError(f"'{where}' must be a list, got {value!r}.")
        (inner, *_) = typing.get_args(annotation)
        return tuple(_convert(v, inner, f"{where}[{i}]") for i, v in enumerate(value))
    if annotation is bool:
        if not isinstance(value, bool):
            raise ValueError(f"'{where}' must be true or false, got {value!r}.")
        return value
    if annotation is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"'{where}' must be an integer, got {value!r}.")
        return value
    if annotation is float:
        # PyYAML follows YAML 1.1, where `1e-4` and `1.0e4` are strings; YAML 1.2 and every
        # reader of a config file mean the number. Other strings ('0.5' quoted) stay refused.
        if isinstance(value, str) and _EXPONENT.fullmatch(value):
            return float(value)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"'{where}' must be a number, got {value!r}.")
        return float(value)
    if annotation is str:
        if not isinstance(value, str):
            raise ValueError(f"'{where}' must be a string, got {value!r}.")
        return value
    return value


# a number in exponent notation, the form YAML 1.1 leaves a string (`1e-4`, `2.5e3`)
_EXPONENT = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+")


def _merge(base, overrides: dict, where: str):
    """A copy of dataclass ``base`` with ``overrides`` applied; unknown keys are an error."""
    hints = typing.get_type_hints(type(base))
    known = {f.name for f in fields(base)}
    unknown = sorted(set(overrides) - known)
    if unknown:
        prefix = f"{where}." if where else ""
        raise ValueError(
            f"Unknown configuration key(s) {', '.join(prefix + k for k in unknown)}; "
            f"expected among {', '.join(sorted(known))}."
        )
    changes = {}
    for key, value in overrides.items():
        path = f"{where}.{key}" if where else key
        current = getattr(base, key)
        if dataclasses.is_dataclass(current):
            changes[key] = _merge(current, _convert(value, type(current), path), path)
        else:
            changes[key] = _convert(value, hints[key], path)
    return replace(base, **changes)


def config_from_dict(data: dict) -> Config:
    """A validated Config from a (possibly partial) dict; ``preset`` picks the base."""
    if not isinstance(data, dict):
        raise ValueError(f"A configuration must be a mapping, got {type(data).__name__}.")
    base = preset(data.get("preset", "paper"))
    return _merge(base, {k: v for k, v in data.items() if k != "preset"}, "").validate()


def load_config(path: str | Path) -> Config:
    """Read a YAML configuration file (see the module docstring for the format)."""
    import yaml

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"Configuration file {path} does not exist.")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as err:
        raise ValueError(f"Configuration file {path} is not valid YAML: {err}") from None
    try:
        return config_from_dict(data)
    except ValueError as err:
        raise ValueError(f"{path}: {err}") from None


def save_config(config: Config, path: str | Path) -> None:
    """Write the full, resolved configuration as YAML (loadable by :func:`load_config`)."""
    import yaml

    def plain(x):
        if isinstance(x, dict):
            return {k: plain(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [plain(v) for v in x]
        return x

    Path(path).write_text(yaml.safe_dump(plain(config.to_dict()), sort_keys=False))
