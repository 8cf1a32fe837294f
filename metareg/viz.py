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
    "plot_method_diagram",
    "plot_error_clouds",
    "plot_per_category",
    "plot_noise_sweep",
    "plot_interpolation",
    "plot_ball_vs_knn",
    "plot_against",
    "view_clouds",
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
    """Loss terms and EPE over steps of one or more training runs.

    Each entry of ``run_dirs`` is a run folder (its ``train.csv`` and ``val.csv``) or the path of
    a shipped model without its suffix (``metareg/pretrained/long/synthshapes40/meta_v128``: its
    ``meta_v128.train.csv`` and ``meta_v128.val.csv``). Left: the loss terms of each run (log
    scale). Right: training-batch EPE (thin) and validation EPE (markers) of each run.
    """
    plt = _plt()
    if isinstance(run_dirs, (str, os.PathLike)):
        run_dirs = [run_dirs]
    labels = labels or [Path(d).name for d in run_dirs]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 3.8))
    styles = ["-", "--", ":", "-."]
    for k, (d, lab) in enumerate(zip(run_dirs, labels)):
        d = Path(d)
        logs = (
            (d / "train.csv", d / "val.csv")
            if d.is_dir()
            else (d.with_name(d.name + ".train.csv"), d.with_name(d.name + ".val.csv"))
        )
        train, val = read_log(logs[0]), read_log(logs[1])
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


def plot_method_diagram():
    """The paper's model as a block diagram: the learner g with weights theta_1 + theta_2, the
    task encoder f1 and the hypernetwork f2 that predicts theta_2 from the pair (Eq. 1-2, 6-10)."""
    plt = _plt()
    from matplotlib.patches import FancyBboxPatch

    fig, ax = plt.subplots(figsize=(10, 4.6))
    ax.set_xlim(0, 10), ax.set_ylim(0, 4.6), ax.set_axis_off()

    def box(x, y, w, h, text, color, size=9):
        ax.add_patch(FancyBboxPatch((x, y), w, h, boxstyle="round,pad=0.05", fc=color, ec="0.3", lw=1.0))
        ax.text(x + w / 2, y + h / 2, text, ha="center", va="center", fontsize=size)

    def arrow(a, b, text=None, dy=0.12):
        ax.annotate("", xy=b, xytext=a, arrowprops=dict(arrowstyle="->", lw=1.2, color="0.25"))
        if text:
            ax.text((a[0] + b[0]) / 2, (a[1] + b[1]) / 2 + dy, text, ha="center", fontsize=8)

    box(0.1, 3.3, 1.3, 0.7, "source $S$\n(N, 3)", "#f4c7c3")
    box(0.1, 0.6, 1.3, 0.7, "target $G$\n(M, 3)", "#c8e6c9")
    # meta-learner (top lane)
    box(2.2, 3.2, 2.0, 0.9, "$f_1$: VAE task encoder\nTaskEncoder (Eq. 6-9)", "#fff3c4")
    box(5.0, 3.2, 2.1, 0.9, "$f_2$: hypernetwork\nHyperNetwork (Eq. 10)", "#fff3c4")
    ax.text(4.6, 4.35, "meta-learner $f_\\sigma$ ($\\sigma = \\sigma_1, \\sigma_2$)", ha="center", fontsize=9)
    arrow((1.4, 3.65), (2.2, 3.65))
    arrow((1.4, 0.95), (2.2, 3.35))
    arrow((4.2, 3.65), (5.0, 3.65), "$L_S, L_G$")
    # learner (bottom lane)
    box(2.2, 1.3, 1.5, 1.0, "$g_1$\nset convs 1-2\n(Eq. 3)", "#d6e4f5")
    box(4.1, 1.3, 1.5, 1.0, "$g_2$\nflow embedding\n(Eq. 4)", "#d6e4f5")
    box(6.0, 1.3, 1.7, 1.0, "$g_3$\nset convs 3-4, up-convs,\nhead (Eq. 5)", "#d6e4f5")
    ax.text(
        4.95,
        0.95,
        "learner $g_{(\\theta_1, \\theta_2)}$: every layer a MetaLinear",
        ha="center",
        fontsize=9,
    )
    arrow((1.4, 3.45), (2.2, 2.1))
    arrow((1.4, 0.95), (2.2, 1.5))
    arrow((3.7, 1.8), (4.1, 1.8))
    arrow((5.6, 1.8), (6.0, 1.8))
    box(8.3, 1.45, 1.5, 0.7, "flow $v$ (N, 3)\n$S' = S + v$", "#d9d2e9")
    arrow((7.7, 1.8), (8.3, 1.8))
    # theta_2 into every block of the learner
    box(7.5, 3.3, 2.3, 0.7, "$\\theta = \\theta_1 + \\theta_2$\n(per pair, Eq. 2)", "#eeeeee")
    arrow((7.1, 3.65), (7.5, 3.65), "$\\theta_2$")
    for x in (2.95, 4.85, 6.85):
        ax.annotate(
            "",
            xy=(x, 2.3),
            xytext=(8.2, 3.3),
            arrowprops=dict(arrowstyle="->", lw=0.8, color="0.5", ls="--", connectionstyle="arc3,rad=0.1"),
        )
    fig.tight_layout()
    return fig


