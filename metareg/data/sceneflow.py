"""Scene-flow datasets in their public preprocessed formats.

- FlyingThings3DNpz: FlowNet3D's `data_processed_maxcut_35_20k_2k_8192` (TRAIN_*.npz / TEST_*.npz with
  points1, points2, color1, color2, flow, valid_mask1); also FlyingShapes3D, written in that format.
- HPLFlowNetFolders: HPLFlowNet's FlyingThings3D_subset / KITTI_s (folders of pc1.npy, pc2.npy).
- KITTISceneFlowNpz: FlowNet3D's `kitti_rm_ground` (npz with pos1, pos2, gt); also KITTI-like.

Items are dicts of tensors: source (N, 3), target (M, 3), flow (N, 3) float32, mask (N,) bool, and
source_color (N, 3) / target_color (M, 3) float32 where the format has colour.
Files holding NaN / inf are skipped with a warning naming the file.
"""

from __future__ import annotations

import os
import warnings

import numpy as np
import torch
from torch.utils.data import Dataset

from .checks import check_cloud, has_nan, load_npz, require_dir

FT3D_KEYS = ("points1", "points2", "color1", "color2", "flow", "valid_mask1")
KITTI_KEYS = ("pos1", "pos2", "gt")


def _item(source, target, flow, mask, c1=None, c2=None) -> dict:
    out = {
        "source": torch.from_numpy(np.ascontiguousarray(source, np.float32)),
        "target": torch.from_numpy(np.ascontiguousarray(target, np.float32)),
        "flow": torch.from_numpy(np.ascontiguousarray(flow, np.float32)),
        "mask": torch.from_numpy(np.ascontiguousarray(mask, bool)),
    }
    if c1 is not None:
        out["source_color"] = torch.from_numpy(np.ascontiguousarray(c1, np.float32))
        out["target_color"] = torch.from_numpy(np.ascontiguousarray(c2, np.float32))
    return out


def _train_rng(seed: int) -> np.random.Generator:
    # torch's generator differs per epoch and per DataLoader worker and follows torch.manual_seed
    return np.random.default_rng([seed, int(torch.randint(0, 2**62, (1,)).item())])


def _choose(n: int, k: int, rng: np.random.Generator) -> np.ndarray:
    """k indices into n points: without replacement when possible, else all points padded by repetition."""
    if n >= k:
        return rng.choice(n, k, replace=False)
    return np.concatenate([np.arange(n), rng.choice(n, k - n, replace=True)])


def _scan(files, loader) -> list[str]:
    good = []
    for f in files:
        arrays = loader(f)
        if has_nan(*arrays.values()):
            warnings.warn(f"skipping {f}: it contains NaN or inf values.", stacklevel=3)
            continue
        good.append(f)
    return good


class FlyingThings3DNpz(Dataset):
    """FlowNet3D's FlyingThings3D npz files (or FlyingShapes3D), split 'train' (TRAIN_*) or 'test' (TEST_*).

    Training samples num_points per frame independently at random on every access; testing takes the
    first num_points of each frame. mask = valid_mask1 (in view and not occluded in frame 2).
    scan_nan: read every file once at construction and drop those with NaN (the real training set
    holds ~20k files, ~10 GB: scan_nan=False defers the check to access time, where a NaN file is
    replaced, with a warning, by the next file).
    """

    def __init__(
        self, root, split: str = "train", num_points: int = 2048, seed: int = 0, scan_nan: bool = True
    ):
        if split not in ("train", "test"):
            raise ValueError(f"split must be 'train' or 'test', got {split!r}.")
        root = require_dir(root, "FlyingThings3D npz")
        prefix = "TRAIN_" if split == "train" else "TEST_"
        files = sorted(
            os.path.join(root, f) for f in os.listdir(root) if f.startswith(prefix) and f.endswith(".npz")
        )
        if not files:
            raise FileNotFoundError(f"no {prefix}*.npz files in {root} (FlowNet3D FlyingThings3D layout).")
        self.train, self.num_points, self.seed = split == "train", num_points, seed
        self.files = _scan(files, self._load) if scan_nan else files

    def _load(self, path) -> dict:
        z = load_npz(path, FT3D_KEYS)
        p1 = check_cloud(z["points1"], "points1", path, min_points=self.num_points)
        p2 = check_cloud(z["points2"], "points2", path, min_points=self.num_points)
        c1 = check_cloud(z["color1"], "color1", path, num=len(p1))
        c2 = check_cloud(z["color2"], "color2", path, num=len(p2))
        flow = check_cloud(z["flow"], "flow", path, num=len(p1))
        m = np.asarray(z["valid_mask1"]).reshape(-1)
        if len(m) != len(p1) or m.dtype.kind not in "bui":
            raise ValueError(
                f"{path}: 'valid_mask1' must be a boolean array of {len(p1)} entries, "
                f"got {m.dtype} {np.shape(z['valid_mask1'])}."
            )
        return {
            "points1": p1,
            "points2": p2,
            "color1": c1,
            "color2": c2,
            "flow": flow,
            "valid_mask1": m.astype(bool),
        }

    def __len__(self) -> int:
        return len(self.files)

    def __getitem__(self, i: int) -> dict:
        for k in range(len(self.files)):
            z = self._load(self.files[(i + k) % len(self.files)])
            if not has_nan(*z.values()):
                break
            warnings.warn(
                f"skipping {self.files[(i + k) % len(self.files)]}: it contains NaN or inf values.",
                stacklevel=2,
            )
        else:
            raise ValueError(f"every file in {os.path.dirname(self.files[0])} contains NaN values.")
        n = self.num_points
        if self.train:
            rng = _train_rng(self.seed)
            i1 = rng.choice(len(z["points1"]), n, replace=False)
            i2 = rng.choice(len(z["points2"]), n, replace=False)
        else:
            i1 = i2 = np.arange(n)
        return _item(
            z["points1"][i1],
            z["points2"][i2],
            z["flow"][i1],
            z["valid_mask1"][i1],
            z["color1"][i1],
            z["color2"][i2],
        )


