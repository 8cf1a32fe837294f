"""Pairs posed as users' scans are: the training and benchmark data of the ``register`` tool.

The paper's protocol (:class:`metareg.data.RigidPairs`) rotates by Euler angles in [0, 45]
degrees, always positive, and the target is the source's own points moved. A user's two scans
differ by any rotation sign, are sampled independently, overlap partly, carry outliers and
noise, and after a first alignment differ only by a small residual. :class:`PosedPairs` makes
pairs like that from a dataset of clouds (N, 3) in the unit sphere:

- the cloud's points are split at random into two disjoint halves, one for the source and one
  for the target (independent samplings of the same surface, never a shared point);
- rotation: Euler angles about x, y, z each uniform in [-max_angle, max_angle] degrees, or, for
  a ``residual_fraction`` of the pairs, in [-residual_angle, residual_angle] (a residual that a
  second application must close); translation uniform in [-max_translation, max_translation]^3;
- noise: G.D. (Gaussian drift), D.I. (a crop around a random point, independently in source and
  target) and P.O. (outliers uniform in the cloud's bounding cube), each with its own
  probability and a random strength up to the paper's;
- the frame: both clouds are moved by the one similarity transform of :func:`register_frame` of
  the (noisy, cropped) source, exactly what :func:`metareg.register.register` does with a
  user's files, so that training and use see the same inputs.

Items are those of :mod:`metareg.data` (source, target, flow, mask, rotation, translation,
label); rotation and translation are the motion in the normalised frame, flow = R x + t - x at
the source points (0 with mask False at outliers).

For evaluation, ``noise`` fixes one condition ('clean', 'gd', 'di' or 'po', at the paper's
strength) and every item is seeded by (seed, index).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch.utils.data import Dataset

from .modelnet import _points_of, euler_to_matrix

__all__ = ["PosedPairs", "register_frame", "FRAME_RADIUS", "POSED_CONDITIONS"]

#: Model-space size: the robust radius of the source after :func:`register_frame`.
FRAME_RADIUS = 10.0
#: The fixed conditions of an evaluation set.
POSED_CONDITIONS = ("clean", "gd", "di", "po")

# What a robust radius is: the 90th percentile of the distances from the centroid. The maximum
# (the paper's unit-sphere normalisation) is set by a single outlier; a lower quantile is not.
_RADIUS_QUANTILE = 0.9
# A shape's 90th-percentile radius is 0.82 of its largest (SynthShapes40's training shapes:
# median over categories 0.825, 5-95 % of shapes 0.58-0.93); dividing by it keeps model-space
# clouds at about the paper's radius of 10.
_RADIUS_RATIO = 0.82


def register_frame(source: np.ndarray) -> tuple[np.ndarray, float]:
    """The similarity x -> (x - center) * scale that brings a source into model space.

    center is the source's centroid; scale makes its robust radius (the 90th percentile of the
    distances from the centroid, divided by 0.82) equal to 10, the paper's radius. Both clouds of
    a pair are moved by this one transform, so flows in model space are flows in user units
    times scale. Outliers and crops move the centroid and the radius a little; the tool model is
    trained on pairs normalised by this very function, so it has seen those shifts.

    Args:
        source: (N, 3) array, N >= 1.
    Returns:
        center (3,) float64 and scale (float).
    """
    src = np.asarray(source, dtype=np.float64)
    center = src.mean(axis=0)
    radius = float(np.quantile(np.linalg.norm(src - center, axis=1), _RADIUS_QUANTILE)) / _RADIUS_RATIO
    if not radius > 0:
        raise ValueError("source is degenerate: most of its points coincide, so it has no size to normalise.")
    return center, FRAME_RADIUS / radius


class PosedPairs(Dataset):
    """Pairs in users' poses from clouds in the unit sphere (see the module docstring).

    Args:
        clouds: dataset of (N, 3) clouds or items with 'points' (and 'label').
        train: True draws a new pair on every access from torch's generator; False seeds item i
            by (seed, i).
        noise: None for the training mixture; 'clean', 'gd', 'di' or 'po' for one fixed
            condition at the paper's strength (evaluation).
        max_angle, residual_angle (degrees), residual_fraction, max_translation (unit-sphere
        units, x10 in model space): the pose distribution.
        p_gd, p_di, p_po: probabilities of each noise in the training mixture.
    """

    def __init__(
        self,
        clouds: Sequence,
        train: bool,
        seed: int = 0,
        noise: str | None = None,
        max_angle: float = 45.0,
        residual_angle: float = 5.0,
        residual_fraction: float = 0.25,
        max_translation: float = 0.5,
        p_gd: float = 0.5,
        p_di: float = 0.4,
        p_po: float = 0.3,
    ):
        if noise not in (None, *POSED_CONDITIONS):
            raise ValueError(f"noise must be None or one of {', '.join(POSED_CONDITIONS)}, got {noise!r}.")
        self.clouds, self.train, self.seed, self.noise = clouds, train, seed, noise
        self.max_angle, self.residual_angle, self.residual_fraction = (
            max_angle,
            residual_angle,
            residual_fraction,
        )
        self.max_translation = max_translation
        self.p_gd, self.p_di, self.p_po = p_gd, p_di, p_po

    def __len__(self) -> int:
        return len(self.clouds)

    def _rng(self, i: int) -> np.random.Generator:
        if self.train:
            return np.random.default_rng([self.seed, 7, int(torch.randint(0, 2**62, (1,)).item())])
        return np.random.default_rng([self.seed, 7, i])

    def _conditions(self, rng: np.random.Generator) -> tuple[float, float, float]:
        """(drift std, kept fraction, outlier fraction) in the unit sphere's units."""
        if self.noise is not None:  # the paper's strengths: std 0.005 (0.05 at x10), 1536/2048, 148/2048
            return (
                0.005 if self.noise == "gd" else 0.0,
                0.75 if self.noise == "di" else 1.0,
                148 / 2048 if self.noise == "po" else 0.0,
            )
        std = rng.uniform(0.0, 0.01) if rng.random() < self.p_gd else 0.0
        keep = rng.uniform(0.6, 0.95) if rng.random() < self.p_di else 1.0
        out = rng.uniform(0.0, 0.1) if rng.random() < self.p_po else 0.0
        return std, keep, out

    def make_pair(self, points: np.ndarray, rng: np.random.Generator) -> dict:
        """A numpy pair from one (N, 3) unit-sphere cloud (N >= 2)."""
        n = len(points)
        if n < 2:
            raise ValueError(f"a posed pair needs a cloud of at least 2 points, got {n}.")
        order = rng.permutation(n)
        src, tgt = points[order[: n // 2]].astype(np.float64), points[order[n // 2 :]].astype(np.float64)
        limit = self.max_angle
        if self.noise is None and rng.random() < self.residual_fraction:
            limit = self.residual_angle
        R = euler_to_matrix(*np.deg2rad(rng.uniform(-limit, limit, 3)))
        t = rng.uniform(-self.max_translation, self.max_translation, 3)
        tgt = tgt @ R.T + t
        std, keep, out = self._conditions(rng)
        if std > 0:
            src = src + rng.normal(0.0, std, src.shape)
            tgt = tgt + rng.normal(0.0, std, tgt.shape)
        if keep < 1:
            src, tgt = _crop(src, keep, rng), _crop(tgt, keep, rng)
        mask = np.ones(len(src), bool)
        if out > 0:
            src, mask = _add_outliers(src, mask, out, rng)
            tgt, _ = _add_outliers(tgt, np.ones(len(tgt), bool), out, rng)
        # The motion x -> R x + t in the source's frame: with y = (x - c) s, it is y -> R y + t'.
        center, scale = register_frame(src)
        t_frame = (R @ center + t - center) * scale
        src_f, tgt_f = (src - center) * scale, (tgt - center) * scale
        flow = np.where(mask[:, None], src_f @ R.T + t_frame - src_f, 0.0)
        return {
            "source": src_f.astype(np.float32),
            "target": tgt_f.astype(np.float32),
            "flow": flow.astype(np.float32),
            "mask": mask,
            "rotation": R.astype(np.float32),
            "translation": t_frame.astype(np.float32),
        }

    def __getitem__(self, i: int) -> dict:
        points, label = _points_of(self.clouds[i])
        pair = self.make_pair(points, self._rng(i))
        item = {
            k: torch.from_numpy(np.ascontiguousarray(v, dtype=bool if k == "mask" else np.float32))
            for k, v in pair.items()
        }
        if label is not None:
            item["label"] = torch.tensor(label, dtype=torch.int64)
        return item


def _crop(points: np.ndarray, keep: float, rng: np.random.Generator) -> np.ndarray:
    """The ``keep`` fraction of points nearest to a random point of the cloud (D.I.), in order."""
    k = max(1, int(round(keep * len(points))))
    centre = points[rng.integers(len(points))]
    d = ((points - centre) ** 2).sum(1)
    return points[np.sort(np.argpartition(d, k - 1)[:k])]


def _add_outliers(points: np.ndarray, mask: np.ndarray, fraction: float, rng: np.random.Generator):
    """Append fraction x len(points) points uniform in the cloud's bounding cube, then shuffle."""
    count = int(round(fraction * len(points)))
    if count == 0:
        return points, mask
    lo, hi = points.min(0), points.max(0)
    side = (hi - lo).max()
    mid = (hi + lo) / 2
    extra = mid + rng.uniform(-side / 2, side / 2, (count, 3))
    order = rng.permutation(len(points) + count)
    return np.concatenate([points, extra])[order], np.concatenate([mask, np.zeros(count, bool)])[order]