def plot_error_clouds(clouds, errors, titles, mask=None, up: str = "z", vmax=None, max_points=8192):
    """Clouds coloured by per-point error, one panel per cloud, on one colour scale.

    Args:
        clouds: list of (N, 3) clouds (e.g. the source of one pair for every method).
        errors: list of (N,) per-point errors ||v - v*||, one per cloud.
        mask: optional (N,) bool (shared by all panels): points outside it (not scored, e.g.
            occluded) are drawn small and grey.
        vmax: top of the colour scale (default: the 98th percentile over all panels).
    """
    plt = _plt()
    clouds, errors = [as_numpy(c) for c in clouds], [as_numpy(e) for e in errors]
    m = np.ones(len(clouds[0]), bool) if mask is None else as_numpy(mask).astype(bool)
    if vmax is None:
        vmax = float(np.percentile(np.concatenate([e[m] for e in errors]), 98)) or 1.0
    rng = np.random.default_rng(0)
    keep = rng.permutation(len(clouds[0]))[:max_points]
    fig = plt.figure(figsize=(4.6 * len(clouds) + 0.8, 4.4))
    sc = None
    for k, (p, e, t) in enumerate(zip(clouds, errors, titles)):
        ax = fig.add_subplot(1, len(clouds), k + 1, projection="3d")
        sel, off = keep[m[keep]], keep[~m[keep]]
        if len(off):
            _scatter(ax, p[off], "0.8", size=0.8, up=up, alpha=0.5)
        q = p[sel]
        x, y, z = q[:, 0], q[:, 1], q[:, 2]
        if up == "y":
            x, y, z = q[:, 0], -q[:, 2], q[:, 1]
        elif up == "-y":
            x, y, z = q[:, 0], q[:, 2], -q[:, 1]
        size = 5.0 if len(sel) <= 1500 else 2.0  # sparse clouds need larger dots to be seen
        sc = ax.scatter(
            x, y, z, s=size, c=e[sel], cmap="inferno_r", vmin=0, vmax=vmax, depthshade=False, linewidths=0
        )
        _equal(ax, [p], up)
        ax.view_init(20, -60)
        ax.set_axis_off()
        ax.set_title(t, fontsize=10)
    fig.subplots_adjust(left=0, right=0.9, bottom=0.02, top=0.92, wspace=0.02)
    cax = fig.add_axes([0.92, 0.15, 0.015, 0.7])
    fig.colorbar(sc, cax=cax, label="per-point error $\\|v - v^*\\|$")
    return fig


def plot_per_category(names, rows: dict, ylabel: str = "EPE", title=None, paper: dict | None = None):
    """Grouped bars per category: rows maps a method to its values, one per name; ``paper``
    maps a method to one overall value drawn as a dashed line in the method's colour."""
    plt = _plt()
    methods = list(rows)
    colours = {m: c for m, c in zip(methods, ["0.55", BLUE, "#ff7f0e", GREEN])}
    x = np.arange(len(names))
    width = 0.8 / len(methods)
    fig, ax = plt.subplots(figsize=(max(8, 0.45 * len(names) + 2), 3.6))
    for k, m in enumerate(methods):
        ax.bar(x + (k - (len(methods) - 1) / 2) * width, rows[m], width, label=m, color=colours[m])
    for m, v in (paper or {}).items():
        ax.axhline(v, color=colours.get(m, "0.3"), ls="--", lw=1, label=f"{m}, paper (all categories)")
    ax.set_xticks(x, names, rotation=60, ha="right", fontsize=8)
    ax.set_ylabel(ylabel)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8, ncol=2)
    if title:
        ax.set_title(title)
    fig.tight_layout()
    return fig


