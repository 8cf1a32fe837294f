"""Pictures of the data: a grid of clouds per category, and the paper's scene-flow figure.

Matplotlib only (Agg backend, so it works headless). Clouds are (N, 3) arrays.
"""

from __future__ import annotations

import os

import numpy as np


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _load_h5_folder(folder, split: str):
    import h5py

    files = sorted(f for f in os.listdir(folder) if f.startswith(f"ply_data_{split}") and f.endswith(".h5"))
    if not files:
        raise FileNotFoundError(f"no ply_data_{split}*.h5 files in {folder}")
    data, label = [], []
    for name in files:
        with h5py.File(os.path.join(folder, name), "r") as f:
            data.append(f["data"][:])
            label.append(f["label"][:].reshape(-1))
    return np.concatenate(data), np.concatenate(label).astype(np.int64)


def render_category_grid(
    h5_folder_or_arrays,
    path,
    per_category: int = 4,
    split: str = "train",
    names=None,
    max_points: int = 1024,
    view=(20, -60),
) -> str:
    """Render `per_category` clouds of each category as one row of 3-D scatter plots; returns `path`.

    h5_folder_or_arrays: a `modelnet40_ply_hdf5_2048`-style folder, or a tuple (points (n, N, 3),
    labels (n,)). Clouds are drawn y-up (the HDF5 convention).
    """
    plt = _plt()
    if isinstance(h5_folder_or_arrays, (str, os.PathLike)):
        data, label = _load_h5_folder(h5_folder_or_arrays, split)
        names_file = os.path.join(h5_folder_or_arrays, "shape_names.txt")
        if names is None and os.path.exists(names_file):
            names = open(names_file).read().split()
    else:
        data, label = h5_folder_or_arrays
        data, label = np.asarray(data), np.asarray(label).reshape(-1)
    cats = sorted(set(label.tolist()))
    fig = plt.figure(figsize=(1.6 * per_category + 1.2, 1.6 * len(cats)))
    for r, c in enumerate(cats):
        idx = np.flatnonzero(label == c)[:per_category]
        for k, i in enumerate(idx):
            ax = fig.add_subplot(len(cats), per_category, r * per_category + k + 1, projection="3d")
            p = data[i][:max_points]
            # y is up in the HDF5 files; matplotlib's vertical axis is z
            ax.scatter(p[:, 0], -p[:, 2], p[:, 1], s=0.5, c=p[:, 1], cmap="viridis", depthshade=False)
            ax.set_xlim(-1, 1), ax.set_ylim(-1, 1), ax.set_zlim(-1, 1)
            ax.view_init(*view)
            ax.set_axis_off()
            if k == 0:
                ax.set_title(f"{c}: {names[c] if names else c}", fontsize=8, loc="left")
    fig.subplots_adjust(left=0, right=1, bottom=0, top=0.99, wspace=0, hspace=0.05)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)


def render_scene_flow(
    points1,
    points2,
    flow,
    path,
    max_points: int = 4096,
    title: str | None = None,
    view=(20, -70),
    up: str = "z",
) -> str:
    """The paper's scene-flow picture: frame 1 red, frame 2 green, frame 1 + flow blue; returns `path`.

    points1 (N, 3), points2 (M, 3), flow (N, 3): numpy arrays or tensors. up: which data axis is drawn
    vertical: 'z', 'y', or '-y' (camera coordinates with y down, as FlyingThings3D / FlyingShapes3D).
    """
    if up not in ("z", "y", "-y"):
        raise ValueError(f"up must be 'z', 'y' or '-y', got {up!r}.")
    plt = _plt()
    arrays = (points1, points2, flow)
    p1, p2, fl = (np.asarray(a.numpy() if hasattr(a, "numpy") else a, np.float32) for a in arrays)
    rng = np.random.default_rng(0)
    i1 = rng.permutation(len(p1))[:max_points]
    i2 = rng.permutation(len(p2))[:max_points]
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(111, projection="3d")
    for p, col, lab in (
        (p1[i1], "red", "frame 1"),
        (p2[i2], "green", "frame 2"),
        (p1[i1] + fl[i1], "blue", "frame 1 + flow"),
    ):
        x, y, z = p[:, 0], p[:, 1], p[:, 2]
        if up != "z":  # depth (z) becomes the horizontal depth axis
            x, y, z = x, z, (y if up == "y" else -y)
        ax.scatter(x, y, z, s=0.8, c=col, label=lab, depthshade=False, alpha=0.6)
    ax.view_init(*view)
    ax.legend(loc="upper right", markerscale=8)
    if title:
        ax.set_title(title)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return str(path)
