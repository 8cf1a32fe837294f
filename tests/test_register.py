"""metareg.register: shapes for any N and M, results in the input's units (the normalisation
contract), the rigid iterations and polish, the quality report, the checkpoint lookup, the
picture and the command line."""

import argparse
import warnings

import numpy as np
import pytest
import torch
from picture_checks import centroid, hue_masks, read_rgb
from torch import nn

import metareg.register as reg
from metareg.cli import main as cli_main
from metareg.core.config import preset
from metareg.core.meta import MetaRegistration
from metareg.engine.checkpoint import save_checkpoint
from metareg.io import read_points, write_points
from metareg.refine import rotation_angle_deg
from metareg.register import normalisation, register, resolve_checkpoint
from metareg.register_cli import EXIT_POOR, add_parser, run
from metareg.viz import render_registration

pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def tiny():
    torch.manual_seed(0)
    model = MetaRegistration(preset("tiny")).eval()
    # Random non-zero theta_2, so the meta-learner takes part (its last layer starts at zero).
    with torch.no_grad():
        model.hyper.basis.normal_(0, 0.05)
    return model


@pytest.fixture(scope="module")
def checkpoint(tiny, tmp_path_factory):
    path = tmp_path_factory.mktemp("ckpt") / "tiny.pt"
    save_checkpoint(path, {"config": tiny.config.to_dict(), "model": tiny.state_dict(), "step": 0})
    return path


def _clouds(N=300, M=200, seed=0):
    g = np.random.default_rng(seed)
    return g.normal(size=(N, 3)), g.normal(size=(M, 3)) + [0.3, 0.0, -0.2]


class RigidFlow(nn.Module):
    """Stands in for a trained model: predicts exactly the flow of x -> R x + t in model space."""

    def __init__(self, R, t):
        super().__init__()
        self.config = preset("tiny")
        self.R, self.t = torch.as_tensor(R, dtype=torch.float32), torch.as_tensor(t, dtype=torch.float32)
        self.dummy = nn.Parameter(torch.zeros(1))

    def forward(self, source, target):
        return {"flow": source @ self.R.T + self.t - source}


class NearestFlow(nn.Module):
    """Stands in for a model that only half-knows the answer: each source point flows to its
    nearest target point. Iterated with a robust fit this is ICP, which closes a small rotation
    exactly, so the iteration loop, its frames and units can be checked against the truth."""

    def __init__(self):
        super().__init__()
        self.config = preset("tiny")
        self.dummy = nn.Parameter(torch.zeros(1))

    def forward(self, source, target):
        d = torch.cdist(source, target)
        return {"flow": target[0, d[0].argmin(1)][None] - source}


def _rotation(ax, ay, az):
    from metareg.data.modelnet import euler_to_matrix

    return euler_to_matrix(ax, ay, az).astype(np.float64)


# --------------------------------------------------------------------------------------------------
# The function
# --------------------------------------------------------------------------------------------------
def test_shapes_for_n_not_m(tiny):
    s, t = _clouds(300, 200)
    r = register(s, t, model=tiny)
    assert r.flow.shape == (300, 3) and r.warped.shape == (300, 3)
    np.testing.assert_allclose(r.warped, s + r.flow)
    assert r.num_points == 128 and r.samplings == 3 and r.R is None
    assert np.isfinite(r.warped_rms)


def test_fewer_points_than_the_model_takes_warns(tiny):
    s, t = _clouds(50, 1000)
    with pytest.warns(UserWarning, match="source has 50 points, fewer than the 128"):
        r = register(s, t, model=tiny)
    assert r.flow.shape == (50, 3) and r.samplings == 1


def test_scaling_both_inputs_scales_the_flow(tiny):
    # The normalisation contract: results come back in the input's units.
    s, t = _clouds()
    r = register(s, t, model=tiny, rigid=True)
    big = register(s * 1000, t * 1000, model=tiny, rigid=True)
    tol = 1e-6 * np.abs(r.flow).max()
    np.testing.assert_allclose(big.flow, 1000 * r.flow, rtol=0, atol=1000 * tol)
    np.testing.assert_allclose(big.R, r.R, atol=1e-6)
    np.testing.assert_allclose(big.t, 1000 * r.t, atol=1000 * tol)
    assert big.quality.rms == pytest.approx(1000 * r.quality.rms, rel=1e-4)
    assert big.quality.inlier_fraction == r.quality.inlier_fraction


