"""Checkpoints: atomic writes, safe loads, and the resolved configuration inside.

A checkpoint is a plain dict saved with ``torch.save`` and read back with
``torch.load(..., weights_only=True)``, so a file from the internet cannot run code: only tensors,
numbers, strings, lists and dicts are accepted. Keys:

    format   "metareg-checkpoint-1"
    config   the resolved configuration (``Config.to_dict()``)
    model    the model's state dict
    step     optimisation steps done
    optimizer, scheduler, rng   training state (absent in a model-only export)
    extra    free-form metadata (numbers, strings)
    provenance   where the run came from: {"started": the first process's
             :func:`metareg.engine.provenance.provenance`, "processes": one entry per process of a
             resumed run}; absent in checkpoints written before it existed
"""

from __future__ import annotations

import os
import pickle
import tempfile
from pathlib import Path

import torch

from ..core.config import Config, config_from_dict

__all__ = [
    "FORMAT",
    "save_checkpoint",
    "load_checkpoint",
    "load_model",
    "model_from_checkpoint",
    "export_model",
]

FORMAT = "metareg-checkpoint-1"


def save_checkpoint(path: str | Path, state: dict) -> None:
    """Write ``state`` (see the module docstring) to ``path`` atomically.

    The file is written next to its destination, flushed to disk and renamed over it, so a
    process killed mid-write leaves the previous checkpoint intact.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    state = {"format": FORMAT, **state}
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(state, f)
            f.flush()
            os.fsync(f.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp creates 0600; a checkpoint is an ordinary file
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def load_checkpoint(path: str | Path, map_location="cpu") -> dict:
    """Read a checkpoint safely (``weights_only=True``); clear errors for bad files."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"Checkpoint {path} does not exist.")
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError:
        raise ValueError(
            f"Checkpoint {path} holds objects other than tensors and plain data (a pickled payload) "
            f"and was refused without running it."
        ) from None
    except (RuntimeError, EOFError, OSError) as err:
        raise ValueError(f"Checkpoint {path} is truncated or not a PyTorch file: {err}") from None
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise ValueError(f"{path} is not a metareg checkpoint (no '{FORMAT}' format tag).")
    for key in ("config", "model"):
        if key not in state:
            raise ValueError(f"Checkpoint {path} has no '{key}' entry.")
    return state


def model_from_checkpoint(state: dict, path: str | Path = "checkpoint"):
    """Build the model a loaded checkpoint describes and load its weights."""
    from ..core.meta import MetaRegistration

    try:
        config = config_from_dict(state["config"])
    except ValueError as err:
        raise ValueError(f"Checkpoint {path} carries an invalid configuration: {err}") from None
    model = MetaRegistration(config)
    own, theirs = set(model.state_dict()), set(state["model"])
    if own != theirs:
        missing, unexpected = sorted(own - theirs)[:3], sorted(theirs - own)[:3]
        raise ValueError(
            f"Checkpoint {path} does not match the architecture its configuration describes "
            f"(missing {missing}, unexpected {unexpected})."
        )
    try:
        model.load_state_dict(state["model"])
    except RuntimeError as err:
        raise ValueError(
            f"Checkpoint {path} has weights of the wrong shape: {str(err).splitlines()[-1]}"
        ) from None
    return model


def load_model(path: str | Path, device: str | torch.device = "cpu", expect: Config | None = None):
    """The model stored in a checkpoint, in eval mode on ``device``.

    Args:
        expect: if given, refuse a checkpoint whose configuration's learner or meta-learner
            differs from it (e.g. evaluating with the wrong preset).
    Returns:
        (model, checkpoint dict).
    """
    state = load_checkpoint(path)
    model = model_from_checkpoint(state, path)
    if expect is not None:
        for part in ("learner", "meta"):
            if getattr(expect, part) != getattr(model.config, part):
                raise ValueError(f"Checkpoint {path} was trained with a different {part} configuration.")
    return model.to(device).eval(), state


def export_model(checkpoint: str | Path, out: str | Path, extra: dict | None = None) -> Path:
    """A model-only copy of a training checkpoint (no optimiser, scheduler or random state),
    as shipped in ``metareg/pretrained``; ``extra`` (plain data) is stored beside the weights."""
    state = load_checkpoint(checkpoint)
    model = {"config": state["config"], "model": state["model"], "step": state["step"], "extra": extra or {}}
    if "provenance" in state:  # where the run came from (metareg.engine.provenance) travels with its weights
        model["provenance"] = state["provenance"]
    save_checkpoint(out, model)
    return Path(out)
