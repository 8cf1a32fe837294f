"""Scene-flow loaders (FlowNet3D FlyingThings3D npz, HPLFlowNet folders, KITTI npz) and the synthetic sets."""

import os
import warnings
import zlib
from pathlib import Path

import numpy as np
import pytest
import torch
from picture_checks import hue_masks, read_rgb
from scipy.spatial import cKDTree

from metareg.data import FlyingThings3DNpz, HPLFlowNetFolders, KITTISceneFlowNpz
from metareg.data.flyingshapes import generate_flyingshapes3d
from metareg.data.kittilike import generate_kittilike, make_kittilike_scene
from metareg.data.pictures import render_scene_flow


def _ft3d(path, n=8192, nan=False, **override):
    rng = np.random.default_rng(zlib.crc32(str(path).encode()))
    p1 = rng.normal(size=(n, 3)).astype(np.float32)
    z = {
        "points1": p1,
        "points2": rng.normal(size=(n, 3)).astype(np.float32),
        "color1": rng.random((n, 3)).astype(np.float32),
        "color2": rng.random((n, 3)).astype(np.float32),
        "flow": 2 * p1,
        "valid_mask1": p1[:, 0] > 0,
    }
    if nan:
        z["points1"][5, 1] = np.nan
    z.update(override)
    np.savez(path, **{k: v for k, v in z.items() if v is not None})


def test_flyingthings3d_train_and_test_sampling(tmp_path):
    for name in ("TRAIN_A_0000_left_0006-0", "TRAIN_B_0001_left_0007-0", "TEST_A_0000_left_0006-0"):
        _ft3d(tmp_path / f"{name}.npz")
    train, test = FlyingThings3DNpz(tmp_path, "train"), FlyingThings3DNpz(tmp_path, "test")
    assert len(train) == 2 and len(test) == 1
    it = train[0]
    assert set(it) == {"source", "target", "flow", "mask", "source_color", "target_color"}
    for k, shape in (
        ("source", (2048, 3)),
        ("target", (2048, 3)),
        ("flow", (2048, 3)),
        ("source_color", (2048, 3)),
    ):
        assert it[k].shape == shape and it[k].dtype == torch.float32
    assert it["mask"].dtype == torch.bool
    # flow and mask follow the sampled source points
    torch.testing.assert_close(it["flow"], 2 * it["source"])
    assert torch.equal(it["mask"], it["source"][:, 0] > 0)
    assert not torch.equal(train[0]["source"], train[0]["source"])  # random every access
    z = np.load(tmp_path / "TEST_A_0000_left_0006-0.npz")
    t = test[0]
    np.testing.assert_array_equal(t["source"].numpy(), z["points1"][:2048])  # the first 2048
    np.testing.assert_array_equal(t["target"].numpy(), z["points2"][:2048])


def test_flyingthings3d_skips_nan_files_with_a_warning(tmp_path):
    _ft3d(tmp_path / "TRAIN_good.npz")
    _ft3d(tmp_path / "TRAIN_C_0140_left_0006-0.npz", nan=True)
    with pytest.warns(UserWarning, match="TRAIN_C_0140_left_0006-0.npz"):
        ds = FlyingThings3DNpz(tmp_path, "train")
    assert len(ds) == 1 and ds.files[0].endswith("TRAIN_good.npz")
    lazy = FlyingThings3DNpz(tmp_path, "train", scan_nan=False)
    assert len(lazy) == 2 and lazy.files[0].endswith("TRAIN_C_0140_left_0006-0.npz")
    with pytest.warns(UserWarning, match="TRAIN_C_0140_left_0006-0.npz"):
        item = lazy[0]
    assert torch.isfinite(item["source"]).all()


