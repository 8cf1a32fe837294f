"""Parameter and memory arithmetic of a configuration (``python -m metareg describe``).

Memory is estimated, not measured: parameter state is counted exactly (weights, gradients and
Adam's two moments: 16 bytes per float32 parameter), the per-pair generated weights as theta_2,
theta_1 + theta_2 and both their gradients (16 bytes per weight and pair), and activations from
the layer table: every MLP layer keeps about three tensors of its output size for backward
(linear output, batch-norm output, ReLU output), for the forward and the cycle-consistency pass.
"""

from __future__ import annotations

from .config import Config, meta_layer_selected
from .learner import RegistrationLearner
from .meta import TaskEncoder, hypernetwork_parameter_count

__all__ = ["model_summary", "format_summary"]


def _rows_per_layer(config: Config, batch: int) -> dict[str, int]:
    """Rows (points x neighbours x pairs) each learner MLP block runs on, for one forward pass."""
    c, n = config.learner, config.train.num_points
    rows = {
        "sa1": 2 * batch * c.npoint[0] * c.nsample[0],  # both frames
        "sa2": 2 * batch * c.npoint[1] * c.nsample[1],
        "fe": batch * c.npoint[1] * min(c.fe_nsample, c.npoint[1]),
        "sa3": batch * c.npoint[2] * c.nsample[2],
        "sa4": batch * c.npoint[3] * c.nsample[3],
        "su1.mlp": batch * c.npoint[2] * min(c.up_nsample, c.npoint[3]),
        "su1.mlp2": batch * c.npoint[2],
        "su2.mlp": batch * c.npoint[1] * min(c.up_nsample, c.npoint[2]),
        "su2.mlp2": batch * c.npoint[1],
        "su3.mlp": batch * c.npoint[0] * min(c.up_nsample, c.npoint[1]),
        "su3.mlp2": batch * c.npoint[0],
        "fp": batch * n,
        "head": batch * n,
    }
    return rows


def model_summary(config: Config, batch: int | None = None) -> dict:
    """Counts and memory estimates for ``config`` at ``batch`` pairs (default: train.batch_size)."""
    batch = batch or config.train.batch_size
    learner = RegistrationLearner(config.learner)
    shapes = learner.layer_shapes()
    meta_shapes = {k: s for k, s in shapes.items() if meta_layer_selected(k, config.meta.meta_layers)}
    w = sum(o * i for o, i in meta_shapes.values())
    learner_params = sum(p.numel() for p in learner.parameters())
    encoder_params = sum(p.numel() for p in TaskEncoder(config.meta).parameters())

    rows = _rows_per_layer(config, batch)
    act = 0
    for key, (out, _) in shapes.items():
        block = next(b for b in sorted(rows, key=len, reverse=True) if key.startswith(b + "."))
        act += rows[block] * out
    passes = 2 if config.loss.cycle_weight > 0 else 1
    activation_bytes = 3 * 4 * act * passes

    modes = {}
    for mode in ("full", "factorized"):
        hyper = hypernetwork_parameter_count(config.meta, w, mode)
        params = learner_params + encoder_params + hyper
        modes[mode] = {
            "hypernetwork_params": hyper,
            "total_params": params,
            "param_state_bytes": 16 * params,
            "generated_weight_bytes": 16 * batch * w * passes,
            "refused": mode == "full" and hyper > config.meta.full_max_params,
        }
        modes[mode]["train_bytes"] = (
            modes[mode]["param_state_bytes"] + modes[mode]["generated_weight_bytes"] + activation_bytes
        )
    return {
        "preset": config.preset,
        "batch": batch,
        "num_points": config.train.num_points,
        "learner_params": learner_params,
        "task_encoder_params": encoder_params,
        "meta_layers": meta_shapes,
        "meta_weights": w,
        "activation_bytes": activation_bytes,
        "default_mode": config.meta.mode,
        "rank": config.meta.rank,
        "modes": modes,
    }


def _gib(x: int) -> str:
    return f"{x / 2**30:.2f} GiB" if x >= 2**28 else f"{x / 2**20:.1f} MiB"


def format_summary(s: dict) -> str:
    """A human-readable table of :func:`model_summary`."""
    lines = [
        f"preset {s['preset']}: {s['num_points']} points per cloud, batch {s['batch']}",
        f"learner (theta_1)              {s['learner_params']:>15,} parameters",
        f"task encoder f1 (sigma_1)      {s['task_encoder_params']:>15,} parameters",
        f"meta-learned weights w         {s['meta_weights']:>15,} in {len(s['meta_layers'])} layers: "
        + ", ".join(s["meta_layers"]),
        f"activations (estimated)        {_gib(s['activation_bytes']):>15}",
        "",
        f"{'hypernetwork f2 mode':<24}{'f2 parameters':>16}{'train memory (est.)':>22}  notes",
    ]
    for mode, m in s["modes"].items():
        note = []
        if mode == s["default_mode"]:
            note.append("default")
        if mode == "factorized":
            note.append(f"rank {s['rank']}")
        if m["refused"]:
            note.append("refused: above meta.full_max_params")
        lines.append(
            f"{mode:<24}{m['hypernetwork_params']:>16,}{_gib(m['train_bytes']):>22}  {', '.join(note)}"
        )
    lines += [
        "",
        "train memory = parameters, gradients and Adam state (16 B each) + per-pair weights "
        "theta_2 and theta_1 + theta_2 with gradients + activations (3 tensors per MLP layer output, "
        "forward and cycle pass).",
    ]
    return "\n".join(lines)
