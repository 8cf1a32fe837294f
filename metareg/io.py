"""Reading and writing point clouds and meshes in the formats people have, with numpy only.

``read_points(path)`` returns a dict:

    points   (N, 3) float32 or float64, the file's own coordinates and units (float32 where the
             file stores float32, float64 otherwise)
    colors   (N, 3) float32 in [0, 1], when the file has them
    normals  (N, 3) float32, when the file has them (for meshes: the normals of the sampled faces)
    kind     'points', or 'mesh' when the file held faces and was sampled to points
    format   'ply', 'pcd', 'text', 'npy', 'npz', 'off', 'obj' or 'stl'
    key      (.npz only) the array the points came from

Supported: .ply (ASCII, binary little- and big-endian; with faces it is a mesh), .pcd (ASCII and
binary; fields x y z, optional rgb / rgba and normal_x/y/z; binary_compressed is refused),
.xyz / .txt / .csv / .pts (whitespace, comma or semicolon separated, 3+ columns, optional header
line), .npy ((N, 3+) array), .npz ('points' or the first (N, 3+) array), and meshes .off, .obj,
.stl (ASCII and binary) sampled uniformly by area with a seeded generator.

``write_points(path, points, colors=None)`` writes .ply (binary little-endian, or ASCII), .pcd
(ASCII), .xyz / .txt / .csv / .pts, .npy and .npz, chosen by the extension.

Every failure is one sentence naming the file: a missing file raises ``FileNotFoundError``, everything
else (unknown extension, unparsable content, wrong shape, NaN / Inf values, an empty cloud) ``ValueError``.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np

__all__ = [
    "POINT_EXTENSIONS",
    "MESH_EXTENSIONS",
    "DEFAULT_MESH_POINTS",
    "read_points",
    "write_points",
    "sample_surface",
]

TEXT_EXTENSIONS = (".xyz", ".txt", ".csv", ".pts")
POINT_EXTENSIONS = (".ply", ".pcd", *TEXT_EXTENSIONS, ".npy", ".npz")
MESH_EXTENSIONS = (".off", ".obj", ".stl")  # and .ply with faces
#: Points drawn from a mesh surface when the caller does not say how many.
DEFAULT_MESH_POINTS = 10000


class _Unreadable(Exception):
    """Raised inside a parser with the reason; ``read_points`` turns it into one sentence with the path."""


# --------------------------------------------------------------------------------------------------
# Public API
# --------------------------------------------------------------------------------------------------
def read_points(
    path: str | os.PathLike,
    num_mesh_points: int = DEFAULT_MESH_POINTS,
    seed: int = 0,
    drop_nonfinite: bool = False,
) -> dict:
    """Points of a point-cloud or mesh file (see the module docstring for the dict it returns).

    Args:
        path: the file; the format is chosen by its extension (case-insensitive).
        num_mesh_points: points sampled uniformly by area when the file is a mesh.
        seed: seed of the mesh sampling (the same seed gives the same points).
        drop_nonfinite: drop points with NaN / Inf coordinates (as organised PCD files from depth
            cameras have) instead of refusing the file.
    Returns:
        dict with 'points' (N, 3) and the optional keys described in the module docstring.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path} does not exist.")
    if path.is_dir():
        raise ValueError(f"{path} is a directory, not a point cloud or mesh file.")
    ext = path.suffix.lower()
    readers = {
        ".ply": _read_ply,
        ".pcd": _read_pcd,
        ".npy": _read_npy,
        ".npz": _read_npz,
        ".off": _read_off,
        ".obj": _read_obj,
        ".stl": _read_stl,
        **{e: _read_text for e in TEXT_EXTENSIONS},
    }
    if ext not in readers:
        raise ValueError(
            f"{path} has an unknown extension '{path.suffix}'; supported are "
            f"{', '.join(POINT_EXTENSIONS + MESH_EXTENSIONS)}."
        )
    if int(num_mesh_points) < 1:
        raise ValueError(f"num_mesh_points must be at least 1, got {num_mesh_points}.")
    try:
        out = readers[ext](path)
    except _Unreadable as err:
        raise ValueError(f"Cannot read {path}: {err}.") from None
    except (OSError, UnicodeDecodeError, MemoryError) as err:
        raise ValueError(f"Cannot read {path}: {err}.") from None

    if "faces" in out:
        verts, faces = out.pop("verts"), out.pop("faces")
        _check_finite(path, verts, "vertices", drop=False)
        if len(faces) == 0:
            raise ValueError(f"{path} is a mesh without faces, so there is no surface to sample.")
        if faces.min() < 0 or faces.max() >= len(verts):
            raise ValueError(f"{path} has face indices outside its {len(verts)} vertices.")
        try:
            points, normals = sample_surface(verts, faces, int(num_mesh_points), np.random.default_rng(seed))
        except ValueError as err:
            raise ValueError(f"Cannot sample {path}: {err}") from None
        out.update(points=points, normals=normals, kind="mesh")
    out.setdefault("kind", "points")

    points = out["points"]
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"{path} gave points of shape {points.shape}, not (N, 3).")
    if len(points) == 0:
        raise ValueError(f"{path} holds no points (an empty cloud).")
    if points.dtype not in (np.float32, np.float64):
        points = points.astype(np.float64)
    keep = _check_finite(path, points, "points", drop=drop_nonfinite)
    if keep is not None:
        for k in ("points", "colors", "normals"):
            if k in out:
                out[k] = out[k][keep]
        points = out["points"]
        if len(points) == 0:
            raise ValueError(f"{path} holds no finite points (every point has a NaN or Inf coordinate).")
    out["points"] = np.ascontiguousarray(points)
    for k in ("colors", "normals"):
        if k in out and out[k] is not None:
            out[k] = np.ascontiguousarray(out[k], dtype=np.float32)
        elif k in out:
            del out[k]
    return out


