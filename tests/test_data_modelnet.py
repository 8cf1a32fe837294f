"""ModelNet40 readers (HDF5 and OFF), rigid pairs (paper / DCP convention) and the three noise variants."""

import os

import h5py
import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from metareg.data import (
    ModelNet40H5,
    ModelNet40Off,
    RigidPairs,
    euler_to_matrix,
    generate_synthshapes40,
    modelnet40_pairs,
)


@pytest.fixture(scope="module")
def h5root(tmp_path_factory):
    return generate_synthshapes40(tmp_path_factory.mktemp("mn"), n_train=1, n_test=1, seed=0, workers=1)


@pytest.fixture(scope="module")
def clouds(h5root):
    return ModelNet40H5(h5root, "train", categories=range(0, 4))


def test_h5_reader_filters_categories_and_resolves_listing_by_basename(h5root):
    assert "data/modelnet40_ply_hdf5_2048/" in open(f"{h5root}/train_files.txt").read()
    seen = ModelNet40H5(h5root, "train", categories=range(0, 20))
    unseen = ModelNet40H5(h5root, "test", categories=range(20, 40), with_normals=True)
    assert sorted(int(seen[i]["label"]) for i in range(len(seen))) == list(range(20))
    assert sorted(int(unseen[i]["label"]) for i in range(len(unseen))) == list(range(20, 40))
    item = unseen[0]
    assert item["points"].shape == (2048, 3) and item["points"].dtype == torch.float32
    assert item["label"].dtype == torch.int64 and item["label"].shape == ()
    assert item["normal"].shape == (2048, 3)
    by_name = ModelNet40H5(h5root, "train", categories=["chair", "airplane"])
    assert sorted(int(by_name[i]["label"]) for i in range(len(by_name))) == [0, 8]


def test_h5_reader_globs_without_listing(h5root, tmp_path):
    os.symlink(f"{h5root}/ply_data_test0.h5", tmp_path / "ply_data_test0.h5")
    assert len(ModelNet40H5(tmp_path, "test")) == 40


def test_unseen_split(h5root):
    train, test = modelnet40_pairs(h5root, setting="unseen")
    assert {int(train[i]["label"]) for i in range(len(train))} == set(range(20))
    assert {int(test[i]["label"]) for i in range(len(test))} == set(range(20, 40))
    assert train.train and not test.train


def test_rigid_pair_invariants(clouds):
    pairs = RigidPairs(clouds, train=False, seed=5)
    for i in range(len(pairs)):
        it = pairs[i]
        keys = {"source", "target", "flow", "mask", "rotation", "translation", "correspondence", "label"}
        assert set(it) == keys
        src, tgt, flow, R, t = (
            it[k].numpy() for k in ("source", "target", "flow", "rotation", "translation")
        )
        assert src.shape == tgt.shape == flow.shape == (2048, 3) and it["mask"].all()
        assert it["mask"].dtype == torch.bool and it["source"].dtype == torch.float32
        # the ground truth is the rigid motion of every source point, in the x10 units
        np.testing.assert_allclose(src + flow, src @ R.T + t, atol=1e-4)
        # ... and the target is that moved source up to a permutation
        d, j = cKDTree(tgt).query(src + flow)
        assert d.max() < 1e-3 and len(np.unique(j)) == 2048
        # which the correspondence gives: target[correspondence[i]] is source point i moved
        np.testing.assert_array_equal(it["correspondence"].numpy(), j)
        # the source is the original cloud x10, permuted
        orig = clouds[i]["points"].numpy() * 10
        assert cKDTree(orig).query(src)[0].max() < 1e-4
        angles = Rotation.from_matrix(R.astype(np.float64)).as_euler("XYZ", degrees=True)
        assert (angles >= -1e-3).all() and (angles <= 45 + 1e-3).all()
        assert (np.abs(t) <= 5.0 + 1e-5).all()
        assert not np.array_equal(src, orig)  # permuted


def test_euler_convention_matches_scipy():
    a = np.deg2rad([10.0, 20.0, 30.0])
    np.testing.assert_allclose(euler_to_matrix(*a), Rotation.from_euler("XYZ", a).as_matrix(), atol=1e-12)


