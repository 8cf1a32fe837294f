"""From datasets of pair items to batches: fixed-size sampling, seeded items, step-indexed batches.

Every random choice a training batch depends on is a function of (seed, sample position), never
of hidden state carried between batches. An interrupted run that resumes at step k therefore
sees exactly the batches an uninterrupted run sees from step k on, whatever the number of
DataLoader workers, and each rank of a distributed run takes its own disjoint positions.

Items are dicts of tensors (see :mod:`metareg.data`): source (N, 3), target (M, 3), flow (N, 3),
mask (N,) and optionally source_color, target_color, rotation, translation, correspondence
(N,) int64, label; the
per-point features a model takes from a batch (:func:`batch_features`) are read here for both
training and evaluation.
"""

from __future__ import annotations

import hashlib
import warnings

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, Sampler

from ..core.config import Config
from ..data.noise import remap_correspondence

__all__ = [
    "PAIRINGS",
    "fit_point_count",
    "independent_pairs",
    "with_pairing",
    "SeededItems",
    "StepBatches",
    "collate_pairs",
    "batch_features",
    "step_loader",
    "eval_loader",
]

_SOURCE_KEYS = ("source", "flow", "mask", "source_color")
_TARGET_KEYS = ("target", "target_color")


def mix_seed(*parts: int) -> int:
    """A 63-bit seed from integers, stable across processes and Python versions."""
    digest = hashlib.blake2b(",".join(str(int(p)) for p in parts).encode(), digest_size=8).digest()
    return int.from_bytes(digest, "little") >> 1


def _fill_index(n: int, num_points: int, min_points: int, rng: np.random.Generator, what: str):
    """Indices bringing a cloud of ``n`` points to the input size (None: leave it as it is)."""
    if n == 0:
        raise ValueError(f"The {what} cloud of a pair is empty.")
    if n > num_points:
        return np.sort(rng.choice(n, num_points, replace=False))
    if n < min_points:
        warnings.warn(
            f"The {what} cloud has {n} points, fewer than the {min_points} the model samples; "
            f"repeating random points to reach {num_points}.",
            stacklevel=3,
        )
        return np.concatenate([np.arange(n), rng.choice(n, num_points - n, replace=True)])
    return None


def _take(item: dict, keys, idx: np.ndarray) -> dict:
    index = torch.from_numpy(idx)
    return {k: item[k][index] for k in keys if k in item}


def fit_point_count(item: dict, num_points: int, min_points: int, rng: np.random.Generator) -> dict:
    """Bring each cloud of a pair item to the model's input size.

    A cloud with more than ``num_points`` points is reduced to a random subset of ``num_points``
    (the source's flow, mask and colour follow it). A cloud with at least ``min_points`` (what
    set conv 1 samples) but at most ``num_points`` is left as it is: the learner takes any size.
    A cloud with fewer than ``min_points`` is filled up to ``num_points`` by repeating random
    points, with a warning, since the model cannot sample more centres than there are points.

    How the target is reduced depends on the pair. A pair with one-to-one points (a
    ``correspondence`` (N,) int64, the target index of each source point's moved image, -1 for
    none; :class:`metareg.data.RigidPairs`) keeps them, as the paper's G = R S + t: one subset of
    the source is drawn, and the target keeps the images of the kept source points, filled up to
    ``num_points`` with target points that are the image of no source point (outliers, a crop's
    other part), then with others, and shuffled; the correspondence is re-pointed into the new
    target. A pair without one (scans, scene flow, :func:`independent_pairs`) has each cloud
    reduced by its own independent draw, so that only a fraction of the kept target points are
    images of kept source points.
    """
    out = dict(item)
    n, m = item["source"].shape[0], item["target"].shape[0]
    corr = item.get("correspondence")
    src_idx = _fill_index(n, num_points, min_points, rng, "source")
    if src_idx is not None:
        out.update(_take(item, (*_SOURCE_KEYS, "correspondence"), src_idx))
    if corr is None:
        tgt_idx = _fill_index(m, num_points, min_points, rng, "target")
        if tgt_idx is not None:
            out.update(_take(item, _TARGET_KEYS, tgt_idx))
        return out
    if m == 0:
        raise ValueError("The target cloud of a pair is empty.")
    if m <= num_points:
        tgt_idx = _fill_index(m, num_points, min_points, rng, "target")
        if tgt_idx is None:
            return out
    else:
        kept = out["correspondence"].numpy()
        images = np.unique(kept[kept >= 0])
        rest = np.setdiff1d(np.arange(m), images)
        of_nothing = np.setdiff1d(rest, corr.numpy())  # the image of no source point at all
        others = np.setdiff1d(rest, of_nothing)
        fill = num_points - len(images)
        first = rng.choice(of_nothing, min(fill, len(of_nothing)), replace=False)
        second = rng.choice(others, fill - len(first), replace=False)
        tgt_idx = rng.permutation(np.concatenate([images, first, second]))
    out.update(_take(item, _TARGET_KEYS, tgt_idx))
    out["correspondence"] = torch.from_numpy(remap_correspondence(out["correspondence"].numpy(), tgt_idx, m))
    return out


class IndependentPairs(Dataset):
    """The pairs of ``dataset`` without their correspondences: a loader then reduces source and
    target to the input size by independent draws (see :func:`fit_point_count`)."""

    def __init__(self, dataset: Dataset):
        self.dataset = dataset

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, key) -> dict:
        item = dict(self.dataset[key])
        item.pop("correspondence", None)
        return item


