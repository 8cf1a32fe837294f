"""SynthShapes40: file layout, determinism, unit-sphere clouds, and that categories differ in shape."""

import h5py
import numpy as np
import pytest
from picture_checks import centroid, read_rgb

from metareg.data import MODELNET40_CATEGORIES, ModelNet40H5, generate_synthshapes40, synth_shape
from metareg.data.pictures import render_category_grid


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp("synth")
    return generate_synthshapes40(root, n_train=2, n_test=1, seed=3, workers=1)


def test_layout_and_dtypes(tiny):
    files = open(f"{tiny}/train_files.txt").read().split()
    assert files == ["data/modelnet40_ply_hdf5_2048/ply_data_train0.h5"]
    assert open(f"{tiny}/shape_names.txt").read().split() == MODELNET40_CATEGORIES
    with h5py.File(f"{tiny}/ply_data_train0.h5") as f:
        assert f["data"].shape == (80, 2048, 3) and f["data"].dtype == np.float32
        assert f["label"].shape == (80, 1) and f["label"].dtype.kind in "iu"
        assert f["normal"].shape == (80, 2048, 3) and f["normal"].dtype == np.float32
        assert f["faceId"].shape == (80, 2048)
        assert sorted(np.bincount(f["label"][:, 0])) == [2] * 40
        n = np.linalg.norm(f["normal"][:], axis=-1)
        np.testing.assert_allclose(n, 1.0, atol=1e-4)


def test_clouds_are_in_the_unit_sphere(tiny):
    ds = ModelNet40H5(tiny, "test")
    assert len(ds) == 40
    for i in range(len(ds)):
        p = ds[i]["points"].numpy()
        np.testing.assert_allclose(np.linalg.norm(p, axis=1).max(), 1.0, atol=1e-5)
        np.testing.assert_allclose(p.mean(0), 0.0, atol=1e-5)


def test_deterministic_by_seed_and_varied_within_a_category():
    a = synth_shape(8, [0, 1, 2])[0]
    b = synth_shape(8, [0, 1, 2])[0]
    c = synth_shape(8, [0, 1, 3])[0]
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 0.1


def test_worker_count_does_not_change_files(tmp_path):
    one = generate_synthshapes40(
        tmp_path / "a", n_train=1, n_test=1, seed=1, workers=1, categories=[0, 8, 33]
    )
    two = generate_synthshapes40(
        tmp_path / "b", n_train=1, n_test=1, seed=1, workers=2, categories=[0, 8, 33]
    )
    for name in ("ply_data_train0.h5", "ply_data_test0.h5"):
        with h5py.File(f"{one}/{name}") as f, h5py.File(f"{two}/{name}") as g:
            np.testing.assert_array_equal(f["data"][:], g["data"][:])
            np.testing.assert_array_equal(f["label"][:], g["label"][:])


def _descriptor(p):
    """Shape descriptor: covariance spectrum + distance-to-centre and pair-distance histograms."""
    ev = np.sort(np.linalg.eigvalsh(np.cov(p.T)))
    r = np.histogram(np.linalg.norm(p, axis=1), bins=8, range=(0, 1))[0] / len(p)
    rng = np.random.default_rng(0)
    i, j = rng.integers(len(p), size=(2, 2000))
    d2 = np.histogram(np.linalg.norm(p[i] - p[j], axis=1), bins=10, range=(0, 2))[0] / 2000
    return np.concatenate([ev / ev.sum(), r, d2])


def test_categories_are_told_apart_by_shape():
    # 1-NN on a rotation-invariant descriptor: chance is 1/40; recognisable categories give far more
    train = [(_descriptor(synth_shape(c, [7, c, k])[0]), c) for c in range(40) for k in range(4)]
    X = np.stack([x for x, _ in train])
    y = np.array([c for _, c in train])
    correct = 0
    for c in range(40):
        for k in range(2):
            d = _descriptor(synth_shape(c, [8, c, k])[0])
            correct += y[np.argmin(((X - d) ** 2).sum(1))] == c
    assert correct / 80 > 0.4


def test_unknown_category_is_an_error():
    from metareg.data.synthshapes import make_mesh

    with pytest.raises(ValueError, match="unknown SynthShapes40 category"):
        make_mesh("spaceship", np.random.default_rng(0))


def test_category_grid_picture(tiny, tmp_path):
    path = render_category_grid(tiny, tmp_path / "grid.png", per_category=2)
    rgb = read_rgb(path)
    H, W, _ = rgb.shape
    assert (H, W) == (7040, 484)  # 40 rows of 1.6 inches, 2 x 1.6 + 1.2 inches wide, at 110 dpi
    # Every one of the 80 panels shows a cloud coloured by height (viridis): its yellow (high)
    # points lie above its purple (low) ones where y is drawn up, as the HDF5 convention has it.
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    coloured = rgb.max(-1) - rgb.min(-1) > 0.2  # not white, grey or black (the titles)
    yellow, purple = (r > 0.6) & (g > 0.6) & (b < 0.4), (g < 0.25) & (b > 0.2) & (0.15 < r) & (r < 0.45)
    upright = 0
    for row in range(40):
        for col in range(2):
            cell = (slice(row * H // 40, (row + 1) * H // 40), slice(col * W // 2, (col + 1) * W // 2))
            assert coloured[cell].sum() > 300, (row, col)
            assert yellow[cell].any() and purple[cell].any(), (row, col)
            upright += centroid(yellow[cell])[0] < centroid(purple[cell])[0]
    assert upright >= 70, upright
