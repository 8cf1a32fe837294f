"""metareg.io: every format round-trips, hand-written files in the real formats parse, meshes are
sampled by area, and every bad input fails with one sentence that names the file."""

import struct

import numpy as np
import pytest

from metareg.io import read_points, write_points


def _cloud(n=50, seed=0, dtype=np.float64):
    g = np.random.default_rng(seed)
    return (g.normal(size=(n, 3)) * 3 + 100).astype(dtype), g.random((n, 3))


# --------------------------------------------------------------------------------------------------
# Round trips through write_points
# --------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("ext", ["ply", "pcd", "xyz", "txt", "csv", "pts", "npy", "npz"])
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_round_trip_every_format(tmp_path, ext, dtype):
    points, colors = _cloud(dtype=dtype)
    path = write_points(tmp_path / f"cloud.{ext}", points, None if ext == "npy" else colors)
    d = read_points(path)
    assert d["kind"] == "points"
    if ext in ("ply", "pcd", "npy", "npz"):
        assert d["points"].dtype == dtype
        np.testing.assert_array_equal(d["points"], points)
    else:
        # Text is read as float64 and written with enough digits to give the same float back.
        np.testing.assert_array_equal(d["points"].astype(dtype), points)
    if ext != "npy":
        # Colours are stored as 8 bits.
        np.testing.assert_allclose(d["colors"], colors, atol=0.5 / 255 + 1e-6)
    if ext == "npz":
        assert d["key"] == "points"


def test_ascii_ply_round_trip_keeps_float32(tmp_path):
    points, colors = _cloud(dtype=np.float32)
    write_points(tmp_path / "a.ply", points, colors, binary=False)
    assert (tmp_path / "a.ply").read_bytes().startswith(b"ply\nformat ascii 1.0")
    d = read_points(tmp_path / "a.ply")
    assert d["points"].dtype == np.float32
    np.testing.assert_array_equal(d["points"], points)
    np.testing.assert_allclose(d["colors"], colors, atol=0.5 / 255 + 1e-6)


# --------------------------------------------------------------------------------------------------
# Files written by hand in the real formats (as other tools write them)
# --------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("endian, name", [("<", "binary_little_endian"), (">", "binary_big_endian")])
def test_binary_ply_by_hand(tmp_path, endian, name):
    points, colors = _cloud(7, dtype=np.float32)
    rgb = (colors * 255).astype(np.uint8)
    header = (
        f"ply\nformat {name} 1.0\ncomment from a scanner\nelement vertex 7\n"
        "property float x\nproperty float y\nproperty float z\nproperty float intensity\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\n"
        "element face 0\nproperty list uchar int vertex_indices\nend_header\n"
    ).encode()
    body = b"".join(struct.pack(endian + "4f3B", *p, 0.5, *c) for p, c in zip(points.tolist(), rgb.tolist()))
    (tmp_path / "s.ply").write_bytes(header + body)
    d = read_points(tmp_path / "s.ply")
    assert d["kind"] == "points"
    np.testing.assert_array_equal(d["points"], points)
    np.testing.assert_allclose(d["colors"], rgb / 255.0, atol=1e-6)


def _cube():
    """Unit cube centred at the origin: 8 vertices, 6 quads."""
    v = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)])
    quads = [[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]]
    return v, quads


def _on_cube_surface(p):
    return np.allclose(np.abs(p).max(axis=1), 0.5) and np.abs(p).max() <= 0.5 + 1e-9


def test_binary_ply_triangle_mesh_is_sampled(tmp_path):
    v, quads = _cube()
    tris = [[q[0], q[j], q[j + 1]] for q in quads for j in (1, 2)]
    header = (
        b"ply\nformat binary_little_endian 1.0\nelement vertex 8\n"
        b"property double x\nproperty double y\nproperty double z\n"
        b"element face 12\nproperty list uchar uint vertex_indices\nend_header\n"
    )
    body = v.astype("<f8").tobytes() + b"".join(struct.pack("<B3I", 3, *t) for t in tris)
    (tmp_path / "cube.ply").write_bytes(header + body)
    d = read_points(tmp_path / "cube.ply", num_mesh_points=600, seed=3)
    assert d["kind"] == "mesh" and d["points"].shape == (600, 3) and d["normals"].shape == (600, 3)
    assert _on_cube_surface(d["points"])
    # Area-uniform: each of the 6 equal faces gets about 1/6 of the points.
    face = np.argmax(np.abs(d["points"]), axis=1) * 2 + (
        d["points"][np.arange(600), np.argmax(np.abs(d["points"]), 1)] > 0
    )
    assert np.bincount(face, minlength=6).min() > 60
    again = read_points(tmp_path / "cube.ply", num_mesh_points=600, seed=3)
    np.testing.assert_array_equal(again["points"], d["points"])  # seeded


