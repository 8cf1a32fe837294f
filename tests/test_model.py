"""The learner, the meta-learner and the properties the paper's method rests on."""

import dataclasses
import math

import pytest
import torch

from metareg.core import ops
from metareg.core.config import LearnerConfig, MetaConfig, preset
from metareg.core.layers import MetaLinear, PairGroupNorm, SetConv, SharedMLP, reuse_neighbourhoods
from metareg.core.learner import RegistrationLearner
from metareg.core.meta import HyperNetwork, MetaRegistration, TaskEncoder
from metareg.core.metrics import flow_metrics


def _tiny(**meta):
    cfg = preset("tiny")
    return dataclasses.replace(cfg, meta=dataclasses.replace(cfg.meta, **meta)) if meta else cfg


def _pair(B=2, N=128, M=None, seed=0):
    g = torch.Generator().manual_seed(seed)
    s = (torch.rand(B, N, 3, generator=g) * 2 - 1) * 10
    t = (torch.rand(B, M or N, 3, generator=g) * 2 - 1) * 10
    return s, t


def _random_theta_2(shapes, B, scale=0.05, seed=1):
    g = torch.Generator().manual_seed(seed)
    return {k: torch.randn(B, o, i, generator=g) * scale for k, (o, i) in shapes.items()}


# ---------------------------------------------------------------- the layer table
def test_paper_learner_matches_flownet3d_weight_counts():
    # FACTS.md §1: conv weights (no bias) of FlowNet3D with colour input, ~1.23 M parameters.
    learner = RegistrationLearner(LearnerConfig(in_features=3))
    shapes = learner.layer_shapes()

    def block(prefix):
        return sum(o * i for k, (o, i) in shapes.items() if k.startswith(prefix + "."))

    assert block("sa1") == 3264 and block("sa2") == 16576 and block("fe") == 65920
    assert block("sa3") == 65920 and block("sa4") == 262912
    assert abs(sum(p.numel() for p in learner.parameters()) - 1.23e6) < 0.01e6


def test_default_meta_layers_are_every_layer_of_the_learner_as_in_the_paper():
    """g1, g2 and all of g3 (set up-convs, feature propagation and the head) get a theta_2."""
    model = MetaRegistration(preset("cpu"))
    keys = list(model.hyper.layer_shapes)
    linears = [m.key for m in model.learner.modules() if isinstance(m, MetaLinear)]
    assert keys == linears
    groups = {"sa1", "sa2", "sa3", "sa4", "fe", "su1", "su2", "su3", "fp", "head"}
    assert {k.split(".")[0] for k in keys} == groups
    assert model.hyper.num_weights == sum(o * i for o, i in model.hyper.layer_shapes.values())
    # the narrower reading stays a knob: without feature propagation and the head
    cfg = preset("cpu")
    narrow = dataclasses.replace(cfg, meta=dataclasses.replace(cfg.meta, meta_layers=("sa*", "fe.*", "su*")))
    narrow_keys = MetaRegistration(narrow).hyper.layer_shapes
    assert {k.split(".")[0] for k in narrow_keys} == groups - {"fp", "head"}


def test_forward_shapes_with_unequal_point_counts_and_colour():
    cfg = dataclasses.replace(
        preset("tiny"), learner=dataclasses.replace(preset("tiny").learner, in_features=3)
    )
    model = MetaRegistration(cfg).eval()
    s, t = _pair(B=2, N=150, M=97)
    out = model(s, t, torch.rand(2, 150, 3), torch.rand(2, 97, 3))
    assert out["flow"].shape == (2, 150, 3)
    assert out["recon_s"].shape == (2, cfg.meta.recon_points, 3)
    assert out["latent_s"].shape == (2, cfg.meta.latent_dim)
    with pytest.raises(ValueError, match="source_features"):
        model(s, t)


# ---------------------------------------------------------------- theta_1 + theta_2
def test_set_conv_reuses_neighbourhoods_only_of_the_same_unmodified_cloud():
    conv = SetConv(8, 0.8, 4, 0, [8])
    xyz, _ = _pair(N=40)
    with reuse_neighbourhoods(conv):
        centres, idx = conv.neighbourhoods(xyz)
        assert conv.neighbourhoods(xyz)[0] is centres
        equal_values = conv.neighbourhoods(xyz.clone())[0]
        assert equal_values is not centres and torch.equal(equal_values, centres)
        xyz.mul_(2.0)  # in place: the remembered centres are stale
        torch.testing.assert_close(conv.neighbourhoods(xyz)[0], 2.0 * centres)
    assert conv._memo is None and conv.neighbourhoods(xyz)[0] is not centres