def test_test_pairs_are_fixed_and_train_pairs_are_fresh(clouds):
    a, b = RigidPairs(clouds, train=False, seed=1), RigidPairs(clouds, train=False, seed=1)
    for k in ("source", "target", "rotation"):
        assert torch.equal(a[2][k], b[2][k])
    assert not torch.equal(a[2]["rotation"], RigidPairs(clouds, train=False, seed=2)[2]["rotation"])
    tr = RigidPairs(clouds, train=True, seed=1)
    assert not torch.equal(tr[2]["rotation"], tr[2]["rotation"])  # epoch 1 vs epoch 2
    torch.manual_seed(0)
    r1 = tr[2]["rotation"]
    torch.manual_seed(0)
    assert torch.equal(r1, tr[2]["rotation"])  # reproducible under torch.manual_seed


def test_pairs_batch_with_a_dataloader(clouds):
    batch = next(iter(torch.utils.data.DataLoader(RigidPairs(clouds, train=True), batch_size=4)))
    assert batch["source"].shape == (4, 2048, 3) and batch["rotation"].shape == (4, 3, 3)
    assert batch["label"].dtype == torch.int64


def _clean_and_noisy(clouds, kind, i=0):
    return RigidPairs(clouds, train=False, seed=3)[i], RigidPairs(clouds, train=False, seed=3, noise=kind)[i]


def test_gaussian_drift(clouds):
    clean, noisy = _clean_and_noisy(clouds, "gd")
    for k in ("source", "target"):
        std = (noisy[k] - clean[k]).std().item()
        assert 0.045 < std < 0.055, std
    R, t = noisy["rotation"], noisy["translation"]
    torch.testing.assert_close(noisy["source"] + noisy["flow"], noisy["source"] @ R.T + t, atol=1e-4, rtol=0)


def test_data_incompleteness(clouds):
    clean, noisy = _clean_and_noisy(clouds, "di")
    for k in ("source", "target"):
        assert noisy[k].shape == (1536, 3)
        d = cKDTree(clean[k].numpy()).query(noisy[k].numpy())[0]
        assert d.max() < 1e-6  # a subset of the clean cloud
    assert noisy["flow"].shape == (1536, 3) and noisy["mask"].shape == (1536,)
    torch.testing.assert_close(
        noisy["source"] + noisy["flow"],
        noisy["source"] @ noisy["rotation"].T + noisy["translation"],
        atol=1e-4,
        rtol=0,
    )
    # the kept part is a kNN ball: every kept point is nearer its centre than every dropped point
    src, kept = clean["source"].numpy(), noisy["source"].numpy()
    dropped = src[cKDTree(kept).query(src)[0] > 1e-6]
    best = min(
        np.linalg.norm(kept - c, axis=1).max() - np.linalg.norm(dropped - c, axis=1).min() for c in kept
    )
    assert best <= 1e-5


def test_outliers(clouds):
    clean, noisy = _clean_and_noisy(clouds, "po")
    assert noisy["source"].shape == (2048 + 148, 3) and noisy["target"].shape == (2048 + 148, 3)
    m = noisy["mask"]
    assert (~m).sum() == 148
    assert (noisy["flow"][~m] == 0).all()
    assert noisy["source"].abs().max() <= 10
    d = cKDTree(clean["source"].numpy()).query(noisy["source"][m].numpy())[0]
    assert d.max() < 1e-6
    torch.testing.assert_close(
        noisy["source"][m] + noisy["flow"][m],
        noisy["source"][m] @ noisy["rotation"].T + noisy["translation"],
        atol=1e-4,
        rtol=0,
    )


def test_unknown_noise_is_an_error(clouds):
    with pytest.raises(ValueError, match="unknown noise"):
        RigidPairs(clouds, train=False, noise="salt")


# --------------------------------------------------------------------------------------------------
# OFF meshes
# --------------------------------------------------------------------------------------------------

CUBE_V = [(x, y, z) for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]
CUBE_QUADS = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]


