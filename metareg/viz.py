"""Figures for the tutorial notebooks (matplotlib; every function returns its Figure).

Clouds are (N, 3) arrays or tensors (batch index removed). Colours follow the paper's figures:
source / frame 1 red, target / frame 2 green, source + flow blue.

    fig = plot_registration(source, target, flow, title="F3D")
    fig = plot_vs_paper(rows, PAPER["table2"])
    fig = plot_training_curves("runs/quick/synthshapes40/f3d")
"""

from __future__ import annotations

import csv
import os
import warnings
from pathlib import Path

import numpy as np

__all__ = [
    "as_numpy",
    "read_log",
    "plot_cloud_grid",
    "plot_grouping",
    "plot_registration",
    "plot_training_curves",
    "plot_vs_paper",
    "plot_latents",
    "plot_matrices",
    "render_registration",
    "COLORS",
]

#: Paper colours: source red, target green, warped source blue.
COLORS = {"source": (0.85, 0.1, 0.1), "target": (0.1, 0.65, 0.1), "warped": (0.1, 0.25, 0.9)}

RED, GREEN, BLUE = "#d62728", "#2ca02c", "#1f77b4"


def _plt():
    import matplotlib.pyplot as plt

    return plt


def as_numpy(x) -> np.ndarray:
    """A float64 numpy copy of an array or (detached, CPU) tensor."""
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.asarray(x, dtype=np.float64)


def _scatter(ax, p, color, size=1.0, label=None, alpha=0.7, up="z"):
    p = as_numpy(p)
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    if up == "y":  # y-up data (ModelNet40's HDF5): draw y vertical
        x, y, z = p[:, 0], -p[:, 2], p[:, 1]
    elif up == "-y":  # camera coordinates (FlyingThings3D): y down, z depth
        x, y, z = p[:, 0], p[:, 2], -p[:, 1]
    ax.scatter(x, y, z, s=size, c=color, label=label, alpha=alpha, depthshade=False, linewidths=0)


def _equal(ax, clouds, up="z"):
    pts = np.concatenate([as_numpy(c) for c in clouds])
    if up == "y":
        pts = np.stack([pts[:, 0], -pts[:, 2], pts[:, 1]], 1)
    elif up == "-y":
        pts = np.stack([pts[:, 0], pts[:, 2], -pts[:, 1]], 1)
    centre, half = (pts.max(0) + pts.min(0)) / 2, (pts.max(0) - pts.min(0)).max() / 2
    for setter, c in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), centre):
        setter(c - half, c + half)
    ax.set_box_aspect((1, 1, 1))


def plot_cloud_grid(
    clouds, titles, columns: int = 8, size: float = 1.6, up: str = "y", max_points: int = 1024
):
    """Small 3-D scatter plots of many clouds (e.g. one per category), ``columns`` per row."""
    plt = _plt()
    rows = int(np.ceil(len(clouds) / columns))
    fig = plt.figure(figsize=(size * columns, size * rows))
    for i, (cloud, title) in enumerate(zip(clouds, titles)):
        ax = fig.add_subplot(rows, columns, i + 1, projection="3d")
        p = as_numpy(cloud)[:max_points]
        height = p[:, 1] if up == "y" else p[:, 2]
        _scatter(ax, p, height, size=0.6, up=up, alpha=1.0)
        _equal(ax, [p], up)
        ax.view_init(20, -60)
        ax.set_axis_off()
        ax.set_title(title, fontsize=8, pad=-4)
    fig.subplots_adjust(left=0, right=1, bottom=0, top=0.97, wspace=0, hspace=0.1)
    return fig