def test_reused_neighbourhoods_give_the_same_cycle_pass_with_fewer_samplings(monkeypatch):
    # The training loss's two passes, (S, G) then (S + v, S): inside reuse_neighbourhoods set
    # convs 1 and 2 sample S once; flows and every parameter gradient stay bit-identical.
    model = MetaRegistration(_tiny()).train()
    s, t = _pair()
    calls = []
    fps = ops.farthest_point_sample
    monkeypatch.setattr(ops, "farthest_point_sample", lambda *a: calls.append(a[1]) or fps(*a))

    def two_passes():
        torch.manual_seed(3)  # the VAE's samples
        flow = model(s, t)["flow"]
        back = model(s + flow.detach(), s)["flow"]
        loss = (flow + back).square().sum()
        return [flow, back, *torch.autograd.grad(loss, list(model.parameters()), allow_unused=True)]

    plain, plain_calls = two_passes(), list(calls)
    calls.clear()
    with reuse_neighbourhoods(model):
        reused = two_passes()
    c = model.config.learner
    assert sorted(plain_calls) == sorted([*calls, c.npoint[0], c.npoint[1]])
    for a, b in zip(plain, reused):
        assert (a is None and b is None) or torch.equal(a, b)


def test_meta_linear_adds_the_per_pair_delta():
    layer = MetaLinear(4, 3)
    layer.key = "x"
    x = torch.randn(2, 5, 4)
    delta = torch.randn(2, 3, 4)
    y = layer(x, {"x": delta})
    for b in range(2):
        torch.testing.assert_close(y[b], x[b] @ (layer.weight + delta[b]).t())


def test_bn_and_relu_on_every_layer_but_the_output_layer():
    mlp = SharedMLP(3, (8, 8, 2), last_is_output=True)
    assert [type(n).__name__ for n in mlp.norms] == ["BatchNorm1d", "BatchNorm1d", "Identity"]
    assert [layer.bias is not None for layer in mlp.layers] == [False, False, True]
    out = mlp(torch.randn(2, 50, 3))
    assert (out < 0).any()  # no ReLU on the output layer


@pytest.mark.parametrize("train", [True, False])
def test_zero_theta_2_is_bit_identical_to_the_baseline(train):
    learner = RegistrationLearner(preset("tiny").learner)
    learner.train(train)
    s, t = _pair()
    zeros = {k: torch.zeros(2, o, i) for k, (o, i) in learner.layer_shapes().items()}
    torch.manual_seed(0)
    base = learner(s, t)
    torch.manual_seed(0)
    assert torch.equal(learner(s, t, zeros), base)


def test_fresh_meta_model_starts_as_the_f3d_baseline():
    cfg = preset("tiny")
    meta = MetaRegistration(cfg).eval()
    f3d = MetaRegistration(dataclasses.replace(cfg, meta=dataclasses.replace(cfg.meta, enabled=False))).eval()
    f3d.learner.load_state_dict(meta.learner.state_dict())
    s, t = _pair()
    out = meta(s, t)
    assert all(float(v.detach().abs().max()) == 0.0 for v in out["theta_2"].values())
    assert torch.equal(out["flow"], f3d(s, t)["flow"])
    assert set(f3d(s, t)) == {"flow"}  # F3D: the same learner, no meta-learner outputs


def test_theta_2_changes_the_prediction():
    learner = RegistrationLearner(preset("tiny").learner).eval()
    s, t = _pair()
    theta = _random_theta_2(learner.meta_layer_shapes(("sa*", "fe.*", "su*")), 2)
    assert not torch.allclose(learner(s, t), learner(s, t, theta))


def test_theta_2_with_wrong_shape_is_refused():
    learner = RegistrationLearner(preset("tiny").learner)
    s, t = _pair()
    bad = {"sa1.0": torch.zeros(3, *learner.layer_shapes()["sa1.0"])}
    with pytest.raises(ValueError, match="sa1.0"):
        learner(s, t, bad)