def independent_pairs(dataset: Dataset) -> Dataset:
    """``dataset`` with each pair's clouds sub-sampled independently (pairing 'independent')."""
    return IndependentPairs(dataset)


#: How a loader reduces a pair to the input size: 'one_to_one' keeps the correspondences of pairs
#: that have them (the paper's protocol); 'independent' draws source and target separately.
PAIRINGS = ("one_to_one", "independent")


def with_pairing(dataset: Dataset, pairing: str) -> Dataset:
    """``dataset`` as a loader should reduce it under ``pairing`` (one of :data:`PAIRINGS`)."""
    if pairing not in PAIRINGS:
        raise ValueError(f"pairing must be one of {', '.join(PAIRINGS)}, got {pairing!r}.")
    return independent_pairs(dataset) if pairing == "independent" else dataset


class SeededItems(Dataset):
    """Wraps a pair dataset so that item ``(index, seed)`` is a pure function of its arguments.

    The wrapped dataset's own training randomness draws from torch's global generator; here it
    is seeded per item inside :func:`torch.random.fork_rng`, so the caller's generator (which
    also drives the VAE's sampling) is left exactly as it was.
    """

    def __init__(self, dataset: Dataset, num_points: int, min_points: int):
        self.dataset, self.num_points, self.min_points = dataset, num_points, min_points

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, key) -> dict:
        index, seed = key if isinstance(key, tuple) else (key, mix_seed(key))
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            item = self.dataset[index]
        return fit_point_count(item, self.num_points, self.min_points, np.random.default_rng(seed))


class StepBatches(Sampler):
    """Batches of (index, seed) for steps ``start_step .. total_steps - 1``.

    Sample position p = (step * world + rank) * batch + j walks through epochs of a permutation
    seeded by (seed, epoch); its item seed is mix(seed, p).
    """

    def __init__(
        self,
        size: int,
        batch: int,
        start_step: int,
        total_steps: int,
        seed: int,
        rank: int = 0,
        world: int = 1,
    ):
        if size < 1:
            raise ValueError("The training dataset is empty.")
        self.size, self.batch, self.seed = size, batch, seed
        self.start_step, self.total_steps, self.rank, self.world = start_step, total_steps, rank, world
        self._epoch, self._perm = -1, None

    def __len__(self) -> int:
        return max(0, self.total_steps - self.start_step)

    def _index(self, position: int) -> int:
        epoch, k = divmod(position, self.size)
        if epoch != self._epoch:
            g = torch.Generator().manual_seed(mix_seed(self.seed, epoch))
            self._epoch, self._perm = epoch, torch.randperm(self.size, generator=g)
        return int(self._perm[k])

    def __iter__(self):
        for step in range(self.start_step, self.total_steps):
            base = (step * self.world + self.rank) * self.batch
            yield [(self._index(p), mix_seed(self.seed, 1, p)) for p in range(base, base + self.batch)]


def collate_pairs(items: list[dict]) -> dict:
    """Stack pair items into a batch; clouds of one batch must have equal sizes."""
    keys = items[0].keys()
    out = {}
    for k in keys:
        values = [it[k] for it in items]
        shapes = {tuple(v.shape) for v in values}
        if len(shapes) > 1:
            raise ValueError(
                f"Items of one batch have different '{k}' shapes {sorted(shapes)}; use batch size 1 "
                f"or a dataset with a fixed point count."
            )
        out[k] = torch.stack(values)
    return out


def batch_features(batch: dict, config: Config):
    """The per-point features a model built with ``learner.in_features`` takes from a batch:
    the colours when it takes 3 channels, nothing when it takes coordinates only (colour in the
    data is then ignored, e.g. FlyingThings3D for a model that must also run on KITTI)."""
    if config.learner.in_features == 0:
        return None, None
    if "source_color" not in batch:
        raise ValueError(
            f"The model takes {config.learner.in_features} feature channels per point, "
            f"but the data has no colours."
        )
    return batch["source_color"], batch["target_color"]


def step_loader(
    dataset: Dataset,
    num_points: int,
    min_points: int,
    batch: int,
    start_step: int,
    total_steps: int,
    seed: int,
    num_workers: int = 0,
    rank: int = 0,
    world: int = 1,
) -> DataLoader:
    """The training loader: one batch per step from ``start_step`` on (see :class:`StepBatches`)."""
    sampler = StepBatches(len(dataset), batch, start_step, total_steps, seed, rank, world)
    return _loader(dataset, num_points, min_points, sampler, num_workers)


def _loader(dataset, num_points: int, min_points: int, batches, num_workers: int) -> DataLoader:
    return DataLoader(
        SeededItems(dataset, num_points, min_points),
        batch_sampler=batches,
        num_workers=num_workers,
        collate_fn=collate_pairs,
        # A private generator: creating the iterator must not draw from the global RNG, or a
        # resumed run would shift every later random number.
        generator=torch.Generator(),
    )


def eval_loader(
    dataset: Dataset,
    num_points: int,
    min_points: int,
    batch: int,
    seed: int = 0,
    num_workers: int = 0,
    pairing: str = "one_to_one",
) -> DataLoader:
    """Evaluation loader: every item in order, sub-sampled with a seed fixed per index under
    ``pairing`` (see :data:`PAIRINGS`)."""
    dataset = with_pairing(dataset, pairing)
    keys = [(i, mix_seed(seed, 2, i)) for i in range(len(dataset))]
    batches = [keys[i : i + batch] for i in range(0, len(keys), batch)]
    return _loader(dataset, num_points, min_points, batches, num_workers)
