"""metareg.io: every format round-trips, files written by hand and by the format's own library (trimesh,
pypcd4, laspy) parse, meshes are sampled by area, and every bad input fails with one sentence that names
the file."""

import struct
import subprocess
import sys

import laspy
import numpy as np
import pytest
import trimesh
from pypcd4 import Encoding, PointCloud

from metareg.io import read_mesh, read_points, write_points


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


def test_mesh_sampling_follows_triangle_area(tmp_path):
    # Four separate right triangles in the plane z = 0 with areas 1, 2, 4 and 8: each gets its
    # area's share of the points (1/15 ... 8/15). 6000 points: a share's standard deviation is at
    # most 0.0065, so 0.025 is about four of them, where sampling every face equally (1/4 each)
    # would be off by 0.18 for the smallest and 0.28 for the largest.
    areas = np.array([1.0, 2.0, 4.0, 8.0])
    legs = np.sqrt(2 * areas)
    x0 = np.concatenate([[0.0], np.cumsum(legs + 1.0)[:-1]])
    verts = np.concatenate([[[x, 0, 0], [x + a, 0, 0], [x, a, 0]] for x, a in zip(x0, legs)])
    off = "OFF\n12 4 0\n" + "".join(" ".join(map(str, p)) + "\n" for p in verts)
    off += "".join(f"3 {3 * i} {3 * i + 1} {3 * i + 2}\n" for i in range(4))
    (tmp_path / "strip.off").write_text(off)
    p = read_points(tmp_path / "strip.off", num_mesh_points=6000, seed=0)["points"]
    assert p.shape == (6000, 3) and np.abs(p[:, 2]).max() == 0
    inside = [
        (p[:, 0] >= x - 1e-9) & (p[:, 1] >= -1e-9) & ((p[:, 0] - x) + p[:, 1] <= a + 1e-9)
        for x, a in zip(x0, legs)
    ]
    counts = np.sum(inside, axis=1)
    assert counts.sum() == 6000  # every point lies on one of the triangles
    np.testing.assert_allclose(counts / 6000, areas / areas.sum(), atol=0.025)
    # Uniform inside each triangle too: the points' mean is the triangle's centroid (x + a/3, a/3).
    for x, a, on in zip(x0, legs, inside):
        np.testing.assert_allclose(p[on, :2].mean(0), [x + a / 3, a / 3], atol=0.05 * a)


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
    (tmp / "scan.e57").write_bytes(b"ASTM-E57")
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
        "notply.ply": "trimesh cannot parse it as PLY (ValueError: Not a ply file)",
        "short.ply": "PLY is unexpected length",
        "lzf.pcd": "pypcd4 cannot parse it as PCD",
        "cloud.las": "laspy cannot parse it as LAS",
        "scan.e57": "unknown extension",
        "flat.off": "zero surface area",
        "garbage.stl": "trimesh found no vertices in it",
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


# --------------------------------------------------------------------------------------------------
# Formats added with the libraries: PCD encodings, LAS / LAZ, GLB / glTF, read_mesh
# --------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("encoding", ["ascii", "binary", "binary_compressed"])
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_pcd_round_trip_in_every_encoding(tmp_path, encoding, dtype):
    points, colors = (np.tile(a, (20, 1)) for a in _cloud(10, dtype=dtype))  # LZF needs repeats to shrink
    path = write_points(tmp_path / "c.pcd", points, colors, pcd_encoding=encoding)
    assert f"DATA {encoding}\n".encode() in path.read_bytes()[:400]
    d = read_points(path)
    assert d["points"].dtype == dtype
    np.testing.assert_array_equal(d["points"], points)
    np.testing.assert_allclose(d["colors"], colors, atol=0.5 / 255 + 1e-6)


