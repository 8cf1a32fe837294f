"""ModelNet40 readers and the rigid registration pairs of the paper (Sec. 4.1, DCP convention).

Clouds (ModelNet40H5, ModelNet40Off) yield {'points': (N, 3) float32 in the unit sphere, 'label': int64}.
RigidPairs turns any such dataset into registration pairs, dicts of tensors:
    source (N, 3) float32, target (N, 3) float32, flow (N, 3) float32, mask (N,) bool,
    rotation (3, 3) float32, translation (3,) float32, correspondence (N,) int64, label () int64
with, for every original source point x, R x + t its position in the target, all in [-10, 10] units:
target[correspondence[i]] is the moved source[i] (before noise), the one-to-one pairs of the paper.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence

import h5py
import numpy as np
import torch
from torch.utils.data import Dataset

from ..io import read_mesh
from .checks import require_dir
from .noise import apply_noise
from .synthshapes import MODELNET40_CATEGORIES

SEEN_LABELS = tuple(range(0, 20))
UNSEEN_LABELS = tuple(range(20, 40))


def _label_set(categories) -> set[int] | None:
    if categories is None:
        return None
    out = set()
    for c in categories:
        if isinstance(c, str):
            if c not in MODELNET40_CATEGORIES:
                raise ValueError(f"unknown ModelNet40 category {c!r}.")
            c = MODELNET40_CATEGORIES.index(c)
        out.add(int(c))
    return out


def _h5_files(root: str, split: str) -> list[str]:
    """The split's .h5 files: from <split>_files.txt (entries resolved by basename), else by glob."""
    listing = os.path.join(root, f"{split}_files.txt")
    if os.path.exists(listing):
        names = [ln.strip() for ln in open(listing) if ln.strip()]
        files = [os.path.join(root, os.path.basename(n)) for n in names]
        for f in files:
            if not os.path.exists(f):
                raise FileNotFoundError(f"{listing} lists {os.path.basename(f)}, but {f} does not exist.")
    else:
        files = sorted(
            os.path.join(root, f)
            for f in os.listdir(root)
            if f.startswith(f"ply_data_{split}") and f.endswith(".h5")
        )
    if not files:
        raise FileNotFoundError(f"no ply_data_{split}*.h5 files (nor {split}_files.txt) in {root}.")
    return files


def _read_h5(path: str, with_normals: bool):
    try:
        f = h5py.File(path, "r")
    except Exception as e:  # OSError for truncated / non-HDF5 files
        raise ValueError(f"{path}: not a readable HDF5 file ({type(e).__name__}: {e}).") from e
    with f:
        for k in ("data", "label"):
            if k not in f:
                raise ValueError(
                    f"{path}: missing dataset '{k}'; expected 'data' (n, N, 3) and 'label' (n, 1)."
                )
        data, label = f["data"][:], f["label"][:]
        normal = f["normal"][:] if with_normals and "normal" in f else None
    if data.dtype.kind != "f" or data.ndim != 3 or data.shape[2] != 3:
        raise ValueError(
            f"{path}: 'data' must be a float array of shape (n, N, 3), got {data.dtype} {data.shape}."
        )
    if data.shape[1] == 0:
        raise ValueError(f"{path}: 'data' holds empty clouds (shape {data.shape}).")
    if label.dtype.kind not in "iu" or label.reshape(len(label), -1).shape != (len(data), 1):
        raise ValueError(
            f"{path}: 'label' must be integers of shape (n, 1) with n = {len(data)}, "
            f"got {label.dtype} {label.shape}."
        )
    label = label.reshape(-1).astype(np.int64)
    if label.min(initial=0) < 0 or label.max(initial=0) >= 40:
        raise ValueError(f"{path}: labels must lie in [0, 40), got range [{label.min()}, {label.max()}].")
    if normal is not None and normal.shape != data.shape:
        raise ValueError(f"{path}: 'normal' must have the shape of 'data' {data.shape}, got {normal.shape}.")
    return data.astype(np.float32), label, normal