def plot_noise_sweep(sweeps: dict, paper: dict | None = None, title=None):
    """EPE against noise strength, one panel per kind of noise.

    Args:
        sweeps: kind label -> (x label, strengths, {method: EPEs}); the paper's strength should be
            among the strengths.
        paper: kind label -> (strength, {method: EPE}) drawn as hollow markers.
    """
    plt = _plt()
    fig, axes = plt.subplots(1, len(sweeps), figsize=(4.0 * len(sweeps), 3.4))
    axes = np.atleast_1d(axes)
    styles = {0: ("o-", "0.45"), 1: ("s-", BLUE), 2: ("^-", "#ff7f0e")}
    for ax, (kind, (xlabel, xs, methods)) in zip(axes, sweeps.items()):
        for k, (m, ys) in enumerate(methods.items()):
            fmt, c = styles[k % 3]
            ax.plot(xs, ys, fmt, color=c, label=f"{m} (measured)", ms=4)
            if paper and kind in paper and m in paper[kind][1]:
                ax.plot(
                    [paper[kind][0]],
                    [paper[kind][1][m]],
                    fmt[0],
                    mfc="none",
                    mec=c,
                    ms=9,
                    mew=1.5,
                    label=f"{m}, paper",
                )
        if len(xs) > 1 and xs[0] > xs[-1]:  # e.g. points kept: draw the noise growing to the right
            ax.invert_xaxis()
        ax.set_xlabel(xlabel), ax.set_title(kind), ax.grid(alpha=0.3)
    axes[0].set_ylabel("EPE")
    axes[0].legend(fontsize=7)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


def plot_interpolation(cloud, centres, centre_values, values, up: str = "y"):
    """3-NN interpolation: a scalar known only at the centres (left) carried to every point
    (right) by the inverse-distance-weighted mean of its three nearest centres.

    Args: cloud (N, 3); centres (S, 3); centre_values (S,); values (N,) the interpolated ones.
    """
    plt = _plt()
    p, c = as_numpy(cloud), as_numpy(centres)
    cv, v = as_numpy(centre_values), as_numpy(values)
    lo, hi = float(min(cv.min(), v.min())), float(max(cv.max(), v.max()))
    fig = plt.figure(figsize=(10.5, 4.6))
    for k, (pts, vals, t, s) in enumerate(
        ((c, cv, f"known at {len(c)} centres", 16), (p, v, f"3-NN interpolation to all {len(p)} points", 5))
    ):
        ax = fig.add_subplot(1, 2, k + 1, projection="3d")
        if k == 0:
            _scatter(ax, p, "0.8", size=2.0, up=up, alpha=0.5)
        q = pts
        x, y, z = q[:, 0], q[:, 1], q[:, 2]
        if up == "y":
            x, y, z = q[:, 0], -q[:, 2], q[:, 1]
        sc = ax.scatter(
            x, y, z, s=s, c=vals, cmap="viridis", vmin=lo, vmax=hi, depthshade=False, linewidths=0
        )
        _equal(ax, [p], up)
        ax.view_init(20, -60)
        ax.set_axis_off()
        ax.set_title(t, fontsize=10)
    fig.subplots_adjust(left=0, right=0.9, wspace=0.02)
    fig.colorbar(sc, cax=fig.add_axes([0.92, 0.15, 0.015, 0.7]))
    return fig