def test_binary_compressed_pcd_written_by_pypcd4(tmp_path):
    points, colors = _cloud(40, dtype=np.float32)
    rgb = (colors * 255).astype(np.uint8)
    normals = np.tile(np.float32([0, 0, 1]), (40, 1))
    columns = [*points.T, *normals.T, PointCloud.encode_rgb(rgb), np.arange(40, dtype=np.float32)]
    fields = ("x", "y", "z", "normal_x", "normal_y", "normal_z", "rgb", "intensity")
    PointCloud.from_points(columns, fields, (np.float32,) * 8).save(
        tmp_path / "lidar.pcd", encoding=Encoding.BINARY_COMPRESSED
    )
    assert b"DATA binary_compressed" in (tmp_path / "lidar.pcd").read_bytes()[:300]
    d = read_points(tmp_path / "lidar.pcd")
    np.testing.assert_array_equal(d["points"], points)
    np.testing.assert_allclose(d["colors"], rgb / 255.0, atol=1e-6)
    np.testing.assert_array_equal(d["normals"], normals)


def test_ascii_pcd_with_pcl_integer_rgb(tmp_path):
    # PCL writes a float rgb field in ASCII as the integer 0x00RRGGBB.
    header = "VERSION 0.7\nFIELDS x y z rgb\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\n"
    header += "WIDTH 2\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 2\nDATA ascii\n"
    (tmp_path / "pcl.pcd").write_text(header + f"1 2 3 {0xFF0000}\n4 5 6 {0x0080FF}\n")
    d = read_points(tmp_path / "pcl.pcd")
    np.testing.assert_allclose(d["colors"], [[1, 0, 0], [0, 128 / 255, 1]], atol=1e-6)


@pytest.mark.parametrize("ext", ["las", "laz"])
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_las_round_trip(tmp_path, ext, dtype):
    points, colors = _cloud(dtype=dtype)
    path = write_points(tmp_path / f"scan.{ext}", points, colors)
    d = read_points(path)
    assert d["format"] == ext and d["points"].dtype == np.float64
    # LAS stores int32 multiples of a power-of-ten scale: ~1e-9 of the cloud's extent.
    np.testing.assert_allclose(d["points"], points, rtol=0, atol=1e-8 * np.ptp(points))
    np.testing.assert_allclose(d["colors"], colors, atol=0.5 / 255 + 1e-6)
    assert "colors" not in read_points(write_points(tmp_path / f"plain.{ext}", points))


@pytest.mark.parametrize("ext, version, point_format", [("las", "1.2", 3), ("laz", "1.4", 7)])
def test_las_and_laz_written_by_laspy(tmp_path, ext, version, point_format):
    g = np.random.default_rng(1)
    xyz = g.uniform([500000, 4000000, 100], [500100, 4000100, 130], (300, 3))  # UTM metres
    header = laspy.LasHeader(point_format=point_format, version=version)
    header.offsets, header.scales = [500000, 4000000, 0], [0.001, 0.001, 0.001]
    las = laspy.LasData(header)
    las.x, las.y, las.z = xyz.T
    rgb16 = g.integers(0, 65536, (300, 3)).astype(np.uint16)
    las.red, las.green, las.blue = rgb16.T
    las.intensity = g.integers(0, 1000, 300)
    las.write(tmp_path / f"tile.{ext}")
    if ext == "laz":
        assert laspy.open(tmp_path / "tile.laz").header.are_points_compressed
    d = read_points(tmp_path / f"tile.{ext}")
    assert d["kind"] == "points" and d["points"].shape == (300, 3)
    np.testing.assert_allclose(d["points"], xyz, atol=0.0005 + 1e-9)
    np.testing.assert_allclose(d["colors"], rgb16 / 65535.0, atol=1e-6)


def _two_boxes_scene():
    scene = trimesh.Scene()
    scene.add_geometry(trimesh.creation.box(extents=(1, 1, 1)), node_name="a")
    moved = trimesh.transformations.translation_matrix([5, 0, 0])
    scene.add_geometry(trimesh.creation.box(extents=(1, 1, 1)), node_name="b", transform=moved)
    return scene