def test_ascii_ply_quad_mesh(tmp_path):
    v, quads = _cube()
    text = "ply\nformat ascii 1.0\nelement vertex 8\nproperty float x\nproperty float y\nproperty float z\n"
    text += "element face 6\nproperty list uchar int vertex_indices\nend_header\n"
    text += "".join(" ".join(map(str, p)) + "\n" for p in v)
    text += "".join("4 " + " ".join(map(str, q)) + "\n" for q in quads)
    (tmp_path / "cube.ply").write_text(text)
    d = read_points(tmp_path / "cube.ply", num_mesh_points=100)
    assert d["kind"] == "mesh" and d["points"].shape == (100, 3) and _on_cube_surface(d["points"])


def test_binary_pcd_by_hand_with_packed_rgb_and_padding(tmp_path):
    points, colors = _cloud(9, dtype=np.float32)
    rgb = (colors * 255).astype(np.uint32)
    packed = ((rgb[:, 0] << 16) | (rgb[:, 1] << 8) | rgb[:, 2]).astype("<u4").view("<f4")  # PCL's float rgb
    header = (
        b"# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z _ rgb intensity\n"
        b"SIZE 4 4 4 1 4 2\nTYPE F F F U F U\nCOUNT 1 1 1 4 1 1\nWIDTH 9\nHEIGHT 1\n"
        b"VIEWPOINT 0 0 0 1 0 0 0\nPOINTS 9\nDATA binary\n"
    )
    body = b"".join(struct.pack("<3f4xfH", *p, c, 7) for p, c in zip(points.tolist(), packed.tolist()))
    (tmp_path / "s.pcd").write_bytes(header + body)
    d = read_points(tmp_path / "s.pcd")
    np.testing.assert_array_equal(d["points"], points)
    np.testing.assert_allclose(d["colors"], rgb / 255.0, atol=1e-6)


def test_ascii_pcd_with_nan_points(tmp_path):
    rows = "1 2 3\nnan nan nan\n4 5 6\n"
    header = "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n"
    header += "WIDTH 3\nHEIGHT 1\nPOINTS 3\nDATA ascii\n"
    (tmp_path / "organised.pcd").write_text(header + rows)
    with pytest.raises(ValueError, match=r"organised\.pcd has 1 points with NaN"):
        read_points(tmp_path / "organised.pcd")
    d = read_points(tmp_path / "organised.pcd", drop_nonfinite=True)
    np.testing.assert_array_equal(d["points"], [[1, 2, 3], [4, 5, 6]])


def test_text_with_header_commas_and_extra_columns(tmp_path):
    (tmp_path / "a.csv").write_text("x,y,z,intensity\n1,2,3,0.5\n4,5,6,0.25\n")
    d = read_points(tmp_path / "a.csv")
    np.testing.assert_array_equal(d["points"], [[1, 2, 3], [4, 5, 6]])
    assert "colors" not in d
    (tmp_path / "b.xyz").write_text("# scan\n1 2 3 255 0 10\n4 5 6 0 128 0\n")
    d = read_points(tmp_path / "b.xyz")
    np.testing.assert_allclose(d["colors"], [[1, 0, 10 / 255], [0, 128 / 255, 0]], atol=1e-6)


def test_npz_without_points_key_says_which_key(tmp_path):
    np.savez(tmp_path / "a.npz", label=np.arange(3), pc1=np.ones((5, 3)), pc2=np.zeros((4, 3)))
    d = read_points(tmp_path / "a.npz")
    assert d["key"] == "pc1" and d["points"].shape == (5, 3)


def test_npy_with_more_columns_takes_xyz(tmp_path):
    a = np.arange(24, dtype=np.float32).reshape(4, 6)
    np.save(tmp_path / "a.npy", a)
    np.testing.assert_array_equal(read_points(tmp_path / "a.npy")["points"], a[:, :3])