# ---------------------------------------------------------------- the hypernetwork
def test_full_and_factorized_modes_give_the_same_effective_weights():
    torch.manual_seed(0)
    meta_cfg = preset("tiny").meta
    learner = RegistrationLearner(preset("tiny").learner).eval()
    shapes = learner.meta_layer_shapes(meta_cfg.meta_layers)
    fact = HyperNetwork(meta_cfg, shapes).eval()
    full = HyperNetwork(dataclasses.replace(meta_cfg, mode="full"), shapes).eval()
    with torch.no_grad():  # a trained-looking factorized f2, then its literal equivalent
        fact.basis.normal_(0, 0.1)
        fact.bias.normal_(0, 0.01)
        full.trunk.load_state_dict(fact.trunk.state_dict())
        weight, bias = fact.as_full_weights()
        full.out.weight.copy_(weight)
        full.out.bias.copy_(bias)
    zs, zg = torch.randn(2, meta_cfg.latent_dim), torch.randn(2, meta_cfg.latent_dim)
    a, b = fact(zs, zg), full(zs, zg)
    assert list(a) == list(b) == list(shapes)
    for key in shapes:
        torch.testing.assert_close(a[key], b[key], rtol=1e-5, atol=1e-6)
    s, t = _pair()
    torch.testing.assert_close(learner(s, t, a), learner(s, t, b), rtol=1e-4, atol=1e-5)


def test_unflatten_lays_out_layers_in_order():
    shapes = {"a": (2, 3), "b": (1, 2)}
    hyper = HyperNetwork(dataclasses.replace(preset("tiny").meta, mode="full"), shapes)
    flat = torch.arange(8.0).view(1, 8)
    theta = hyper.unflatten(flat)
    assert torch.equal(theta["a"][0], torch.arange(6.0).view(2, 3))
    assert torch.equal(theta["b"][0], torch.tensor([[6.0, 7.0]]))


def test_full_mode_refuses_at_paper_width_with_the_numbers():
    cfg = dataclasses.replace(preset("paper").meta, mode="full")
    shapes = RegistrationLearner(preset("paper").learner).meta_layer_shapes(cfg.meta_layers)
    w = sum(o * i for o, i in shapes.values())
    with pytest.raises(ValueError) as err:
        HyperNetwork(cfg, shapes)
    message = str(err.value)
    assert f"{w:,}" in message and "GiB" in message and "full_max_params" in message
    need = int(message.split(" needs ")[1].split(" ")[0].replace(",", ""))
    assert need > 2048 * w  # the last FC alone


def test_theta_2_of_a_pair_does_not_depend_on_its_batch():
    hyper = HyperNetwork(preset("tiny").meta, {"a": (2, 3)})
    with torch.no_grad():
        hyper.basis.normal_()
    zs, zg = torch.randn(4, 16), torch.randn(4, 16)
    alone = hyper(zs[:1], zg[:1])["a"]  # a batch of one trains too
    together = hyper(zs, zg)["a"][:1]
    torch.testing.assert_close(alone, together)
    hyper.eval()
    torch.testing.assert_close(hyper(zs[:1], zg[:1])["a"], alone)  # and evaluates the same


def test_theta_2_depends_on_the_targets_encoding():
    # A pair's weights come from both clouds' codes: another target gives another theta_2 for
    # the same source, and theta_2 is f2(L_S, L_G) with each code in its own place.
    torch.manual_seed(0)
    model = MetaRegistration(preset("tiny")).eval()
    with torch.no_grad():
        model.hyper.basis.normal_(0, 0.05)  # its last layer starts at zero
    s, t = _pair(B=1, seed=3)
    other = t.flip(-1) * 0.5  # another shape
    a, b = model.encode_task(s, t), model.encode_task(s, other)
    assert not torch.allclose(a["latent_g"], b["latent_g"])
    torch.testing.assert_close(a["latent_s"], b["latent_s"])
    for key, theta in a["theta_2"].items():  # 4-9 % of each layer's largest weight here
        assert (theta - b["theta_2"][key]).abs().max() > 0.01 * theta.abs().max(), key
    by_hand = model.hyper(model.encoder(s)["mean"], model.encoder(t)["mean"])  # eval: latent = mean
    swapped = model.hyper(model.encoder(t)["mean"], model.encoder(s)["mean"])
    for key, theta in a["theta_2"].items():
        torch.testing.assert_close(theta, by_hand[key])
        assert (theta - swapped[key]).abs().max() > 0.01 * theta.abs().max(), key
    # ... and so does the flow of the same source.
    flow = model(s, t)["flow"]
    assert (flow - model(s, other)["flow"]).abs().max() > 1e-3 * flow.abs().max()