def _on_two_boxes(p):
    centred = p - np.where(p[:, :1] > 2.5, [5, 0, 0], [0, 0, 0])
    return _on_cube_surface(centred)


def test_glb_and_gltf_scenes_are_one_mesh_with_transforms_applied(tmp_path):
    scene = _two_boxes_scene()
    scene.export(tmp_path / "boxes.glb")
    for name, blob in scene.export(file_type="gltf").items():
        (tmp_path / name).write_bytes(blob)
    for name in ("boxes.glb", "model.gltf"):
        d = read_points(tmp_path / name, num_mesh_points=400)
        assert d["kind"] == "mesh" and d["points"].shape == (400, 3), name
        assert _on_two_boxes(d["points"]), name
        assert (d["points"][:, 0] > 2.5).sum() > 100, name  # both boxes are sampled


def test_glb_point_cloud_keeps_colors(tmp_path):
    points, colors = _cloud(20)
    rgba = np.hstack([(colors * 255).astype(np.uint8), np.full((20, 1), 255, np.uint8)])
    trimesh.Scene([trimesh.PointCloud(points, colors=rgba)]).export(tmp_path / "pc.glb")
    d = read_points(tmp_path / "pc.glb")
    assert d["kind"] == "points"
    np.testing.assert_allclose(d["points"], points, atol=1e-4)  # glTF stores float32
    np.testing.assert_allclose(d["colors"], rgba[:, :3] / 255.0, atol=1e-6)


def test_ply_written_by_trimesh_and_other_ply_variants(tmp_path):
    v, quads = _cube()
    tris = np.array([[q[0], q[j], q[j + 1]] for q in quads for j in (1, 2)])
    trimesh.Trimesh(v, tris, process=False).export(tmp_path / "t.ply")
    d = read_points(tmp_path / "t.ply", num_mesh_points=200)
    assert d["kind"] == "mesh" and _on_cube_surface(d["points"])
    # big-endian, 16-bit colours and normals on a point cloud
    points = _cloud(5, dtype=np.float32)[0]
    header = (
        b"ply\nformat binary_big_endian 1.0\nelement vertex 5\nproperty float x\nproperty float y\n"
        b"property float z\nproperty float nx\nproperty float ny\nproperty float nz\n"
        b"property ushort red\nproperty ushort green\nproperty ushort blue\nend_header\n"
    )
    body = b"".join(struct.pack(">6f3H", *p, 0, 1, 0, 65535, 0, 32768) for p in points.tolist())
    (tmp_path / "be.ply").write_bytes(header + body)
    d = read_points(tmp_path / "be.ply")
    assert d["points"].dtype == np.float32 and d["points"].dtype.isnative
    np.testing.assert_array_equal(d["points"], points)
    np.testing.assert_allclose(d["colors"], np.tile([1, 0, 32768 / 65535], (5, 1)), atol=1e-6)
    np.testing.assert_array_equal(d["normals"], np.tile([0, 1, 0], (5, 1)))
    # ASCII with a pentagon, a triangle and MeshLab's diffuse_* colour names
    text = "ply\nformat ascii 1.0\nelement vertex 5\nproperty float x\nproperty float y\nproperty float z\n"
    text += "element face 2\nproperty list uchar int vertex_indices\nend_header\n"
    text += "0 0 0\n1 0 0\n1 1 0\n0.5 1.5 0\n0 1 0\n5 0 1 2 3 4\n3 0 1 2\n"
    (tmp_path / "poly.ply").write_text(text)
    verts, faces = read_mesh(tmp_path / "poly.ply")
    assert verts.shape == (5, 3) and faces.shape == (4, 3) and faces.dtype == np.int64
    text = "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\n"
    text += "property uchar diffuse_red\nproperty uchar diffuse_green\nproperty uchar diffuse_blue\n"
    (tmp_path / "diffuse.ply").write_text(text + "end_header\n1 2 3 255 0 51\n")
    np.testing.assert_allclose(read_points(tmp_path / "diffuse.ply")["colors"], [[1, 0, 0.2]], atol=1e-6)