def test_moving_both_inputs_leaves_the_flow(tiny):
    s, t = _clouds()
    r = register(s, t, model=tiny)
    far = register(s + [1e5, -2e4, 3e3], t + [1e5, -2e4, 3e3], model=tiny)
    np.testing.assert_allclose(far.flow, r.flow, atol=1e-6 * np.abs(r.flow).max())


def test_same_seed_same_result_and_samplings_average(tiny):
    s, t = _clouds()
    a, b = register(s, t, model=tiny, seed=4), register(s, t, model=tiny, seed=4)
    np.testing.assert_array_equal(a.flow, b.flow)
    assert register(s, t, model=tiny, samplings=1).samplings == 1


def _flow_truth(s, R, t_model):
    """The user-space flow of a model predicting x -> R x + t_model in model space (register's
    frame x -> (x - c) * scale): R (x - c) - (x - c) + t_model / scale."""
    center, scale = normalisation(s)
    return (s - center) @ R.T - (s - center) + t_model / scale


def test_flow_mode_returns_the_models_flow_with_its_sign_and_size():
    # Exactly num_points source points: every one is sampled, so each gets the model's own flow,
    # carried back to the user's units (far from the origin, 40 units across).
    s, _, R, _ = _posed(n=128, angles=(0.2, -0.3, 0.25))
    t_model = np.array([1.0, -2.0, 0.5])
    truth = _flow_truth(s, R, t_model)
    r = register(s, s + truth, model=RigidFlow(R, t_model))
    assert np.linalg.norm(truth, axis=1).min() > 1.0  # a motion of several units at every point
    np.testing.assert_allclose(r.flow, truth, rtol=0, atol=1e-5 * np.abs(truth).max())
    np.testing.assert_allclose(r.warped, s + truth, rtol=0, atol=1e-5 * np.abs(truth).max())


def test_flow_mode_seed_draws_the_sampling_and_carries_the_flow_to_the_rest(monkeypatch):
    # 1000 source points, one sampling of 128: the sampled points keep the model's exact flow,
    # the others get the inverse-distance mix of their 3 nearest sampled neighbours' flows. Another
    # seed draws other points.
    s, _, R, _ = _posed(n=1000, angles=(0.2, -0.3, 0.25))
    t_model = np.array([1.0, -2.0, 0.5])
    truth = _flow_truth(s, R, t_model)
    target = (s + truth)[:700]
    drawn = []
    original = reg._sample_indices

    def recording(n, k, rng):
        idx = original(n, k, rng)
        if n == len(s):  # the source's sampling (the target has another size)
            drawn.append(idx)
        return idx

    monkeypatch.setattr(reg, "_sample_indices", recording)
    flows = [register(s, target, model=RigidFlow(R, t_model), seed=seed, samplings=1).flow for seed in (0, 1)]
    assert len(drawn) == 2 and len(set(drawn[0]) ^ set(drawn[1])) > 100
    size = np.linalg.norm(truth, axis=1)
    for flow, idx in zip(flows, drawn):
        err = np.linalg.norm(flow - truth, axis=1)
        rest = np.setdiff1d(np.arange(len(s)), idx)
        assert err[idx].max() < 1e-5 * size.max()
        # Interpolating a linear field between neighbours a few units apart: a few % off, the
        # right way (a negated flow would be 200 % off).
        assert np.median(err[rest] / size[rest]) < 0.2
        assert (err[rest] > 1e-3 * size.max()).mean() > 0.5  # ... and not by a copy of the truth
    assert np.abs(flows[0] - flows[1]).max() > 1e-2 * size.max()


