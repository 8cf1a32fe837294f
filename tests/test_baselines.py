"""The other systems of the paper's tables: EM, LM, ICP, and the training-free prior."""

import numpy as np
import pytest
import torch

from metareg.core.baselines import icp, neural_prior
from metareg.core.config import config_from_dict
from metareg.core.losses import chamfer_distance, registration_loss
from metareg.core.meta import MetaRegistration
from metareg.data import euler_to_matrix


def _rigid(B=2, N=200, seed=0):
    g = np.random.default_rng(seed)
    s = torch.from_numpy(g.normal(size=(B, N, 3)).astype(np.float32)) * 4
    R = torch.from_numpy(
        np.stack([euler_to_matrix(*np.deg2rad(g.uniform(0, 20, 3))) for _ in range(B)])
    ).float()
    t = torch.from_numpy(g.uniform(-0.5, 0.5, (B, 3)).astype(np.float32))
    moved = s @ R.transpose(1, 2) + t.unsqueeze(1)
    return s, moved, R, t


@pytest.mark.parametrize("architecture", ["early_mixture", "late_mixture"])
def test_mixture_baselines_train_and_predict(architecture):
    cfg = config_from_dict(
        {"preset": "tiny", "learner": {"architecture": architecture}, "meta": {"enabled": False}}
    )
    model = MetaRegistration(cfg)
    s, t, _, _ = _rigid(N=128)
    out = model(s, t[:, :100])  # N != M
    assert set(out) == {"flow"} and out["flow"].shape == (2, 128, 3)
    loss, terms, _ = registration_loss(model, s, t, t - s)
    loss.backward()
    assert all(p.grad is not None for p in model.parameters())
    # EM needs to know which frame a point is from: swapping the roles changes the answer.
    if architecture == "early_mixture":
        model.eval()
        assert not torch.allclose(model(s, t)["flow"], model(t, s)["flow"])


def test_mixture_baselines_refuse_the_meta_learner():
    with pytest.raises(ValueError, match="meta.enabled: false"):
        config_from_dict({"preset": "tiny", "learner": {"architecture": "late_mixture"}})


def test_icp_recovers_a_small_rigid_motion_from_shuffled_points():
    s, moved, R, t = _rigid()
    target = moved[:, torch.randperm(moved.shape[1])]
    flow, R_est, t_est = icp(s, target)
    torch.testing.assert_close(R_est, R, atol=1e-4, rtol=0)
    torch.testing.assert_close(t_est, t, atol=1e-4, rtol=0)
    torch.testing.assert_close(flow, moved - s, atol=1e-3, rtol=0)


def _kabsch_by_hand(a, b):
    """The rigid fit a -> b of one pair (N, 3) in float64 numpy, by the SVD of the covariance."""
    ca, cb = a.mean(0), b.mean(0)
    U, _, Vt = np.linalg.svd((a - ca).T @ (b - cb))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    return R, cb - R @ ca


def test_icp_stops_at_the_iteration_cap(monkeypatch):
    import metareg.core.baselines as baselines

    # A 20-degree turn of a blob takes ICP many iterations; a cap of k must give exactly the
    # transform of k match-and-refit steps, done here by hand, and make exactly k refits.
    s, moved, R_true, _ = _rigid(B=1, N=200, seed=1)
    fits = []
    fit_rigid = baselines.fit_rigid
    monkeypatch.setattr(baselines, "fit_rigid", lambda *a: fits.append(1) or fit_rigid(*a))
    _, R_free, _ = icp(s, moved)
    assert len(fits) > 5, "the pair converges too fast to test a cap"
    a, b = s[0].double().numpy(), moved[0].double().numpy()
    R, t = np.eye(3), np.zeros(3)
    for k in (1, 2, 3):
        fits.clear()
        flow, R_k, t_k = icp(s, moved, max_iterations=k)
        assert len(fits) == k
        # Step k by hand: match the source as moved by step k - 1 to its nearest targets, refit.
        nearest = (((a @ R.T + t)[:, None] - b[None]) ** 2).sum(-1).argmin(1)
        R, t = _kabsch_by_hand(a, b[nearest])
        np.testing.assert_allclose(R_k[0].double().numpy(), R, atol=1e-5)
        np.testing.assert_allclose(t_k[0].double().numpy(), t, atol=1e-4)
        torch.testing.assert_close(flow, s @ R_k.transpose(1, 2) + t_k[:, None] - s)
        # ... and it is still on its way: farther from the answer than the uncapped run.
        assert (R_k - R_true).abs().max() > 10 * (R_free - R_true).abs().max()


def test_icp_result_of_a_pair_does_not_depend_on_its_batch_mates():
    # Pair 0 (its target another sample of the same blob: no exact correspondences) stops within
    # a few iterations; pair 1 (turned by about 160 degrees) goes on. Pair 0 must keep the
    # transform it stopped at, as when run alone (before the fix it went on iterating: 0.03 off).
    s, moved, _, _ = _rigid(B=2, N=300, seed=3)
    moved[0] = 4 * torch.randn(300, 3, generator=torch.Generator().manual_seed(0))
    moved[1] = s[1] @ torch.from_numpy(euler_to_matrix(2.5, -1.25, 2.5 / 3)).float().T
    together = icp(s, moved, tolerance=1e-3)
    for i in range(2):
        alone = icp(s[i : i + 1], moved[i : i + 1], tolerance=1e-3)
        for a, b in zip(together, alone):
            torch.testing.assert_close(a[i : i + 1], b, atol=1e-6, rtol=0)


def test_neural_prior_fits_each_pair_without_training_data():
    s, moved, _, _ = _rigid(N=150)
    before = chamfer_distance(s, moved)
    flow = neural_prior(s, moved, iterations=80, hidden=64, layers=4)
    after = chamfer_distance(s + flow, moved)
    assert (after < 0.5 * before).all(), (before, after)
    assert torch.equal(flow, neural_prior(s, moved, iterations=80, hidden=64, layers=4))  # seeded


def test_zero_flow_scores_the_mean_length_of_the_true_flow_over_valid_points(tmp_path):
    """Tables 4 and 5's floor: the zero flow's EPE is, per scene, the mean |flow| of the valid
    (non-occluded) points, then averaged over scenes; computed here by hand from the files."""
    from metareg.core.baselines import zero_flow_predictor
    from metareg.data import FlyingThings3DNpz
    from metareg.engine.evaluate import evaluate

    g = np.random.default_rng(3)
    expected = []
    for i in range(3):
        n = 2048
        p1 = g.normal(size=(n, 3)).astype(np.float32)
        flow = g.normal(size=(n, 3)).astype(np.float32) * (i + 1)
        valid = g.random(n) > 0.3
        z = {"points1": p1, "points2": p1 + flow, "color1": g.random((n, 3)).astype(np.float32)}
        z.update(color2=z["color1"], flow=flow, valid_mask1=valid)
        np.savez(tmp_path / f"TEST_A_000{i}_left_0006-0.npz", **z)
        expected.append(np.linalg.norm(flow[valid], axis=1).mean())
    cfg = config_from_dict({"preset": "tiny", "train": {"num_points": 2048}})
    result = evaluate(zero_flow_predictor(), FlyingThings3DNpz(tmp_path, "test"), cfg, batch_size=2)
    assert result["num_samples"] == 3
    assert result["epe"] == pytest.approx(float(np.mean(expected)), rel=1e-5)