class HPLFlowNetFolders(Dataset):
    """HPLFlowNet preprocessing: every folder under root holding pc1.npy and pc2.npy is one frame pair.

    flow = pc2 - pc1 (same-index correspondence), mask all True. Points with depth (z) >= max_depth in
    either frame are dropped (HPLFlowNet's 35 m cut; None keeps all). num_points indices are shared by
    both frames (so correspondence survives): random per access when train, seeded per item otherwise.
    """

    def __init__(
        self, root, train: bool = False, num_points: int = 8192, max_depth: float | None = 35.0, seed: int = 0
    ):
        root = require_dir(root, "HPLFlowNet")
        dirs = sorted(d for d, _, fs in os.walk(root) if "pc1.npy" in fs and "pc2.npy" in fs)
        if not dirs:
            raise FileNotFoundError(f"no folders with pc1.npy and pc2.npy under {root} (HPLFlowNet layout).")
        self.train, self.num_points, self.max_depth, self.seed = train, num_points, max_depth, seed
        self.dirs = []
        for d in dirs:
            pc1, pc2 = self._load(d)
            if has_nan(pc1, pc2):
                warnings.warn(f"skipping {d}: pc1.npy or pc2.npy contains NaN or inf values.", stacklevel=2)
                continue
            self.dirs.append(d)

    def _load(self, d):
        arrs = []
        for name in ("pc1.npy", "pc2.npy"):
            path = os.path.join(d, name)
            try:
                a = np.load(path, allow_pickle=False)
            except Exception as e:
                raise ValueError(f"{path}: not a readable .npy file ({type(e).__name__}: {e}).") from e
            arrs.append(check_cloud(a, name, path))
        if len(arrs[0]) != len(arrs[1]):
            raise ValueError(
                f"{d}: pc1.npy has {len(arrs[0])} points but pc2.npy has {len(arrs[1])}; "
                "HPLFlowNet frames must correspond index by index."
            )
        return arrs

    def __len__(self) -> int:
        return len(self.dirs)

    def __getitem__(self, i: int) -> dict:
        pc1, pc2 = self._load(self.dirs[i])
        if self.max_depth is not None:
            near = (pc1[:, 2] < self.max_depth) & (pc2[:, 2] < self.max_depth)
            if not near.any():
                raise ValueError(f"{self.dirs[i]}: no point is nearer than max_depth={self.max_depth}.")
            pc1, pc2 = pc1[near], pc2[near]
        rng = _train_rng(self.seed) if self.train else np.random.default_rng([self.seed, i])
        idx = _choose(len(pc1), self.num_points, rng)
        pc1, pc2 = pc1[idx], pc2[idx]
        return _item(pc1, pc2, pc2 - pc1, np.ones(len(pc1), bool))


class KITTISceneFlowNpz(Dataset):
    """FlowNet3D's `kitti_rm_ground` (150 npz, keys pos1, pos2, gt), or the KITTI-like synthetic set.

    num_points (16384) per frame, sampled independently per frame and seeded per item (evaluation set);
    frames with fewer points are padded by repetition. flow = gt of the sampled pos1 points; mask all True.
    """

    def __init__(self, root, num_points: int = 16384, seed: int = 0, train: bool = False):
        root = require_dir(root, "KITTI npz")
        files = sorted(os.path.join(root, f) for f in os.listdir(root) if f.endswith(".npz"))
        if not files:
            raise FileNotFoundError(f"no .npz files in {root} (FlowNet3D kitti_rm_ground layout).")
        self.num_points, self.seed, self.train = num_points, seed, train
        self.files = _scan(files, self._load)

    def _load(self, path) -> dict:
        z = load_npz(path, KITTI_KEYS)
        p1 = check_cloud(z["pos1"], "pos1", path)
        p2 = check_cloud(z["pos2"], "pos2", path)
        gt = check_cloud(z["gt"], "gt", path, num=len(p1))
        return {"pos1": p1, "pos2": p2, "gt": gt}

    def __len__(self) -> int:
        return len(self.files)

    def __getitem__(self, i: int) -> dict:
        z = self._load(self.files[i])
        rng = _train_rng(self.seed) if self.train else np.random.default_rng([self.seed, i])
        i1 = _choose(len(z["pos1"]), self.num_points, rng)
        i2 = _choose(len(z["pos2"]), self.num_points, rng)
        return _item(z["pos1"][i1], z["pos2"][i2], z["gt"][i1], np.ones(self.num_points, bool))