def test_normalisation_is_the_training_frame():
    # The tool model's training pairs are normalised by this very function (metareg.data.posed).
    from metareg.data.posed import register_frame

    assert normalisation is register_frame
    s, _ = _clouds()
    center, scale = normalisation(s * 7 + 3)
    x = (s * 7 + 3 - center) * scale
    np.testing.assert_allclose(x.mean(0), 0, atol=1e-12)
    # The robust radius: the 90th percentile of the distances, over 0.82, is 10.
    assert np.quantile(np.linalg.norm(x, axis=1), 0.9) / 0.82 == pytest.approx(10.0)
    # Outliers in the cloud's bounding cube (as P.O.) barely change it; the largest radius
    # would shrink the shape by a fifth.
    g = np.random.default_rng(2)
    with_outliers = np.vstack([s, g.uniform(s.min(0), s.max(0), (6, 3))])
    assert normalisation(with_outliers)[1] == pytest.approx(normalisation(s)[1], rel=0.03)


def _posed(seed=1, n=128, angles=(0.3, -0.5, 0.8)):
    g = np.random.default_rng(seed)
    s = g.normal(size=(n, 3)) * [40, 25, 10] + [500, -20, 7]
    R, t = _rotation(*angles), np.array([12.0, -3.0, 40.0])
    return s, s @ R.T + t, R, t


def test_one_application_of_a_perfect_model_is_exact():
    # Source of exactly num_points points: every one is sampled, so the fit sees the exact flow.
    s, target, R, t = _posed()
    # register starts with the centroids on each other and shows the model the source centred
    # where it then lies; the target being the source moved, what is left is R about the centroid.
    model = RigidFlow(R, np.zeros(3))
    r = register(s, target, model=model, rigid=True, refine="none", iterations=1)
    np.testing.assert_allclose(r.R, R, atol=1e-6)
    np.testing.assert_allclose(r.t, t, atol=1e-3)
    np.testing.assert_allclose(r.transform[:3, :3], R, atol=1e-6)
    np.testing.assert_allclose(r.transform[3], [0, 0, 0, 1])
    np.testing.assert_allclose(r.warped, target, atol=1e-3)
    assert r.quality.inlier_fraction == 1.0 and r.quality.rms < 1e-3 and r.iterations == 1


def test_iterations_close_what_one_application_leaves():
    # A nearest-point flow gets a 6-degree rotation only partly right in one application; the
    # loop re-predicts from where the source now lies until the update is below the tolerance.
    s, target, R, t = _posed(angles=(0.2, -0.15, 0.2), n=128)
    one = register(s, target, model=NearestFlow(), rigid=True, refine="none", iterations=1)
    many = register(
        s, target, model=NearestFlow(), rigid=True, refine="none", iterations=50, tolerance_deg=1e-4
    )
    err_one = rotation_angle_deg(one.R.T @ R)
    err_many = rotation_angle_deg(many.R.T @ R)
    assert err_one > 0.5 and err_many < 1e-3, (err_one, err_many)
    assert many.converged and 1 < many.iterations < 50 and len(many.history) == many.iterations
    np.testing.assert_allclose(many.t, t, atol=1e-3 * np.abs(s).max())


def test_polish_finishes_and_reports_its_start():
    s, target, R, t = _posed(angles=(0.15, -0.1, 0.12), n=400)
    target = target + np.random.default_rng(3).normal(0, 0.05, target.shape)
    # A model that predicts nothing: the network start is the identity, the polish does the work.
    zero = RigidFlow(np.eye(3), np.zeros(3))
    raw = register(s, target, model=zero, rigid=True, refine="none")
    done = register(s, target, model=zero, rigid=True, refine="icp")
    assert rotation_angle_deg(raw.R.T @ R) > 10
    assert rotation_angle_deg(done.R.T @ R) < 0.5
    assert done.refine == "icp" and done.start in ("network", "identity") and done.icp_iterations >= 1
    assert done.quality.inlier_fraction > raw.quality.inlier_fraction


def test_poor_alignment_warns():
    s, _, _, _ = _posed(n=300)
    # Another cloud altogether: a thin ring where the source is a blob.
    a = np.random.default_rng(5).uniform(0, 2 * np.pi, 300)
    other = np.stack([np.cos(a), np.sin(a), 0 * a], 1) * 200 + [9000, 0, 0]
    with pytest.warns(UserWarning, match=r"the alignment looks poor: only \d+\.\d % of the source points"):
        r = register(s, other, model=RigidFlow(np.eye(3), np.zeros(3)), rigid=True, refine="none")
    assert r.poor and r.quality.inlier_fraction < 0.5