def plot_ball_vs_knn(cloud, centres, ball_idx, knn_idx, radius: float, up: str = "y"):
    """Ball query against kNN around the same centres.

    Args: cloud (N, 3); centres (S, 3); ball_idx, knn_idx (S, K) neighbour indices into the cloud.
    Left: the distinct points each ball holds (at most K, all within ``radius``; the first in index
    order). Right: the K nearest points, however far they reach.
    """
    plt = _plt()
    p, c = as_numpy(cloud), as_numpy(centres)
    ball_idx, knn_idx = as_numpy(ball_idx).astype(int), as_numpy(knn_idx).astype(int)
    colours = plt.get_cmap("tab10")
    fig = plt.figure(figsize=(10.5, 4.8))
    for k, (idx, t) in enumerate(
        (
            (ball_idx, f"ball query, r = {radius:g}, first {ball_idx.shape[1]}"),
            (knn_idx, f"{knn_idx.shape[1]} nearest"),
        )
    ):
        ax = fig.add_subplot(1, 2, k + 1, projection="3d")
        _scatter(ax, p, "0.8", size=2.0, up=up, alpha=0.5)
        for s in range(len(c)):
            group = np.unique(idx[s])
            reach = np.linalg.norm(p[group] - c[s], axis=1).max()
            _scatter(
                ax,
                p[group],
                [colours(s % 10)],
                size=9,
                up=up,
                alpha=1.0,
                label=f"{len(group)} distinct, reach {reach:.2f}",
            )
            _scatter(ax, c[s][None], "black", size=30, up=up, alpha=1.0)
        _equal(ax, [p], up)
        ax.view_init(20, -60)
        ax.set_axis_off()
        ax.set_title(t, fontsize=10)
        ax.legend(fontsize=7, loc="upper right", markerscale=1.5)
    fig.tight_layout()
    return fig


