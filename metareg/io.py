"""Reading and writing point clouds and meshes in the formats people have, by the libraries made for them.

``read_points(path)`` returns a dict:

    points   (N, 3) float32 or float64, the file's own coordinates and units (float32 where the
             file stores float32, float64 otherwise)
    colors   (N, 3) float32 in [0, 1], when the file has them
    normals  (N, 3) float32, when the file has them (for meshes: the normals of the sampled faces)
    kind     'points', or 'mesh' when the file held faces and was sampled to points
    format   'ply', 'pcd', 'las', 'laz', 'text', 'npy', 'npz', 'off', 'obj', 'stl', 'glb' or 'gltf'
    key      (.npz only) the array the points came from

Who reads what:

    trimesh  .ply (ASCII, binary little- and big-endian; with faces it is a mesh), meshes .off
             (ModelNet's "OFF490 518 0" too), .obj, .stl (ASCII and binary), .glb / .gltf; a file
             with vertices and no faces is a point cloud. Meshes are sampled uniformly by area with a
             seeded generator (``sample_surface``). The vertex and face counts an OFF header declares
             are compared with the lines that follow (trimesh reads what is there).
    pypcd4   .pcd, DATA ascii, binary and binary_compressed; fields x y z, optional rgb / rgba
             (packed 0x00RRGGBB) and normal_x/y/z.
    laspy    .las and .laz (with lazrs, the LAZ backend): scaled coordinates, optional 16-bit RGB.
    numpy    .xyz / .txt / .csv / .pts (whitespace, comma or semicolon separated, 3+ columns, optional
             header line), .npy ((N, 3+) array), .npz ('points' or the first (N, 3+) array).

``write_points(path, points, colors=None)`` writes .ply (binary little-endian, or ASCII), .pcd (ASCII,
binary or binary_compressed), .las / .laz, .xyz / .txt / .csv / .pts, .npy and .npz, chosen by the
extension. ``read_mesh(path)`` gives the vertices and triangles of a mesh file unsampled.

pypcd4 and laspy are imported when a .pcd or .las / .laz file is met, so ``import metareg.io`` needs
neither; without them those formats raise ``ImportError`` saying what to install.
Every failure is one sentence naming the file: a missing file raises ``FileNotFoundError``, everything
else (unknown extension, unparsable content, wrong shape, NaN / Inf values, an empty cloud) ``ValueError``.
"""

from __future__ import annotations

import importlib
import os
import re
import struct
import sys
from pathlib import Path

import numpy as np

__all__ = [
    "POINT_EXTENSIONS",
    "MESH_EXTENSIONS",
    "DEFAULT_MESH_POINTS",
    "PCD_ENCODINGS",
    "read_points",
    "read_mesh",
    "write_points",
    "sample_surface",
]

TEXT_EXTENSIONS = (".xyz", ".txt", ".csv", ".pts")
POINT_EXTENSIONS = (".ply", ".pcd", ".las", ".laz", *TEXT_EXTENSIONS, ".npy", ".npz")
MESH_EXTENSIONS = (".off", ".obj", ".stl", ".glb", ".gltf")  # and .ply with faces
PCD_ENCODINGS = ("ascii", "binary", "binary_compressed")
#: Points drawn from a mesh surface when the caller does not say how many.
DEFAULT_MESH_POINTS = 10000


class _Unreadable(Exception):
    """Raised inside a reader with the reason; ``read_points`` turns it into one sentence with the path."""