def test_large_clouds_are_measured_on_a_subset():
    g = np.random.default_rng(0)
    s = g.normal(size=(5000, 3))
    r = register(
        s, s + 0.01, model=RigidFlow(np.eye(3), np.zeros(3)), rigid=True, refine="none", max_points=1000
    )
    assert r.quality.evaluated == 1000 and r.warped.shape == (5000, 3)


def test_bad_options_name_the_argument(tiny):
    s, t = _clouds()
    with pytest.raises(ValueError, match="refine must be 'icp' or 'none', got 'sharp'"):
        register(s, t, model=tiny, rigid=True, refine="sharp")
    with pytest.raises(ValueError, match="iterations must be at least 1"):
        register(s, t, model=tiny, rigid=True, iterations=0)
    with pytest.raises(ValueError, match="inlier_threshold must be positive"):
        register(s, t, model=tiny, inlier_threshold=-1.0)


@pytest.mark.parametrize(
    "source, target, message",
    [
        (np.zeros((0, 3)), np.ones((5, 3)), "source is an empty cloud"),
        (np.ones((5, 3)), np.zeros((0, 3)), "target is an empty cloud"),
        (np.ones((5, 2)), np.ones((5, 3)), r"source must be an \(N, 3\) array"),
        (np.array([[0, 0, 0], [1, np.nan, 0]]), np.ones((5, 3)), "source has 1 points with NaN"),
        (np.ones((5, 3)), np.array([[np.inf, 0, 0]]), "target has 1 points with NaN or infinite"),
        (np.ones((5, 3)), np.ones((5, 3)), "source is degenerate"),
    ],
)
def test_bad_arrays_name_the_argument(tiny, source, target, message):
    with pytest.raises(ValueError, match=message):
        register(source, target, model=tiny)


def test_checkpoint_lookup(checkpoint, tmp_path, monkeypatch):
    monkeypatch.setattr(reg, "DEFAULT_CHECKPOINT", tmp_path / "pretrained" / "cpu_synthshapes.pt")
    with pytest.raises(FileNotFoundError, match="No checkpoint was given .* none is shipped yet"):
        resolve_checkpoint(None)
    with pytest.raises(FileNotFoundError, match="nope.pt does not exist"):
        resolve_checkpoint(tmp_path / "nope.pt")
    assert resolve_checkpoint(checkpoint) == checkpoint
    monkeypatch.setattr(reg, "DEFAULT_CHECKPOINT", checkpoint)
    assert resolve_checkpoint(None) == checkpoint
    s, t = _clouds(128, 150)
    assert register(s, t).flow.shape == (128, 3)  # the default file, loaded


def _check_registration_picture(path, size):
    """Before (left half): source red and target green, no blue; after (right half): warped blue
    and target green, no red; ``size`` (width, height) pixels. Returns the colour masks."""
    rgb = read_rgb(path)
    assert rgb.shape[:2] == (size[1], size[0])
    masks = hue_masks(rgb)
    half = rgb.shape[1] // 2
    left = {k: m[:, :half] for k, m in masks.items()}
    right = {k: m[:, half:] for k, m in masks.items()}
    assert left["red"].mean() > 1e-3 and left["green"].mean() > 1e-3 and not left["blue"].any()
    assert right["blue"].mean() > 1e-3 and right["green"].mean() > 1e-3 and not right["red"].any()
    return left, right


def test_render_matplotlib_draws_each_cloud_where_it_lies(tmp_path):
    # The source lies 4 units off the target; the "warped" cloud is another sampling of the
    # target's blob, so after the registration blue sits on green and before red does not.
    # (The pyvista picture is checked by the command-line test below.)
    g = np.random.default_rng(0)
    t = g.normal(size=(300, 3))
    s, w = g.normal(size=(300, 3)) + [4.0, 0.0, 0.0], g.normal(size=(300, 3))
    path = render_registration(s, t, w, tmp_path / "pic.png", backend="matplotlib")
    size = (1200, 600)
    left, right = _check_registration_picture(path, size)
    # One camera for both panels: the target is drawn at the same place in each half.
    assert np.abs(centroid(left["green"]) - centroid(right["green"])).max() < 0.02 * size[0]
    assert np.abs(centroid(right["blue"]) - centroid(right["green"])).max() < 0.03 * size[0]
    assert np.abs(centroid(left["red"]) - centroid(left["green"])).max() > 0.06 * size[0]