def _write_off(path, quirk=False):
    os.makedirs(os.path.dirname(path), exist_ok=True)
    head = "OFF8 6 0\n" if quirk else "OFF\n8 6 0\n"
    body = "".join(f"{x} {y} {z}\n" for x, y, z in CUBE_V) + "".join(
        f"4 {a} {b} {c} {d}\n" for a, b, c, d in CUBE_QUADS
    )
    open(path, "w").write(head + body)


def test_off_reader_samples_the_surface(tmp_path):
    _write_off(tmp_path / "chair" / "train" / "chair_0001.off")
    _write_off(tmp_path / "chair" / "train" / "chair_0002.off", quirk=True)
    _write_off(tmp_path / "table" / "test" / "table_0001.off")
    ds = ModelNet40Off(tmp_path, "train")
    assert len(ds) == 2 and int(ds[0]["label"]) == 8
    p = ds[1]["points"].numpy()
    assert p.shape == (2048, 3)
    np.testing.assert_allclose(np.linalg.norm(p, axis=1).max(), 1.0, atol=1e-5)
    # every point is on the cube's surface: its largest |coordinate - centre| is the half side
    q = np.abs(p - (p.min(0) + p.max(0)) / 2)
    np.testing.assert_allclose(q.max(1), q.max(), atol=2e-3)
    assert np.ptp(p, 0).min() > 1.1  # spread over the whole cube, not one face
    assert torch.equal(ModelNet40Off(tmp_path, "train")[0]["points"], ds[0]["points"])  # seeded
    assert len(ModelNet40Off(tmp_path, "test", categories=["table"])) == 1


def test_bad_off_names_the_file(tmp_path):
    bad = tmp_path / "cup" / "train" / "cup_0001.off"
    os.makedirs(bad.parent)
    bad.write_text("PLY\n1 2 3\n")
    with pytest.raises(ValueError, match="cup_0001.off"):
        ModelNet40Off(tmp_path, "train")[0]


# --------------------------------------------------------------------------------------------------
# Bad HDF5 input: one sentence naming the file
# --------------------------------------------------------------------------------------------------


def _h5(path, **datasets):
    with h5py.File(path, "w") as f:
        for k, v in datasets.items():
            f.create_dataset(k, data=v)


def test_missing_folder(tmp_path):
    with pytest.raises(FileNotFoundError, match="nowhere"):
        ModelNet40H5(tmp_path / "nowhere")


def test_folder_without_files(tmp_path):
    with pytest.raises(FileNotFoundError, match="ply_data_train"):
        ModelNet40H5(tmp_path)


@pytest.mark.parametrize(
    "datasets, message",
    [
        ({"data": np.zeros((2, 2048, 2), np.float32), "label": np.zeros((2, 1), np.uint8)}, "shape"),
        ({"data": np.zeros((2, 2048, 3), np.int32), "label": np.zeros((2, 1), np.uint8)}, "float"),
        ({"data": np.zeros((2, 0, 3), np.float32), "label": np.zeros((2, 1), np.uint8)}, "empty"),
        ({"data": np.zeros((2, 2048, 3), np.float32)}, "missing dataset 'label'"),
        ({"data": np.zeros((2, 2048, 3), np.float32), "label": np.zeros((3, 1), np.uint8)}, "label"),
        ({"data": np.zeros((2, 2048, 3), np.float32), "label": np.full((2, 1), 40, np.uint8)}, r"\[0, 40\)"),
    ],
)
def test_bad_h5_names_the_file(tmp_path, datasets, message):
    _h5(tmp_path / "ply_data_train0.h5", **datasets)
    with pytest.raises(ValueError, match=message) as e:
        ModelNet40H5(tmp_path, "train")
    assert "ply_data_train0.h5" in str(e.value)


def test_corrupt_h5_names_the_file(tmp_path):
    (tmp_path / "ply_data_train0.h5").write_bytes(b"not an hdf5 file at all")
    with pytest.raises(ValueError, match="ply_data_train0.h5.*not a readable HDF5"):
        ModelNet40H5(tmp_path, "train")


def test_listing_naming_a_missing_file(tmp_path):
    (tmp_path / "train_files.txt").write_text("data/modelnet40_ply_hdf5_2048/ply_data_train7.h5\n")
    with pytest.raises(FileNotFoundError, match="ply_data_train7.h5"):
        ModelNet40H5(tmp_path, "train")