class _MissingPackage(ImportError):
    """An optional reader's package is not installed; passed to the caller as it is."""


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
    path = _existing_file(path)
    if int(num_mesh_points) < 1:
        raise ValueError(f"num_mesh_points must be at least 1, got {num_mesh_points}.")
    out = _parse(path, POINT_EXTENSIONS + MESH_EXTENSIONS)

    if "faces" in out:
        verts, faces = _checked_mesh(path, out.pop("verts"), out.pop("faces"))
        try:
            points, normals = sample_surface(verts, faces, int(num_mesh_points), np.random.default_rng(seed))
        except ValueError as err:
            raise ValueError(f"Cannot sample {path}: {err}") from None
        out.update(points=points, normals=normals, kind="mesh")
    out.setdefault("kind", "points")

    points = np.asarray(out["points"])
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"{path} gave points of shape {points.shape}, not (N, 3).")
    if len(points) == 0:
        raise ValueError(f"{path} holds no points (an empty cloud).")
    if points.dtype.kind != "f" or points.dtype.itemsize not in (4, 8):
        points = points.astype(np.float64)
    out["points"] = points.astype(points.dtype.newbyteorder("="), copy=False)
    keep = _check_finite(path, out["points"], "points", drop=drop_nonfinite)
    if keep is not None:
        for k in ("points", "colors", "normals"):
            if k in out:
                out[k] = out[k][keep]
        if len(out["points"]) == 0:
            raise ValueError(f"{path} holds no finite points (every point has a NaN or Inf coordinate).")
    out["points"] = np.ascontiguousarray(out["points"])
    for k in ("colors", "normals"):
        if k in out:
            out[k] = np.ascontiguousarray(out[k], dtype=np.float32)
    return out