def plot_grouping(cloud, centre_idx, neighbour_idx, show: int = 6, up: str = "y"):
    """Farthest point sampling and ball query on one cloud.

    Args:
        cloud: (N, 3). centre_idx: (S,) indices of the sampled centres. neighbour_idx: (S, K)
            ball-query indices into the cloud.
        show: how many centres' groups to colour in the right panel.
    Left: the cloud (grey) and its FPS centres (red). Right: the groups of ``show`` centres.
    """
    plt = _plt()
    p = as_numpy(cloud)
    centre_idx, neighbour_idx = as_numpy(centre_idx).astype(int), as_numpy(neighbour_idx).astype(int)
    fig = plt.figure(figsize=(11, 5))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    _scatter(ax, p, "0.75", size=1.5, up=up, alpha=0.5)
    _scatter(ax, p[centre_idx], RED, size=12, up=up, alpha=1.0, label=f"{len(centre_idx)} FPS centres")
    ax.set_title("farthest point sampling")
    ax.legend(loc="upper right", fontsize=8)
    ax2 = fig.add_subplot(1, 2, 2, projection="3d")
    _scatter(ax2, p, "0.8", size=1.5, up=up, alpha=0.4)
    colours = plt.get_cmap("tab10")
    pick = np.linspace(0, len(centre_idx) - 1, show).astype(int)
    for k, s in enumerate(pick):
        group = np.unique(neighbour_idx[s])
        _scatter(ax2, p[group], [colours(k % 10)], size=10, up=up, alpha=1.0)
        _scatter(ax2, p[centre_idx[s]][None], "black", size=40, up=up, alpha=1.0)
    ax2.set_title(f"ball query: {neighbour_idx.shape[1]} neighbours of {show} centres (black)")
    for a in (ax, ax2):
        _equal(a, [p], up)
        a.view_init(20, -60)
        a.set_axis_off()
    fig.tight_layout()
    return fig


def plot_registration(source, target, flow=None, title: str | None = None, up: str = "z", max_points=4096):
    """The paper's registration picture in two panels sharing one view: before (source red,
    target green) and after (source + flow blue, target green). Without ``flow`` only 'before'."""
    plt = _plt()
    s, g = as_numpy(source), as_numpy(target)
    rng = np.random.default_rng(0)
    si, gi = rng.permutation(len(s))[:max_points], rng.permutation(len(g))[:max_points]
    panels = [("before", [(s[si], RED, "source"), (g[gi], GREEN, "target")])]
    clouds = [s, g]
    if flow is not None:
        w = s + as_numpy(flow)
        clouds.append(w)
        panels.append(("after", [(w[si], BLUE, "source + flow"), (g[gi], GREEN, "target")]))
    fig = plt.figure(figsize=(5 * len(panels), 4.6))
    for k, (name, items) in enumerate(panels):
        ax = fig.add_subplot(1, len(panels), k + 1, projection="3d")
        for p, c, lab in items:
            _scatter(ax, p, c, size=1.5, label=lab, up=up)
        _equal(ax, clouds, up)
        ax.view_init(20, -60)
        ax.set_axis_off()
        ax.set_title(name)
        ax.legend(loc="upper right", fontsize=8, markerscale=6)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