@pytest.mark.parametrize(
    "override, message",
    [
        ({"valid_mask1": None}, "missing key"),
        ({"points2": np.zeros((8192, 2), np.float32)}, r"points2.*shape \(N, 3\)"),
        ({"points1": np.zeros((8192, 3), np.int64)}, "floating-point"),
        ({"points1": np.zeros((0, 3), np.float32)}, "empty cloud"),
        ({"flow": np.zeros((100, 3), np.float32)}, "flow"),
        ({"valid_mask1": np.ones(7, bool)}, "valid_mask1"),
    ],
)
def test_flyingthings3d_bad_files_name_the_file(tmp_path, override, message):
    _ft3d(tmp_path / "TRAIN_bad.npz", **override)
    with pytest.raises(ValueError, match=message) as e:
        FlyingThings3DNpz(tmp_path, "train")
    assert "TRAIN_bad.npz" in str(e.value)


def test_corrupt_npz_and_missing_folder(tmp_path):
    (tmp_path / "TEST_x.npz").write_bytes(b"PK\x03\x04 truncated")
    with pytest.raises(ValueError, match="TEST_x.npz.*not a readable .npz"):
        FlyingThings3DNpz(tmp_path, "test")
    with pytest.raises(FileNotFoundError, match="missing_dir"):
        FlyingThings3DNpz(tmp_path / "missing_dir")
    with pytest.raises(FileNotFoundError, match="TRAIN_"):
        FlyingThings3DNpz(tmp_path, "train")


def test_hplflownet_folders(tmp_path):
    rng = np.random.default_rng(0)
    for i in range(2):
        d = tmp_path / "train" / f"{i:07d}"
        os.makedirs(d)
        pc1 = rng.uniform(0, 40, (3000, 3)).astype(np.float32)
        np.save(d / "pc1.npy", pc1)
        np.save(d / "pc2.npy", pc1 + [0.1, 0.2, 0.3])
    ds = HPLFlowNetFolders(tmp_path, num_points=1024)
    it = ds[1]
    assert it["source"].shape == (1024, 3) and it["mask"].all()
    torch.testing.assert_close(it["flow"], it["target"] - it["source"])
    assert (it["source"][:, 2] < 35).all() and (it["target"][:, 2] < 35).all()
    assert torch.equal(ds[1]["source"], HPLFlowNetFolders(tmp_path, num_points=1024)[1]["source"])
    np.save(tmp_path / "train" / "0000000" / "pc2.npy", np.zeros((10, 3), np.float32))
    with pytest.raises(ValueError, match="0000000.*correspond"):
        HPLFlowNetFolders(tmp_path)


def _kitti(path, n, nan=False):
    rng = np.random.default_rng(n)
    p1 = rng.normal(size=(n, 3)).astype(np.float32)
    gt = (p1 * 0.5).astype(np.float32)
    if nan:
        gt[0, 0] = np.nan
    np.savez(path, pos1=p1, pos2=rng.normal(size=(n + 7, 3)).astype(np.float32), gt=gt)


def test_kitti_npz_pads_by_repetition_and_skips_nan(tmp_path):
    _kitti(tmp_path / "000000.npz", 20000)
    _kitti(tmp_path / "000001.npz", 5000)
    _kitti(tmp_path / "000002.npz", 6000, nan=True)
    with pytest.warns(UserWarning, match="000002.npz"):
        ds = KITTISceneFlowNpz(tmp_path)
    assert len(ds) == 2
    for i in range(2):
        it = ds[i]
        assert it["source"].shape == (16384, 3) and it["target"].shape == (16384, 3) and it["mask"].all()
        torch.testing.assert_close(it["flow"], 0.5 * it["source"])
    z = np.load(tmp_path / "000001.npz")
    src = ds[1]["source"].numpy()
    assert len(np.unique(src, axis=0)) == 5000  # every point once, then repeats
    assert cKDTree(z["pos1"]).query(src)[0].max() == 0
    with pytest.warns(UserWarning):
        again = KITTISceneFlowNpz(tmp_path)
    assert torch.equal(ds[1]["source"], again[1]["source"])  # seeded evaluation