# --------------------------------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------------------------------
def _parse(argv):
    parser = argparse.ArgumentParser()
    add_parser(parser.add_subparsers(dest="command"))
    return parser.parse_args(["register", *argv])


def test_cli_writes_every_file(checkpoint, tmp_path, capsys):
    s, t = _clouds(300, 250)
    colors = np.random.default_rng(0).random((300, 3))
    write_points(tmp_path / "src.pcd", s, colors)
    write_points(tmp_path / "tgt.xyz", t)
    out, flow, T, pic = (tmp_path / n for n in ("warped.pcd", "flow.npy", "T.txt", "pic.png"))
    argv = [str(tmp_path / "src.pcd"), str(tmp_path / "tgt.xyz"), "--checkpoint", str(checkpoint)]
    argv += ["--out", str(out), "--flow", str(flow), "--transform", str(T), "--render", str(pic)]
    assert run(_parse(argv)) == 0
    printed = capsys.readouterr().out
    assert "rigid transform" in printed and "quality: RMS distance to the target" in printed
    assert "polish: point-to-plane ICP" in printed
    warped = read_points(out)
    v = np.load(flow)
    assert v.shape == (300, 3) and v.dtype == np.float32
    np.testing.assert_allclose(warped["points"], s + v, atol=1e-5)
    np.testing.assert_allclose(warped["colors"], colors, atol=0.5 / 255 + 1e-6)
    matrix = np.loadtxt(T)
    assert matrix.shape == (4, 4) and np.allclose(matrix[3], [0, 0, 0, 1])
    np.testing.assert_allclose(matrix[:3, :3] @ matrix[:3, :3].T, np.eye(3), atol=1e-9)
    _check_registration_picture(pic, (1600, 800) if read_rgb(pic).shape[1] == 1600 else (1200, 600))


def test_cli_mesh_source_writes_ply_by_default(checkpoint, tmp_path, monkeypatch):
    v = np.array([[x, y, z] for x in (0, 2.0) for y in (0, 1.0) for z in (0, 3.0)])
    quads = [[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]]
    off = "OFF\n8 6 0\n" + "".join(" ".join(map(str, p)) + "\n" for p in v)
    (tmp_path / "box.off").write_text(off + "".join("4 " + " ".join(map(str, q)) + "\n" for q in quads))
    np.save(tmp_path / "tgt.npy", _clouds(10, 400)[1])
    monkeypatch.chdir(tmp_path)
    argv = ["box.off", "tgt.npy", "--checkpoint", str(checkpoint), "--mesh-points", "500", "--no-progress"]
    assert run(_parse(argv)) == 0
    assert read_points(tmp_path / "box.warped.ply")["points"].shape == (500, 3)


def test_cli_errors(checkpoint, tmp_path, monkeypatch, capsys):
    np.save(tmp_path / "a.npy", _clouds(200)[0])
    with pytest.raises(ValueError, match=r"--out .*w\.obj: '\.obj' is a mesh format"):
        run(_parse([str(tmp_path / "a.npy"), str(tmp_path / "a.npy"), "--out", str(tmp_path / "w.obj")]))
    monkeypatch.setattr(reg, "DEFAULT_CHECKPOINT", tmp_path / "none.pt")
    with pytest.raises(FileNotFoundError, match="none is shipped yet"):
        run(_parse([str(tmp_path / "a.npy"), str(tmp_path / "a.npy")]))
    # The command line prints one line naming the file and exits with 2.
    argv = [
        "register",
        str(tmp_path / "missing.ply"),
        str(tmp_path / "a.npy"),
        "--checkpoint",
        str(checkpoint),
    ]
    assert cli_main(argv) == 2
    assert "missing.ply does not exist" in capsys.readouterr().err
    with pytest.raises(ValueError, match="--min-inliers must be a share between 0 and 1"):
        run(
            _parse(
                [
                    str(tmp_path / "a.npy"),
                    str(tmp_path / "a.npy"),
                    "--checkpoint",
                    str(checkpoint),
                    "--min-inliers",
                    "40",
                ]
            )
        )