def read_log(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """A CSV log written by :class:`metareg.engine.train.Trainer` as column -> float array ({} if absent)."""
    path = Path(path)
    if not path.is_file():
        return {}
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return {}

    def num(v):
        try:
            return float(v)
        except (TypeError, ValueError):
            return float("nan")

    return {k: np.array([num(r[k]) for r in rows]) for k in rows[0]}


def plot_training_curves(run_dirs, labels=None, terms=("flow", "cycle", "recon", "kl")):
    """Loss terms and EPE over steps of one or more training runs (``train.csv``, ``val.csv``).

    Left: the loss terms of each run (log scale). Right: training-batch EPE (thin) and validation
    EPE (markers) of each run.
    """
    plt = _plt()
    if isinstance(run_dirs, (str, os.PathLike)):
        run_dirs = [run_dirs]
    labels = labels or [Path(d).name for d in run_dirs]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 3.8))
    styles = ["-", "--", ":", "-."]
    for k, (d, lab) in enumerate(zip(run_dirs, labels)):
        train, val = read_log(Path(d) / "train.csv"), read_log(Path(d) / "val.csv")
        if not train:
            continue
        for j, t in enumerate(x for x in terms if x in train):
            ax1.plot(train["step"], train[t], styles[k % 4], color=f"C{j}", label=f"{lab}: {t}")
        line = ax2.plot(train["step"], train["epe"], lw=0.8, alpha=0.6, label=f"{lab}: train batch")[0]
        if val:
            ax2.plot(val["step"], val["epe"], "o-", color=line.get_color(), label=f"{lab}: validation")
    ax1.set_yscale("log")
    ax1.set_xlabel("step"), ax1.set_ylabel("loss term"), ax1.set_title("loss terms")
    ax2.set_xlabel("step"), ax2.set_ylabel("EPE"), ax2.set_title("end-point error")
    for a in (ax1, ax2):
        a.legend(fontsize=7)
        a.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def plot_vs_paper(rows: dict, paper: dict | None = None, metrics=("epe", "acc_0.05", "acc_0.1"), title=None):
    """Grouped bars: for each metric, our value of every method beside the paper's (hatched).

    rows / paper: method -> {metric: value}, as :func:`metareg.engine.evaluate.evaluate` and
    :data:`metareg.reproduce.PAPER` give them.
    """
    plt = _plt()
    paper = paper or {}
    methods = list(rows)
    fig, axes = plt.subplots(1, len(metrics), figsize=(3.6 * len(metrics), 3.4))
    axes = np.atleast_1d(axes)
    width = 0.38
    for ax, m in zip(axes, metrics):
        x = np.arange(len(methods))
        ours = [rows[k].get(m, np.nan) for k in methods]
        theirs = [paper.get(k, {}).get(m, np.nan) for k in methods]
        ax.bar(x - width / 2, ours, width, label="ours (measured)", color=BLUE)
        ax.bar(x + width / 2, theirs, width, label="paper", color="0.7", hatch="//", edgecolor="0.4")
        ax.set_xticks(x, methods, rotation=30, ha="right", fontsize=8)
        ax.set_title(m)
        ax.grid(axis="y", alpha=0.3)
    axes[0].legend(fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


def plot_latents(latents, labels, names=None, title="task codes (PCA)"):
    """2-D PCA projection of latent codes (n, v), one colour per label."""
    plt = _plt()
    z = as_numpy(latents)
    z = z - z.mean(0)
    _, _, vt = np.linalg.svd(z, full_matrices=False)
    xy = z @ vt[:2].T
    labels = as_numpy(labels).astype(int)
    fig, ax = plt.subplots(figsize=(6.5, 5))
    cmap = plt.get_cmap("tab20")
    for k, lab in enumerate(sorted(set(labels.tolist()))):
        sel = labels == lab
        ax.scatter(xy[sel, 0], xy[sel, 1], s=14, color=cmap(k % 20), label=names[lab] if names else lab)
    ax.set_xlabel("PC 1"), ax.set_ylabel("PC 2"), ax.set_title(title)
    ax.legend(fontsize=6, ncol=2, loc="center left", bbox_to_anchor=(1, 0.5))
    fig.tight_layout()
    return fig


def plot_matrices(matrices, titles, suptitle=None, symmetric=True):
    """Heat maps of 2-D arrays side by side (e.g. theta_2 of one layer for different pairs)."""
    plt = _plt()
    mats = [as_numpy(m) for m in matrices]
    vmax = max(float(np.abs(m).max()) for m in mats) or 1.0
    fig, axes = plt.subplots(1, len(mats), figsize=(3.2 * len(mats), 3.2))
    axes = np.atleast_1d(axes)
    for ax, m, t in zip(axes, mats, titles):
        im = ax.imshow(
            m,
            cmap="RdBu_r" if symmetric else "viridis",
            vmin=-vmax if symmetric else None,
            vmax=vmax,
            aspect="auto",
            interpolation="nearest",
        )
        ax.set_title(t, fontsize=9)
        ax.set_xlabel("in")
    axes[0].set_ylabel("out")
    fig.colorbar(im, ax=list(axes), shrink=0.8)
    if suptitle:
        fig.suptitle(suptitle)
    return fig


# --------------------------------------------------------------------------------------------------
# Registration pictures (off-screen pyvista, matplotlib fallback)
# --------------------------------------------------------------------------------------------------
def _subsample(x: np.ndarray, max_points: int, rng: np.random.Generator) -> np.ndarray:
    return x if len(x) <= max_points else x[rng.choice(len(x), max_points, replace=False)]


def render_registration(
    source,
    target,
    warped,
    path: str | os.PathLike,
    max_points: int = 20000,
    backend: str = "auto",
    title: str | None = None,
) -> Path:
    """Draw the registration in the paper's colours and save it as an image; returns the path.

    Two panels share one fixed camera: before (source red, target green) and after (warped source
    blue, target green). pyvista renders off-screen; where it cannot (no pyvista, no OpenGL), the
    same picture is drawn with matplotlib.

    Args:
        source (N, 3), target (M, 3), warped (N, 3): clouds in any units.
        max_points: points drawn per cloud (a seeded random subset beyond that).
        backend: 'auto' (pyvista, falling back to matplotlib), 'pyvista' or 'matplotlib'.
    """
    from .refine import as_cloud

    source, target, warped = (
        as_cloud(x, n) for x, n in ((source, "source"), (target, "target"), (warped, "warped"))
    )
    if backend not in ("auto", "pyvista", "matplotlib"):
        raise ValueError(f"backend must be 'auto', 'pyvista' or 'matplotlib', got {backend!r}.")
    rng = np.random.default_rng(0)
    source, target, warped = (_subsample(x, max_points, rng) for x in (source, target, warped))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if backend in ("auto", "pyvista"):
        try:
            _render_pyvista(source, target, warped, path, title)
            return path
        except Exception as err:  # no pyvista, no OpenGL context, ...: any of them means "fall back"
            if backend == "pyvista":
                raise
            warnings.warn(f"pyvista could not render ({err}); drawing {path} with matplotlib.", stacklevel=2)
    _render_matplotlib(source, target, warped, path, title)
    return path


def _camera(clouds) -> tuple[np.ndarray, float]:
    """Centre of the clouds' bounding box and the radius of the ball around it that holds them all."""
    allpts = np.concatenate(clouds)
    center = (allpts.min(0) + allpts.max(0)) / 2
    return center, float(np.linalg.norm(allpts - center, axis=1).max()) or 1.0


def _render_pyvista(source, target, warped, path: Path, title: str | None) -> None:
    # Off-screen without X: the EGL window avoids VTK's "bad X server connection" noise.
    os.environ.setdefault("PYVISTA_OFF_SCREEN", "true")
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    import pyvista as pv

    center, radius = _camera((source, target, warped))
    # A fixed three-quarter view from +x, +y, +z; VTK's 30 degree view angle sees a ball of radius r
    # whole from r / sin(15 deg).
    direction = np.array([1.1, 0.8, 1.4])
    eye = center + radius / np.sin(np.deg2rad(15)) * direction / np.linalg.norm(direction)
    panels = (
        ("before: source (red), target (green)", (("target", target), ("source", source))),
        ("after: warped source (blue), target (green)", (("target", target), ("warped", warped))),
    )
    plotter = pv.Plotter(off_screen=True, shape=(1, 2), window_size=(1600, 800), border=False)
    try:
        plotter.set_background("white")
        for col, (label, clouds) in enumerate(panels):
            plotter.subplot(0, col)
            for name, pts in clouds:
                plotter.add_points(
                    pv.PolyData(np.ascontiguousarray(pts, dtype=np.float32)),
                    color=COLORS[name],
                    point_size=6,
                    render_points_as_spheres=True,
                )
            plotter.add_text(
                label if title is None or col else f"{title}\n{label}", font_size=11, color="black"
            )
            plotter.camera_position = [tuple(eye), tuple(center), (0.0, 1.0, 0.0)]
        plotter.screenshot(str(path))
    finally:
        plotter.close()


def _render_matplotlib(source, target, warped, path: Path, title: str | None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    center, radius = _camera((source, target, warped))
    fig = plt.figure(figsize=(12, 6))
    panels = (
        ("before: source (red), target (green)", (("target", target), ("source", source))),
        ("after: warped source (blue), target (green)", (("target", target), ("warped", warped))),
    )
    for col, (label, clouds) in enumerate(panels):
        ax = fig.add_subplot(1, 2, col + 1, projection="3d")
        for name, pts in clouds:
            ax.scatter(pts[:, 0], pts[:, 2], pts[:, 1], s=2, color=COLORS[name], label=name, depthshade=False)
        for setlim, i in ((ax.set_xlim, 0), (ax.set_ylim, 2), (ax.set_zlim, 1)):
            setlim(center[i] - radius, center[i] + radius)
        ax.view_init(elev=25, azim=-60)
        ax.set_title(label, fontsize=10)
        ax.legend(loc="upper right", markerscale=4)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