def _flows_with_pair_0_scaled(learner, shapes):
    """The flows of three pairs before and after pair 0's effective weights of the first
    meta-learned layer are scaled by 100: (before, after), each (3, N, 3)."""
    s, t = _pair(B=3)
    theta = _random_theta_2(shapes, 3)
    key = next(iter(shapes))
    w1 = next(m.weight for m in learner.modules() if isinstance(m, MetaLinear) and m.key == key)
    scaled = {k: v.clone() for k, v in theta.items()}
    scaled[key][0] = 100 * (w1 + theta[key][0]) - w1
    with torch.no_grad():
        return learner(s, t, theta), learner(s, t, scaled)


@pytest.mark.parametrize("pair_scale", [False, True])
def test_pair_scale_keeps_one_pair_from_taking_over_the_batch_norms(pair_scale):
    # Pair 0's effective weights of the first meta-learned layer scaled by 100: with the paper's
    # shared batch norm the other pairs' flows change (their statistics are now pair 0's); with
    # meta.pair_scale every pair's flow stays what it was, pair 0's own included.
    model = MetaRegistration(_tiny(pair_scale=pair_scale)).train()
    learner = model.learner
    shapes = learner.meta_layer_shapes(model.config.meta.meta_layers)
    before, after = _flows_with_pair_0_scaled(learner, shapes)
    others_same = torch.allclose(before[1:], after[1:], atol=1e-4)
    assert others_same == pair_scale
    if pair_scale:
        torch.testing.assert_close(after[0], before[0], atol=1e-4, rtol=1e-4)


def test_pair_scale_leaves_the_f3d_baseline_alone():
    # no theta_2, nothing to rescale: F3D is the paper's learner whatever meta.pair_scale says
    def f3d(pair_scale):
        return MetaRegistration(_tiny(enabled=False, pair_scale=pair_scale)).train()

    with_flag, paper = f3d(True), f3d(False)
    paper.learner.load_state_dict(with_flag.learner.state_dict())
    s, t = _pair()
    torch.manual_seed(0)
    a = with_flag(s, t)["flow"]
    torch.manual_seed(0)
    assert torch.equal(a, paper(s, t)["flow"])


def test_pair_group_norm_is_group_norm_over_each_pairs_points():
    # slow reference: torch's group norm on (B, C, points), one pair at a time
    norm = PairGroupNorm(12, 4)
    with torch.no_grad():
        norm.weight.uniform_(0.5, 2)
        norm.bias.uniform_(-1, 1)
    y = torch.randn(3, 5, 7, 12) * 3 + 1
    expected = torch.stack(
        [
            torch.nn.functional.group_norm(p.reshape(-1, 12).t().unsqueeze(0), 4, norm.weight, norm.bias)
            .squeeze(0)
            .t()
            .reshape(5, 7, 12)
            for p in y
        ]
    )
    torch.testing.assert_close(norm(y), expected, atol=1e-5, rtol=1e-5)
    assert [PairGroupNorm.groups_for(c) for c in (64, 48, 12, 7)] == [32, 16, 4, 1]


def test_group_norm_keeps_one_pair_from_taking_over_and_only_in_meta_layers():
    # As with pair_scale above: pair 0's effective weights of a meta-learned layer scaled by 100.
    # With meta.norm 'group' the other pairs' flows stay what they were.
    model = MetaRegistration(_tiny(norm="group", meta_layers=("sa*",))).train()
    learner = model.learner
    shapes = learner.meta_layer_shapes(model.config.meta.meta_layers)
    kinds = {
        layer.key: type(norm).__name__
        for m in learner.modules()
        if isinstance(m, SharedMLP)
        for layer, norm in zip(m.layers, m.norms)
    }
    assert {kinds[k] for k in shapes} == {"PairGroupNorm"}
    assert {v for k, v in kinds.items() if k not in shapes} <= {"BatchNorm1d", "Identity"}
    before, after = _flows_with_pair_0_scaled(learner, shapes)
    torch.testing.assert_close(before[1:], after[1:], atol=1e-4, rtol=1e-4)
    # F3D has no meta-learned layer: its batch norms stay whatever meta.norm says
    f3d = MetaRegistration(_tiny(enabled=False, norm="group"))
    assert not any(isinstance(m, PairGroupNorm) for m in f3d.modules())