def write_points(
    path: str | os.PathLike, points: np.ndarray, colors: np.ndarray | None = None, binary: bool = True
) -> Path:
    """Write a cloud, in the format its extension names; returns the path.

    Args:
        points: (N, 3); float32 input is stored as float32, anything else as float64.
        colors: optional (N, 3) in [0, 1] (stored as 8-bit); dropped for .npy.
        binary: .ply only: binary little-endian (default) or ASCII.
    """
    path = Path(path)
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points written to {path} must have shape (N, 3), got {points.shape}.")
    if points.dtype != np.float32:
        points = points.astype(np.float64)
    rgb = None
    if colors is not None:
        colors = np.asarray(colors, dtype=np.float64)
        if colors.shape != points.shape:
            raise ValueError(f"colors written to {path} must have shape {points.shape}, got {colors.shape}.")
        rgb = np.clip(np.rint(colors * 255), 0, 255).astype(np.uint8)  # (N, 3)
    ext = path.suffix.lower()
    path.parent.mkdir(parents=True, exist_ok=True)
    if ext == ".ply":
        _write_ply(path, points, rgb, binary)
    elif ext == ".pcd":
        _write_pcd(path, points, rgb)
    elif ext in TEXT_EXTENSIONS:
        _write_text(path, points, rgb, "," if ext == ".csv" else " ")
    elif ext == ".npy":
        np.save(path, points)
    elif ext == ".npz":
        extra = {} if rgb is None else {"colors": (rgb / 255.0).astype(np.float32)}
        np.savez(path, points=points, **extra)
    else:
        raise ValueError(
            f"Cannot write {path}: unknown extension '{path.suffix}'; point formats are "
            f"{', '.join(POINT_EXTENSIONS)}."
        )
    return path