def test_obj_of_vertices_is_a_point_cloud_with_its_colors(tmp_path):
    (tmp_path / "v.obj").write_text("v 0 0 0 1 0 0\nv 1 2 3 0 1 0\nv 4 5 6 0 0 1\n")
    d = read_points(tmp_path / "v.obj")
    assert d["kind"] == "points"
    np.testing.assert_array_equal(d["points"], [[0, 0, 0], [1, 2, 3], [4, 5, 6]])
    np.testing.assert_allclose(d["colors"], np.eye(3), atol=1e-6)
    with pytest.raises(ValueError, match=r"v\.obj has no faces, so it is a point cloud"):
        read_mesh(tmp_path / "v.obj")


def test_read_mesh_keeps_the_file_vertices(tmp_path):
    v, quads = _cube()
    off = "OFF8 6 0\n" + "".join(" ".join(map(str, p)) + "\n" for p in v)  # ModelNet's first line
    off += "".join("4 " + " ".join(map(str, q)) + "\n" for q in quads)
    (tmp_path / "c.off").write_text(off)
    verts, faces = read_mesh(tmp_path / "c.off")
    np.testing.assert_array_equal(verts, v)
    assert verts.dtype == np.float64 and faces.shape == (12, 3) and faces.dtype == np.int64
    assert sorted(map(sorted, faces.tolist())) == sorted(
        sorted(t) for q in quads for t in ([q[0], q[1], q[2]], [q[2], q[3], q[0]])
    )
    (tmp_path / "c.xyz").write_text("1 2 3\n")
    with pytest.raises(ValueError, match=r"c\.xyz has an unknown extension"):
        read_mesh(tmp_path / "c.xyz")


def test_off_cut_off_in_its_face_list_is_refused(tmp_path):
    # trimesh reads the face lines there are and does not compare them with the header's counts;
    # a download or a copy cut short must not become a mesh with faces missing.
    from metareg.data import read_off

    v, quads = _cube()
    off = "OFF8 6 0\n" + "".join(" ".join(map(str, p)) + "\n" for p in v)  # ModelNet's first line
    lines = ["4 " + " ".join(map(str, q)) + "\n" for q in quads]
    faces = "".join(lines)
    cut = {
        "lines.off": (off + "".join(lines[:3]), "holds 3 of the 6 faces"),  # after a whole line
        "inside.off": (off + faces[:-4], "holds 5 of the 6 faces"),  # inside the last face
        "vertices.off": (off[:-8], "holds 7 of the 8 vertices"),  # inside the vertex list
    }
    for name, (text, reason) in cut.items():
        (tmp_path / name).write_text(text)
        for read in (read_mesh, read_points, read_off):
            with pytest.raises(ValueError) as err:
                read(tmp_path / name)
            message = str(err.value)
            assert str(tmp_path / name) in message and f"{reason} its header declares" in message, message
            assert message.count("\n") == 0 and message.endswith("."), message
    (tmp_path / "whole.off").write_text(off + faces)  # the uncut file still reads
    assert read_mesh(tmp_path / "whole.off")[1].shape == (12, 3)