def test_theta2_warmup_schedule():
    meta = MetaConfig(theta2_warmup=4)
    assert [meta.theta2_scale(s) for s in (0, 3, 4, 5, 6, 8, 100)] == [0, 0, 0, 0.25, 0.5, 1, 1]
    assert MetaConfig().theta2_scale(0) == 1.0
    cfg = _tiny(theta2_warmup=4)
    with pytest.raises(ValueError, match="meta.theta2_warmup = 4 steps off"):
        dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, steps=7)).validate()
    with pytest.raises(ValueError, match="meta.theta2_warmup must be >= 0"):
        MetaConfig(theta2_warmup=-1).validate()
    with pytest.raises(ValueError, match="meta.norm must be 'batch' or 'group'"):
        MetaConfig(norm="layer").validate()


# ---------------------------------------------------------------- the task encoder
def test_task_encoder_samples_while_training_and_uses_the_mean_in_eval():
    enc = TaskEncoder(MetaConfig(latent_dim=8, encoder_widths=(8, 8, 16), recon_points=32))
    cloud = torch.randn(3, 40, 3)
    out = enc(cloud)
    assert out["mean"].shape == out["log_std"].shape == out["latent"].shape == (3, 8)
    assert out["recon"].shape == (3, 32, 3)
    assert not torch.equal(out["latent"], out["mean"])
    enc.eval()
    out = enc(cloud)
    assert torch.equal(out["latent"], out["mean"])
    # The encoder is permutation invariant (max-pool over points).
    perm = torch.randperm(40)
    torch.testing.assert_close(enc(cloud[:, perm])["mean"], out["mean"])


# ---------------------------------------------------------------- gradients and training
def test_gradients_reach_theta_1_and_both_meta_learner_networks():
    from metareg.core.losses import registration_loss

    torch.manual_seed(0)
    cfg = preset("tiny")
    cfg = dataclasses.replace(cfg, loss=dataclasses.replace(cfg.loss, recon_weight=0.0, kl_weight=0.0))
    model = MetaRegistration(cfg)
    s, t = _pair(B=3)
    opt = torch.optim.Adam(model.parameters(), 1e-2)
    for _ in range(2):  # the first step moves f2's zero-initialised basis off zero
        opt.zero_grad()
        loss, _, _ = registration_loss(model, s, t, t[:, :128] - s, None)
        loss.backward()
        opt.step()
    # Only the flow and cycle terms are on: the encoder can be reached only through theta_2.
    for name, part in (("learner", model.learner), ("encoder", model.encoder), ("hypernetwork", model.hyper)):
        grads = [p.grad for n, p in part.named_parameters() if "decoder" not in n and "log_std" not in n]
        assert all(g is not None for g in grads), name
        assert all(float(g.abs().sum()) > 0 for g in grads), name


def _rigid_pair(N, seed):
    g = torch.Generator().manual_seed(seed)
    s = torch.randn(N, 3, generator=g)
    s = s / s.norm(dim=-1, keepdim=True) * (0.5 + 0.5 * torch.rand(N, 1, generator=g))
    ang = torch.deg2rad(torch.rand(3, generator=g) * 45)
    cx, cy, cz = torch.cos(ang)
    sx, sy, sz = torch.sin(ang)
    rx = torch.tensor([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = torch.tensor([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = torch.tensor([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    R = rz @ ry @ rx
    tr = torch.rand(3, generator=g) - 0.5
    moved = s @ R.t() + tr
    return s * 10, moved[torch.randperm(N, generator=g)] * 10, (moved - s) * 10


@pytest.mark.slow
def test_tiny_model_overfits_one_rigid_pair():
    # The cycle term asks one pair's network to also learn the reverse task (S + v, S), which
    # slows a single-pair overfit several-fold; it is checked on its own in test_losses.py.
    torch.manual_seed(0)
    cfg = preset("tiny")
    model = MetaRegistration(dataclasses.replace(cfg, loss=dataclasses.replace(cfg.loss, cycle_weight=0.0)))
    s, t, gt = _rigid_pair(128, seed=3)
    s, t, gt = s.expand(2, -1, -1), t.expand(2, -1, -1), gt.expand(2, -1, -1)
    from metareg.core.losses import registration_loss

    opt = torch.optim.Adam(model.parameters(), 3e-3)
    model.eval()
    with torch.no_grad():
        start = flow_metrics(model(s, t)["flow"], gt)["epe"].mean().item()
    model.train()
    for _ in range(300):
        opt.zero_grad()
        loss, _, _ = registration_loss(model, s, t, gt, None)
        loss.backward()
        opt.step()
    model.eval()
    with torch.no_grad():
        end = flow_metrics(model(s, t)["flow"], gt)["epe"].mean().item()
    assert end < 0.25 and end < 0.05 * start, (start, end)
    assert math.isfinite(end)