def test_off_obj_stl_meshes(tmp_path):
    v, quads = _cube()
    # ModelNet's quirk: the counts follow OFF on the first line.
    off = "OFF8 6 0\n" + "".join(" ".join(map(str, p)) + "\n" for p in v)
    off += "".join("4 " + " ".join(map(str, q)) + "\n" for q in quads)
    (tmp_path / "c.off").write_text(off)
    # OBJ: 1-based, slashes, negative indices for the last face.
    obj = "# cube\n" + "".join("v " + " ".join(map(str, p)) + "\n" for p in v)
    obj += "".join("f " + " ".join(f"{i + 1}/{i + 1}/1" for i in q) + "\n" for q in quads[:-1])
    obj += "f " + " ".join(str(i - 8) for i in quads[-1]) + "\n"
    (tmp_path / "c.obj").write_text(obj)
    tris = np.array([[v[q[0]], v[q[j]], v[q[j + 1]]] for q in quads for j in (1, 2)])  # (12, 3, 3)
    binary = b"\0" * 80 + struct.pack("<I", 12)
    binary += b"".join(struct.pack("<3f9fH", 0, 0, 0, *t.reshape(-1), 0) for t in tris)
    (tmp_path / "c.stl").write_bytes(binary)
    ascii_stl = "solid cube\n" + "".join(
        "facet normal 0 0 0\nouter loop\n"
        + "".join(f"vertex {a} {b} {c}\n" for a, b, c in t)
        + "endloop\nendfacet\n"
        for t in tris
    )
    (tmp_path / "a.stl").write_text(ascii_stl + "endsolid cube\n")
    for name in ("c.off", "c.obj", "c.stl", "a.stl"):
        d = read_points(tmp_path / name, num_mesh_points=321)
        assert d["kind"] == "mesh" and d["points"].shape == (321, 3), name
        assert _on_cube_surface(d["points"]), name


# --------------------------------------------------------------------------------------------------
# Bad input: one sentence naming the file
# --------------------------------------------------------------------------------------------------
def _bad_files(tmp):
    (tmp / "bad.txt").write_text("1 2 3\n4 five 6\n")
    (tmp / "narrow.xyz").write_text("1 2\n3 4\n")
    np.save(tmp / "flat.npy", np.arange(6.0))
    np.save(tmp / "two.npy", np.ones((5, 2)))
    np.save(tmp / "nan.npy", np.array([[0, 0, 0], [np.nan, 1, 1.0]]))
    np.save(tmp / "inf.npy", np.array([[0, 0, np.inf]]))
    np.save(tmp / "empty.npy", np.zeros((0, 3)))
    (tmp / "empty.xyz").write_text("# nothing\n")
    (tmp / "notply.ply").write_text("hello\n")
    (tmp / "short.ply").write_bytes(
        b"ply\nformat binary_little_endian 1.0\nelement vertex 10\nproperty float x\nproperty float y\n"
        b"property float z\nend_header\n" + b"\0" * 12
    )
    (tmp / "lzf.pcd").write_text(
        "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nPOINTS 1\nDATA binary_compressed\n"
    )
    (tmp / "cloud.las").write_bytes(b"LASF")
    (tmp / "flat.off").write_text("OFF\n3 1 0\n0 0 0\n1 0 0\n2 0 0\n3 0 1 2\n")
    (tmp / "garbage.stl").write_bytes(b"\x01\x02\x03")
    np.savez(tmp / "labels.npz", label=np.arange(3))
    return {
        "bad.txt": "not a number",
        "narrow.xyz": "at least 3",
        "flat.npy": "shape",
        "two.npy": "shape",
        "nan.npy": "NaN",
        "inf.npy": "NaN or infinite",
        "empty.npy": "no points",
        "empty.xyz": "no points",
        "notply.ply": "not a PLY file",
        "short.ply": "shorter than the header",
        "lzf.pcd": "not supported",
        "cloud.las": "unknown extension",
        "flat.off": "zero surface area",
        "garbage.stl": "neither a binary STL",
        "labels.npz": "none of its arrays",
    }


def test_every_bad_input_names_the_file(tmp_path):
    for name, reason in _bad_files(tmp_path).items():
        with pytest.raises(ValueError) as err:
            read_points(tmp_path / name)
        message = str(err.value)
        assert str(tmp_path / name) in message and reason in message, (name, message)
        assert message.count("\n") == 0


def test_missing_file_and_directory(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.ply does not exist"):
        read_points(tmp_path / "nope.ply")
    with pytest.raises(ValueError, match="is a directory"):
        read_points(tmp_path)


def test_write_errors_name_the_file(tmp_path):
    with pytest.raises(ValueError, match=r"out\.obj.*unknown extension"):
        write_points(tmp_path / "out.obj", np.zeros((2, 3)))
    with pytest.raises(ValueError, match=r"out\.ply.*\(N, 3\)"):
        write_points(tmp_path / "out.ply", np.zeros((2, 2)))
