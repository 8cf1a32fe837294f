"""Input checks shared by the loaders: every error is one sentence naming the file and what was expected."""

from __future__ import annotations

import os

import numpy as np


def require_dir(path, what: str) -> str:
    """Raise FileNotFoundError unless `path` is a folder."""
    if not os.path.isdir(path):
        raise FileNotFoundError(f"{what} folder {os.fspath(path)!r} does not exist (or is not a folder).")
    return os.fspath(path)


def check_cloud(arr, key: str, path, min_points: int = 1, num: int | None = None) -> np.ndarray:
    """Check that arr[key] is a non-empty (N, 3) floating array; returns it as float32.

    num: the required N, when it must match another array of the same file.
    """
    a = np.asarray(arr)
    if a.dtype.kind != "f":
        raise ValueError(f"{path}: '{key}' must be a floating-point array, got dtype {a.dtype}.")
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"{path}: '{key}' must have shape (N, 3), got {tuple(a.shape)}.")
    if len(a) < min_points:
        raise ValueError(f"{path}: '{key}' is an empty cloud ({len(a)} points, need at least {min_points}).")
    if num is not None and len(a) != num:
        raise ValueError(f"{path}: '{key}' has {len(a)} points but must have {num} to match the first frame.")
    return a.astype(np.float32, copy=False)


def check_keys(keys, required, path) -> None:
    missing = [k for k in required if k not in keys]
    if missing:
        raise ValueError(
            f"{path}: missing key(s) {missing}; expected keys {list(required)}, found {sorted(keys)}."
        )


def load_npz(path, required) -> dict:
    """Load an .npz into a dict of arrays, with clear errors for corrupt files and missing keys."""
    try:
        with np.load(path, allow_pickle=False) as z:
            check_keys(z.files, required, path)
            return {k: z[k] for k in z.files}
    except ValueError:
        raise
    except Exception as e:  # zipfile.BadZipFile, OSError, EOFError, ...
        raise ValueError(f"{path}: not a readable .npz file ({type(e).__name__}: {e}).") from e


def has_nan(*arrays) -> bool:
    return any(np.asarray(a).dtype.kind == "f" and not np.isfinite(a).all() for a in arrays)
