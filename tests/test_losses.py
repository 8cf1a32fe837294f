"""Losses on hand-computed cases and against brute force."""

import dataclasses
import math

import pytest
import torch

from metareg.core.config import preset
from metareg.core.losses import (
    chamfer_distance,
    flow_loss,
    frozen_batchnorm_statistics,
    kl_divergence,
    registration_loss,
)
from metareg.core.meta import MetaRegistration


def chamfer_brute(a, b):
    d = ((a.unsqueeze(2) - b.unsqueeze(1)) ** 2).sum(-1)  # (B, N, M)
    return d.min(2).values.mean(1) + d.min(1).values.mean(1)


def test_chamfer_hand_computed():
    a = torch.tensor([[[0.0, 0, 0], [1, 0, 0]]])
    b = torch.tensor([[[0.0, 0, 0], [0, 2, 0], [1, 0, 1]]])
    # a -> b: 0, 1 (to (1,0,1)) -> mean 0.5; b -> a: 0, 4, 1 -> mean 5/3.
    torch.testing.assert_close(chamfer_distance(a, b), torch.tensor([0.5 + 5 / 3]))
    torch.testing.assert_close(chamfer_distance(a, b, reduction="sum"), torch.tensor([1.0 + 5.0]))


def test_chamfer_matches_brute_force_with_gradients():
    g = torch.Generator().manual_seed(0)
    a = torch.randn(3, 40, 3, generator=g, dtype=torch.float64, requires_grad=True)
    b = torch.randn(3, 25, 3, generator=g, dtype=torch.float64, requires_grad=True)
    torch.testing.assert_close(chamfer_distance(a, b), chamfer_brute(a, b))
    ga = torch.autograd.grad(chamfer_distance(a, b).sum(), (a, b))
    gb = torch.autograd.grad(chamfer_brute(a, b).sum(), (a, b))
    for x, y in zip(ga, gb):
        torch.testing.assert_close(x, y)
    # Memory-bounded path (one query point per chunk) gives the same value.
    torch.testing.assert_close(chamfer_distance(a, b, chunk_bytes=1), chamfer_brute(a, b))


def test_chamfer_masks_leave_points_out_as_queries():
    a = torch.tensor([[[0.0, 0, 0], [100, 0, 0]]])
    b = torch.tensor([[[0.0, 0, 0]]])
    mask_a = torch.tensor([[True, False]])
    # The far point is no longer a query; b's nearest in a is still the origin.
    torch.testing.assert_close(chamfer_distance(a, b, mask_a=mask_a), torch.tensor([0.0]))


def test_flow_loss_hand_computed_with_mask_and_cycle():
    flow = torch.tensor([[[1.0, 0, 0], [0, 0, 0], [9, 9, 9]]])
    gt = torch.tensor([[[1.0, 0, 0], [0, 3, 4], [0, 0, 0]]])
    mask = torch.tensor([[True, True, False]])
    # flow term over the two valid points: (0 + 5) / 2
    torch.testing.assert_close(flow_loss(flow, gt, mask), torch.tensor([2.5]))
    cycle = torch.tensor([[[-1.0, 0, 0], [0, 0, 2], [-9, -9, -9]]])
    # cycle term over all points: |v + v'| = 0, 2, 0 -> mean 2/3, times lambda 0.3
    torch.testing.assert_close(flow_loss(flow, gt, mask, cycle, 0.3), torch.tensor([2.5 + 0.3 * 2 / 3]))


def test_kl_divergence():
    zero = torch.zeros(2, 4)
    torch.testing.assert_close(kl_divergence(zero, zero), torch.zeros(2))
    mean = torch.tensor([[1.0, 0.0]])
    log_std = torch.tensor([[0.0, 0.5]])
    expected = 0.5 * (1.0 + (torch.e - 1 - 1.0))  # 0.5 * (mu^2) + 0.5 * (s^2 - 1 - 2 log s)
    torch.testing.assert_close(kl_divergence(mean, log_std), torch.tensor([expected]))


def _model(**loss):
    cfg = preset("tiny")
    return MetaRegistration(dataclasses.replace(cfg, loss=dataclasses.replace(cfg.loss, **loss)))


class _HandModel(torch.nn.Module):
    """A model whose every output is known: flow = alpha (target - source) point by point, and
    fixed reconstructions, codes and theta_2. Records the clouds each pass was given."""

    def __init__(self, **loss):
        super().__init__()
        cfg = preset("tiny")
        self.config = dataclasses.replace(cfg, loss=dataclasses.replace(cfg.loss, **loss))
        self.meta_enabled = True
        self.alpha = torch.nn.Parameter(torch.tensor(0.5))
        self.calls = []

    def forward(self, source, target, source_features=None, target_features=None):
        self.calls.append((source, target))
        B = source.shape[0]
        return {
            "flow": self.alpha * (target - source),
            "recon_s": source + torch.tensor([0.0, 0.0, 1.0]),  # every point 1 off along z
            "recon_g": target + torch.tensor([0.0, 0.0, 2.0]),  # 2 off
            "mean_s": torch.tensor([[1.0, 0.0]]).expand(B, 2),
            "log_std_s": torch.zeros(B, 2),
            "mean_g": torch.zeros(B, 2),
            "log_std_g": torch.tensor([[math.log(2.0), 0.0]]).expand(B, 2),
            "theta_2": {"layer": torch.ones(B, 2, 2)},
        }