class ModelNet40H5(Dataset):
    """The `modelnet40_ply_hdf5_2048` release (or SynthShapes40 written in its layout).

    root: the folder holding ply_data_*.h5 and *_files.txt. categories: labels or names to keep (None: all).
    Items: {'points': (num_points, 3) float32, 'label': () int64, ['normal': (num_points, 3) float32]}.
    """

    def __init__(
        self,
        root,
        split: str = "train",
        categories: Iterable | None = None,
        num_points: int = 2048,
        with_normals: bool = False,
    ):
        if split not in ("train", "test"):
            raise ValueError(f"split must be 'train' or 'test', got {split!r}.")
        root = require_dir(root, "ModelNet40 HDF5")
        self.files = _h5_files(root, split)
        keep = _label_set(categories)
        data, label, normal = [], [], []
        for path in self.files:
            d, lab, n = _read_h5(path, with_normals)
            if d.shape[1] < num_points:
                raise ValueError(
                    f"{path}: clouds have {d.shape[1]} points, fewer than num_points={num_points}."
                )
            sel = np.ones(len(lab), bool) if keep is None else np.isin(lab, sorted(keep))
            data.append(d[sel, :num_points])
            label.append(lab[sel])
            if with_normals:
                if n is None:
                    raise ValueError(f"{path}: with_normals=True but the file has no 'normal' dataset.")
                normal.append(n[sel, :num_points].astype(np.float32))
        self.data = np.concatenate(data)
        self.label = np.concatenate(label)
        self.normal = np.concatenate(normal) if with_normals else None

    def __len__(self) -> int:
        return len(self.data)

    def __getitem__(self, i: int) -> dict:
        item = {
            "points": torch.from_numpy(self.data[i]),
            "label": torch.tensor(self.label[i], dtype=torch.int64),
        }
        if self.normal is not None:
            item["normal"] = torch.from_numpy(self.normal[i])
        return item


# --------------------------------------------------------------------------------------------------
# Raw OFF meshes
# --------------------------------------------------------------------------------------------------


