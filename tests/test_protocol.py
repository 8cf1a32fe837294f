"""The paper's protocol: one-to-one pairs at every input size, D.I. around one centre."""

import numpy as np
import pytest
import torch

from metareg.core.config import preset
from metareg.data import RigidPairs
from metareg.data.posed import PosedPairs
from metareg.engine.batching import eval_loader, fit_point_count, independent_pairs, step_loader
from metareg.engine.evaluate import evaluate


def _clouds(count=3, n=600, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):  # points on a unit sphere's surface, as a shape's are
        p = rng.normal(size=(n, 3))
        out.append((p / np.linalg.norm(p, axis=1, keepdims=True)).astype(np.float32))
    return out


def _moved(item, points):
    return points @ item["rotation"].T + item["translation"]


def _nearest(a, b):
    """(len(a),) distance from each point of a to its nearest point of b (exact, no matmul)."""
    return torch.cdist(a.double(), b.double(), compute_mode="donot_use_mm_for_euclid_dist").min(1).values


def _fit(item, n=128, seed=3):
    return fit_point_count(item, n, 64, np.random.default_rng(seed))


@pytest.mark.parametrize("noise", [None, "di", "po"])
def test_a_reduced_pair_keeps_its_target_the_moved_image_of_its_source(noise):
    item = RigidPairs(_clouds(), train=False, seed=1, noise=noise)[0]
    out = _fit(item)
    assert out["source"].shape == out["target"].shape == (128, 3)
    corr, mask = out["correspondence"], out["mask"]
    # every kept inlier's image is in the target, where the correspondence says
    assert (corr[mask] >= 0).all()
    torch.testing.assert_close(out["target"][corr[mask]], _moved(out, out["source"][mask]), atol=1e-4, rtol=0)
    # and the target holds nothing else but as many outliers as the source kept
    images = _nearest(out["target"], _moved(out, out["source"][mask])) < 1e-4
    assert int(images.sum()) == int(mask.sum())
    # shuffled: the target's order tells nothing about the correspondence
    assert not torch.equal(corr[mask], torch.sort(corr[mask]).values)


def test_independent_pairs_draw_each_cloud_by_itself():
    item = RigidPairs(_clouds(), train=False, seed=1)[0]
    out = _fit(independent_pairs([item])[0])
    assert "correspondence" not in out
    images = _nearest(out["target"], _moved(out, out["source"])) < 1e-4
    assert images.float().mean() < 0.5  # about 128 / 600 of them, by chance


def test_drift_applies_to_the_one_to_one_pair():
    clean = RigidPairs(_clouds(), train=False, seed=1)[0]
    noisy = RigidPairs(_clouds(), train=False, seed=1, noise="gd")[0]
    out = _fit(noisy)
    corr = out["correspondence"]
    # each target point is its source point's image, drifted by std 0.05 per axis on each cloud
    gap = out["target"][corr] - _moved(out, out["source"])
    assert 0.04 < gap.std().item() < 0.1
    assert torch.equal(clean["correspondence"], noisy["correspondence"])


def test_one_centre_crop_covers_the_same_part_of_the_shape():
    one = RigidPairs(_clouds(n=2048), train=False, seed=2, noise="di")
    two = RigidPairs(_clouds(n=2048), train=False, seed=2, noise="di2")
    for i in range(3):
        a, b = one[i], two[i]
        assert a["source"].shape == a["target"].shape == (1536, 3)
        # one centre: the target crop is the moved source crop (distances are kept by a rigid motion)
        assert _nearest(a["target"], _moved(a, a["source"])).max() < 1e-4
        assert (a["correspondence"] >= 0).all()
        # two centres: a good part of the target crop lies where the source crop is not
        assert _nearest(b["target"], _moved(b, b["source"])).max() > 0.5


def test_true_flow_closes_the_chamfer_distance_on_one_to_one_pairs_only():
    config = preset("tiny")  # 128 input points
    test = RigidPairs(_clouds(4), train=False, seed=4)
    true_flow = lambda batch: batch["flow"]  # noqa: E731
    one = evaluate(true_flow, test, config, batch_size=2)
    separate = evaluate(true_flow, test, config, batch_size=2, pairing="independent")
    assert one["epe"] < 1e-6 and one["chamfer"] < 1e-8
    assert separate["chamfer"] > 0.1
    with pytest.raises(ValueError, match="pairing"):
        evaluate(true_flow, test, config, pairing="shared")


def test_training_and_evaluation_batches_are_one_to_one():
    train = RigidPairs(_clouds(), train=True)
    test = RigidPairs(_clouds(), train=False)
    for batch in (
        next(iter(step_loader(train, 128, 64, 2, 0, 1, seed=0))),
        next(iter(eval_loader(test, 128, 64, 2))),
    ):
        for b in range(2):
            corr = batch["correspondence"][b]
            moved = batch["source"][b] @ batch["rotation"][b].T + batch["translation"][b]
            torch.testing.assert_close(batch["target"][b][corr], moved, atol=1e-4, rtol=0)


def test_posed_pairs_stay_independent_samplings():
    # the register tool's data: two disjoint halves of the cloud, never a shared point
    item = PosedPairs(_clouds(), train=False, noise="clean")[0]
    assert "correspondence" not in item
    moved = item["source"] @ item["rotation"].T + item["translation"]
    assert _nearest(item["target"], moved).min() > 1e-4