def test_cli_min_inliers_exit_status(checkpoint, tmp_path, capsys):
    s, _ = _clouds(300, 10)
    np.save(tmp_path / "a.npy", s)
    np.save(tmp_path / "far.npy", s[:, [0, 1]] @ [[1, 0, 0], [0, 0, 0]] * 50 + [1e4, 0, 0])  # a flat line
    argv = [
        str(tmp_path / "a.npy"),
        str(tmp_path / "far.npy"),
        "--checkpoint",
        str(checkpoint),
        "--rigid",
        "--refine",
        "none",
        "--out",
        str(tmp_path / "w.npy"),
    ]
    assert run(_parse(argv)) == 0  # a poor result alone is a warning ...
    assert "warning: the alignment looks poor" in capsys.readouterr().out
    assert run(_parse([*argv, "--min-inliers", "0.5"])) == EXIT_POOR  # ... and an error on request
    assert "fewer than --min-inliers 50 %" in capsys.readouterr().err


def test_no_point_count_warning_for_large_enough_clouds(tiny):
    s, t = _clouds(300, 200)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # An untrained model's result is poor, and says so; nothing else may warn.
        warnings.filterwarnings("ignore", message="the alignment looks poor")
        register(s, t, model=tiny)


def test_colour_model_needs_features():
    import dataclasses

    cfg = preset("tiny")
    cfg = dataclasses.replace(cfg, learner=dataclasses.replace(cfg.learner, in_features=3))
    model = MetaRegistration(cfg).eval()
    s, t = _clouds(150, 140)
    with pytest.raises(ValueError, match="takes 3 feature channels per point"):
        register(s, t, model=model)
    g = np.random.default_rng(0)
    r = register(s, t, model=model, source_features=g.random((150, 3)), target_features=g.random((140, 3)))
    assert r.flow.shape == (150, 3)
    with pytest.raises(ValueError, match=r"source_features must have shape \(150, 3\)"):
        register(s, t, model=model, source_features=g.random((10, 3)), target_features=g.random((140, 3)))


def test_choose_keeps_the_equal_fit_nearest_the_network():
    flip = _rotation(np.pi, 0, 0)  # a box's symmetry: this pose fits as well as the true one
    near = _rotation(0.01, 0, 0)
    cands = [
        {"start": "network", "robust_cost": 0.100, "R": near},
        {"start": "principal axes 2", "robust_cost": 0.098, "R": flip},
        {"start": "identity", "robust_cost": 0.600, "R": np.eye(3)},
    ]
    chosen = reg._choose(cands, np.eye(3))
    assert chosen["start"] == "network" and reg._alternatives(cands, chosen) == 1
    # A clearly better fit elsewhere wins: the network's estimate only breaks ties.
    cands[1]["robust_cost"] = 0.05
    chosen = reg._choose(cands, np.eye(3))
    assert chosen["start"] == "principal axes 2" and reg._alternatives(cands, chosen) == 0
    # register chooses among its first three starts only; a better fit among the principal-axes
    # starts is counted as another pose that fits as well, a worse one is not.
    kept = reg._choose([cands[0], cands[2]], np.eye(3))
    assert kept["start"] == "network" and reg._alternatives(cands, kept) == 1
    cands[1]["robust_cost"] = 0.2
    assert reg._alternatives(cands, kept) == 0


def test_symmetric_shape_keeps_the_network_pose_and_warns():
    from test_refine import _box_surface

    g = np.random.default_rng(4)
    # A box has three 180-degree symmetries; source and target are independent samplings of it.
    s = _box_surface(600, g, size=(40.0, 20.0, 10.0))
    R, t = _rotation(0.2, -0.1, 0.15), np.array([5.0, -2.0, 3.0])
    target = _box_surface(2000, g, size=(40.0, 20.0, 10.0)) @ R.T + t
    with pytest.warns(UserWarning, match=r"the pose is ambiguous: \d other pose"):
        r = register(s, target, model=RigidFlow(R, np.zeros(3)), rigid=True, iterations=1)
    assert rotation_angle_deg(r.R.T @ R) < 1.0 and r.alternatives >= 1
    assert len(r.candidates) == 3 + reg.SCREEN_KEEP + reg.NETWORK_STARTS
    assert {"start", "robust_cost", "R"} <= set(r.candidates[0])
