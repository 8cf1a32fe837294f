"""The paper's three noise variants (Sec. 4.1 / Table 3), applied to a pair after the x10 scaling.

A pair here is a dict of numpy arrays: source (N, 3), target (M, 3), flow (N, 3), mask (N,) bool, and
optionally source_color (N, 3), target_color (M, 3), rotation (3, 3), translation (3,).

- 'gd' (G.D. / P.D., position drift): zero-mean Gaussian, std 0.05, added to every source and target point.
  For rigid pairs the flow is re-evaluated at the drifted source point (R x' + t - x'), so
  source + flow == R source + t still holds; for scene-flow pairs the flow is left as it was.
- 'di' (D.I., data incompleteness): pick a random point and keep its 1536 nearest points, independently
  in source and target; flow / mask / colour are cropped with the source.
- 'po' (P.O. / D.O., outliers): 148 points uniform in [-10, 10]^3 appended to source and target, then
  each cloud is shuffled (so no model can find outliers by index); the source's outliers get mask False
  and flow 0.
"""

from __future__ import annotations

import numpy as np

NOISE_KINDS = ("gd", "di", "po")


def position_drift(pair: dict, rng: np.random.Generator, std: float = 0.05) -> dict:
    pair = dict(pair)
    pair["source"] = pair["source"] + rng.normal(0.0, std, pair["source"].shape).astype(np.float32)
    pair["target"] = pair["target"] + rng.normal(0.0, std, pair["target"].shape).astype(np.float32)
    if "rotation" in pair:
        R, t = pair["rotation"], pair["translation"]
        pair["flow"] = (pair["source"] @ R.T + t - pair["source"]).astype(np.float32)
    return pair


def _knn_crop(points: np.ndarray, rng: np.random.Generator, keep: int) -> np.ndarray:
    """Indices (keep,) of the `keep` points nearest to a random point of `points`, in their original order."""
    if keep >= len(points):
        return np.arange(len(points))
    centre = points[rng.integers(len(points))]
    d = ((points - centre) ** 2).sum(1)
    return np.sort(np.argpartition(d, keep - 1)[:keep])


def data_incompleteness(pair: dict, rng: np.random.Generator, keep: int = 1536) -> dict:
    pair = dict(pair)
    i = _knn_crop(pair["source"], rng, keep)
    j = _knn_crop(pair["target"], rng, keep)
    for k in ("source", "flow", "mask", "source_color"):
        if k in pair:
            pair[k] = pair[k][i]
    for k in ("target", "target_color"):
        if k in pair:
            pair[k] = pair[k][j]
    return pair


def outliers(pair: dict, rng: np.random.Generator, count: int = 148, bound: float = 10.0) -> dict:
    pair = dict(pair)
    n, m = len(pair["source"]), len(pair["target"])
    out_s = rng.uniform(-bound, bound, (count, 3)).astype(np.float32)
    out_t = rng.uniform(-bound, bound, (count, 3)).astype(np.float32)
    pair["source"] = np.concatenate([pair["source"], out_s])
    pair["target"] = np.concatenate([pair["target"], out_t])
    pair["flow"] = np.concatenate([pair["flow"], np.zeros((count, 3), np.float32)])
    pair["mask"] = np.concatenate([pair["mask"], np.zeros(count, bool)])
    if "source_color" in pair:
        pair["source_color"] = np.concatenate(
            [pair["source_color"], rng.uniform(0, 1, (count, 3)).astype(np.float32)]
        )
    if "target_color" in pair:
        pair["target_color"] = np.concatenate(
            [pair["target_color"], rng.uniform(0, 1, (count, 3)).astype(np.float32)]
        )
    ps, pt = rng.permutation(n + count), rng.permutation(m + count)
    for k in ("source", "flow", "mask", "source_color"):
        if k in pair:
            pair[k] = pair[k][ps]
    for k in ("target", "target_color"):
        if k in pair:
            pair[k] = pair[k][pt]
    return pair


def apply_noise(pair: dict, kind: str | None, rng: np.random.Generator) -> dict:
    """Apply one noise variant ('gd', 'di', 'po') or none (None / 'none'); returns a new dict."""
    if kind in (None, "none", "clean"):
        return pair
    if kind == "gd":
        return position_drift(pair, rng)
    if kind == "di":
        return data_incompleteness(pair, rng)
    if kind == "po":
        return outliers(pair, rng)
    raise ValueError(f"unknown noise kind {kind!r}; expected one of {NOISE_KINDS} or None.")