def test_registration_loss_terms_and_weights_by_hand():
    # Three source points 10 apart on x, each moved by d = (0, 2), (0, 4), (0, 6) along y: the
    # model predicts v = d / 2, so S + v is halfway and every nearest neighbour is the point's own.
    s = torch.tensor([[[0.0, 0, 0], [10, 0, 0], [20, 0, 0]]])
    d = torch.tensor([[[0.0, 2, 0], [0, 4, 0], [0, 6, 0]]])
    weights = dict(flow_weight=1.5, cycle_weight=0.3, chamfer_weight=2.0, recon_weight=0.7)
    model = _HandModel(**weights, kl_weight=0.01, theta_weight=0.5)
    total, terms, out = registration_loss(model, s, s + d, d)
    by_hand = {
        "flow": 1.5 * (1 + 2 + 3) / 3,  # |v - v*| = |d| / 2
        # The cycle pass on (S + v, S) predicts v' = -v / 2: |v + v'| = |d| / 4.
        "cycle": 0.3 * (0.5 + 1 + 1.5) / 3,
        "chamfer": 2.0 * 2 * (1 + 4 + 9) / 3,  # S + v is |d| / 2 from its target, both ways
        "recon": 0.7 * (2 * 1 + 2 * 4),  # CD(S_rec, S) = 1 + 1, CD(G_rec, G) = 4 + 4
        # KL_S = 0.5 (1^2 + 1 - 1 - 0); KL_G = 0.5 (0 + 2^2 - 1 - 2 log 2)
        "kl": 0.01 * (0.5 + 0.5 * (3 - 2 * math.log(2))),
        "theta": 0.5 * 4,  # four ones squared
    }
    assert set(terms) == set(by_hand)
    for name, value in by_hand.items():
        assert terms[name].item() == pytest.approx(value, rel=1e-6), name
    assert total.item() == pytest.approx(sum(by_hand.values()), rel=1e-6)
    # Two passes: (S, G), then (S + v, S) with S + v entering as data, without a gradient.
    (s1, g1), (s2, g2) = model.calls
    assert s1 is s and g2 is s
    torch.testing.assert_close(s2, s + d / 2)
    assert out["flow"].requires_grad and not s2.requires_grad
    # d total / d alpha by hand at alpha = 1/2, with v detached in the second pass (v' = -alpha v):
    # flow 1.5 * -mean|d| = -6; cycle 0.3 * (1 - 1/2) mean|d| = 0.6; chamfer
    # 2 * 2 * -2 (1 - alpha) mean|d|^2 = -224/3. Through S + v the cycle part would be 0.
    total.backward()
    assert model.alpha.grad.item() == pytest.approx(-6 + 0.6 - 224 / 3, rel=1e-6)


def test_registration_loss_terms_and_cycle_pass():
    torch.manual_seed(0)
    model = _model().eval()
    g = torch.Generator().manual_seed(1)
    s = torch.randn(2, 128, 3, generator=g) * 5
    t = s + 1.0
    total, terms, out = registration_loss(model, s, t, t - s)
    assert set(terms) == {"flow", "cycle", "recon", "kl"}
    torch.testing.assert_close(total, sum(terms.values()))
    # The cycle term equals lambda * mean |v + v'| with v' predicted for (S + v, S), and the
    # flow term mean |v - v*|, on the real model.
    v = out["flow"]
    v_back = model(s + v, s)["flow"]
    torch.testing.assert_close(terms["cycle"], 0.3 * (v + v_back).norm(dim=-1).mean())
    torch.testing.assert_close(terms["flow"], (v - (t - s)).norm(dim=-1).mean())


def test_theta_weight_penalises_the_size_of_theta_2():
    torch.manual_seed(0)
    model = _model(theta_weight=0.01).eval()
    with torch.no_grad():
        model.hyper.basis.normal_()  # a theta_2 well away from 0
    s = torch.randn(2, 128, 3) * 5
    _, terms, out = registration_loss(model, s, s + 1.0, torch.ones_like(s))
    by_hand = sum((th**2).sum(dim=(1, 2)) for th in out["theta_2"].values()).mean()
    torch.testing.assert_close(terms["theta"], 0.01 * by_hand)
    assert terms["theta"] > 0.01 * terms["flow"]
    # the term trains the meta-learner (encoder and hypernetwork), never the learner's own weights
    model.zero_grad()
    torch.manual_seed(1)  # the same sampled centres in both passes
    registration_loss(model, s, s + 1.0, torch.ones_like(s))[0].backward()
    with_term = {n: p.grad.clone() for n, p in model.named_parameters() if p.grad is not None}
    assert "theta" not in registration_loss(_model(), s, s + 1.0, torch.ones_like(s))[1]
    plain = dataclasses.replace(model.config.loss, theta_weight=0.0)
    model.zero_grad()
    torch.manual_seed(1)
    registration_loss(model, s, s + 1.0, torch.ones_like(s), weights=plain)[0].backward()
    changed = {
        n for n, p in model.named_parameters() if n in with_term and not torch.equal(with_term[n], p.grad)
    }
    assert not any(n.startswith("learner.") for n in changed)
    assert {n for n in with_term if n.startswith("hyper.")} <= changed


def test_unsupervised_mode_needs_no_ground_truth():
    model = _model(flow_weight=0.0, chamfer_weight=1.0)
    s = torch.randn(2, 128, 3) * 5
    total, terms, _ = registration_loss(model, s, s + 0.5)
    assert "flow" not in terms and "chamfer" in terms
    total.backward()
    with pytest.raises(ValueError, match="flow_gt"):
        registration_loss(_model(), s, s)


def test_cycle_pass_leaves_batchnorm_running_statistics_alone():
    model = _model()
    bn = model.learner.sa1.mlp.norms[0]
    s = torch.randn(2, 128, 3) * 5
    model(s, s + 1)
    before = bn.running_mean.clone()
    with frozen_batchnorm_statistics(model):
        model(s * 3, s)
    assert torch.equal(bn.running_mean, before)
    assert bn.momentum == 0.1