def test_kitti_missing_key_names_the_file(tmp_path):
    np.savez(tmp_path / "000000.npz", pos1=np.zeros((10, 3), np.float32), pos2=np.zeros((10, 3), np.float32))
    with pytest.raises(ValueError, match="000000.npz.*missing key.*gt"):
        KITTISceneFlowNpz(tmp_path)


# --------------------------------------------------------------------------------------------------
# Generated FlyingShapes3D and KITTI-like, read back by the real loaders
# --------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def flyingshapes(tmp_path_factory):
    return generate_flyingshapes3d(tmp_path_factory.mktemp("fs"), n_train=2, n_test=1, seed=0, workers=1)


def test_flyingshapes_format_round_trip(flyingshapes):
    z = np.load(os.path.join(flyingshapes, "TRAIN_00000.npz"))
    assert sorted(z.files) == sorted(["points1", "points2", "color1", "color2", "flow", "valid_mask1"])
    for k in ("points1", "points2", "color1", "color2", "flow"):
        assert z[k].shape == (8192, 3) and z[k].dtype == np.float32
    assert z["valid_mask1"].shape == (8192,) and z["valid_mask1"].dtype == bool
    assert (z["points1"][:, 2] < 35).all() and (z["points2"][:, 2] < 35).all()
    assert 0 <= z["color1"].min() and z["color1"].max() <= 1
    assert 0.5 < z["valid_mask1"].mean() < 1.0  # some points leave the view or get occluded
    assert FlyingThings3DNpz(flyingshapes, "train")[0]["source"].shape == (2048, 3)
    assert len(FlyingThings3DNpz(flyingshapes, "test")) == 1


def test_flyingshapes_flow_lands_on_frame_2(flyingshapes):
    z = np.load(os.path.join(flyingshapes, "TRAIN_00001.npz"))
    p1, p2, flow, m = z["points1"], z["points2"], z["flow"], z["valid_mask1"]
    tree = cKDTree(p2)
    warped = tree.query((p1 + flow)[m])[0]
    unwarped = tree.query(p1[m])[0]
    assert np.median(warped) < 0.7 * np.median(unwarped)
    # colour is attached to the surface: a warped point's nearest frame-2 point has (nearly) its colour
    j = tree.query((p1 + flow)[m])[1]
    close = warped < 0.05
    assert np.median(np.abs(z["color1"][m][close] - z["color2"][j[close]]).sum(1)) < 0.05


@pytest.mark.parametrize("construction", ["flow", "sweeps"])
def test_kittilike_format_and_flow(construction):
    z = make_kittilike_scene(np.random.default_rng(0), beams=32, construction=construction)
    assert sorted(z) == ["gt", "pos1", "pos2"]
    assert z["pos1"].dtype == np.float32 and z["gt"].shape == z["pos1"].shape and len(z["pos2"]) > 1000
    assert z["pos1"][:, 1].min() > -1.73 + 1e-3  # the road is removed
    assert (z["pos1"][:, 2] < 35).all() and (z["pos2"][:, 2] < 35).all()
    tree = cKDTree(z["pos2"])
    assert np.median(tree.query(z["pos1"] + z["gt"])[0]) < np.median(tree.query(z["pos1"])[0])


def test_kittilike_frame_2_is_frame_1_moved_by_the_flow():
    """The default construction, as FlowNet3D's KITTI files: before the loader samples, frame 2
    holds frame 1's points moved by their flow, point for point; the two-sweep construction of the
    same scene has the same frame 1 and shares no point with it."""
    flow = make_kittilike_scene(np.random.default_rng([0, 1, 0]), beams=16)
    sweeps = make_kittilike_scene(np.random.default_rng([0, 1, 0]), beams=16, construction="sweeps")
    p1, p2, gt = flow["pos1"], flow["pos2"], flow["gt"]
    assert p2.shape == p1.shape and np.array_equal(p2, p1 + gt)
    assert np.percentile(np.linalg.norm(gt, axis=1), 90) > 0.3  # the scene moves: pos2 is not pos1
    # the same sweep as frame 1 of the other construction (less the points beyond 35 m in frame 2)
    assert cKDTree(sweeps["pos1"]).query(p1)[0].max() == 0
    assert len(sweeps["pos1"]) - len(p1) < 0.05 * len(p1)
    moved = sweeps["pos1"] + sweeps["gt"]
    assert (cKDTree(sweeps["pos2"]).query(moved)[0] < 1e-3).mean() < 0.01
    with pytest.raises(ValueError, match="construction must be one of flow, sweeps, got 'stereo'"):
        make_kittilike_scene(np.random.default_rng(0), beams=16, construction="stereo")