def read_off(path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (V, 3) float64 and triangles (F, 3) int64 of an OFF file, by :func:`metareg.io.read_mesh`.

    That is trimesh's OFF reader (polygons become triangle fans). It also reads ModelNet's quirk, the
    counts straight after the keyword on the first line ("OFF490 518 0"): it splits the text at "OFF"
    before reading the counts. A file that holds fewer vertices or faces than those counts (cut short)
    is refused. Errors are one sentence naming the file.
    """
    return read_mesh(path)


def sample_mesh(
    verts: np.ndarray, faces: np.ndarray, num_points: int, rng: np.random.Generator
) -> np.ndarray:
    """(num_points, 3) float32 points uniform by area on a triangle mesh, normalised to the unit sphere."""
    tri = verts[faces]  # (F, 3, 3)
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    if not area.sum() > 0:
        raise ValueError("mesh has zero surface area.")
    f = rng.choice(len(faces), num_points, p=area / area.sum())
    u, v = rng.random(num_points), rng.random(num_points)
    flip = u + v > 1  # fold the unit square onto the triangle
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    p = tri[f, 0] + u[:, None] * (tri[f, 1] - tri[f, 0]) + v[:, None] * (tri[f, 2] - tri[f, 0])
    p = p - p.mean(0)
    return (p / np.linalg.norm(p, axis=1).max()).astype(np.float32)


class ModelNet40Off(Dataset):
    """Raw ModelNet40: root/<category>/<split>/*.off, each sampled to num_points by area (seeded per item).

    Items as ModelNet40H5. Sampled clouds are cached in memory (a mesh is parsed once).
    """

    def __init__(
        self,
        root,
        split: str = "train",
        categories: Iterable | None = None,
        num_points: int = 2048,
        seed: int = 0,
    ):
        root = require_dir(root, "ModelNet40 OFF")
        keep = _label_set(categories)
        self.files, self.labels = [], []
        for lab, name in enumerate(MODELNET40_CATEGORIES):
            if keep is not None and lab not in keep:
                continue
            d = os.path.join(root, name, split)
            if not os.path.isdir(d):
                continue
            for f in sorted(os.listdir(d)):
                if f.lower().endswith(".off"):
                    self.files.append(os.path.join(d, f))
                    self.labels.append(lab)
        if not self.files:
            raise FileNotFoundError(
                f"no <category>/{split}/*.off files under {root} (ModelNet40 OFF layout)."
            )
        self.num_points, self.seed = num_points, seed
        self._cache: dict[int, np.ndarray] = {}

    def __len__(self) -> int:
        return len(self.files)

    def __getitem__(self, i: int) -> dict:
        if i not in self._cache:
            v, f = read_off(self.files[i])
            try:
                self._cache[i] = sample_mesh(v, f, self.num_points, np.random.default_rng([self.seed, i]))
            except ValueError as e:
                raise ValueError(f"{self.files[i]}: {e}") from e
        return {
            "points": torch.from_numpy(self._cache[i]),
            "label": torch.tensor(self.labels[i], dtype=torch.int64),
        }


# --------------------------------------------------------------------------------------------------
# Rigid pairs
# --------------------------------------------------------------------------------------------------


def euler_to_matrix(ax: float, ay: float, az: float) -> np.ndarray:
    """R = Rx(ax) Ry(ay) Rz(az), angles in radians: rotate about z, then y, then x, in fixed axes (as DCP)."""
    cx, sx, cy, sy, cz, sz = np.cos(ax), np.sin(ax), np.cos(ay), np.sin(ay), np.cos(az), np.sin(az)
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return Rx @ Ry @ Rz


def _points_of(item) -> tuple[np.ndarray, int | None]:
    if isinstance(item, dict):
        p, lab = item["points"], item.get("label")
    else:
        p, lab = item, None
    p = p.numpy() if isinstance(p, torch.Tensor) else np.asarray(p)
    lab = None if lab is None else int(lab)
    return p.astype(np.float32), lab


class RigidPairs(Dataset):
    """Registration pairs built from a dataset of clouds, exactly as the paper / DCP.

    For a cloud S (N, 3) in the unit sphere: Euler angles about x, y, z each U[0, max_angle] degrees,
    t ~ U[-max_translation, max_translation]^3, G = R S + t, flow = R x + t - x (before any permutation);
    then source and target are permuted independently (flow and mask with the source), everything is
    scaled by `scale` (10: [-10, 10]) and the optional noise ('gd', 'di', 'di2', 'po') is applied.
    The pair keeps its one-to-one points: ``correspondence[i]`` is the index in the target of the
    image of source point i (-1 where noise left it none: a crop, an outlier), so that a loader
    reducing the pair to fewer points can keep the target the moved image of the kept source
    (:func:`metareg.engine.batching.fit_point_count`).

    train=True draws a new pair on every access from torch's generator (so it differs per epoch and per
    DataLoader worker and follows torch.manual_seed); train=False seeds each item by (seed, index), so
    every evaluation, and every instance, sees identical pairs.
    """

    def __init__(
        self,
        clouds: Sequence,
        train: bool,
        seed: int = 0,
        noise: str | None = None,
        max_angle: float = 45.0,
        max_translation: float = 0.5,
        scale: float = 10.0,
    ):
        self.clouds, self.train, self.seed, self.noise = clouds, train, seed, noise
        self.max_angle, self.max_translation, self.scale = max_angle, max_translation, scale
        if noise not in (None, "none", "clean", "gd", "di", "di2", "po"):
            raise ValueError(f"unknown noise kind {noise!r}; expected 'gd', 'di', 'di2', 'po' or None.")

    def __len__(self) -> int:
        return len(self.clouds)

    def _rng(self, i: int) -> np.random.Generator:
        if self.train:
            return np.random.default_rng([self.seed, int(torch.randint(0, 2**62, (1,)).item())])
        return np.random.default_rng([self.seed, i])

    def make_pair(self, points: np.ndarray, rng: np.random.Generator) -> dict:
        """Numpy pair (see class doc) from one (N, 3) cloud."""
        angles = np.deg2rad(rng.uniform(0.0, self.max_angle, 3))
        R = euler_to_matrix(*angles).astype(np.float32)
        t = rng.uniform(-self.max_translation, self.max_translation, 3).astype(np.float32)
        target = points @ R.T + t
        flow = target - points  # ground truth BEFORE permuting
        p1, p2 = rng.permutation(len(points)), rng.permutation(len(points))
        # source position a holds point p1[a], whose image sits where p2 put it
        where = np.empty(len(points), np.int64)
        where[p2] = np.arange(len(points))
        s = np.float32(self.scale)
        pair = {
            "source": points[p1] * s,
            "target": target[p2] * s,
            "flow": flow[p1] * s,
            "mask": np.ones(len(points), bool),
            "rotation": R,
            "translation": t * s,
            "correspondence": where[p1],
        }
        return apply_noise(pair, self.noise, rng)

    def __getitem__(self, i: int) -> dict:
        points, label = _points_of(self.clouds[i])
        pair = self.make_pair(points, self._rng(i))
        dtypes = {"mask": bool, "correspondence": np.int64}
        item = {
            k: torch.from_numpy(np.ascontiguousarray(v, dtype=dtypes.get(k, np.float32)))
            for k, v in pair.items()
        }
        if label is not None:
            item["label"] = torch.tensor(label, dtype=torch.int64)
        return item


def modelnet40_pairs(
    root, setting: str = "unseen", noise: str | None = None, seed: int = 0, fmt: str = "h5", **kw
) -> tuple[RigidPairs, RigidPairs]:
    """(train pairs, test pairs) for a paper setting.

    setting: 'unseen' (train split of labels 0-19, test split of labels 20-39, Table 2), or 'seen'
    (all 40 categories in both). fmt: 'h5' (ModelNet40H5) or 'off' (ModelNet40Off).
    """
    cls = {"h5": ModelNet40H5, "off": ModelNet40Off}.get(fmt)
    if cls is None:
        raise ValueError(f"fmt must be 'h5' or 'off', got {fmt!r}.")
    if setting == "unseen":
        tr, te = SEEN_LABELS, UNSEEN_LABELS
    elif setting == "seen":
        tr = te = None
    else:
        raise ValueError(f"setting must be 'unseen' or 'seen', got {setting!r}.")
    train = RigidPairs(cls(root, "train", categories=tr, **kw), train=True, seed=seed, noise=noise)
    test = RigidPairs(cls(root, "test", categories=te, **kw), train=False, seed=seed, noise=noise)
    return train, test
