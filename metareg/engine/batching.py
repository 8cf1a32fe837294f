"""From datasets of pair items to batches: fixed-size sampling, seeded items, step-indexed batches.

Every random choice a training batch depends on is a function of (seed, sample position), never
of hidden state carried between batches. An interrupted run that resumes at step k therefore
sees exactly the batches an uninterrupted run sees from step k on, whatever the number of
DataLoader workers, and each rank of a distributed run takes its own disjoint positions.

Items are dicts of tensors (see :mod:`metareg.data`): source (N, 3), target (M, 3), flow (N, 3),
mask (N,) and optionally source_color, target_color, rotation, translation, label; the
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

__all__ = [
    "fit_point_count",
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


def fit_point_count(item: dict, num_points: int, min_points: int, rng: np.random.Generator) -> dict:
    """Bring each cloud of a pair item to the model's input size.

    A cloud with more than ``num_points`` points is reduced to a random subset of ``num_points``
    (the source's flow, mask and colour follow it). A cloud with at least ``min_points`` (what
    set conv 1 samples) but at most ``num_points`` is left as it is: the learner takes any size.
    A cloud with fewer than ``min_points`` is filled up to ``num_points`` by repeating random
    points, with a warning, since the model cannot sample more centres than there are points.
    """
    out = dict(item)
    for cloud_key, keys in (("source", _SOURCE_KEYS), ("target", _TARGET_KEYS)):
        n = item[cloud_key].shape[0]
        if n == 0:
            raise ValueError(f"The {cloud_key} cloud of a pair is empty.")
        if n > num_points:
            idx = torch.from_numpy(np.sort(rng.choice(n, num_points, replace=False)))
        elif n < min_points:
            warnings.warn(
                f"The {cloud_key} cloud has {n} points, fewer than the {min_points} the model samples; "
                f"repeating random points to reach {num_points}.",
                stacklevel=2,
            )
            idx = torch.from_numpy(
                np.concatenate([np.arange(n), rng.choice(n, num_points - n, replace=True)])
            )
        else:
            continue
        for k in keys:
            if k in item:
                out[k] = item[k][idx]
    return out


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
    dataset: Dataset, num_points: int, min_points: int, batch: int, seed: int = 0, num_workers: int = 0
) -> DataLoader:
    """Evaluation loader: every item in order, sub-sampled with a seed fixed per index."""
    keys = [(i, mix_seed(seed, 2, i)) for i in range(len(dataset))]
    batches = [keys[i : i + batch] for i in range(0, len(keys), batch)]
    return _loader(dataset, num_points, min_points, batches, num_workers)