@pytest.mark.parametrize("construction", ["flow", "sweeps"])
def test_kittilike_read_back(tmp_path, construction):
    root = generate_kittilike(tmp_path, n_train=0, n_test=1, beams=16, workers=1, construction=construction)
    z = np.load(os.path.join(root, "test", "000000.npz"))
    ds = KITTISceneFlowNpz(os.path.join(root, "test"), num_points=4096)
    item = ds[0]
    assert item["source"].shape == (4096, 3) and item["mask"].all()
    # each frame sampled on its own (padded by repetition: these scans hold fewer than 4096 points)
    assert cKDTree(z["pos2"]).query(item["target"].numpy())[0].max() == 0
    warped = (item["source"] + item["flow"]).numpy()
    landed = cKDTree(z["pos2"]).query(warped)[0] < 1e-5
    if construction == "flow":
        assert landed.all() and not torch.equal(item["target"], item["source"] + item["flow"])
    else:
        assert landed.mean() < 0.01


def test_scene_flow_picture(flyingshapes, tmp_path):
    z = np.load(os.path.join(flyingshapes, "TEST_00000.npz"))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        path = render_scene_flow(z["points1"], z["points2"], z["flow"], tmp_path / "flow.png", up="-y")
    rgb = read_rgb(path)
    assert rgb.shape == (600, 700, 3)  # 7 x 6 inches at 100 dpi
    # Frame 1 red, frame 2 green, frame 1 + flow blue, each drawn over a good part of the plot
    # (the left 60 % of the picture holds no legend).
    masks = hue_masks(rgb[:, :420])
    shares = {c: m.mean() for c, m in masks.items()}
    assert all(share > 2e-3 for share in shares.values()), shares


def _data_script():
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "generate_synthetic", Path(__file__).parents[1] / "data_scripts" / "generate_synthetic.py"
    )
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    return script


def test_generated_by_the_data_script_is_not_generated_again(tmp_path, monkeypatch):
    """data_scripts/generate_synthetic.py marks what it wrote as complete: a training that
    follows the README's data step uses those files instead of writing them all again."""
    from metareg.data import named

    script = _data_script()
    args = ["--root", str(tmp_path), "--only", "kittilike", "--lidar-train", "0", "--lidar-test", "1"]
    assert script.main([*args, "--workers", "1"]) == 0

    def must_not_run(*a, **k):
        raise AssertionError("ensure_embedded generated a set the data script had written")

    monkeypatch.setattr("metareg.data.generate_kittilike", must_not_run)
    # 1 test scan is not the default 50: the set has a folder of its own, where asking for it finds it
    assert named.ensure_embedded("kittilike", tmp_path, sizes=(0, 1)) == tmp_path / "kittilike_flow_0x1"
    assert (tmp_path / "kittilike_flow_0x1" / ".complete").read_text() == "0 1 0\n"


