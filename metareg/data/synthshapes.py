"""SynthShapes40: a procedural stand-in for ModelNet40, written in the `modelnet40_ply_hdf5_2048` layout.

Each of the 40 ModelNet40 categories (same names, same label order) has a parametric mesh generator
that assembles trimesh primitives into parts (an airplane is a fuselage, swept wings, a tail and
optional engines; a chair is a seat, a back, legs and optional arms, ...). Proportions, part counts
and details are drawn from a seeded generator, so every shape in a category differs.

A shape is turned into a cloud like the public release: 2048 points sampled uniformly by area
(`trimesh.sample.sample_surface`), normals taken from the sampled faces, centred and divided by the
largest radius (unit sphere). Meshes are built z-up and turned y-up at the end, as in the HDF5 release.

Files written by `generate_synthshapes40(root)`:
    ply_data_train0.h5 ... / ply_data_test0.h5 ...  (at most 2048 shapes each, shuffled)
        data (n, 2048, 3) float32, label (n, 1) uint8, normal (n, 2048, 3) float32, faceId (n, 2048) int32
    shape_names.txt, train_files.txt, test_files.txt (listing data/modelnet40_ply_hdf5_2048/<file>,
    like the real release)
"""

from __future__ import annotations

import os
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor

import h5py
import numpy as np
import trimesh

MODELNET40_CATEGORIES = (
    "airplane bathtub bed bench bookshelf bottle bowl car chair cone cup curtain desk door dresser "
    "flower_pot glass_box guitar keyboard lamp laptop mantel monitor night_stand person piano plant "
    "radio range_hood sink sofa stairs stool table tent toilet tv_stand vase wardrobe xbox"
).split()

SHAPES_PER_FILE = 2048  # the public release also splits at 2048 shapes per file

# --------------------------------------------------------------------------------------------------
# Primitive helpers (all z-up, metres-ish; the final normalisation removes absolute scale)
# --------------------------------------------------------------------------------------------------


def _box(ext, pos=(0, 0, 0), rot: np.ndarray | None = None) -> trimesh.Trimesh:
    m = trimesh.creation.box(extents=np.asarray(ext, float))
    if rot is not None:
        m.apply_transform(rot)
    m.apply_translation(pos)
    return m


def _rod(p0, p1, r: float, sections: int = 12) -> trimesh.Trimesh:
    """Cylinder of radius r between two points."""
    return trimesh.creation.cylinder(radius=r, segment=np.array([p0, p1], float), sections=sections)


def _cyl(r: float, h: float, pos=(0, 0, 0), axis: str = "z", sections: int = 24) -> trimesh.Trimesh:
    m = trimesh.creation.cylinder(radius=r, height=h, sections=sections)
    m.apply_transform(_axis_rot(axis))
    m.apply_translation(pos)
    return m


def _sphere(r: float, pos=(0, 0, 0), scale=(1, 1, 1), subdiv: int = 2) -> trimesh.Trimesh:
    m = trimesh.creation.icosphere(subdivisions=subdiv, radius=r)
    m.apply_scale(scale)
    m.apply_translation(pos)
    return m


def _torus(R: float, r: float, pos=(0, 0, 0), axis: str = "z") -> trimesh.Trimesh:
    m = trimesh.creation.torus(R, r, major_sections=24, minor_sections=8)
    m.apply_transform(_axis_rot(axis))
    m.apply_translation(pos)
    return m


def _hull(points) -> trimesh.Trimesh:
    return trimesh.convex.convex_hull(np.asarray(points, float))


def _revolve(profile, pos=(0, 0, 0), sections: int = 32, scale=(1, 1, 1)) -> trimesh.Trimesh:
    """Surface of revolution about z of a (radius, height) polyline."""
    m = trimesh.creation.revolve(np.asarray(profile, float), sections=sections)
    m.apply_scale(scale)
    m.apply_translation(pos)
    return m


def _axis_rot(axis: str) -> np.ndarray:
    """4x4 rotation taking the z axis onto `axis`."""
    if axis == "z":
        return np.eye(4)
    if axis == "x":
        return trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0])
    if axis == "y":
        return trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0])
    raise ValueError(f"axis must be 'x', 'y' or 'z', got {axis!r}")


def _rot(angle: float, axis, point=(0, 0, 0)) -> np.ndarray:
    return trimesh.transformations.rotation_matrix(angle, axis, point)


def _moved(m: trimesh.Trimesh, T: np.ndarray) -> trimesh.Trimesh:
    m = m.copy()
    m.apply_transform(T)
    return m


def _grid_sheet(xs: np.ndarray, zs: np.ndarray, y: np.ndarray) -> trimesh.Trimesh:
    """Open sheet over the grid xs x zs with depth y[i, j] (a curtain, a lid)."""
    X, Z = np.meshgrid(xs, zs, indexing="ij")
    v = np.stack([X, y, Z], -1).reshape(-1, 3)
    nx, nz = len(xs), len(zs)
    idx = np.arange(nx * nz).reshape(nx, nz)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    f = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    return trimesh.Trimesh(v, f, process=False)


def _legs4(w: float, d: float, h: float, r: float, inset: float, z0: float = 0.0, round_=True, splay=0.0):
    """Four legs under a w x d rectangle, from z0 to z0 + h."""
    out = []
    for sx in (-1, 1):
        for sy in (-1, 1):
            top = (sx * (w / 2 - inset), sy * (d / 2 - inset), z0 + h)
            bot = (top[0] + sx * splay, top[1] + sy * splay, z0)
            if round_:
                out.append(_rod(bot, top, r))
            else:
                out.append(
                    _box((2 * r, 2 * r, h), ((top[0] + bot[0]) / 2, (top[1] + bot[1]) / 2, z0 + h / 2))
                )
    return out


# --------------------------------------------------------------------------------------------------
# Category generators: rng -> list of meshes (z-up)
# --------------------------------------------------------------------------------------------------