def plot_against(x, series: dict, xlabel: str, ylabel: str, logx: bool = False, title=None, paper=None):
    """Lines of ``series`` (label -> values over ``x``); ``paper`` (label -> values) dashed grey."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.6, 3.4))
    for label, ys in series.items():
        ax.plot(x, ys, "o-", label=label, ms=4)
    for label, ys in (paper or {}).items():
        ax.plot(x, ys, "s--", color="0.55", label=label, ms=4)
    if logx:
        ax.set_xscale("log", base=2)
        ax.set_xticks(list(x), [str(v) for v in x])
    ax.set_xlabel(xlabel), ax.set_ylabel(ylabel), ax.grid(alpha=0.3), ax.legend(fontsize=8)
    if title:
        ax.set_title(title)
    fig.tight_layout()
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


_VIEW_JS = """
(function () {
  const data = %(data)s, cv = document.getElementById("%(id)s"), ctx = cv.getContext("2d");
  const W = cv.width, H = cv.height, shown = data.map(() => true);
  let yaw = 0.5, pitch = 0.35, zoom = 1, drag = null, lo = [1e9, 1e9, 1e9], hi = [-1e9, -1e9, -1e9];
  data.forEach(d => { for (let i = 0; i < d.xyz.length; i++) {
    lo[i %% 3] = Math.min(lo[i %% 3], d.xyz[i]); hi[i %% 3] = Math.max(hi[i %% 3], d.xyz[i]); } });
  const c = [0, 1, 2].map(k => (lo[k] + hi[k]) / 2);
  let r = 0;  // the radius of the sphere around the centre that holds every point: no turn leaves the frame
  data.forEach(d => { for (let i = 0; i < d.xyz.length; i += 3) r = Math.max(r, Math.hypot(
    d.xyz[i] - c[0], d.xyz[i + 1] - c[1], d.xyz[i + 2] - c[2])); });
  r = r || 1;
  function draw() {
    ctx.fillStyle = "#ffffff"; ctx.fillRect(0, 0, W, H);
    const cy = Math.cos(yaw), sy = Math.sin(yaw), cp = Math.cos(pitch), sp = Math.sin(pitch);
    const s = zoom * 0.45 * Math.min(W, H) / r, pts = [];
    data.forEach((d, k) => { if (!shown[k]) return;
      for (let i = 0; i < d.xyz.length / 3; i++) {
        const x = d.xyz[3 * i] - c[0], y = d.xyz[3 * i + 1] - c[1], z = d.xyz[3 * i + 2] - c[2];
        const x1 = cy * x + sy * z, z1 = -sy * x + cy * z;
        pts.push([x1, cp * y - sp * z1, sp * y + cp * z1, d.colors[i] || d.color]); } });
    pts.sort((a, b) => a[2] - b[2]);
    for (const q of pts) { ctx.fillStyle = q[3];
      ctx.fillRect(W / 2 + q[0] * s - %(ps)s / 2, H / 2 - q[1] * s - %(ps)s / 2, %(ps)s, %(ps)s); }
  }
  cv.onmousedown = e => { drag = [e.clientX, e.clientY]; };
  window.addEventListener("mouseup", () => { drag = null; });
  cv.onmousemove = e => { if (!drag) return;
    yaw += (e.clientX - drag[0]) * 0.01; pitch += (e.clientY - drag[1]) * 0.01;
    drag = [e.clientX, e.clientY]; draw(); };
  cv.onwheel = e => { e.preventDefault(); zoom *= Math.exp(-e.deltaY * 0.001); draw(); };
  const legend = document.getElementById("%(id)s-legend");
  data.forEach((d, k) => { const l = document.createElement("label"), b = document.createElement("input");
    b.type = "checkbox"; b.checked = true; b.onchange = () => { shown[k] = b.checked; draw(); };
    l.style.marginRight = "1em"; l.style.color = d.color; l.append(b, " " + d.name); legend.append(l); });
  draw();
})();
"""


def view_clouds(
    clouds: dict,
    values: dict | None = None,
    up: str = "y",
    size: int = 480,
    point_size: int = 3,
    title: str | None = None,
):
    """An interactive 3D view of point clouds: drag to turn, wheel to zoom, tick a cloud on or off.

    clouds: name -> (N, 3) cloud, drawn in the paper's colours for the names 'source', 'target'
    and 'source + flow' (red, green, blue), else in matplotlib's cycle. values: name -> (N,)
    per-point values (e.g. the error ||v - v*||) that colour that cloud instead, on one inferno
    scale over all of them (light: small, dark: large). up: the axis drawn upwards ('y', '-y' or 'z').

    Returns an IPython HTML object: a canvas and a few dozen lines of plain JavaScript with the
    points embedded, no library and no network, so it works offline. JupyterLab runs it in the
    notebook and nbconvert's HTML pages (the book) when they are opened; a viewer that runs no
    JavaScript (the repository's web page) shows only its text.
    """
    import json
    import uuid

    from IPython.display import HTML
    from matplotlib import colormaps
    from matplotlib.colors import Normalize, to_hex

    if up not in ("y", "-y", "z"):
        raise ValueError(f"up must be 'y', '-y' or 'z', got {up!r}.")
    values = {k: as_numpy(v).reshape(-1) for k, v in (values or {}).items()}
    scale = (
        Normalize(min(float(v.min()) for v in values.values()), max(float(v.max()) for v in values.values()))
        if values
        else None
    )
    named = {"source": RED, "target": GREEN, "source + flow": BLUE}
    data = []
    for k, (name, cloud) in enumerate(clouds.items()):
        xyz = as_numpy(cloud).reshape(-1, 3).astype(float)  # (N, 3)
        xyz = {"y": xyz, "-y": xyz * [1, -1, -1], "z": xyz[:, [0, 2, 1]] * [1, 1, -1]}[up]
        colors = [to_hex(colormaps["inferno_r"](scale(v))) for v in values[name]] if name in values else []
        data.append(
            {
                "name": name,
                "color": named.get(name, f"C{k}") if not colors else "#333333",
                "colors": colors,
                "xyz": [round(float(x), 4) for x in xyz.reshape(-1)],
            }
        )
    for d in data:
        if d["color"].startswith("C"):
            d["color"] = to_hex(d["color"])
    view = f"view-{uuid.uuid4().hex[:8]}"
    heading = f"<div style='font-weight:bold'>{title}</div>" if title else ""
    scale_note = (
        f"<span style='font-size:85%'> colour: {scale.vmin:.3g} (light) to {scale.vmax:.3g} (dark)</span>"
        if scale
        else ""
    )
    script = _VIEW_JS % {"data": json.dumps(data), "id": view, "ps": int(point_size)}
    return HTML(
        f"<div>{heading}<canvas id='{view}' width='{size}' height='{size}' "
        f"style='border:1px solid #ddd; cursor:grab'></canvas>"
        f"<div id='{view}-legend' style='font-family:sans-serif; font-size:90%'>{scale_note}</div>"
        f"<script>{script}</script></div>"
    )