def test_a_set_generated_again_replaces_the_old_one_and_an_interrupted_run_leaves_it(tmp_path, monkeypatch):
    """Generating a set again in its folder with other sizes leaves exactly the new set (before,
    the old set's extra files stayed beside it); a run of the data script interrupted half-way
    leaves the old, complete set as it was (before, its .complete marker stayed beside partly
    rewritten files and was trusted)."""
    from metareg.data import named

    folder = tmp_path / "kittilike_flow_0x1"
    named.generate_embedded("kittilike", folder, 0, 2, workers=1)
    assert sorted(p.name for p in (folder / "test").iterdir()) == ["000000.npz", "000001.npz"]
    script = _data_script()
    args = ["--root", str(tmp_path), "--only", "kittilike", "--lidar-train", "0", "--workers", "1"]
    assert script.main([*args, "--lidar-test", "1"]) == 0
    assert sorted(p.name for p in (folder / "test").iterdir()) == ["000000.npz"]
    assert (folder / ".complete").read_text() == "0 1 0\n"
    before = (folder / "test" / "000000.npz").read_bytes()

    def interrupted(root, n_train, n_test, **kw):
        (Path(root) / "test").mkdir(parents=True)
        (Path(root) / "test" / "000000.npz").write_bytes(b"half written")
        raise KeyboardInterrupt

    monkeypatch.setattr("metareg.data.generate_kittilike", interrupted)
    with pytest.raises(KeyboardInterrupt):
        script.main([*args, "--lidar-test", "1"])
    assert (folder / ".complete").read_text() == "0 1 0\n"
    assert (folder / "test" / "000000.npz").read_bytes() == before
    assert sorted(p.name for p in (folder / "test").iterdir()) == ["000000.npz"]


def test_a_set_of_another_seed_never_stands_in_for_the_commands_set(tmp_path, monkeypatch):
    """The data script's --seed 1 writes a folder of its own (before, it replaced the set of those
    sizes, which reproductions then read as seed 0's); a seed-1 set moved into the default folder
    is refused where sizes are asked for, and read where they are not (the train and evaluate
    commands). Markers written before the seed was recorded count as seed 0; a damaged marker is
    named."""
    from metareg.data import named

    script = _data_script()
    args = ["--root", str(tmp_path), "--only", "kittilike", "--lidar-train", "0", "--workers", "1"]
    assert script.main([*args, "--lidar-test", "1", "--seed", "1"]) == 0
    assert (tmp_path / "kittilike_flow_0x1_seed1" / ".complete").read_text() == "0 1 1\n"
    assert not (tmp_path / "kittilike_flow_0x1").exists() and not (tmp_path / "kittilike_flow").exists()
    for sizes, seed, folder in (
        ((0, 50), 2, "kittilike_flow_seed2"),
        (None, 1, "kittilike_flow_seed1"),
        ((2, 1), 1, "synthshapes40_2x1_seed1"),
    ):
        name = "kittilike" if folder.startswith("kittilike") else "synthshapes40_posed"
        assert named.embedded_folder(name, tmp_path, sizes, seed=seed) == tmp_path / folder

    def must_not_run(*a, **k):
        raise AssertionError("ensure_embedded generated a set that was already there")

    monkeypatch.setattr("metareg.data.generate_kittilike", must_not_run)
    default = tmp_path / "kittilike_flow"
    default.mkdir()
    named.mark_complete(default, 0, 50, seed=1)  # e.g. a seed-1 set moved there by hand
    with pytest.raises(ValueError, match=r"kittilike.*generated with seed 1, but reproductions read seed 0"):
        named.ensure_embedded("kittilike", tmp_path, sizes=(0, 50))
    assert named.ensure_embedded("kittilike", tmp_path) == default
    (default / ".complete").write_text("0 50\n")  # an older marker: seed 0
    assert named.ensure_embedded("kittilike", tmp_path, sizes=(0, 50)) == default
    (default / ".complete").write_text("0 fifty\n")
    with pytest.raises(
        ValueError, match=r"kittilike_flow/\.complete should hold '<train> <test> \[<seed>\]'"
    ):
        named.ensure_embedded("kittilike", tmp_path, sizes=(0, 50))