def sample_surface(
    verts: np.ndarray, faces: np.ndarray, num_points: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Points uniform by area on a triangle mesh, in the mesh's own coordinates.

    Args:
        verts: (V, 3) vertices; faces: (F, 3) int triangle indices.
    Returns:
        points (num_points, 3) float64 and the unit normals of their faces (num_points, 3) float32.
    """
    tri = np.asarray(verts, dtype=np.float64)[faces]  # (F, 3, 3)
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # (F, 3), |cross| = 2 area
    area = np.linalg.norm(cross, axis=1)
    if not area.sum() > 0:
        raise ValueError("the mesh has zero surface area.")
    f = rng.choice(len(faces), num_points, p=area / area.sum())
    u, v = rng.random(num_points), rng.random(num_points)
    flip = u + v > 1  # fold the unit square onto the triangle, keeping the density uniform
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    t = tri[f]
    points = t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])
    normals = cross[f] / area[f, None]
    return points, normals.astype(np.float32)


# --------------------------------------------------------------------------------------------------
# Checks shared by the readers
# --------------------------------------------------------------------------------------------------
def _check_finite(path: Path, x: np.ndarray, what: str, drop: bool) -> np.ndarray | None:
    """None when every row is finite; with ``drop`` the boolean mask of finite rows; else raise."""
    finite = np.isfinite(x).all(axis=1)
    if finite.all():
        return None
    if drop:
        return finite
    bad = np.flatnonzero(~finite)
    raise ValueError(
        f"{path} has {len(bad)} {what} with NaN or infinite coordinates (the first at row {bad[0]}); "
        f"remove them, or pass drop_nonfinite=True (--drop-nonfinite) to skip them."
    )


def _points_from_columns(columns: np.ndarray, where: str) -> np.ndarray:
    if columns.ndim != 2 or columns.shape[1] < 3:
        raise _Unreadable(f"{where} has shape {columns.shape}, expected (N, 3) or more columns")
    return columns[:, :3]


def _colors_from_channels(r, g, b) -> np.ndarray:
    """(N, 3) float32 in [0, 1] from per-channel arrays: integers are 8-bit (or 16-bit), floats as given."""
    c = np.stack([r, g, b], axis=1)
    if np.issubdtype(c.dtype, np.integer):
        top = 65535.0 if c.dtype.itemsize >= 2 and c.size and c.max() > 255 else 255.0
        return (c / top).astype(np.float32)
    c = c.astype(np.float32)
    return c / 255.0 if c.size and c.max() > 1.0 else c


# --------------------------------------------------------------------------------------------------
# PLY
# --------------------------------------------------------------------------------------------------
_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}  # fmt: skip


def _ply_type(name: str) -> str:
    if name not in _PLY_TYPES:
        raise _Unreadable(f"the header names an unknown property type '{name}'")
    return _PLY_TYPES[name]


def _parse_ply_header(data: bytes):
    """-> (format, elements [(name, count, [(prop, dtype, list count dtype or None)])], body offset)."""
    if not data.startswith(b"ply"):
        raise _Unreadable("it does not start with 'ply', so it is not a PLY file")
    end = data.find(b"end_header")
    if end < 0:
        raise _Unreadable("the PLY header has no 'end_header' line")
    body = data.index(b"\n", end) + 1 if b"\n" in data[end:] else len(data)
    fmt, elements = None, []
    for line in data[:end].decode("ascii", errors="replace").splitlines()[1:]:
        tok = line.split()
        if not tok or tok[0] in ("comment", "obj_info"):
            continue
        if tok[0] == "format" and len(tok) >= 2:
            fmt = tok[1]
        elif tok[0] == "element" and len(tok) == 3:
            elements.append((tok[1], int(tok[2]), []))
        elif tok[0] == "property" and elements:
            if tok[1] == "list" and len(tok) == 5:
                elements[-1][2].append((tok[4], _ply_type(tok[3]), _ply_type(tok[2])))
            elif len(tok) == 3:
                elements[-1][2].append((tok[2], _ply_type(tok[1]), None))
            else:
                raise _Unreadable(f"the header line '{line.strip()}' is malformed")
        else:
            raise _Unreadable(f"the header line '{line.strip()}' is not understood")
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise _Unreadable(f"the PLY format '{fmt}' is not ascii or binary_little/big_endian")
    return fmt, elements, body


def _ply_binary_element(data: bytes, offset: int, count: int, props, endian: str):
    """Read one element block; lists become (count, k) arrays when every list has length k."""
    if all(ct is None for _, _, ct in props):
        dt = np.dtype([(n, endian + t) for n, t, _ in props])
        if offset + count * dt.itemsize > len(data):
            raise _Unreadable("the binary body is shorter than the header promises")
        arr = np.frombuffer(data, dt, count=count, offset=offset)
        return {n: arr[n] for n, _, _ in props}, offset + count * dt.itemsize
    if count == 0:
        return {n: np.zeros((0, 3), int) for n, _, _ in props}, offset
    # Fast path: meshes almost always have the same list length everywhere (triangles), which makes
    # the block a fixed-size record array; read the first element's list lengths to find it.
    fields, pos = [], offset
    for n, t, ct in props:
        if ct is None:
            fields.append((n, endian + t))
            pos += np.dtype(t).itemsize
        else:
            if pos + np.dtype(ct).itemsize > len(data):
                raise _Unreadable("the binary body is shorter than the header promises")
            k = int(np.frombuffer(data, endian + ct, count=1, offset=pos)[0])
            fields += [(n + "#count", endian + ct), (n, endian + t, (k,))]
            pos += np.dtype(ct).itemsize + k * np.dtype(t).itemsize
    dt = np.dtype(fields)
    if offset + count * dt.itemsize <= len(data):
        arr = np.frombuffer(data, dt, count=count, offset=offset)
        lists = [n for n, _, ct in props if ct is not None]
        if all((arr[n + "#count"] == arr[n].shape[1]).all() for n in lists):
            return {n: arr[n] for n, _, _ in props}, offset + count * dt.itemsize
    # Slow path: mixed polygon sizes, one element at a time.
    out = {n: [] for n, _, _ in props}
    pos = offset
    try:
        for _ in range(count):
            for n, t, ct in props:
                if ct is None:
                    out[n].append(np.frombuffer(data, endian + t, count=1, offset=pos)[0])
                    pos += np.dtype(t).itemsize
                else:
                    k = int(np.frombuffer(data, endian + ct, count=1, offset=pos)[0])
                    pos += np.dtype(ct).itemsize
                    out[n].append(np.frombuffer(data, endian + t, count=k, offset=pos))
                    pos += k * np.dtype(t).itemsize
    except ValueError:
        raise _Unreadable("the binary body is shorter than the header promises") from None
    return out, pos


def _ply_ascii_elements(text: str, elements):
    lines = [ln for ln in text.splitlines() if ln.strip()]
    start, result = 0, {}
    for name, count, props in elements:
        rows = lines[start : start + count]
        if len(rows) < count:
            raise _Unreadable(f"the file ends before its {count} '{name}' elements are complete")
        start += count
        try:
            if all(ct is None for _, _, ct in props):
                flat = np.array(" ".join(rows).split(), dtype=np.float64)
                if flat.size != count * len(props):
                    raise _Unreadable(f"the '{name}' rows do not all have {len(props)} values")
                table = flat.reshape(count, len(props))
                # Keep the declared types, so a float32 file reads as float32 and uchar colours as 8-bit.
                result[name] = {n: table[:, i].astype(t) for i, (n, t, _) in enumerate(props)}
            else:
                out = {n: [] for n, _, _ in props}
                for row in rows:
                    tok, i = row.split(), 0
                    for n, _, ct in props:
                        if ct is None:
                            out[n].append(float(tok[i]))
                            i += 1
                        else:
                            k = int(tok[i])
                            out[n].append(np.array(tok[i + 1 : i + 1 + k], dtype=np.int64))
                            i += 1 + k
                result[name] = out
        except (ValueError, IndexError):
            raise _Unreadable(f"a '{name}' row holds something that is not a number") from None
    return result


def _fan_triangulate(polys) -> np.ndarray:
    """(F, 3) int64 triangles from an (F, k) array or a list of index arrays of any length >= 3."""
    if isinstance(polys, np.ndarray) and polys.ndim == 2:
        k = polys.shape[1]
        if k < 3:
            return np.zeros((0, 3), np.int64)
        tris = [polys[:, [0, j, j + 1]] for j in range(1, k - 1)]
        return np.concatenate(tris).astype(np.int64)
    tris = [(p[0], p[j], p[j + 1]) for p in polys for j in range(1, len(p) - 1)]
    return np.array(tris, dtype=np.int64).reshape(-1, 3)


def _read_ply(path: Path) -> dict:
    data = path.read_bytes()
    fmt, elements, body = _parse_ply_header(data)
    names = [e[0] for e in elements]
    if "vertex" not in names:
        raise _Unreadable("the PLY header declares no 'vertex' element")
    if fmt == "ascii":
        values = _ply_ascii_elements(data[body:].decode("ascii", errors="replace"), elements)
    else:
        endian = "<" if fmt == "binary_little_endian" else ">"
        values, offset = {}, body
        for name, count, props in elements:
            values[name], offset = _ply_binary_element(data, offset, count, props, endian)
            if "vertex" in values and ("face" in values or "face" not in names):
                break  # nothing after the vertices and faces is needed (edges, materials, ...)
    v = values["vertex"]
    if not {"x", "y", "z"} <= set(v):
        raise _Unreadable("its vertices have no x, y and z properties")
    points = np.stack([np.asarray(v[a]) for a in "xyz"], axis=1)
    out = {"points": points, "format": "ply"}
    for r, g, b in (
        ("red", "green", "blue"),
        ("r", "g", "b"),
        ("diffuse_red", "diffuse_green", "diffuse_blue"),
    ):
        if {r, g, b} <= set(v):
            out["colors"] = _colors_from_channels(np.asarray(v[r]), np.asarray(v[g]), np.asarray(v[b]))
            break
    if {"nx", "ny", "nz"} <= set(v):
        out["normals"] = np.stack([np.asarray(v[a]) for a in ("nx", "ny", "nz")], axis=1)
    face = values.get("face", {})
    key = next((k for k in ("vertex_indices", "vertex_index") if k in face), None)
    if key is not None and len(face[key]):
        out.update(verts=points, faces=_fan_triangulate(face[key]))
        out.pop("colors", None)
        out.pop("normals", None)
    return out


def _write_ply(path: Path, points: np.ndarray, rgb: np.ndarray | None, binary: bool) -> None:
    ftype = "float" if points.dtype == np.float32 else "double"
    props = [(a, points.dtype.str[1:]) for a in "xyz"]
    header = [
        "ply",
        f"format {'binary_little_endian' if binary else 'ascii'} 1.0",
        "comment written by metareg",
    ]
    header += [f"element vertex {len(points)}"] + [f"property {ftype} {a}" for a in "xyz"]
    if rgb is not None:
        header += [f"property uchar {c}" for c in ("red", "green", "blue")]
        props += [(c, "u1") for c in ("red", "green", "blue")]
    header.append("end_header")
    with open(path, "wb") as f:
        f.write(("\n".join(header) + "\n").encode("ascii"))
        if binary:
            rec = np.empty(len(points), dtype=np.dtype([(n, "<" + t) for n, t in props]))
            for i, a in enumerate("xyz"):
                rec[a] = points[:, i]
            if rgb is not None:
                for i, c in enumerate(("red", "green", "blue")):
                    rec[c] = rgb[:, i]
            f.write(rec.tobytes())
        else:
            _savetxt(f, points, rgb, " ")


# --------------------------------------------------------------------------------------------------
# PCD (Point Cloud Library)
# --------------------------------------------------------------------------------------------------
_PCD_KEYS = ("VERSION", "FIELDS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT", "VIEWPOINT", "POINTS", "DATA")


def _read_pcd(path: Path) -> dict:
    data = path.read_bytes()
    header, pos = {}, 0
    while "DATA" not in header:
        nl = data.find(b"\n", pos)
        if nl < 0:
            raise _Unreadable("the PCD header has no DATA line")
        line = data[pos:nl].decode("ascii", errors="replace").strip()
        pos = nl + 1
        if not line or line.startswith("#"):
            continue
        tok = line.split()
        if tok[0] not in _PCD_KEYS:
            raise _Unreadable(f"the PCD header line '{line}' is not understood")
        header[tok[0]] = tok[1:]
    fields = header.get("FIELDS", [])
    n_fields = len(fields)
    sizes = [int(s) for s in header.get("SIZE", ["4"] * n_fields)]
    types = header.get("TYPE", ["F"] * n_fields)
    counts = [int(c) for c in header.get("COUNT", ["1"] * n_fields)]
    if not (len(sizes) == len(types) == len(counts) == n_fields) or not {"x", "y", "z"} <= set(fields):
        raise _Unreadable("the PCD header must list fields x, y and z with one SIZE, TYPE and COUNT each")
    if "POINTS" in header:
        n = int(header["POINTS"][0])
    else:
        n = int(header["WIDTH"][0]) * int(header.get("HEIGHT", ["1"])[0])
    codes = []
    for s, t in zip(sizes, types):
        if t not in "FUI" or (t == "F" and s not in (4, 8)) or s not in (1, 2, 4, 8):
            raise _Unreadable(f"the PCD field type {t}{s} is not a valid type")
        codes.append({"F": "f", "U": "u", "I": "i"}[t] + str(s))
    mode = header["DATA"][0].lower() if header["DATA"] else ""
    # Repeated '_' padding fields need unique names in a numpy record.
    names = [f if f != "_" else f"_pad{i}" for i, f in enumerate(fields)]
    dt = np.dtype([(nm, "<" + c, (k,)) if k > 1 else (nm, "<" + c) for nm, c, k in zip(names, codes, counts)])
    if mode == "binary":
        if pos + n * dt.itemsize > len(data):
            raise _Unreadable(f"the binary body is shorter than the {n} points the header promises")
        rec = np.frombuffer(data, dt, count=n, offset=pos)
        col = {nm: rec[nm] for nm in names}
    elif mode == "ascii":
        try:
            table = np.array(data[pos:].decode("ascii").split(), dtype=np.float64)
        except ValueError:
            raise _Unreadable("a data row holds something that is not a number") from None
        width = sum(counts)
        if table.size != n * width:
            raise _Unreadable(f"the data holds {table.size} values, not {n} points x {width} values")
        table = table.reshape(n, width)
        col, start = {}, 0
        for nm, c, k in zip(names, codes, counts):
            # Keep the declared types, so that float32 coordinates read back as float32.
            col[nm] = (table[:, start] if k == 1 else table[:, start : start + k]).astype(c)
            start += k
            if nm in ("rgb", "rgba"):
                # Packed colour stored as the float whose bits are 0x00RRGGBB (PCL's convention).
                col[nm] = col[nm].view("u4") if c == "f4" else col[nm].astype("u4")
    else:
        raise _Unreadable(f"PCD DATA '{mode}' is not supported (only ascii and binary)")
    points = np.stack([col[a] for a in "xyz"], axis=1)
    out = {"points": points, "format": "pcd"}
    packed = next((col[k] for k in ("rgb", "rgba") if k in col), None)
    if packed is not None:
        packed = np.ascontiguousarray(packed)
        packed = packed.view("u4") if packed.dtype.itemsize == 4 else packed.astype("u4")
        out["colors"] = _colors_from_channels((packed >> 16) & 255, (packed >> 8) & 255, packed & 255)
    if {"normal_x", "normal_y", "normal_z"} <= set(col):
        out["normals"] = np.stack([col[f"normal_{a}"] for a in "xyz"], axis=1)
    return out


def _write_pcd(path: Path, points: np.ndarray, rgb: np.ndarray | None) -> None:
    size = points.dtype.itemsize
    fields, sizes, types = ["x", "y", "z"], [size] * 3, ["F"] * 3
    if rgb is not None:
        fields, sizes, types = fields + ["rgb"], sizes + [4], types + ["U"]
    header = [
        "# .PCD v0.7 - Point Cloud Data file format (written by metareg)",
        "VERSION 0.7",
        "FIELDS " + " ".join(fields),
        "SIZE " + " ".join(map(str, sizes)),
        "TYPE " + " ".join(types),
        "COUNT " + " ".join("1" for _ in fields),
        f"WIDTH {len(points)}",
        "HEIGHT 1",
        "VIEWPOINT 0 0 0 1 0 0 0",
        f"POINTS {len(points)}",
        "DATA ascii",
    ]
    with open(path, "wb") as f:
        f.write(("\n".join(header) + "\n").encode("ascii"))
        fmt = "%.9g" if points.dtype == np.float32 else "%.17g"
        cols = [points]
        if rgb is not None:
            # An unsigned packed 0x00RRGGBB, readable by PCL and Open3D, and exact in text.
            packed = (rgb[:, 0].astype(np.uint32) << 16) | (rgb[:, 1].astype(np.uint32) << 8) | rgb[:, 2]
            cols.append(packed[:, None].astype(np.float64))
        np.savetxt(f, np.hstack(cols), fmt=[fmt] * 3 + (["%d"] if rgb is not None else []))


# --------------------------------------------------------------------------------------------------
# Text (.xyz, .txt, .csv, .pts)
# --------------------------------------------------------------------------------------------------
def _read_text(path: Path) -> dict:
    text = path.read_text(encoding="utf-8", errors="replace")
    rows = []
    for line in text.splitlines():
        line = line.strip()
        if line and not line.startswith(("#", "//", "%")):
            rows.append(line.replace(",", " ").replace(";", " ").split())
    if rows and not _is_numeric(rows[0]):
        rows = rows[1:]  # a header line such as "x,y,z"
    if rows and len(rows[0]) == 1 and path.suffix.lower() == ".pts":
        rows = rows[1:]  # the point count some .pts files start with
    if not rows:
        return {"points": np.zeros((0, 3)), "format": "text"}
    width = len(rows[0])
    if width < 3:
        raise _Unreadable(f"its rows have {width} column(s); at least 3 (x y z) are needed")
    for i, r in enumerate(rows):
        if len(r) != width:
            raise _Unreadable(f"data row {i + 1} has {len(r)} columns where the first has {width}")
    try:
        table = np.array([r for row in rows for r in row], dtype=np.float64).reshape(len(rows), width)
    except ValueError:
        raise _Unreadable("a data row holds something that is not a number") from None
    out = {"points": table[:, :3], "format": "text"}
    # x y z r g b with 8-bit integer colours (as CloudCompare and MeshLab write them); other extra
    # columns (intensity, normals) are ignored.
    if width == 6:
        c = table[:, 3:6]
        if (c == np.rint(c)).all() and c.min() >= 0 and c.max() <= 255 and c.max() > 1:
            out["colors"] = (c / 255.0).astype(np.float32)
    return out


def _is_numeric(tokens) -> bool:
    try:
        [float(t) for t in tokens]
    except ValueError:
        return False
    return True


def _savetxt(f, points: np.ndarray, rgb: np.ndarray | None, sep: str) -> None:
    fmt = "%.9g" if points.dtype == np.float32 else "%.17g"
    if rgb is None:
        np.savetxt(f, points, fmt=fmt, delimiter=sep)
    else:
        np.savetxt(f, np.hstack([points.astype(np.float64), rgb]), fmt=[fmt] * 3 + ["%d"] * 3, delimiter=sep)


def _write_text(path: Path, points: np.ndarray, rgb: np.ndarray | None, sep: str) -> None:
    with open(path, "wb") as f:
        _savetxt(f, points, rgb, sep)


# --------------------------------------------------------------------------------------------------
# NumPy
# --------------------------------------------------------------------------------------------------
def _read_npy(path: Path) -> dict:
    try:
        arr = np.load(path, allow_pickle=False)
    except ValueError as err:
        raise _Unreadable(f"it is not a plain numeric .npy array ({err})") from None
    if not np.issubdtype(arr.dtype, np.number):
        raise _Unreadable(f"it holds a {arr.dtype} array, not numbers")
    return {"points": _points_from_columns(arr, "its array"), "format": "npy"}


def _read_npz(path: Path) -> dict:
    try:
        archive = np.load(path, allow_pickle=False)
    except ValueError as err:
        raise _Unreadable(f"it is not a .npz archive ({err})") from None
    with archive:
        keys = list(archive.keys())
        key = "points" if "points" in keys else None
        if key is None:
            for k in keys:
                a = archive[k]
                if a.ndim == 2 and a.shape[1] >= 3 and np.issubdtype(a.dtype, np.number):
                    key = k
                    break
        if key is None:
            raise _Unreadable(
                f"none of its arrays ({', '.join(keys) or 'none'}) is 'points' or of shape (N, 3+)"
            )
        points = _points_from_columns(archive[key], f"its array '{key}'")
        out = {"points": points, "format": "npz", "key": key}
        for name in ("colors", "normals"):
            if name in keys and archive[name].shape == points.shape:
                out[name] = archive[name]
    return out


# --------------------------------------------------------------------------------------------------
# Meshes (.off, .obj, .stl)
# --------------------------------------------------------------------------------------------------
def _read_off(path: Path) -> dict:
    lines = [ln.split("#")[0].split() for ln in path.read_text(errors="replace").splitlines()]
    lines = [t for t in lines if t]
    if not lines or "OFF" not in lines[0][0].upper():
        raise _Unreadable("it does not start with 'OFF', so it is not an OFF file")
    head, body = lines[0], lines[1:]
    # ModelNet writes the counts straight after the keyword ("OFF490 518 0").
    rest = head[0].upper().split("OFF", 1)[1]
    counts = ([rest] if rest else []) + head[1:]
    if len(counts) < 2:
        if not body:
            raise _Unreadable("the OFF header has no vertex and face counts")
        counts, body = body[0], body[1:]
    try:
        nv, nf = int(counts[0]), int(counts[1])
        verts = np.array([[float(x) for x in ln[:3]] for ln in body[:nv]], dtype=np.float64).reshape(-1, 3)
        polys = [[int(x) for x in ln[1 : 1 + int(ln[0])]] for ln in body[nv : nv + nf]]
    except (ValueError, IndexError):
        raise _Unreadable("its vertex or face lines hold something that is not a number") from None
    if len(verts) != nv or len(polys) != nf:
        raise _Unreadable(f"it declares {nv} vertices and {nf} faces but holds {len(verts)} and {len(polys)}")
    return {"verts": verts, "faces": _fan_triangulate(polys), "format": "off"}


def _read_obj(path: Path) -> dict:
    verts, polys = [], []
    try:
        for line in path.read_text(errors="replace").splitlines():
            tok = line.split()
            if not tok:
                continue
            if tok[0] == "v":
                verts.append([float(x) for x in tok[1:4]])
            elif tok[0] == "f":
                # "f 1/2/3 4//6 -1": 1-based, negative counts back from the latest vertex.
                idx = [int(t.split("/")[0]) for t in tok[1:]]
                polys.append([i - 1 if i > 0 else len(verts) + i for i in idx])
    except ValueError:
        raise _Unreadable("a 'v' or 'f' line holds something that is not a number") from None
    verts = np.array(verts, dtype=np.float64).reshape(-1, 3)
    if len(polys) == 0:
        # An OBJ of vertices only is a point cloud.
        return {"points": verts, "format": "obj"}
    return {"verts": verts, "faces": _fan_triangulate(polys), "format": "obj"}


def _read_stl(path: Path) -> dict:
    data = path.read_bytes()
    if len(data) >= 84:
        n = int(np.frombuffer(data, "<u4", count=1, offset=80)[0])
        if len(data) == 84 + 50 * n:
            rec = np.frombuffer(
                data, np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")]), count=n, offset=84
            )
            tri = rec["v"].reshape(-1, 3)
            return {"verts": tri, "faces": np.arange(len(tri)).reshape(-1, 3), "format": "stl"}
    if not data.lstrip().startswith(b"solid"):
        raise _Unreadable("it is neither a binary STL (size does not match its triangle count) nor ASCII STL")
    try:
        tri = [
            [float(x) for x in line.split()[1:4]]
            for line in data.decode("ascii", errors="replace").splitlines()
            if line.strip().startswith("vertex")
        ]
    except ValueError:
        raise _Unreadable("a 'vertex' line holds something that is not a number") from None
    tri = np.array(tri, dtype=np.float64).reshape(-1, 3)
    if len(tri) % 3:
        raise _Unreadable(f"it has {len(tri)} vertex lines, not a multiple of 3")
    return {"verts": tri, "faces": np.arange(len(tri)).reshape(-1, 3), "format": "stl"}


if __name__ == "__main__":  # pragma: no cover - quick inspection: python -m metareg.io FILE
    for p in sys.argv[1:]:
        d = read_points(p)
        print(p, d["kind"], d["points"].shape, sorted(k for k in d if k not in ("points",)))
