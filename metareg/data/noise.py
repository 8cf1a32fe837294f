"""The paper's three noise variants (Sec. 4.1 / Table 3), applied to a pair after the x10 scaling.

A pair here is a dict of numpy arrays: source (N, 3), target (M, 3), flow (N, 3), mask (N,) bool, and
optionally source_color (N, 3), target_color (M, 3), rotation (3, 3), translation (3,) and
correspondence (N,) int64 (the index in the target of each source point's moved image, -1 where it
has none; see :class:`metareg.data.RigidPairs`). Every variant keeps the correspondence true.

- 'gd' (G.D. / P.D., position drift): zero-mean Gaussian, std 0.05, added to every source and target point.
  For rigid pairs the flow is re-evaluated at the drifted source point (R x' + t - x'), so
  source + flow == R source + t still holds; for scene-flow pairs the flow is left as it was.
- 'di' (D.I., data incompleteness), the paper's sentence "we randomly choose a point and keep its
  nearest 1536 points from both the source and target point set": one random source point c is the
  centre; the source keeps its 1536 points nearest to c, the target its 1536 points nearest to c's
  moved position c + flow(c) (R c + t for rigid pairs). Both crops cover the same part of the shape
  (for a rigid pair without drift, exactly the same points).
- 'di2' (D.I. with two centres): a random point of the source and, independently, one of the target,
  each cloud keeping its 1536 points nearest to its own centre; the crops mostly cover different
  parts of the shape. Not the paper's reading; kept for comparison (Table 3's second D.I. row).
- 'po' (P.O. / D.O., outliers): 148 points uniform in [-10, 10]^3 appended to source and target, then
  each cloud is shuffled (so no model can find outliers by index); the source's outliers get mask False
  and flow 0.

Flow / mask / colour are cropped and shuffled with the source, target colours with the target.
"""

from __future__ import annotations

import numpy as np

NOISE_KINDS = ("gd", "di", "di2", "po")

_SOURCE_KEYS = ("source", "flow", "mask", "source_color")
_TARGET_KEYS = ("target", "target_color")


def position_drift(pair: dict, rng: np.random.Generator, std: float = 0.05) -> dict:
    pair = dict(pair)
    pair["source"] = pair["source"] + rng.normal(0.0, std, pair["source"].shape).astype(np.float32)
    pair["target"] = pair["target"] + rng.normal(0.0, std, pair["target"].shape).astype(np.float32)
    if "rotation" in pair:
        R, t = pair["rotation"], pair["translation"]
        pair["flow"] = (pair["source"] @ R.T + t - pair["source"]).astype(np.float32)
    return pair


def _nearest(points: np.ndarray, centre: np.ndarray, keep: int) -> np.ndarray:
    """Indices (keep,) of the ``keep`` points (N, 3) nearest to ``centre`` (3,), in their original order."""
    if keep >= len(points):
        return np.arange(len(points))
    d = ((points - centre) ** 2).sum(1)
    return np.sort(np.argpartition(d, keep - 1)[:keep])


def _knn_crop(points: np.ndarray, rng: np.random.Generator, keep: int) -> np.ndarray:
    """Indices (keep,) of the `keep` points nearest to a random point of `points`, in their original order."""
    if keep >= len(points):
        return np.arange(len(points))
    return _nearest(points, points[rng.integers(len(points))], keep)


def remap_correspondence(
    correspondence: np.ndarray, target_index: np.ndarray, target_size: int
) -> np.ndarray:
    """A correspondence (N,) into an old target of ``target_size`` points, re-pointed into the new
    target ``old_target[target_index]``: -1 where a source point's image was dropped."""
    new_position = np.full(target_size + 1, -1, np.int64)  # the extra slot maps -1 to -1
    new_position[target_index] = np.arange(len(target_index))
    return new_position[correspondence]


def _select(pair: dict, source_index: np.ndarray, target_index: np.ndarray) -> dict:
    """The pair with its source reduced / reordered to ``source_index`` and its target to
    ``target_index``, the correspondence following both."""
    out = dict(pair)
    for k in _SOURCE_KEYS:
        if k in pair:
            out[k] = pair[k][source_index]
    for k in _TARGET_KEYS:
        if k in pair:
            out[k] = pair[k][target_index]
    if "correspondence" in pair:
        out["correspondence"] = remap_correspondence(
            pair["correspondence"][source_index], target_index, len(pair["target"])
        )
    return out


def data_incompleteness(pair: dict, rng: np.random.Generator, keep: int = 1536) -> dict:
    """D.I. with one centre (the paper's reading): a random source point c; the source keeps its
    ``keep`` points nearest to c, the target its ``keep`` points nearest to c + flow(c), where c
    went. Flow, mask and colours follow their clouds."""
    c = rng.integers(len(pair["source"]))
    centre = pair["source"][c]
    moved = centre + pair["flow"][c]  # R c + t for a rigid pair
    i = _nearest(pair["source"], centre, keep)
    j = _nearest(pair["target"], moved, keep)
    return _select(pair, i, j)


def data_incompleteness_two_centres(pair: dict, rng: np.random.Generator, keep: int = 1536) -> dict:
    """D.I. with two independent centres: source and target each keep their ``keep`` points nearest
    to a random point of their own (the crops mostly cover different parts of the shape)."""
    i = _knn_crop(pair["source"], rng, keep)
    j = _knn_crop(pair["target"], rng, keep)
    return _select(pair, i, j)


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
    if "correspondence" in pair:  # outliers are the image of nothing
        pair["correspondence"] = np.concatenate([pair["correspondence"], np.full(count, -1, np.int64)])
    ps, pt = rng.permutation(n + count), rng.permutation(m + count)
    return _select(pair, ps, pt)


def apply_noise(pair: dict, kind: str | None, rng: np.random.Generator) -> dict:
    """Apply one noise variant ('gd', 'di', 'di2', 'po') or none (None / 'none'); returns a new dict."""
    if kind in (None, "none", "clean"):
        return pair
    if kind == "gd":
        return position_drift(pair, rng)
    if kind == "di":
        return data_incompleteness(pair, rng)
    if kind == "di2":
        return data_incompleteness_two_centres(pair, rng)
    if kind == "po":
        return outliers(pair, rng)
    raise ValueError(f"unknown noise kind {kind!r}; expected one of {NOISE_KINDS} or None.")