# --------------------------------------------------------------------------------------------------
# Garbage in each library's format: one sentence naming the file
# --------------------------------------------------------------------------------------------------
def _library_bad_files(tmp):
    points, colors = _cloud(30)
    write_points(tmp / "good.pcd", points, colors, pcd_encoding="binary")
    lzf = [np.tile(a, (10, 1)) for a in _cloud(30)]  # repeats, so that LZF can compress it
    write_points(tmp / "good_c.pcd", *lzf, pcd_encoding="binary_compressed")
    assert b"DATA binary_compressed" in (tmp / "good_c.pcd").read_bytes()[:300]
    write_points(tmp / "good.ply", points, colors)
    write_points(tmp / "good.las", points, colors)
    write_points(tmp / "good.laz", points, colors)
    bad = {
        "cut.pcd": (tmp / "good.pcd").read_bytes()[:-7],
        "cut_c.pcd": (tmp / "good_c.pcd").read_bytes()[:-7],
        "zeroed_c.pcd": (tmp / "good_c.pcd").read_bytes()[:-40] + b"\0" * 40,
        "ply_inside.pcd": (tmp / "good.ply").read_bytes(),
        "bytes.pcd": bytes(range(256)) * 4,
        "no_xyz.pcd": b"VERSION 0.7\nFIELDS a b c\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 1\nHEIGHT 1\n"
        b"POINTS 1\nDATA binary\n" + b"\0" * 12,
        "rows.pcd": b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 3\nHEIGHT 1\n"
        b"POINTS 3\nDATA ascii\n1 2 3\n4 5 6\n",
        "empty.pcd": b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 0\nHEIGHT 1\n"
        b"POINTS 0\nDATA binary\n",
        "cut.las": (tmp / "good.las").read_bytes()[:-100],
        "cut.laz": (tmp / "good.laz").read_bytes()[:-100],
        "pcd_inside.las": (tmp / "good.pcd").read_bytes(),
        "cut.ply": (tmp / "good.ply").read_bytes()[:-5],
        "pcd_inside.ply": (tmp / "good.pcd").read_bytes(),
        # trimesh reads binary PLY face lists of one length only: a triangle and a quad are refused.
        "mixed.ply": b"ply\nformat binary_little_endian 1.0\nelement vertex 4\nproperty float x\n"
        b"property float y\nproperty float z\nelement face 2\nproperty list uchar int vertex_indices\n"
        b"end_header\n"
        + np.eye(4, 3, dtype="<f4").tobytes()
        + struct.pack("<B3iB4i", 3, 0, 1, 2, 4, 0, 1, 2, 3),
        "rows.ply": b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
        b"property float z\nend_header\n1 2 3\n4 5 6\n",
        "nan.ply": b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n"
        b"property float z\nend_header\n1 2 3\nnan 5 6\n",
        "empty.ply": b"ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\n"
        b"property float z\nend_header\n",
        "index.ply": b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
        b"property float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n"
        b"0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n",
        "cut.off": b"OFF\n4 1 0\n0 0 0\n1 0 0\n3 0 1 2\n",
        "index.off": b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 5\n",
        "word.obj": b"v 0 0 zero\nv 1 0 0\nv 0 1 0\nf 1 2 3\n",
        "nan.obj": b"v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n",
        "empty.obj": b"# nothing here\n",
        "cut.stl": (b"\0" * 80 + struct.pack("<I", 2) + b"\0" * 50 * 2)[:-10],
        "bytes.glb": b"glTF\x02\0\0\0" + b"\xff" * 20,
        "text.glb": b"solid cube\n",
        "nan.xyz": b"1 2 3\nnan 5 6\n",
        "ragged.csv": b"x,y,z\n1,2,3\n4,5\n",
    }
    for name, blob in bad.items():
        (tmp / name).write_bytes(blob)
    return {
        "cut.pcd": "pypcd4 cannot parse it as PCD (ValueError: buffer size must be a multiple",
        "cut_c.pcd": "pypcd4 cannot parse it as PCD (ValueError: error in compressed data)",
        "zeroed_c.pcd": "pypcd4 cannot parse it as PCD (RuntimeError: Failed to decompress data",
        "ply_inside.pcd": "pypcd4 cannot parse it as PCD (PCD header",
        "bytes.pcd": "pypcd4 cannot parse it as PCD (UnicodeDecodeError",
        "no_xyz.pcd": "its fields (a b c) do not include x, y and z",
        "rows.pcd": "holds 2 of the 3 points its header declares",
        "empty.pcd": "holds no points",
        "cut.las": "laspy cannot parse it as LAS",
        "cut.laz": "laspy cannot parse it as LAZ",
        "pcd_inside.las": "laspy cannot parse it as LAS (LaspyException: Invalid file signature",
        "cut.ply": "PLY is unexpected length",
        "pcd_inside.ply": "Not a ply file",
        "mixed.ply": "PLY is unexpected length",
        "rows.ply": "holds 2 of the 3 'vertex' elements its header declares",
        "nan.ply": "1 points with NaN",
        "empty.ply": "holds no points",
        "index.ply": "face indices outside its 3 vertices",
        "cut.off": "holds 3 of the 4 vertices its header declares",
        "index.off": "trimesh cannot parse it as OFF",
        "word.obj": "trimesh cannot parse it as OBJ",
        "nan.obj": "1 vertices with NaN",
        "empty.obj": "trimesh found no vertices in it",
        "cut.stl": "trimesh found no vertices in it",
        "bytes.glb": "trimesh cannot parse it as GLB",
        "text.glb": "trimesh cannot parse it as GLB",
        "nan.xyz": "1 points with NaN",
        "ragged.csv": "its rows do not all have the same number of columns",
    }