def read_mesh(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (V, 3) float64 and triangles (F, 3) int64 of a mesh file (.ply with faces or a mesh format).

    Polygons are triangulated by trimesh; vertices are kept as the file lists them (nothing merged).
    """
    path = _existing_file(path)
    out = _parse(path, (".ply", *MESH_EXTENSIONS))
    if "faces" not in out:
        raise ValueError(f"{path} has no faces, so it is a point cloud rather than a mesh.")
    return _checked_mesh(path, out["verts"], out["faces"])


def write_points(
    path: str | os.PathLike,
    points: np.ndarray,
    colors: np.ndarray | None = None,
    binary: bool = True,
    pcd_encoding: str = "ascii",
) -> Path:
    """Write a cloud, in the format its extension names; returns the path.

    Args:
        points: (N, 3); float32 input is stored as float32, anything else as float64 (.las / .laz
            store scaled 32-bit integers: see ``_write_las``).
        colors: optional (N, 3) in [0, 1] (stored as 8-bit); dropped for .npy.
        binary: .ply only: binary little-endian (default) or ASCII.
        pcd_encoding: .pcd only: the PCD DATA encoding, 'ascii' (default), 'binary' or 'binary_compressed'
            (pypcd4 writes binary instead when LZF cannot make the data smaller).
    """
    path = Path(path)
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points written to {path} must have shape (N, 3), got {points.shape}.")
    if points.dtype != np.float32:
        points = points.astype(np.float64)
    if pcd_encoding not in PCD_ENCODINGS:
        raise ValueError(f"pcd_encoding must be one of {', '.join(PCD_ENCODINGS)}, got {pcd_encoding!r}.")
    rgb = None
    if colors is not None:
        colors = np.asarray(colors, dtype=np.float64)
        if colors.shape != points.shape:
            raise ValueError(f"colors written to {path} must have shape {points.shape}, got {colors.shape}.")
        rgb = np.clip(np.rint(colors * 255), 0, 255).astype(np.uint8)  # (N, 3)
    ext = path.suffix.lower()
    if ext not in POINT_EXTENSIONS:
        raise ValueError(
            f"Cannot write {path}: unknown extension '{path.suffix}'; point formats are "
            f"{', '.join(POINT_EXTENSIONS)}."
        )
    path.parent.mkdir(parents=True, exist_ok=True)
    if ext == ".ply":
        _write_ply(path, points, rgb, binary)
    elif ext == ".pcd":
        _write_pcd(path, points, rgb, pcd_encoding)
    elif ext in (".las", ".laz"):
        _write_las(path, points, rgb, compress=ext == ".laz")
    elif ext in TEXT_EXTENSIONS:
        _write_text(path, points, rgb, "," if ext == ".csv" else " ")
    elif ext == ".npy":
        np.save(path, points)
    else:
        extra = {} if rgb is None else {"colors": (rgb / 255.0).astype(np.float32)}
        np.savez(path, points=points, **extra)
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
# Dispatch and the checks shared by the readers
# --------------------------------------------------------------------------------------------------
def _existing_file(path) -> Path:
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path} does not exist.")
    if path.is_dir():
        raise ValueError(f"{path} is a directory, not a point cloud or mesh file.")
    return path


def _parse(path: Path, accepted: tuple[str, ...]) -> dict:
    """The reader's dict for ``path``: {'points', ...} or, for meshes, {'verts', 'faces', ...}."""
    ext = path.suffix.lower()
    if ext not in accepted:
        raise ValueError(
            f"{path} has an unknown extension '{path.suffix}'; supported are {', '.join(accepted)}."
        )
    read, library = _READERS[ext]
    try:
        return read(path)
    except (_MissingPackage, KeyboardInterrupt, SystemExit):
        raise
    except _Unreadable as err:
        raise ValueError(f"Cannot read {path}: {err}.") from None
    except BaseException as err:  # the library's own error; BaseException for lazrs' Rust panics
        raise ValueError(
            f"Cannot read {path}: {library} cannot parse it as {ext[1:].upper()} ({_why(err)})."
        ) from err


def _why(err: BaseException) -> str:
    """A library's error as a clause: its type and the first line of its message, without end punctuation."""
    if hasattr(err, "errors") and callable(err.errors):  # pydantic (pypcd4's header model)
        problems = [f"{'.'.join(map(str, e['loc']))}: {e['msg']}" for e in err.errors()[:3]]
        return "PCD header " + "; ".join(problems)
    lines = str(err).strip().splitlines()
    text = lines[0].rstrip(".!") if lines else ""
    return f"{type(err).__name__}: {text}" if text else type(err).__name__


def _need(module: str, path: Path, install: str):
    try:
        return importlib.import_module(module)
    except ImportError:
        raise _MissingPackage(
            f"{path} needs the {module} package, which is not installed: pip install {install}."
        ) from None


def _checked_mesh(path: Path, verts, faces) -> tuple[np.ndarray, np.ndarray]:
    verts, faces = np.asarray(verts), np.asarray(faces)
    if verts.ndim != 2 or verts.shape[1] != 3:
        raise ValueError(f"{path} gave vertices of shape {verts.shape}, not (V, 3).")
    if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
        raise ValueError(f"{path} gave faces of shape {faces.shape}, not (F, 3) triangles with F >= 1.")
    _check_finite(path, verts, "vertices", drop=None)
    if faces.min() < 0 or faces.max() >= len(verts):
        raise ValueError(f"{path} has face indices outside its {len(verts)} vertices.")
    return verts.astype(np.float64), faces.astype(np.int64)


def _check_finite(path: Path, x: np.ndarray, what: str, drop: bool | None) -> np.ndarray | None:
    """None when every row is finite; with ``drop`` the boolean mask of finite rows; else raise.

    ``drop=None``: dropping is not on offer (mesh vertices), so the message does not suggest it.
    """
    finite = np.isfinite(x).all(axis=1)
    if finite.all():
        return None
    if drop:
        return finite
    bad = np.flatnonzero(~finite)
    hint = "" if drop is None else ", or pass drop_nonfinite=True (--drop-nonfinite) to skip them"
    raise ValueError(
        f"{path} has {len(bad)} {what} with NaN or infinite coordinates (the first at row {bad[0]}); "
        f"remove them{hint}."
    )


def _colors_from_channels(r, g, b) -> np.ndarray:
    """(N, 3) float32 in [0, 1] from per-channel arrays: integers are 8-bit (or 16-bit), floats as given.

    16-bit channels (PLY ushort, LAS) are divided by 65535 only when a value exceeds 255: many tools
    store 8-bit colours in 16-bit fields.
    """
    c = np.stack([np.ravel(r), np.ravel(g), np.ravel(b)], axis=1)
    if np.issubdtype(c.dtype, np.integer):
        top = 65535.0 if c.dtype.itemsize >= 2 and c.size and c.max() > 255 else 255.0
        return (c / top).astype(np.float32)
    c = c.astype(np.float32)
    return c / 255.0 if c.size and c.max() > 1.0 else c


# --------------------------------------------------------------------------------------------------
# PLY, OFF, OBJ, STL, GLB / glTF (trimesh)
# --------------------------------------------------------------------------------------------------
def _read_ply(path: Path) -> dict:
    # trimesh's PLY parser, without building a Trimesh: its raw elements keep the stored types
    # (float32 stays float32, 8- or 16-bit colours stay integers) and every vertex property.
    from trimesh.exchange.ply import load_ply
    from trimesh.geometry import triangulate_quads

    with open(path, "rb") as f:
        parsed = load_ply(f, skip_materials=True, fix_texture=False)
    elements = parsed["metadata"]["_ply_raw"]
    for name, element in elements.items():
        # An ASCII body that ends early gives fewer rows without complaint; count them.
        data = element.get("data")  # a record array (binary) or a dict of columns (ASCII)
        if isinstance(data, dict):
            rows = min(map(len, data.values()), default=0)
        else:
            rows = 0 if data is None else len(data)
        if element["length"] and rows != element["length"]:
            declared = element["length"]
            raise _Unreadable(f"it holds {rows} of the {declared} '{name}' elements its header declares")
    if "vertex" not in elements:
        raise _Unreadable("its header declares no 'vertex' element")
    if elements["vertex"]["length"] == 0:
        return {"points": np.zeros((0, 3)), "format": "ply"}
    values, names = elements["vertex"]["data"], set(elements["vertex"]["properties"])
    out = {"points": parsed["vertices"], "format": "ply"}
    colour_names = (
        ("red", "green", "blue"),
        ("r", "g", "b"),
        ("diffuse_red", "diffuse_green", "diffuse_blue"),
    )
    for r, g, b in colour_names:
        if {r, g, b} <= names:
            out["colors"] = _colors_from_channels(values[r], values[g], values[b])
            break
    if {"nx", "ny", "nz"} <= names:
        out["normals"] = np.stack([np.ravel(values[a]) for a in ("nx", "ny", "nz")], axis=1)
    faces = parsed.get("faces")
    if faces is not None and len(faces):
        # Triangles pass through; quads and other polygons (an (F, k) array, or mixed sizes) become fans.
        if not (np.ndim(faces) == 2 and np.shape(faces)[1] == 3):
            faces = triangulate_quads(faces)
        return {"verts": out["points"], "faces": faces, "format": "ply"}  # per-vertex colours are not sampled
    return out


def _read_trimesh(path: Path) -> dict:
    import trimesh

    fmt = path.suffix.lower()[1:]
    # process=False: nothing merged or removed; the vertices and faces are the file's.
    loaded = trimesh.load(str(path), file_type=fmt, process=False)
    geometry = loaded.dump() if isinstance(loaded, trimesh.Scene) else [loaded]  # transforms applied
    meshes, clouds, other = [], [], []
    for g in geometry:
        if isinstance(g, trimesh.Trimesh) and len(g.faces):
            meshes.append(g)
        elif isinstance(g, (trimesh.Trimesh, trimesh.PointCloud)):
            clouds.append(g)  # vertices without faces
        else:
            other.append(g)
    if other or (meshes and clouds):
        raise _Unreadable(
            f"it holds {len(meshes)} meshes, {len(clouds)} point clouds and {len(other)} lines or curves; "
            "only meshes, or only point clouds, can be read as one cloud"
        )
    if meshes:
        mesh = meshes[0] if len(meshes) == 1 else trimesh.util.concatenate(meshes)
        return {"verts": np.asarray(mesh.vertices), "faces": np.asarray(mesh.faces), "format": fmt}
    if not clouds:
        raise _Unreadable(f"trimesh found no vertices in it (an empty or unreadable {fmt.upper()} file)")
    out = {"points": np.concatenate([np.asarray(c.vertices) for c in clouds]), "format": fmt}
    rgba = [np.asarray(getattr(c, "colors", ())) for c in clouds]
    if all(len(a) == len(c.vertices) for a, c in zip(rgba, clouds)):
        out["colors"] = np.concatenate(rgba)[:, :3] / 255.0
    return out


def _read_off(path: Path) -> dict:
    # trimesh reads the lines that are there: a file cut off inside its face list (or inside its
    # last face) loses those faces without a word. Compare what follows the header with its counts.
    from trimesh.util import comment_strip, decode_text

    text = comment_strip(decode_text(path.read_bytes())).strip()
    parts = re.split("(COFF|OFF)", text, maxsplit=1)  # as trimesh splits it ("OFF490 518 0" too)
    lines = [line.split() for line in parts[-1].splitlines() if line.strip()]
    try:
        n_verts, n_faces = (int(c) for c in lines[0][:2])
    except (IndexError, ValueError):
        n_verts = n_faces = -1
    if len(parts) != 3 or n_verts < 0 or n_faces < 0:
        return _read_trimesh(path)  # no counts to compare with: trimesh says what is wrong
    verts = lines[1 : 1 + n_verts]
    faces = lines[1 + n_verts : 1 + n_verts + n_faces]
    # A file cut inside a line leaves that line short: a vertex of fewer than 3 values, or a face
    # of fewer indices than its first number says.
    if verts and len(verts[-1]) < 3:
        verts = verts[:-1]
    if faces and not (faces[-1][0].isdigit() and len(faces[-1]) > int(faces[-1][0])):
        faces = faces[:-1]
    for what, read, declared in (("vertices", len(verts), n_verts), ("faces", len(faces), n_faces)):
        if read < declared:
            raise _Unreadable(f"it holds {read} of the {declared} {what} its header declares")
    return _read_trimesh(path)


def _write_ply(path: Path, points: np.ndarray, rgb: np.ndarray | None, binary: bool) -> None:
    # Written here rather than by trimesh's exporter, which stores every vertex as float32 and so would
    # round float64 clouds (georeferenced scans lose centimetres).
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
# PCD (Point Cloud Library), with pypcd4
# --------------------------------------------------------------------------------------------------
def _read_pcd(path: Path) -> dict:
    pypcd4 = _need("pypcd4", path, "pypcd4")
    cloud = pypcd4.PointCloud.from_path(path)
    rec = np.atleast_1d(cloud.pc_data)  # a one-point ASCII file parses to a 0-d record
    declared = cloud.metadata.points
    if len(rec) != declared:
        raise _Unreadable(f"it holds {len(rec)} of the {declared} points its header declares")
    names = set(rec.dtype.names)
    if not {"x", "y", "z"} <= names:
        raise _Unreadable(f"its fields ({' '.join(cloud.metadata.fields)}) do not include x, y and z")
    out = {"points": np.stack([rec[a] for a in "xyz"], axis=1), "format": "pcd"}
    packed = next((np.ascontiguousarray(rec[k]) for k in ("rgb", "rgba") if k in names), None)
    if packed is not None:
        if packed.dtype.kind == "f" and cloud.metadata.data == pypcd4.Encoding.ASCII and (packed >= 1).any():
            # PCL writes an ASCII float rgb as the integer 0x00RRGGBB ("16711680"), not as the float
            # with those bits (a subnormal below 1); 24-bit integers are exact in float32.
            packed = packed.astype(np.uint32)
        packed = packed.view("u4") if packed.dtype.itemsize == 4 else packed.astype("u4")
        out["colors"] = _colors_from_channels((packed >> 16) & 255, (packed >> 8) & 255, packed & 255)
    if {"normal_x", "normal_y", "normal_z"} <= names:
        out["normals"] = np.stack([rec[f"normal_{a}"] for a in "xyz"], axis=1)
    return out


def _write_pcd(path: Path, points: np.ndarray, rgb: np.ndarray | None, encoding: str) -> None:
    pypcd4 = _need("pypcd4", path, "pypcd4")
    columns, fields, types = [points[:, 0], points[:, 1], points[:, 2]], ["x", "y", "z"], [points.dtype] * 3
    if rgb is not None:
        # An unsigned packed 0x00RRGGBB, readable by PCL and Open3D, and exact in text.
        packed = (rgb[:, 0].astype(np.uint32) << 16) | (rgb[:, 1].astype(np.uint32) << 8) | rgb[:, 2]
        columns, fields, types = columns + [packed], fields + ["rgb"], types + [np.uint32]
    cloud = pypcd4.PointCloud.from_points(columns, fields, types)
    if encoding != "ascii":
        cloud.save(path, encoding=pypcd4.Encoding(encoding))
        return
    # pypcd4 prints ASCII floats with '%.10f', which rounds float64 values and zeroes small ones: its
    # header, then the rows at full precision.
    with open(path, "wb") as f:
        f.write(cloud.metadata.compose_header(pypcd4.Encoding.ASCII).encode("ascii"))
        _savetxt(f, points, None if rgb is None else packed[:, None], " ")


# --------------------------------------------------------------------------------------------------
# LAS / LAZ (ASPRS LiDAR), with laspy and lazrs
# --------------------------------------------------------------------------------------------------
def _read_las(path: Path) -> dict:
    laspy = _need("laspy", path, "laspy lazrs")
    with laspy.open(path) as reader:
        header = reader.header
        if header.are_points_compressed:
            if not laspy.LazBackend.detect_available():
                raise _MissingPackage(f"{path} is LAZ-compressed and needs a LAZ backend: pip install lazrs.")
            _check_laz_chunk_table(path, header.offset_to_point_data, header.point_count)
        las = reader.read()
    if len(las.points) != header.point_count:
        raise _Unreadable(
            f"it holds {len(las.points)} of the {header.point_count} points its header declares"
        )
    out = {"points": np.stack([las.x, las.y, las.z], axis=1).astype(np.float64)}  # scaled, in file units
    out["format"] = "laz" if header.are_points_compressed else "las"
    if {"red", "green", "blue"} <= set(las.point_format.dimension_names):
        out["colors"] = _colors_from_channels(las.red, las.green, las.blue)
    return out


def _check_laz_chunk_table(path: Path, point_data: int, point_count: int) -> None:
    """Refuse a LAZ chunk table that claims more chunks than the file could hold.

    lazrs allocates the table before reading it, so a corrupt count (0xffffffff chunks: 64 GiB) aborts
    the whole process instead of raising. The table's place is the int64 at the start of the point
    data (-1: not written); it starts with uint32 version and uint32 chunk count. Every chunk holds at
    least one point and one byte.
    """
    size = path.stat().st_size
    with open(path, "rb") as f:
        f.seek(point_data)
        raw = f.read(8)
        (table,) = struct.unpack("<q", raw) if len(raw) == 8 else (-1,)
        if not 0 <= table <= size - 8:
            return  # no table, or none inside the file: lazrs reports that itself
        f.seek(table)
        _, chunks = struct.unpack("<II", f.read(8))
    if chunks > min(point_count + 1, size):
        raise _Unreadable(
            f"its LAZ chunk table claims {chunks} chunks, more than a {size}-byte file "
            f"of {point_count} points can hold"
        )


def _write_las(path: Path, points: np.ndarray, rgb: np.ndarray | None, compress: bool) -> None:
    """LAS 1.2, point format 0 (2 with colours, stored 16-bit as 257 x the 8-bit value).

    LAS stores coordinates as int32 multiples of a scale above an offset: the offset is the cloud's
    minimum and the scale the finest power of ten that spans its extent, so a coordinate comes back
    within scale / 2 (about 1e-9 of the extent).
    """
    laspy = _need("laspy", path, "laspy lazrs")
    if compress and not laspy.LazBackend.detect_available():
        raise _MissingPackage(f"writing {path} needs a LAZ backend: pip install lazrs.")
    if not np.isfinite(points).all():
        raise ValueError(f"points written to {path} must be finite: LAS stores scaled integers.")
    points = points.astype(np.float64)
    header = laspy.LasHeader(point_format=0 if rgb is None else 2, version="1.2")
    span = float(np.ptp(points, axis=0).max()) if len(points) else 0.0
    header.offsets = points.min(axis=0) if len(points) else np.zeros(3)
    header.scales = np.full(3, 10.0 ** np.ceil(np.log10((span or 1.0) / 2e9)))  # span / scale < 2^31
    las = laspy.LasData(header)
    las.x, las.y, las.z = points[:, 0], points[:, 1], points[:, 2]
    if rgb is not None:
        las.red, las.green, las.blue = (rgb[:, i].astype(np.uint16) * 257 for i in range(3))
    las.write(path, do_compress=compress)


# --------------------------------------------------------------------------------------------------
# Text (.xyz, .txt, .csv, .pts), with numpy
# --------------------------------------------------------------------------------------------------
def _read_text(path: Path) -> dict:
    lines = path.read_text(encoding="utf-8", errors="replace").splitlines()
    rows = [ln for ln in lines if ln.strip() and not ln.lstrip().startswith(("#", "//", "%"))]
    sep = ";" if rows and ";" in rows[0] else "," if rows and "," in rows[0] else None
    if rows and not _is_numeric(rows[0].split(sep)):
        rows = rows[1:]  # a header line such as "x,y,z"
    if rows and len(rows[0].split(sep)) == 1 and path.suffix.lower() == ".pts":
        rows = rows[1:]  # the point count some .pts files start with
    if not rows:
        return {"points": np.zeros((0, 3)), "format": "text"}
    width = len(rows[0].split(sep))
    if width < 3:
        raise _Unreadable(f"its rows have {width} column(s); at least 3 (x y z) are needed")
    try:
        table = np.loadtxt(rows, delimiter=sep, ndmin=2, dtype=np.float64, comments=None)
    except ValueError as err:
        ragged = "columns" in str(err)
        what = "its rows do not all have the same number of columns" if ragged else "a value is not a number"
        raise _Unreadable(f"{what} (numpy: {str(err).split(';')[0].rstrip('.')})") from None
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


def _savetxt(f, points: np.ndarray, extra: np.ndarray | None, sep: str) -> None:
    """Rows of x y z at full precision (9 digits for float32, 17 for float64), then integer columns."""
    fmt = "%.9g" if points.dtype == np.float32 else "%.17g"
    if extra is None:
        np.savetxt(f, points, fmt=fmt, delimiter=sep)
    else:
        table = np.hstack([points.astype(np.float64), extra])
        np.savetxt(f, table, fmt=[fmt] * 3 + ["%d"] * extra.shape[1], delimiter=sep)


def _write_text(path: Path, points: np.ndarray, rgb: np.ndarray | None, sep: str) -> None:
    with open(path, "wb") as f:
        _savetxt(f, points, rgb, sep)


# --------------------------------------------------------------------------------------------------
# NumPy
# --------------------------------------------------------------------------------------------------
def _points_from_columns(columns: np.ndarray, where: str) -> np.ndarray:
    if columns.ndim != 2 or columns.shape[1] < 3:
        raise _Unreadable(f"{where} has shape {columns.shape}, expected (N, 3) or more columns")
    return columns[:, :3]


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


# extension -> (reader, the library that parses it, named in errors)
_READERS = {
    ".ply": (_read_ply, "trimesh"),
    ".pcd": (_read_pcd, "pypcd4"),
    ".las": (_read_las, "laspy"),
    ".laz": (_read_las, "laspy"),
    ".npy": (_read_npy, "numpy"),
    ".npz": (_read_npz, "numpy"),
    **{e: (_read_text, "numpy") for e in TEXT_EXTENSIONS},
    ".off": (_read_off, "trimesh"),
    **{e: (_read_trimesh, "trimesh") for e in MESH_EXTENSIONS if e != ".off"},
}


if __name__ == "__main__":  # pragma: no cover - quick inspection: python -m metareg.io FILE
    for p in sys.argv[1:]:
        d = read_points(p)
        print(p, d["kind"], d["points"].shape, sorted(k for k in d if k not in ("points",)))