def _airplane(g: np.random.Generator):
    L = g.uniform(3.5, 5.0)
    R = L * g.uniform(0.045, 0.075)
    prof = [
        (0, 0),
        (0.5 * R, 0.03 * L),
        (0.9 * R, 0.12 * L),
        (R, 0.25 * L),
        (R, 0.7 * L),
        (0.55 * R, 0.92 * L),
        (0.2 * R, L),
        (0, L),
    ]
    fus = _revolve(prof, sections=20)
    fus.apply_transform(_rot(np.pi / 2, [0, 1, 0]))  # z -> x: nose at x = 0, tail at x = L
    parts = [fus]
    span = L * g.uniform(0.8, 1.25)
    chord = L * g.uniform(0.13, 0.22)
    taper = g.uniform(0.3, 0.7)
    sweep = chord * g.uniform(0.2, 1.6)
    x0 = L * g.uniform(0.32, 0.45)
    zw = R * g.choice([-0.6, 0.0, 0.6])
    dihedral = span * g.uniform(-0.02, 0.08)
    th = 0.1 * chord
    for s in (-1, 1):
        pts = []
        for x, y, z, c in [(x0, 0, zw, chord), (x0 + sweep, s * span / 2, zw + dihedral, chord * taper)]:
            for dz in (-th / 2, th / 2):
                pts += [(x, y, z + dz), (x + c, y, z + dz * 0.5)]
        parts.append(_hull(pts))
    # tail: vertical fin and horizontal stabilisers near x = L
    fin_h = L * g.uniform(0.12, 0.2)
    fc = L * g.uniform(0.1, 0.16)
    xt = L * 0.97 - fc
    parts.append(
        _hull(
            [
                (xt, -0.02 * fc, R * 0.5),
                (xt + fc, -0.02 * fc, R * 0.5),
                (xt + fc, 0.02 * fc, R * 0.5),
                (xt, 0.02 * fc, R * 0.5),
                (xt + fc * 0.8, 0, R * 0.5 + fin_h),
                (xt + fc, 0, R * 0.5 + fin_h),
            ]
        )
    )
    hs = span * g.uniform(0.25, 0.38)
    zt = g.choice([0.3 * R, 0.45 * fin_h + 0.5 * R])
    for s in (-1, 1):
        parts.append(
            _hull(
                [
                    (xt, 0, zt - 0.02),
                    (xt + fc * 0.9, 0, zt - 0.02),
                    (xt, 0, zt + 0.02),
                    (xt + fc * 0.9, 0, zt + 0.02),
                    (xt + fc * 0.6, s * hs / 2, zt),
                    (xt + fc, s * hs / 2, zt),
                ]
            )
        )
    n_eng = g.choice([0, 2, 2, 4])
    er = R * g.uniform(0.35, 0.5)
    for k in range(n_eng // 2):
        frac = 0.35 if n_eng == 2 else (0.28, 0.62)[k]
        for s in (-1, 1):
            xe = x0 + sweep * frac * 2 - 0.3 * chord
            parts.append(
                _cyl(er, chord * 0.7, (xe, s * span / 2 * frac, zw - er * 1.3), axis="x", sections=14)
            )
    return parts


def _bathtub(g):
    L, W, H = g.uniform(1.5, 2.0), g.uniform(0.7, 0.95), g.uniform(0.45, 0.65)
    t = g.uniform(0.05, 0.12)
    parts = [
        _box((L, W, t), (0, 0, t / 2 + 0.05)),
        _box((t, W, H), (-L / 2 + t / 2, 0, H / 2 + 0.05)),
        _box((t, W, H), (L / 2 - t / 2, 0, H / 2 + 0.05)),
        _box((L, t, H), (0, -W / 2 + t / 2, H / 2 + 0.05)),
        _box((L, t, H), (0, W / 2 - t / 2, H / 2 + 0.05)),
    ]
    if g.random() < 0.5:  # claw feet
        parts += [
            _sphere(0.07, (sx * (L / 2 - 0.15), sy * (W / 2 - 0.12), 0.05))
            for sx in (-1, 1)
            for sy in (-1, 1)
        ]
    else:  # plinth
        parts.append(_box((L * 0.97, W * 0.97, 0.06), (0, 0, 0.03)))
    if g.random() < 0.6:  # rounded rim
        parts.append(_box((L + 0.04, 0.04, 0.04), (0, W / 2, H + 0.05)))
        parts.append(_box((L + 0.04, 0.04, 0.04), (0, -W / 2, H + 0.05)))
    if g.random() < 0.5:  # faucet
        parts.append(_rod((-L / 2 + t, 0, H), (-L / 2 + t + 0.15, 0, H + 0.1), 0.02))
    return parts


def _bed(g):
    L, W = g.uniform(1.9, 2.2), g.uniform(0.9, 1.9)
    hf = g.uniform(0.15, 0.35)  # frame height above floor
    mt = g.uniform(0.15, 0.28)
    parts = [
        _box((L, W, 0.12), (0, 0, hf + 0.06)),
        _box((L * 0.98, W * 0.98, mt), (0, 0, hf + 0.12 + mt / 2)),
    ]
    top = hf + 0.12 + mt
    hb = g.uniform(0.4, 0.9)
    parts.append(_box((0.07, W + 0.06, top + hb), (-L / 2 - 0.035, 0, (top + hb) / 2)))
    if g.random() < 0.5:
        fb = g.uniform(0.1, 0.4)
        parts.append(_box((0.07, W + 0.06, top + fb), (L / 2 + 0.035, 0, (top + fb) / 2)))
    parts += _legs4(L, W, hf, 0.04, 0.05, round_=False)
    n_p = 1 if W < 1.3 else 2
    for k in range(n_p):
        y = 0 if n_p == 1 else (k - 0.5) * W / 2
        parts.append(
            _sphere(1.0, (-L / 2 + 0.25, y, top + 0.06), scale=(0.18, min(0.3, W / 2.5), 0.07), subdiv=2)
        )
    if g.random() < 0.5:  # blanket fold
        parts.append(_box((L * 0.6, W * 1.0, 0.04), (L * 0.18, 0, top + 0.02)))
    return parts


def _bench(g):
    L, D, H = g.uniform(1.2, 2.0), g.uniform(0.3, 0.5), g.uniform(0.4, 0.5)
    n = g.integers(1, 5)
    gap = 0.02
    sw = (D - gap * (n - 1)) / n
    parts = [_box((L, sw, 0.04), (0, -D / 2 + sw / 2 + k * (sw + gap), H)) for k in range(n)]
    if g.random() < 0.5:
        parts += _legs4(L, D, H - 0.02, 0.03, 0.1, round_=g.random() < 0.5)
    else:  # slab ends
        for s in (-1, 1):
            parts.append(_box((0.05, D * 0.9, H), (s * (L / 2 - 0.12), 0, H / 2)))
    if g.random() < 0.5:  # backrest
        bh = g.uniform(0.3, 0.5)
        nb = g.integers(1, 4)
        for k in range(nb):
            parts.append(_box((L, 0.03, bh / (nb + 1)), (0, D / 2, H + 0.1 + (k + 0.5) * bh / nb)))
        for s in (-1, 1):
            parts.append(_box((0.04, 0.04, bh + 0.1), (s * (L / 2 - 0.12), D / 2, H + (bh + 0.1) / 2)))
    return parts


def _bookshelf(g):
    W, D, H = g.uniform(0.6, 1.4), g.uniform(0.25, 0.4), g.uniform(1.0, 2.2)
    t = 0.025
    parts = [
        _box((t, D, H), (-W / 2, 0, H / 2)),
        _box((t, D, H), (W / 2, 0, H / 2)),
        _box((W, D, t), (0, 0, H)),
        _box((W, D, t), (0, 0, 0.05)),
        _box((W, t, H), (0, D / 2, H / 2)),
    ]
    n = g.integers(2, 7)
    zs = np.linspace(0.05, H, n + 1)
    for z in zs[1:-1]:
        parts.append(_box((W, D, t), (0, 0, z)))
    for z0, z1 in zip(zs[:-1], zs[1:]):
        if g.random() < 0.6:  # a row of books
            x = -W / 2 + t
            while x < W / 2 - 0.08 and g.random() < 0.97:
                bw = g.uniform(0.02, 0.05)
                bh = (z1 - z0) * g.uniform(0.55, 0.9)
                parts.append(_box((bw, D * 0.8, bh), (x + bw / 2, 0.05 * D, z0 + bh / 2 + t / 2)))
                x += bw + 0.002
    return parts


def _bottle(g):
    R, H = g.uniform(0.25, 0.45), g.uniform(1.2, 2.2)
    rn = R * g.uniform(0.22, 0.4)
    hb = H * g.uniform(0.45, 0.7)
    hs = hb + (H - hb) * g.uniform(0.3, 0.6)
    prof = [(0, 0), (0.95 * R, 0), (R, 0.03 * H), (R, hb)]
    for a in np.linspace(0, 1, 5)[1:]:  # rounded shoulder
        prof.append((rn + (R - rn) * np.cos(a * np.pi / 2), hb + (hs - hb) * np.sin(a * np.pi / 2)))
    prof += [(rn, H), (0, H)]
    parts = [_revolve(prof, sections=24)]
    if g.random() < 0.7:
        parts.append(_cyl(rn * 1.15, 0.08 * H, (0, 0, H), sections=16))
    return parts


def _bowl(g):
    R = g.uniform(0.5, 1.0)
    depth = R * g.uniform(0.35, 0.8)
    t = 0.04
    th = np.linspace(0, np.pi / 2, 10)
    outer = [(R * np.sin(a), depth * (1 - np.cos(a))) for a in th]
    inner = [((R - t) * np.sin(a), t + (depth - t) * (1 - np.cos(a))) for a in th[::-1]]
    parts = [_revolve(outer + inner, sections=28)]
    if g.random() < 0.6:
        parts.append(_cyl(R * g.uniform(0.3, 0.5), 0.06, (0, 0, 0.0), sections=24))
    return parts


def _car(g):
    L, W = g.uniform(3.8, 5.0), g.uniform(1.6, 1.9)
    kind = g.choice(["sedan", "suv", "pickup"])
    clear = g.uniform(0.15, 0.3)
    bh = g.uniform(0.5, 0.75)
    nose = g.uniform(0.05, 0.2)
    b = [
        (-L / 2, -W / 2, clear),
        (-L / 2, W / 2, clear),
        (L / 2, -W / 2, clear),
        (L / 2, W / 2, clear),
        (-L / 2, -W / 2, clear + bh),
        (-L / 2, W / 2, clear + bh),
        (L / 2 - nose * L * 0.4, -W / 2, clear + bh * 0.85),
        (L / 2 - nose * L * 0.4, W / 2, clear + bh * 0.85),
        (L / 2, -W / 2, clear + bh * 0.5),
        (L / 2, W / 2, clear + bh * 0.5),
    ]
    parts = [_hull(b)]
    ch = g.uniform(0.4, 0.55) * (1.25 if kind == "suv" else 1.0)
    cl = (
        L
        * {"sedan": g.uniform(0.4, 0.55), "suv": g.uniform(0.6, 0.75), "pickup": g.uniform(0.28, 0.35)}[kind]
    )
    cx = {"sedan": -0.05 * L, "suv": -0.12 * L, "pickup": 0.05 * L}[kind]
    z0 = clear + bh
    wsl = cl * g.uniform(0.15, 0.3)
    cw = W * 0.9
    c = [
        (cx - cl / 2, -cw / 2, z0 - 0.05),
        (cx - cl / 2, cw / 2, z0 - 0.05),
        (cx + cl / 2, -cw / 2, z0 - 0.05),
        (cx + cl / 2, cw / 2, z0 - 0.05),
        (cx - cl / 2 + (0.02 if kind != "sedan" else wsl * 0.8), -cw / 2 * 0.95, z0 + ch),
        (cx - cl / 2 + (0.02 if kind != "sedan" else wsl * 0.8), cw / 2 * 0.95, z0 + ch),
        (cx + cl / 2 - wsl, -cw / 2 * 0.95, z0 + ch),
        (cx + cl / 2 - wsl, cw / 2 * 0.95, z0 + ch),
    ]
    parts.append(_hull(c))
    if kind == "pickup":
        for s in (-1, 1):
            parts.append(_box((L * 0.38, 0.05, 0.25), (-L * 0.3, s * W / 2 * 0.95, z0 + 0.12)))
        parts.append(_box((0.05, W * 0.95, 0.25), (-L / 2 + 0.03, 0, z0 + 0.12)))
    wr = g.uniform(0.3, 0.4)
    wb = L * g.uniform(0.3, 0.36)
    for sx in (-1, 1):
        for sy in (-1, 1):
            parts.append(_cyl(wr, 0.22, (sx * wb, sy * (W / 2 - 0.08), wr), axis="y", sections=18))
    if g.random() < 0.2:  # spoiler
        parts.append(_box((0.15, W * 0.9, 0.03), (-L / 2 + 0.1, 0, z0 + 0.15)))
    return parts


def _chair(g):
    w, d, h = g.uniform(0.4, 0.55), g.uniform(0.4, 0.55), g.uniform(0.4, 0.5)
    st = g.uniform(0.03, 0.08)
    parts = [_box((w, d, st), (0, 0, h))]
    round_ = g.random() < 0.4
    lr = g.uniform(0.015, 0.03)
    parts += _legs4(w, d, h - st / 2, lr, lr + 0.01, round_=round_, splay=g.uniform(0, 0.04))
    bh = g.uniform(0.35, 0.7)
    tilt = g.uniform(0.0, 0.25)
    T = _rot(-tilt, [0, 1, 0], point=(-d / 2, 0, h))
    if g.random() < 0.5:  # solid back
        parts.append(_moved(_box((0.03, w, bh), (-d / 2 + 0.015, 0, h + bh / 2)), T))
    else:  # posts, top rail and slats
        n = g.integers(2, 6)
        for s in (-1, 1):
            parts.append(_moved(_box((0.03, 0.03, bh), (-d / 2 + 0.015, s * (w / 2 - 0.015), h + bh / 2)), T))
        parts.append(_moved(_box((0.03, w, 0.06), (-d / 2 + 0.015, 0, h + bh - 0.03)), T))
        for y in np.linspace(-w / 2, w / 2, n + 2)[1:-1]:
            parts.append(_moved(_box((0.02, 0.02, bh * 0.8), (-d / 2 + 0.015, y, h + bh * 0.45)), T))
    # seat is d deep along x, w wide along y: rotate the seat and legs so the back is at -x
    parts[0] = _box((d, w, st), (0, 0, h))
    for i in range(1, 5):
        parts[i].apply_transform(_rot(np.pi / 2, [0, 0, 1]))
    if g.random() < 0.3:  # arms
        for s in (-1, 1):
            parts.append(_box((d, 0.05, 0.03), (0, s * w / 2, h + 0.22)))
            parts.append(_box((0.03, 0.03, 0.22), (d / 2 - 0.03, s * w / 2, h + 0.11)))
    if g.random() < 0.4:  # stretchers between legs
        parts.append(_box((0.02, w - 0.04, 0.02), (d / 2 - 0.03, 0, h * 0.3)))
        parts.append(_box((0.02, w - 0.04, 0.02), (-d / 2 + 0.03, 0, h * 0.3)))
    return parts


def _cone(g):
    R, H = g.uniform(0.3, 0.6), g.uniform(0.8, 2.2)
    kind = g.integers(0, 3)
    if kind == 0:
        return [_revolve([(0, 0), (R, 0), (0, H)], sections=32)]
    if kind == 1:  # traffic cone on a square base plate
        return [
            _revolve([(0, 0.05), (R * 0.85, 0.05), (R * 0.12, H), (0, H)], sections=32),
            _box((2.2 * R, 2.2 * R, 0.05), (0, 0, 0.025)),
        ]
    tip = g.uniform(0.05, 0.15) * R  # rounded tip
    return [_revolve([(0, 0), (R, 0), (tip, H - tip), (tip * 0.5, H - tip * 0.2), (0, H)], sections=32)]


def _cup(g):
    r1 = g.uniform(0.3, 0.45)
    r2 = r1 * g.uniform(1.0, 1.35)
    H = g.uniform(0.7, 1.2)
    t = 0.04
    parts = [_revolve([(0, 0), (r1, 0), (r2, H), (r2 - t, H), (r1 - t, t), (0, t)], sections=28)]
    if g.random() < 0.8:  # handle: a C of short rods
        hr = H * g.uniform(0.25, 0.35)
        zc = H * 0.5
        ang = np.linspace(-np.pi / 2, np.pi / 2, 7)
        pts = [((r1 + r2) / 2 + hr * 0.9 * np.cos(a), 0, zc + hr * np.sin(a)) for a in ang]
        parts += [_rod(p, q, 0.035, sections=8) for p, q in zip(pts[:-1], pts[1:])]
    if g.random() < 0.3:  # saucer
        parts.append(_cyl(r2 * 1.6, 0.03, (0, 0, -0.015), sections=28))
    return parts


def _curtain(g):
    W, H = g.uniform(1.0, 2.0), g.uniform(1.6, 2.4)
    n_panels = g.integers(1, 3)
    parts = [_rod((-W / 2 - 0.1, 0, H + 0.05), (W / 2 + 0.1, 0, H + 0.05), 0.02)]
    gap = g.uniform(0.0, 0.4) * W if n_panels == 2 else 0
    pw = (W - gap) / n_panels
    for k in range(n_panels):
        x0 = -W / 2 + k * (pw + gap)
        xs = np.linspace(x0, x0 + pw, 48)
        zs = np.linspace(0, H, 12)
        lam = g.uniform(0.12, 0.25)
        amp = g.uniform(0.03, 0.08)
        ph = g.uniform(0, 2 * np.pi)
        y = amp * np.sin(2 * np.pi * xs[:, None] / lam + ph) * (1 + 0.5 * (1 - zs[None, :] / H))
        parts.append(_grid_sheet(xs, zs, y))
    return parts


def _desk(g):
    W, D, H = g.uniform(1.1, 1.8), g.uniform(0.55, 0.8), g.uniform(0.72, 0.78)
    tt = 0.035
    parts = [_box((W, D, tt), (0, 0, H - tt / 2))]
    kind = g.integers(0, 3)
    pw = g.uniform(0.35, 0.45)
    if kind == 0:
        parts += _legs4(W, D, H - tt, 0.025, 0.05, round_=False)
    for s in ((-1,) if kind == 1 else (-1, 1)) if kind else ():
        xc = s * (W / 2 - pw / 2)
        parts.append(_box((pw, D * 0.95, H - tt), (xc, 0, (H - tt) / 2)))
        nd = g.integers(2, 5)
        for j in range(nd):
            zc = (H - tt) * (j + 0.5) / nd
            parts.append(_box((pw * 0.9, 0.02, (H - tt) / nd * 0.85), (xc, -D * 0.475 - 0.01, zc)))
            parts.append(_sphere(0.015, (xc, -D * 0.475 - 0.03, zc), subdiv=1))
    if kind == 1:
        parts += [_box((0.04, D * 0.9, H - tt), (W / 2 - 0.03, 0, (H - tt) / 2))]
    if g.random() < 0.6:  # modesty panel
        parts.append(_box((W * 0.9, 0.02, (H - tt) * 0.5), (0, D / 2 - 0.03, H - tt - (H - tt) * 0.25)))
    if g.random() < 0.3:  # hutch shelf
        parts.append(_box((W, 0.25, 0.02), (0, D / 2 - 0.125, H + 0.35)))
        parts += [_box((0.02, 0.25, 0.35), (s * W / 2, D / 2 - 0.125, H + 0.175)) for s in (-1, 1)]
    return parts


def _door(g):
    W, H, T = g.uniform(0.75, 1.0), g.uniform(1.95, 2.2), g.uniform(0.035, 0.06)
    parts = [_box((W, T, H), (0, 0, H / 2))]
    if g.random() < 0.7:  # frame: jambs and head
        f = g.uniform(0.05, 0.1)
        parts += [_box((f, T * 2, H + f), (s * (W / 2 + f / 2), 0, (H + f) / 2)) for s in (-1, 1)]
        parts.append(_box((W + 2 * f, T * 2, f), (0, 0, H + f / 2)))
    nr, nc = g.integers(1, 4), g.integers(1, 3)
    if g.random() < 0.8:  # raised panels on both faces
        pw = W * 0.8 / nc
        ph = H * 0.8 / nr
        for i in range(nc):
            for j in range(nr):
                x = -W * 0.4 + (i + 0.5) * pw
                z = H * 0.1 + (j + 0.5) * ph
                parts += [_box((pw * 0.8, 0.012, ph * 0.85), (x, s * T / 2, z)) for s in (-1, 1)]
    kx = W / 2 - 0.07
    if g.random() < 0.5:
        parts += [_sphere(0.03, (kx, s * (T / 2 + 0.04), H * 0.48), subdiv=1) for s in (-1, 1)]
    else:
        parts += [_box((0.12, 0.02, 0.02), (kx - 0.05, s * (T / 2 + 0.04), H * 0.48)) for s in (-1, 1)]
    return parts


def _dresser(g):
    W, D, H = g.uniform(0.9, 1.6), g.uniform(0.45, 0.55), g.uniform(0.7, 1.25)
    foot = g.uniform(0.04, 0.12)
    parts = [
        _box((W, D, H - foot), (0, 0, foot + (H - foot) / 2)),
        _box((W + 0.04, D + 0.03, 0.03), (0, 0, H)),
    ]
    parts += _legs4(W, D, foot, 0.025, 0.04, round_=False)
    rows, cols = g.integers(3, 6), g.integers(1, 4)
    dh = (H - foot - 0.04) / rows
    dw = (W - 0.04) / cols
    for i in range(cols):
        for j in range(rows):
            x = -W / 2 + 0.02 + (i + 0.5) * dw
            z = foot + 0.02 + (j + 0.5) * dh
            parts.append(_box((dw * 0.94, 0.02, dh * 0.9), (x, -D / 2 - 0.01, z)))
            nk = 1 if dw < 0.5 else 2
            for k in range(nk):
                xk = x if nk == 1 else x + (k - 0.5) * dw * 0.5
                parts.append(_sphere(0.018, (xk, -D / 2 - 0.03, z), subdiv=1))
    if g.random() < 0.3:  # mirror
        mh = g.uniform(0.5, 0.9)
        parts.append(_box((W * 0.7, 0.03, mh), (0, D / 2 - 0.05, H + mh / 2)))
    return parts


def _flower_pot(g):
    r1 = g.uniform(0.25, 0.4)
    r2 = r1 * g.uniform(1.1, 1.5)
    H = g.uniform(0.5, 0.9)
    t = 0.04
    parts = [
        _revolve(
            [
                (0, 0),
                (r1, 0),
                (r2, H),
                (r2 + 0.04, H),
                (r2 + 0.04, H + 0.06),
                (r2 - t, H + 0.06),
                (r1 - t, t),
                (0, t),
            ],
            sections=28,
        )
    ]
    parts.append(_cyl(r2 - t - 0.01, 0.02, (0, 0, H * 0.85), sections=24))  # soil
    nf = g.integers(0, 6)
    for _ in range(nf):  # a few flowers on thin stems
        a = g.uniform(0, 2 * np.pi)
        rr = g.uniform(0, r2 * 0.6)
        base = (rr * np.cos(a), rr * np.sin(a), H * 0.85)
        hgt = g.uniform(0.2, 0.5)
        top = (base[0] * 1.5, base[1] * 1.5, H * 0.85 + hgt)
        parts.append(_rod(base, top, 0.012, sections=6))
        parts.append(_sphere(g.uniform(0.04, 0.08), top, subdiv=1))
    return parts


def _glass_box(g):
    W, D, H = g.uniform(0.5, 1.2), g.uniform(0.4, 0.8), g.uniform(0.6, 1.8)
    b = 0.025
    base = g.uniform(0.05, 0.3)
    parts = [_box((W, D, base), (0, 0, base / 2))]
    for sx in (-1, 1):  # vertical edges
        for sy in (-1, 1):
            parts.append(_box((b, b, H), (sx * W / 2, sy * D / 2, base + H / 2)))
    for z in (base, base + H):  # horizontal edges
        for sy in (-1, 1):
            parts.append(_box((W, b, b), (0, sy * D / 2, z)))
        for sx in (-1, 1):
            parts.append(_box((b, D, b), (sx * W / 2, 0, z)))
    glass = 0.006
    parts += [_box((W, glass, H), (0, s * D / 2, base + H / 2)) for s in (-1, 1)]
    parts += [_box((glass, D, H), (s * W / 2, 0, base + H / 2)) for s in (-1, 1)]
    parts.append(_box((W, D, glass), (0, 0, base + H)))
    for z in np.linspace(base, base + H, g.integers(2, 5))[1:-1]:  # glass shelves
        parts.append(_box((W, D, glass), (0, 0, z)))
    return parts


def _guitar(g):
    electric = g.random() < 0.35
    Rl = g.uniform(0.18, 0.22)
    Ru = Rl * g.uniform(0.7, 0.85)
    T = g.uniform(0.04, 0.06) if electric else g.uniform(0.09, 0.12)
    parts = [
        _cyl(Rl, T, (0, 0, Rl), axis="y", sections=28),
        _cyl(Ru, T, (0, 0, 2 * Rl + Ru * 0.55), axis="y", sections=28),
    ]
    parts.append(_cyl(Ru * 0.85, T, (0, 0, Rl + Ru * 0.4), axis="y", sections=28))  # waist fill
    if electric:  # a cutaway horn
        parts.append(_sphere(1.0, (Ru * 0.6, 0, 2 * Rl + Ru * 1.1), scale=(0.05, T / 2, 0.12), subdiv=1))
    top = 2 * Rl + Ru * 1.5
    nl = g.uniform(0.45, 0.55)
    parts.append(_box((0.05, 0.03, nl), (0, -T / 4, top + nl / 2 - 0.05)))
    hl = g.uniform(0.14, 0.2)
    parts.append(_box((0.08, 0.025, hl), (0, -T / 4, top + nl + hl / 2 - 0.05)))
    for k in range(3):
        for s in (-1, 1):
            parts.append(
                _cyl(
                    0.008,
                    0.04,
                    (s * 0.055, -T / 4, top + nl + hl * (0.25 + 0.25 * k) - 0.05),
                    axis="x",
                    sections=6,
                )
            )
    if not electric:
        parts.append(_cyl(Ru * 0.35, 0.005, (0, -T / 2, 2 * Rl + Ru * 0.1), axis="y", sections=20))
    parts.append(_box((0.12, 0.02, 0.03), (0, -T / 2, Rl * 0.6)))  # bridge
    return parts


def _keyboard(g):
    W, D = g.uniform(0.36, 0.48), g.uniform(0.12, 0.17)
    parts = [_box((W, D, 0.018), (0, 0, 0.009))]
    rows = g.integers(4, 7)
    numpad = g.random() < 0.5
    kw_area = W * (0.78 if numpad else 0.95)
    cols = g.integers(12, 17)
    kp = kw_area / cols
    kd = D * 0.9 / rows
    for j in range(rows):
        for i in range(cols):
            if j == 0 and cols // 3 < i < 2 * cols // 3:
                continue  # space bar below
            parts.append(
                _box(
                    (kp * 0.85, kd * 0.85, 0.01),
                    (-W * 0.475 + (i + 0.5) * kp, -D * 0.45 + (j + 0.5) * kd, 0.023),
                )
            )
    parts.append(
        _box(
            (kp * (cols // 3) * 0.95, kd * 0.85, 0.01),
            (-W * 0.475 + kp * cols / 2, -D * 0.45 + kd / 2, 0.023),
        )
    )
    if numpad:
        for j in range(rows - 1):
            for i in range(4):
                parts.append(
                    _box(
                        (kp * 0.85, kd * 0.85, 0.01),
                        (W * 0.3 + (i + 0.5) * kp * 0.9, -D * 0.45 + (j + 0.5) * kd, 0.023),
                    )
                )
    if g.random() < 0.3:  # wrist rest
        parts.append(_box((W, D * 0.3, 0.015), (0, -D * 0.65, 0.0075)))
    return parts


def _lamp(g):
    floor = g.random() < 0.4
    H = g.uniform(1.4, 1.8) if floor else g.uniform(0.4, 0.7)
    br = g.uniform(0.1, 0.2) * (1.3 if floor else 1.0)
    parts = [
        _cyl(br, 0.03, (0, 0, 0.015), sections=24)
        if g.random() < 0.7
        else _box((2 * br, 2 * br, 0.03), (0, 0, 0.015))
    ]
    if g.random() < 0.6:  # straight stem, shade on top
        parts.append(_rod((0, 0, 0.03), (0, 0, H), 0.012 * (1.5 if floor else 1)))
        r_top = g.uniform(0.08, 0.16) * (1.4 if floor else 1.0)
        r_bot = r_top * g.uniform(1.2, 1.8)
        sh = g.uniform(0.15, 0.28) * (1.3 if floor else 1.0)
        parts.append(_revolve([(r_bot, H - sh * 0.6), (r_top, H + sh * 0.4)], sections=24))
        parts.append(_sphere(0.04, (0, 0, H - sh * 0.2), subdiv=1))
    else:  # articulated arm with a cone shade at the end
        a1, a2 = g.uniform(0.2, 0.7), g.uniform(0.5, 1.4)
        l1, l2 = H * 0.55, H * 0.5
        j1 = np.array([0, 0, 0.03])
        j2 = j1 + l1 * np.array([np.sin(a1), 0, np.cos(a1)])
        j3 = j2 + l2 * np.array([-np.sin(a2), 0, np.cos(a2)])
        parts += [_rod(j1, j2, 0.012), _rod(j2, j3, 0.012), _sphere(0.025, j2, subdiv=1)]
        shade = _revolve([(0.02, 0.1), (g.uniform(0.07, 0.12), -0.05)], sections=20)
        shade.apply_transform(_rot(g.uniform(0.3, 0.9), [0, 1, 0]))
        shade.apply_translation(j3)
        parts.append(shade)
    return parts


def _laptop(g):
    W, D = g.uniform(0.3, 0.4), g.uniform(0.21, 0.27)
    T = g.uniform(0.012, 0.025)
    parts = [_box((W, D, T), (0, 0, T / 2))]
    parts.append(_box((W * 0.9, D * 0.45, 0.003), (0, D * 0.1, T)))  # key field
    parts.append(_box((W * 0.3, D * 0.22, 0.002), (0, -D * 0.3, T)))  # touchpad
    Hs = D * g.uniform(0.9, 1.05)
    ang = np.deg2rad(g.uniform(95, 135))
    scr = _box((W, 0.008, Hs), (0, 0, Hs / 2))
    scr.apply_transform(_rot(ang - np.pi / 2, [1, 0, 0]))  # hinge at the back edge
    scr.apply_translation((0, D / 2, T))
    parts.append(scr)
    return parts


def _mantel(g):
    W, H, D = g.uniform(1.2, 1.9), g.uniform(1.0, 1.4), g.uniform(0.2, 0.4)
    pw = g.uniform(0.15, 0.3)
    oh = H * g.uniform(0.6, 0.75)
    parts = []
    if g.random() < 0.6:
        parts += [_box((pw, D, oh), (s * (W / 2 - pw / 2), 0, oh / 2)) for s in (-1, 1)]
    else:
        parts += [_cyl(pw / 2, oh, (s * (W / 2 - pw / 2), 0, oh / 2), sections=16) for s in (-1, 1)]
    parts.append(_box((W, D, H - oh), (0, 0, oh + (H - oh) / 2)))  # lintel / frieze
    so = g.uniform(0.05, 0.15)
    parts.append(_box((W + 2 * so, D + so, 0.05), (0, -so / 2, H + 0.025)))  # the mantel shelf
    parts.append(_box((W - 2 * pw, 0.03, oh), (0, D / 2 + 0.2, oh / 2)))  # firebox back
    for s in (-1, 1):
        parts.append(_box((0.03, 0.2, oh), (s * (W / 2 - pw), D / 2 + 0.1, oh / 2)))
    if g.random() < 0.6:  # hearth slab
        parts.append(_box((W + 0.2, D + 0.4, 0.04), (0, -0.15, 0.02)))
    return parts


def _monitor(g):
    W = g.uniform(0.45, 0.7)
    Hs = W * g.choice([9 / 16, 10 / 16, 3 / 4])
    crt = g.random() < 0.25
    T = g.uniform(0.02, 0.05)
    lift = g.uniform(0.08, 0.18)
    parts = [_box((W, T, Hs), (0, 0, lift + Hs / 2))]
    if crt:
        parts.append(
            _hull(
                [
                    (x, y, z)
                    for x in (-W * 0.45, W * 0.45)
                    for z in (lift + Hs * 0.05, lift + Hs * 0.95)
                    for y in (T / 2,)
                ]
                + [
                    (x, W * 0.7, z)
                    for x in (-W * 0.25, W * 0.25)
                    for z in (lift + Hs * 0.25, lift + Hs * 0.75)
                ]
            )
        )
    parts.append(_box((W * 0.94, 0.004, Hs * 0.9), (0, -T / 2, lift + Hs / 2)))  # screen glass
    parts.append(_box((0.06, 0.03, lift + Hs * 0.3), (0, T / 2 + 0.02, (lift + Hs * 0.3) / 2)))  # neck
    if g.random() < 0.5:
        parts.append(_box((W * g.uniform(0.3, 0.5), 0.2, 0.02), (0, 0.03, 0.01)))
    else:
        parts.append(_cyl(g.uniform(0.1, 0.14), 0.02, (0, 0.03, 0.01), sections=24))
    return parts


def _night_stand(g):
    W, D, H = g.uniform(0.4, 0.6), g.uniform(0.35, 0.45), g.uniform(0.5, 0.7)
    foot = g.uniform(0.04, 0.15)
    parts = [
        _box((W, D, H - foot), (0, 0, foot + (H - foot) / 2)),
        _box((W + 0.03, D + 0.03, 0.025), (0, 0, H)),
    ]
    parts += _legs4(W, D, foot, 0.02, 0.03, round_=g.random() < 0.5)
    nd = g.integers(1, 4)
    open_shelf = g.random() < 0.4
    zlo = foot + (0.4 * (H - foot) if open_shelf else 0.02)
    dh = (H - 0.03 - zlo) / nd
    for j in range(nd):
        z = zlo + (j + 0.5) * dh
        parts.append(_box((W * 0.9, 0.02, dh * 0.88), (0, -D / 2 - 0.01, z)))
        parts.append(_sphere(0.02, (0, -D / 2 - 0.03, z), subdiv=1))
    if open_shelf:  # an open niche: a recessed back panel below the drawers
        parts.append(_box((W * 0.9, 0.02, zlo - foot), (0, D * 0.3, foot + (zlo - foot) / 2)))
    return parts


def _person(g):
    H = g.uniform(1.6, 1.9)
    s = H / 1.75
    hip_z = 0.92 * s
    parts = [_sphere(0.11 * s, (0, 0, H - 0.11 * s), scale=(0.9, 0.8, 1.05))]
    parts.append(_rod((0, 0, H - 0.24 * s), (0, 0, H - 0.17 * s), 0.05 * s))  # neck
    torso = _sphere(1.0, (0, 0, hip_z + 0.33 * s), scale=(0.12 * s, 0.19 * s, 0.32 * s), subdiv=2)
    parts.append(torso)
    parts.append(_sphere(1.0, (0, 0, hip_z + 0.02), scale=(0.11 * s, 0.17 * s, 0.1 * s), subdiv=1))
    sh_z = H - 0.3 * s
    for side in (-1, 1):
        sh = np.array([0, side * 0.2 * s, sh_z])
        a_out = g.uniform(0.05, 1.4)  # arm raised sideways
        a_fwd = g.uniform(-0.5, 0.5)
        d1 = np.array([np.sin(a_fwd), side * np.sin(a_out), -np.cos(a_out) * np.cos(a_fwd)])
        el = sh + 0.3 * s * d1 / np.linalg.norm(d1)
        bend = g.uniform(0, 1.2)
        d2 = d1 / np.linalg.norm(d1) + np.array([np.sin(bend), 0, 0])
        wr = el + 0.27 * s * d2 / np.linalg.norm(d2)
        parts += [
            _rod(sh, el, 0.045 * s),
            _rod(el, wr, 0.038 * s),
            _sphere(0.05 * s, wr, subdiv=1),
            _sphere(0.05 * s, sh, subdiv=1),
        ]
        hip = np.array([0, side * 0.09 * s, hip_z])
        stride = g.uniform(-0.35, 0.35) * side
        kn = hip + 0.45 * s * np.array([np.sin(stride), side * 0.03, -np.cos(stride)])
        an = kn + 0.43 * s * np.array([np.sin(stride * 0.3) - g.uniform(0, 0.2), 0, -1])
        parts += [
            _rod(hip, kn, 0.07 * s),
            _rod(kn, an, 0.055 * s),
            _box((0.24 * s, 0.09 * s, 0.07 * s), (an[0] + 0.07 * s, an[1], max(an[2] - 0.03 * s, 0.035 * s))),
        ]
    return parts


def _piano(g):
    parts = []
    if g.random() < 0.6:  # upright
        W, H, D = g.uniform(1.4, 1.6), g.uniform(1.1, 1.4), g.uniform(0.5, 0.65)
        parts.append(_box((W, D * 0.5, H), (0, D * 0.25, H / 2)))
        kz = 0.72
        parts.append(_box((W, D * 0.45, 0.08), (0, -D * 0.2, kz)))
        parts += [_box((0.06, D * 0.5, H * 0.55), (s * (W / 2 - 0.03), -D * 0.2, H * 0.4)) for s in (-1, 1)]
        parts += [_box((0.06, 0.06, kz), (s * (W / 2 - 0.05), -D * 0.4, kz / 2)) for s in (-1, 1)]
        kd = D * 0.35
        ky = -D * 0.25
    else:  # grand: hull of the bent-side outline, lid up, three legs
        W, L = g.uniform(1.4, 1.6), g.uniform(1.5, 2.7)
        zb, tb = 0.65, 0.3
        outline = [(-W / 2, 0), (W / 2, 0), (W / 2, L * 0.45), (W * 0.3, L * 0.8), (0, L), (-W / 2, L * 0.95)]
        parts.append(_hull([(x, y, z) for x, y in outline for z in (zb, zb + tb)]))
        lid = _hull([(x, y, z) for x, y in outline for z in (0, 0.02)])
        lid.apply_transform(_rot(-g.uniform(0.3, 0.7), [0, 1, 0], point=(-W / 2, 0, 0)))
        lid.apply_translation((0, 0, zb + tb))
        parts.append(lid)
        for x, y in [(-W / 2 + 0.1, 0.15), (W / 2 - 0.1, 0.15), (-W * 0.1, L * 0.85)]:
            parts.append(_box((0.08, 0.08, zb), (x, y, zb / 2)))
        kz = zb + 0.1
        kd = 0.2
        ky = -0.1
    n_white = 36
    kw = (W - 0.15) / n_white
    for i in range(n_white):
        parts.append(_box((kw * 0.92, kd, 0.02), (-W / 2 + 0.075 + (i + 0.5) * kw, ky, kz + 0.05)))
        if i % 7 not in (2, 6):
            parts.append(
                _box((kw * 0.5, kd * 0.6, 0.02), (-W / 2 + 0.075 + (i + 1) * kw, ky + kd * 0.2, kz + 0.07))
            )
    return parts


def _plant(g):
    pr = g.uniform(0.1, 0.18)
    ph = pr * g.uniform(0.8, 1.4)
    parts = [_revolve([(0, 0), (pr * 0.8, 0), (pr, ph), (0, ph)], sections=20)]
    n = g.integers(8, 20)
    Lf = g.uniform(0.35, 0.7)
    tall = g.random() < 0.4
    for _ in range(n):
        a = g.uniform(0, 2 * np.pi)
        tilt = g.uniform(0.2, 1.2)
        z0 = ph + (g.uniform(0.0, 0.8) if tall else 0.0)
        if tall:
            parts.append(_rod((0, 0, ph), (0.02 * np.cos(a), 0.02 * np.sin(a), z0), 0.012, sections=6))
        leaf = _sphere(1.0, (0, 0, 0), scale=(Lf / 2, Lf * g.uniform(0.08, 0.2), 0.01), subdiv=1)
        leaf.apply_translation((Lf / 2, 0, 0))
        leaf.apply_transform(_rot(-(np.pi / 2 - tilt), [0, 1, 0]))
        leaf.apply_transform(_rot(a, [0, 0, 1]))
        leaf.apply_translation((0, 0, z0))
        parts.append(leaf)
    return parts


def _radio(g):
    W, H, D = g.uniform(0.3, 0.6), g.uniform(0.15, 0.3), g.uniform(0.08, 0.15)
    parts = [_box((W, D, H), (0, 0, H / 2))]
    ns = g.integers(1, 3)
    sr = min(H * 0.35, W / (2 * ns + 1) * 0.8)
    for k in range(ns):
        x = -W / 2 + W * (k + 0.5) / ns if ns == 2 else -W * 0.2
        parts.append(_cyl(sr, 0.01, (x, -D / 2 - 0.005, H * 0.45), axis="y", sections=20))
    for k in range(g.integers(1, 4)):
        parts.append(_cyl(0.012, 0.02, (W * 0.2 + k * 0.04, -D / 2 - 0.01, H * 0.75), axis="y", sections=10))
    parts.append(_box((W * 0.3, 0.005, H * 0.12), (W * 0.22, -D / 2, H * 0.5)))  # dial window
    if g.random() < 0.6:  # carry handle
        parts += [_rod((s * W * 0.35, 0, H), (s * W * 0.3, 0, H + 0.06), 0.01) for s in (-1, 1)]
        parts.append(_rod((-W * 0.3, 0, H + 0.06), (W * 0.3, 0, H + 0.06), 0.012))
    if g.random() < 0.7:  # antenna
        a = g.uniform(0.0, 0.8)
        La = g.uniform(0.25, 0.5)
        parts.append(
            _rod((W * 0.4, 0, H), (W * 0.4 + La * np.sin(a), 0, H + La * np.cos(a)), 0.005, sections=6)
        )
    return parts


def _range_hood(g):
    W, D = g.uniform(0.6, 0.9), g.uniform(0.45, 0.55)
    hh = g.uniform(0.1, 0.3)
    cw, cd = W * g.uniform(0.3, 0.45), D * g.uniform(0.4, 0.6)
    ch = g.uniform(0.4, 0.8)
    rim = g.uniform(0.03, 0.07)
    parts = [_box((W, D, rim), (0, 0, rim / 2))]
    parts.append(
        _hull(
            [(sx * W / 2, sy * D / 2, rim) for sx in (-1, 1) for sy in (-1, 1)]
            + [
                (sx * cw / 2, D / 2 - cd + sy * 0 + (sy + 1) * cd / 2, rim + hh)
                for sx in (-1, 1)
                for sy in (-1, 1)
            ]
        )
    )
    parts.append(_box((cw, cd, ch), (0, D / 2 - cd / 2, rim + hh + ch / 2)))
    if g.random() < 0.5:  # control buttons on the front rim
        parts += [_box((0.02, 0.01, 0.015), (x, -D / 2 - 0.005, rim / 2)) for x in np.linspace(-0.1, 0.1, 4)]
    return parts


def _sink(g):
    W, D = g.uniform(0.5, 0.8), g.uniform(0.4, 0.55)
    H = g.uniform(0.8, 0.9)
    parts = []
    R = min(W, D) * g.uniform(0.36, 0.45)
    dep = g.uniform(0.12, 0.2)
    th = np.linspace(0, np.pi / 2, 8)
    sx = min(W / D * g.uniform(0.9, 1.2), (W * 0.45) / R)
    basin = _revolve([(R * np.sin(a), H - dep * np.cos(a)) for a in th], sections=24, scale=(sx, 1, 1))
    parts.append(basin)
    # counter slab as a frame around the basin opening, so the bowl stays visible
    ox, oy = R * sx, R
    parts += [_box(((W - 2 * ox) / 2, D, 0.04), (s * (ox + (W - 2 * ox) / 4), 0, H)) for s in (-1, 1)]
    parts += [_box((2 * ox, (D - 2 * oy) / 2, 0.04), (0, s * (oy + (D - 2 * oy) / 4), H)) for s in (-1, 1)]
    if g.random() < 0.6:  # pedestal
        parts.append(_revolve([(0.08, 0), (0.07, H - dep), (0, H - dep)], sections=16))
        parts.append(_revolve([(0, 0), (0.15, 0), (0.08, 0.1), (0, 0.1)], sections=16))
    elif g.random() < 0.5:  # vanity cabinet with two doors
        parts.append(_box((W * 0.95, D * 0.9, H - dep - 0.02), (0, 0.02, (H - dep - 0.02) / 2)))
        parts += [
            _box((W * 0.45, 0.02, (H - dep) * 0.8), (s * W * 0.24, -D * 0.43, (H - dep) * 0.45))
            for s in (-1, 1)
        ]
    else:  # wall-hung: a drain pipe only
        parts.append(_rod((0, 0, H - dep), (0, 0, H - dep - 0.25), 0.025))
        parts.append(_rod((0, 0, H - dep - 0.25), (0, D / 2, H - dep - 0.25), 0.025))
    fz = H + 0.02
    fy = D / 2 - 0.06
    fh = g.uniform(0.12, 0.25)
    parts += [
        _rod((0, fy, fz), (0, fy, fz + fh), 0.015),
        _rod((0, fy, fz + fh), (0, fy - 0.12, fz + fh * 0.9), 0.013),
    ]
    parts += [_cyl(0.02, 0.04, (s * 0.1, fy, fz + 0.02), sections=10) for s in (-1, 1)]
    return parts


def _sofa(g):
    W, D = g.uniform(1.5, 2.6), g.uniform(0.8, 1.0)
    sh, bh = g.uniform(0.38, 0.48), g.uniform(0.35, 0.55)
    aw, ah = g.uniform(0.1, 0.25), g.uniform(0.15, 0.3)
    leg = g.uniform(0.0, 0.12)
    parts = [_box((W, D, sh - leg - 0.12), (0, 0, leg + (sh - leg - 0.12) / 2))]
    parts += _legs4(W, D, leg, 0.025, 0.06, round_=False) if leg > 0.02 else []
    n = g.integers(1, 4)
    cw = (W - 2 * aw) / n
    for k in range(n):
        x = -W / 2 + aw + (k + 0.5) * cw
        parts.append(_box((cw * 0.97, D * 0.8, 0.12), (x, -D * 0.08, sh - 0.06)))
        if g.random() < 0.6:
            parts.append(_box((cw * 0.95, 0.16, bh * 0.75), (x, D * 0.3, sh + bh * 0.37)))
    parts.append(_box((W, D * 0.2, sh + bh - leg), (0, D * 0.4, leg + (sh + bh - leg) / 2)))  # back
    parts += [
        _box((aw, D, sh + ah - leg), (s * (W / 2 - aw / 2), 0, leg + (sh + ah - leg) / 2)) for s in (-1, 1)
    ]
    if g.random() < 0.25:  # chaise: L shape
        cl = g.uniform(0.6, 0.9)
        parts.append(_box((W * 0.35, cl, sh - leg), (W * 0.32, -D / 2 - cl / 2, leg + (sh - leg) / 2)))
    return parts


def _stairs(g):
    n = g.integers(3, 9)
    rise, run, W = g.uniform(0.15, 0.22), g.uniform(0.25, 0.32), g.uniform(0.8, 1.5)
    solid = g.random() < 0.6
    parts = []
    for k in range(n):
        if solid:
            parts.append(_box((run, W, rise * (k + 1)), ((k + 0.5) * run, 0, rise * (k + 1) / 2)))
        else:
            parts.append(_box((run * 1.05, W, 0.04), ((k + 0.5) * run, 0, rise * (k + 1) - 0.02)))
    if not solid:  # stringers
        for s in (-1, 1):
            st = _box((np.hypot(n * run, n * rise), 0.04, 0.08), (0, 0, 0))
            st.apply_transform(_rot(-np.arctan2(rise, run), [0, 1, 0]))
            st.apply_translation((n * run / 2, s * W / 2, n * rise / 2 - 0.06))
            parts.append(st)
    if g.random() < 0.6:  # handrail on one or both sides
        for s in (-1, 1) if g.random() < 0.5 else (1,):
            posts = [((k + 0.5) * run, s * W / 2, rise * (k + 1)) for k in range(0, n, max(1, n // 4))]
            for p in posts:
                parts.append(_rod(p, (p[0], p[1], p[2] + 0.9), 0.02))
            parts.append(
                _rod((0.5 * run, s * W / 2, rise + 0.9), ((n - 0.5) * run, s * W / 2, rise * n + 0.9), 0.025)
            )
    return parts


def _stool(g):
    H = g.uniform(0.45, 0.8)
    round_seat = g.random() < 0.7
    r = g.uniform(0.15, 0.22)
    t = g.uniform(0.03, 0.06)
    parts = [_cyl(r, t, (0, 0, H), sections=24) if round_seat else _box((2 * r, 2 * r, t), (0, 0, H))]
    nl = g.integers(3, 5)
    splay = g.uniform(0.0, 0.12)
    feet = []
    for k in range(nl):
        a = 2 * np.pi * k / nl + np.pi / 4
        top = (0.75 * r * np.cos(a), 0.75 * r * np.sin(a), H)
        bot = ((0.75 * r + splay) * np.cos(a), (0.75 * r + splay) * np.sin(a), 0)
        parts.append(_rod(bot, top, 0.018))
        feet.append((np.array(top), np.array(bot)))
    if g.random() < 0.6:
        fz = g.uniform(0.25, 0.4)
        if g.random() < 0.5:
            parts.append(_torus(0.75 * r + splay * (1 - fz), 0.012, (0, 0, H * fz)))
        else:
            pts = [b + (t_ - b) * fz for t_, b in feet]
            parts += [_rod(p, q, 0.012) for p, q in zip(pts, pts[1:] + pts[:1])]
    return parts


def _table(g):
    shape = g.choice(["rect", "round", "oval"])
    W = g.uniform(0.9, 2.0)
    D = W * g.uniform(0.45, 0.9) if shape != "round" else W
    H = g.uniform(0.68, 0.78)
    tt = g.uniform(0.03, 0.06)
    if shape == "rect":
        top = _box((W, D, tt), (0, 0, H - tt / 2))
    else:
        top = _cyl(W / 2, tt, (0, 0, H - tt / 2), sections=36)
        top.apply_scale((1, D / W, 1))
    parts = [top]
    if g.random() < 0.65:
        inset = 0.08 if shape == "rect" else 0.22 * W
        di = D if shape == "rect" else D * 0.6
        wi = W if shape == "rect" else W * 0.6
        parts += _legs4(
            wi, di, H - tt, g.uniform(0.02, 0.04), inset if shape == "rect" else 0.04, round_=g.random() < 0.5
        )
        if shape == "rect" and g.random() < 0.6:  # apron
            parts += [
                _box((W - 2 * inset, 0.02, 0.08), (0, s * (D / 2 - inset), H - tt - 0.04)) for s in (-1, 1)
            ]
            parts += [
                _box((0.02, D - 2 * inset, 0.08), (s * (W / 2 - inset), 0, H - tt - 0.04)) for s in (-1, 1)
            ]
    else:  # central pedestal with a foot
        parts.append(_rod((0, 0, 0.04), (0, 0, H - tt), g.uniform(0.04, 0.08)))
        if g.random() < 0.5:
            parts.append(_cyl(min(W, D) * 0.3, 0.04, (0, 0, 0.02), sections=24))
        else:
            for k in range(4):
                a = np.pi / 4 + k * np.pi / 2
                parts.append(_rod((0, 0, 0.03), (0.3 * W * np.cos(a), 0.3 * D * np.sin(a), 0.02), 0.025))
    return parts


def _tent(g):
    kind = g.integers(0, 3)
    W, L = g.uniform(1.2, 2.5), g.uniform(1.5, 3.0)
    H = g.uniform(0.9, 1.8)
    if kind == 0:  # A-frame ridge tent
        parts = [
            _hull(
                [
                    (-L / 2, -W / 2, 0),
                    (-L / 2, W / 2, 0),
                    (L / 2, -W / 2, 0),
                    (L / 2, W / 2, 0),
                    (-L / 2, 0, H),
                    (L / 2, 0, H),
                ]
            )
        ]
        parts += [_rod((x, 0, H), (x, 0, H + 0.1), 0.015) for x in (-L / 2, L / 2)]
    elif kind == 1:  # dome
        R = W / 2 * 1.1
        th = np.linspace(0, np.pi / 2, 7)
        parts = [
            _revolve([(R * np.sin(a), H * np.cos(a)) for a in th[::-1]] + [(0, 0)], sections=g.integers(5, 9))
        ]
        parts[0].apply_scale((L / W, 1, 1))
    else:  # pyramid tent
        ns = g.integers(4, 7)
        base = [
            (W / 2 * np.cos(2 * np.pi * k / ns), W / 2 * np.sin(2 * np.pi * k / ns), 0) for k in range(ns)
        ]
        parts = [_hull(base + [(0, 0, H * 1.2)])]
    if kind == 0 and g.random() < 0.5:  # open door flap on the front
        parts.append(
            _hull(
                [
                    (L / 2, -W * 0.3, 0),
                    (L / 2, 0, H * 0.6),
                    (L / 2 + 0.4, -W * 0.1, 0),
                    (L / 2 + 0.02, -W * 0.3, 0.02),
                ]
            )
        )
    return parts


def _toilet(g):
    bl, bw = g.uniform(0.55, 0.7), g.uniform(0.36, 0.42)
    H = g.uniform(0.38, 0.45)
    th = np.linspace(0, np.pi / 2, 8)
    bowl = _revolve(
        [(0.5 * np.sin(a), H - 0.18 * np.cos(a)) for a in th] + [(0.44, H), (0.3, H - 0.2)],
        sections=24,
        scale=(bl, bw, 1),
    )
    parts = [bowl]
    parts.append(
        _revolve([(0, 0), (0.16, 0), (0.14, H - 0.15), (0, H - 0.15)], sections=20, scale=(1.4, 1, 1))
    )
    seat = _torus(0.4, 0.06, (0, 0, H + 0.01))
    seat.apply_scale((bl, bw, 0.5))
    seat.apply_translation((0, 0, H * 0.5))
    parts.append(seat)
    if g.random() < 0.8:  # tank
        tw, td, tk = g.uniform(0.35, 0.45), g.uniform(0.15, 0.22), g.uniform(0.3, 0.45)
        parts.append(_box((td, tw, tk), (-bl * 0.45 - td / 2 + 0.05, 0, H + tk / 2)))
        parts.append(_box((td + 0.02, tw + 0.02, 0.03), (-bl * 0.45 - td / 2 + 0.05, 0, H + tk)))
    if g.random() < 0.4:  # lid up
        lid = _box((0.02, bw * 0.9, bl * 0.8), (-bl * 0.45 + 0.1, 0, H + bl * 0.4))
        parts.append(lid)
    return parts


def _tv_stand(g):
    W, H, D = g.uniform(1.2, 2.2), g.uniform(0.35, 0.6), g.uniform(0.35, 0.5)
    t = 0.03
    foot = g.uniform(0.0, 0.12)
    parts = [
        _box((W, D, t), (0, 0, foot + H)),
        _box((W, D, t), (0, 0, foot + t / 2)),
        _box((t, D, H), (-W / 2, 0, foot + H / 2)),
        _box((t, D, H), (W / 2, 0, foot + H / 2)),
        _box((W, t, H), (0, D / 2, foot + H / 2)),
    ]
    if foot > 0.03:
        parts += _legs4(W, D, foot, 0.02, 0.05, round_=g.random() < 0.5)
    nc = g.integers(2, 5)
    xs = np.linspace(-W / 2, W / 2, nc + 1)
    for x in xs[1:-1]:
        parts.append(_box((t, D, H), (x, 0, foot + H / 2)))
    if g.random() < 0.5:
        parts.append(_box((W, D, t), (0, 0, foot + H / 2)))  # middle shelf
    for x0, x1 in zip(xs[:-1], xs[1:]):
        if g.random() < 0.35:  # a door on this compartment
            parts.append(_box((x1 - x0 - 0.01, 0.02, H - 0.01), ((x0 + x1) / 2, -D / 2, foot + H / 2)))
    return parts


def _vase(g):
    H = g.uniform(0.8, 1.6)
    R0 = g.uniform(0.15, 0.3)
    zs = np.linspace(0, H, 16)
    r = R0 * (
        1
        + g.uniform(0.2, 0.9) * np.exp(-((zs / H - g.uniform(0.25, 0.6)) ** 2) / 0.04)
        - g.uniform(0.0, 0.5) * np.exp(-((zs / H - g.uniform(0.7, 0.85)) ** 2) / 0.01)
        + g.uniform(0.0, 0.6) * (zs / H) ** 4
    )
    r = np.maximum(r, 0.05)
    t = 0.02
    prof = [(0, 0)] + list(zip(r, zs)) + [(ri - t, z) for ri, z in zip(r[::-1], zs[::-1])][:-1] + [(0, t)]
    parts = [_revolve(prof, sections=28)]
    if g.random() < 0.25:  # handles
        for s in (-1, 1):
            i = int(len(zs) * 0.75)
            parts.append(_rod((s * r[i], 0, zs[i]), (s * (r[i] + 0.1), 0, zs[i] - 0.1), 0.02))
            parts.append(_rod((s * (r[i] + 0.1), 0, zs[i] - 0.1), (s * r[i - 4], 0, zs[i - 4]), 0.02))
    return parts


def _wardrobe(g):
    W, D, H = g.uniform(0.9, 2.0), g.uniform(0.5, 0.65), g.uniform(1.8, 2.2)
    foot = g.uniform(0.03, 0.12)
    parts = [_box((W, D, H - foot), (0, 0, foot + (H - foot) / 2))]
    parts.append(_box((W + 0.06, D + 0.04, 0.06), (0, 0, H + 0.03)))  # crown
    parts += _legs4(W, D, foot, 0.03, 0.05, round_=False)
    nd = g.integers(2, 4)
    nd = max(nd, int(W / 0.7))
    dw = W / nd
    drawers = g.random() < 0.4
    z0 = foot + (0.3 if drawers else 0.02)
    for i in range(nd):
        x = -W / 2 + (i + 0.5) * dw
        parts.append(_box((dw * 0.96, 0.02, H - z0 - 0.02), (x, -D / 2 - 0.01, z0 + (H - z0) / 2)))
        hx = x + (dw * 0.38 if i % 2 == 0 else -dw * 0.38)
        parts.append(
            _rod((hx, -D / 2 - 0.04, z0 + (H - z0) * 0.45), (hx, -D / 2 - 0.04, z0 + (H - z0) * 0.6), 0.01)
        )
    if drawers:
        for i in range(2):
            parts.append(_box((W / 2 * 0.96, 0.02, 0.25), ((i - 0.5) * W / 2, -D / 2 - 0.01, foot + 0.14)))
    return parts


def _xbox(g):
    kind = g.integers(0, 2)
    if kind == 0:  # slim vertical console with convex side panels
        W, H, D = g.uniform(0.07, 0.1), g.uniform(0.26, 0.32), g.uniform(0.24, 0.3)
        parts = [_box((W, D, H), (0, 0, H / 2))]
        for s in (-1, 1):
            parts.append(_sphere(1.0, (s * W / 2, 0, H / 2), scale=(0.015, D * 0.45, H * 0.45), subdiv=2))
        parts.append(_box((0.005, 0.01, H * 0.6), (0, -D / 2, H * 0.55)))  # disc slot
        parts.append(_torus(0.012, 0.003, (0, -D / 2, H * 0.15), axis="y"))  # power ring
        parts.append(_box((W * 1.6, D * 0.6, 0.015), (0, 0, 0.0075)))  # stand
    else:  # flat console lying down, with a round emblem and a tray
        W, H, D = g.uniform(0.3, 0.34), g.uniform(0.08, 0.11), g.uniform(0.25, 0.29)
        parts = [_box((W, D, H), (0, 0, H / 2 + 0.01))]
        parts.append(_cyl(W * 0.18, 0.02, (0, 0, H + 0.01), sections=24))
        parts.append(_box((W * 0.5, 0.01, H * 0.25), (-W * 0.1, -D / 2, H * 0.6)))  # tray
        parts += [_cyl(0.01, 0.01, (x, -D / 2, H * 0.3), axis="y", sections=10) for x in (W * 0.3, W * 0.38)]
        parts += _legs4(W, D, 0.01, 0.012, 0.03)
    return parts


GENERATORS: dict[str, Callable[[np.random.Generator], list]] = {
    name: globals()[f"_{name}"] for name in MODELNET40_CATEGORIES
}

# z-up (construction) -> y-up (HDF5 release): (x, y, z) -> (x, z, -y), a proper rotation.
_Z_TO_Y_UP = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])


def make_mesh(category: str | int, rng: np.random.Generator) -> trimesh.Trimesh:
    """One random mesh of a category (name or label), y-up, not normalised."""
    name = MODELNET40_CATEGORIES[category] if isinstance(category, (int, np.integer)) else category
    if name not in GENERATORS:
        raise ValueError(f"unknown SynthShapes40 category {name!r}; expected one of ModelNet40's 40 names")
    mesh = trimesh.util.concatenate(GENERATORS[name](rng))
    mesh.vertices = mesh.vertices @ _Z_TO_Y_UP.T
    return mesh


def sample_cloud(mesh: trimesh.Trimesh, num_points: int, rng: np.random.Generator):
    """Area-uniform surface sample, normalised to the unit sphere.

    Returns points (num_points, 3) float32 centred with max radius 1, normals (num_points, 3) float32
    (the normals of the sampled faces) and face ids (num_points,) int32.
    """
    pts, fid = trimesh.sample.sample_surface(mesh, num_points, seed=rng)
    normals = mesh.face_normals[fid]
    pts = pts - pts.mean(0)
    pts = pts / np.linalg.norm(pts, axis=1).max()
    return pts.astype(np.float32), normals.astype(np.float32), fid.astype(np.int32)


def synth_shape(label: int, seed_seq, num_points: int = 2048):
    """One shape of category `label` from a seed (int or sequence of ints); see `sample_cloud`."""
    rng = np.random.default_rng(seed_seq)
    return sample_cloud(make_mesh(int(label), rng), num_points, rng)


def _generate_category(args):
    label, n_train, n_test, seed, num_points = args
    out = {}
    for split_id, (split, n) in enumerate((("train", n_train), ("test", n_test))):
        shapes = [synth_shape(label, [seed, split_id, label, i], num_points) for i in range(n)]
        if n:
            out[split] = tuple(np.stack(a) for a in zip(*shapes))
        else:
            out[split] = (
                np.zeros((0, num_points, 3), np.float32),
                np.zeros((0, num_points, 3), np.float32),
                np.zeros((0, num_points), np.int32),
            )
    return label, out


def generate_synthshapes40(
    root,
    n_train: int = 100,
    n_test: int = 25,
    seed: int = 0,
    num_points: int = 2048,
    workers: int | None = None,
    categories=None,
) -> str:
    """Write SynthShapes40 into `root` in the `modelnet40_ply_hdf5_2048` layout; returns `root`.

    n_train / n_test shapes per category; every shape depends only on (seed, split, label, index), so
    the files are identical for any number of workers. `categories` (labels) restricts the output.
    """
    labels = list(range(40)) if categories is None else [int(c) for c in categories]
    os.makedirs(root, exist_ok=True)
    jobs = [(lab, n_train, n_test, seed, num_points) for lab in labels]
    workers = workers if workers is not None else min(len(jobs), os.cpu_count() or 1)
    if workers > 1:
        with ProcessPoolExecutor(workers) as ex:
            results = dict(ex.map(_generate_category, jobs))
    else:
        results = dict(map(_generate_category, jobs))
    rng = np.random.default_rng([seed, 99])
    for split in ("train", "test"):
        data = np.concatenate([results[lab][split][0] for lab in labels])
        normal = np.concatenate([results[lab][split][1] for lab in labels])
        face = np.concatenate([results[lab][split][2] for lab in labels])
        label = np.concatenate([np.full(len(results[lab][split][0]), lab, np.uint8) for lab in labels])
        order = rng.permutation(len(data))  # the public files are shuffled across categories too
        names = []
        for k, start in enumerate(range(0, max(len(order), 1), SHAPES_PER_FILE)):
            idx = order[start : start + SHAPES_PER_FILE]
            name = f"ply_data_{split}{k}.h5"
            with h5py.File(os.path.join(root, name), "w") as f:
                f.create_dataset("data", data=data[idx])
                f.create_dataset("label", data=label[idx, None])
                f.create_dataset("normal", data=normal[idx])
                f.create_dataset("faceId", data=face[idx])
            names.append(name)
        with open(os.path.join(root, f"{split}_files.txt"), "w") as f:
            f.writelines(f"data/modelnet40_ply_hdf5_2048/{n}\n" for n in names)
    with open(os.path.join(root, "shape_names.txt"), "w") as f:
        f.writelines(f"{n}\n" for n in MODELNET40_CATEGORIES)
    return str(root)