def test_two_processes_generate_an_embedded_set_once(tmp_path):
    """Two trainings started side by side on a fresh machine: one generates, the other waits
    for it and then uses its files (without the lock both wrote the same files at once).

    Both processes must be at the lock before either may generate: each says so on a pipe as it
    gets there, and generation waits for the word the test sends once both have."""
    import select
    import subprocess
    import sys

    arrived_r, arrived_w = os.pipe()
    go_r, go_w = os.pipe()
    code = (
        "import contextlib, os, metareg.data as d, metareg.data.named as n\n"
        "real_lock, real = n._generation_lock, d.generate_kittilike\n"
        "@contextlib.contextmanager\n"
        "def lock(folder):\n"
        f"    os.write({arrived_w}, b'x')\n"
        "    with real_lock(folder):\n"
        "        yield\n"
        "def gated(folder, n_train, n_test, **kw):\n"
        f"    os.read({go_r}, 1)\n"
        "    return real(folder, n_train=n_train, n_test=n_test, beams=16, workers=1, **kw)\n"
        "n._generation_lock, d.generate_kittilike = lock, gated\n"
        f"n.ensure_embedded('kittilike', {str(tmp_path)!r}, sizes=(0, 1))\n"
    )
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", code], stdout=subprocess.PIPE, text=True, pass_fds=(arrived_w, go_r)
        )
        for _ in range(2)
    ]
    os.close(arrived_w)
    os.close(go_r)
    try:
        arrived = b""
        while len(arrived) < 2:
            readable, _, _ = select.select([arrived_r], [], [], 120)
            assert readable, f"only {len(arrived)} of the 2 processes reached the lock"
            chunk = os.read(arrived_r, 2)
            assert chunk, "a process ended before it reached the lock"
            arrived += chunk
        os.write(go_w, b"xx")  # enough for two generations, should the lock let both in
        outputs = [p.communicate(timeout=120)[0] for p in procs]
    finally:
        os.close(arrived_r)
        os.close(go_w)
        for p in procs:
            if p.poll() is None:
                p.kill()
    assert all(p.returncode == 0 for p in procs)
    assert sum("generating the embedded kittilike" in out for out in outputs) == 1
    assert len(list((tmp_path / "kittilike_flow_0x1").rglob("*.npz"))) == 1


def test_a_set_of_other_sizes_is_refused_not_used(tmp_path, monkeypatch):
    """A data root holding another preset's set (the tiny preset's, say) must not be used by a
    preset that asks for other sizes: before, the first set generated there was used whatever the
    sizes asked for."""

    def must_not_run(*a, **k):
        raise AssertionError("ensure_embedded generated a set that was already there")

    from metareg.data import named

    (tmp_path / "kittilike_flow").mkdir()
    named.mark_complete(tmp_path / "kittilike_flow", 0, 2)
    monkeypatch.setattr("metareg.data.generate_kittilike", must_not_run)
    assert named.ensure_embedded("kittilike", tmp_path, sizes=(0, 2)) == tmp_path / "kittilike_flow"
    assert named.ensure_embedded("kittilike", tmp_path) == tmp_path / "kittilike_flow"  # no sizes: any
    with pytest.raises(ValueError, match=r"kittilike.*0 training / 2 test items, but 0 / 50 were asked"):
        named.ensure_embedded("kittilike", tmp_path, sizes=(0, 50))


def test_a_set_of_the_other_construction_is_never_read_in_its_place(tmp_path, monkeypatch):
    """The two KITTI-like constructions have folders of their own, and neither is the folder
    ``kittilike`` that earlier versions filled with the two-sweep scans: a data root holding such
    a set, complete and of the default sizes, gets the flow construction generated beside it."""
    from metareg.data import named

    old = tmp_path / "kittilike"
    old.mkdir()
    named.mark_complete(old, 0, 50)
    asked = []

    def record(root, n_train, n_test, **kw):
        asked.append(kw["construction"])
        (Path(root) / "test").mkdir(parents=True)

    monkeypatch.setattr("metareg.data.generate_kittilike", record)
    assert named.ensure_embedded("kittilike", tmp_path, sizes=(0, 50)) == tmp_path / "kittilike_flow"
    assert named.ensure_embedded("kittilike_sweeps", tmp_path, sizes=(0, 50)) == tmp_path / "kittilike_sweeps"
    assert (
        named.ensure_embedded("kittilike_sweeps", tmp_path, sizes=(0, 2)) == tmp_path / "kittilike_sweeps_0x2"
    )
    assert asked == ["flow", "sweeps", "sweeps"]
    assert named.ensure_embedded("kittilike", tmp_path) == tmp_path / "kittilike_flow"  # now there