def test_garbage_in_each_library_format_names_the_file(tmp_path):
    for name, reason in _library_bad_files(tmp_path).items():
        with pytest.raises(ValueError) as err:
            read_points(tmp_path / name)
        message = str(err.value)
        assert str(tmp_path / name) in message and reason in message, (name, message)
        assert message.count("\n") == 0 and message.endswith("."), (name, message)


def test_corrupt_laz_chunk_table_is_refused_not_a_crash(tmp_path):
    # lazrs allocates the chunk count it reads (here 0xffffffff chunks, 64 GiB) and aborts the process;
    # read_points must refuse the file first. Run in a child so a regression cannot kill the test run.
    points = _cloud(30)[0]
    write_points(tmp_path / "good.laz", points)
    blob = bytearray((tmp_path / "good.laz").read_bytes())
    start = laspy.open(tmp_path / "good.laz").header.offset_to_point_data
    (table,) = struct.unpack_from("<q", blob, start)
    struct.pack_into("<I", blob, table + 4, 0xFFFFFFFF)
    (tmp_path / "bad.laz").write_bytes(bytes(blob))
    code = (
        "import sys\nfrom metareg.io import read_points\n"
        "try:\n    read_points(sys.argv[1])\nexcept ValueError as err:\n    print(err)\n"
    )
    run = subprocess.run(
        [sys.executable, "-c", code, str(tmp_path / "bad.laz")], capture_output=True, text=True
    )
    assert run.returncode == 0, run.stderr[-2000:]
    assert f"Cannot read {tmp_path / 'bad.laz'}: its LAZ chunk table claims 4294967295 chunks" in run.stdout


def test_missing_optional_packages_say_what_to_install(tmp_path, monkeypatch):
    write_points(tmp_path / "a.pcd", np.zeros((2, 3)))
    write_points(tmp_path / "a.las", np.zeros((2, 3)))
    monkeypatch.setitem(sys.modules, "pypcd4", None)  # makes `import pypcd4` fail
    monkeypatch.setitem(sys.modules, "laspy", None)
    with pytest.raises(ImportError, match=r"a\.pcd needs the pypcd4 package.*pip install pypcd4"):
        read_points(tmp_path / "a.pcd")
    with pytest.raises(ImportError, match=r"a\.las needs the laspy package.*pip install laspy lazrs"):
        read_points(tmp_path / "a.las")
    with pytest.raises(ImportError, match=r"b\.pcd needs the pypcd4 package"):
        write_points(tmp_path / "b.pcd", np.zeros((2, 3)))


def test_new_write_errors_name_the_file(tmp_path):
    with pytest.raises(ValueError, match="pcd_encoding must be one of ascii, binary, binary_compressed"):
        write_points(tmp_path / "a.pcd", np.zeros((2, 3)), pcd_encoding="lzf")
    with pytest.raises(ValueError, match=r"a\.las must be finite"):
        write_points(tmp_path / "a.las", np.array([[0, 0, np.nan]]))