def test_sets_of_other_sizes_lie_beside_the_default_one(tmp_path, monkeypatch):
    """One data root serves every preset: a set of other than the default sizes (the tiny
    preset's, a 2000-scene set) has a folder of its own instead of being refused or taking the
    default set's place; asking for no sizes finds the default set."""
    from metareg.data import named

    def must_not_run(*a, **k):
        raise AssertionError("ensure_embedded generated a set that was already there")

    for folder, sizes in (("kittilike_flow", (0, 50)), ("kittilike_flow_0x2", (0, 2))):
        (tmp_path / folder).mkdir()
        named.mark_complete(tmp_path / folder, *sizes)
    monkeypatch.setattr("metareg.data.generate_kittilike", must_not_run)
    assert named.ensure_embedded("kittilike", tmp_path, sizes=(0, 2)) == tmp_path / "kittilike_flow_0x2"
    assert named.ensure_embedded("kittilike", tmp_path, sizes=(0, 50)) == tmp_path / "kittilike_flow"
    assert named.ensure_embedded("kittilike", tmp_path) == tmp_path / "kittilike_flow"
    # the posed shapes are the same set as synthshapes40, in the same folder
    assert named.embedded_folder("synthshapes40_posed", tmp_path, (2, 1)) == tmp_path / "synthshapes40_2x1"
    assert named.embedded_folder("flyingshapes3d", tmp_path, (200, 50)) == tmp_path / "flyingshapes3d"
    big = named.embedded_folder("flyingshapes3d", tmp_path, (2000, 50))
    assert big == tmp_path / "flyingshapes3d_2000x50"


def test_reproduce_asks_for_its_preset_sizes():
    from metareg.data import named
    from metareg.reproduce.runner import Reproduction

    assert Reproduction("quick")._sizes("flyingshapes3d") == named.EMBEDDED_SIZES["flyingshapes3d"]
    assert Reproduction("tiny")._sizes("flyingshapes3d") == (10, 3)
    assert Reproduction("paper")._sizes("flyingthings3d") is None  # not embedded: nothing to check


def test_an_evaluation_generates_only_the_test_scenes_and_they_are_the_whole_sets(tmp_path):
    """With only the test split wanted (reproduce evaluating shipped models), a scene set not
    there yet is generated as its test scenes alone, which are the whole set's test scenes byte
    for byte; once the whole set is there, it is what an evaluation reads."""
    from metareg.data import named

    with pytest.raises(ValueError, match="noise applies to ModelNet-style pairs"):
        named.splits("flyingshapes3d", tmp_path, noise="gd", sizes=(3, 2), test_only=True)
    _, _, test = named.splits("flyingshapes3d", tmp_path, num_points=64, sizes=(3, 2), test_only=True)
    alone, whole = tmp_path / "flyingshapes3d_0x2", tmp_path / "flyingshapes3d_3x2"
    assert {Path(f).parent for f in test.files} == {alone} and len(test) == 2
    assert not whole.exists() and not list(alone.glob("TRAIN_*"))
    train, val, test = named.splits("flyingshapes3d", tmp_path, num_points=64, sizes=(3, 2))
    assert len(train) + len(val) == 3 and {Path(f).parent for f in test.files} == {whole}
    for name in ("TEST_00000.npz", "TEST_00001.npz"):
        assert (alone / name).read_bytes() == (whole / name).read_bytes()
    _, _, test = named.splits("flyingshapes3d", tmp_path, num_points=64, sizes=(3, 2), test_only=True)
    assert {Path(f).parent for f in test.files} == {whole}
