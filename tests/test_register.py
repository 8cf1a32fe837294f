"""metareg.register: shapes for any N and M, results in the input's units (the normalisation
contract), the rigid fit, the checkpoint lookup, the picture and the command line."""

import argparse
import warnings

import numpy as np
import pytest
import torch
from torch import nn

import metareg.register as reg
from metareg.checkpoint import save_checkpoint
from metareg.config import preset
from metareg.io import read_points, write_points
from metareg.meta import MetaRegistration
from metareg.register import add_parser, normalisation, register, render_registration, resolve_checkpoint, run


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    # On small tensors intra-op threading costs more than it gains (here: batch norm on 2 threads
    # took ~10 ms a call against ~20 us on one), which would make these tests ten times slower.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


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
    assert big.residual == pytest.approx(1000 * r.residual, rel=1e-4)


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


def test_normalisation_is_the_training_frame():
    s, _ = _clouds()
    center, scale = normalisation(s * 7 + 3)
    x = (s * 7 + 3 - center) * scale
    np.testing.assert_allclose(x.mean(0), 0, atol=1e-12)
    assert np.linalg.norm(x, axis=1).max() == pytest.approx(10.0)


def test_rigid_fit_on_a_perfect_flow_is_exact():
    # Source of exactly num_points points: every one is sampled, so the carried flow is exact.
    g = np.random.default_rng(1)
    s = g.normal(size=(128, 3)) * 40 + [500, -20, 7]
    R, t = _rotation(0.3, -0.5, 0.8), np.array([12.0, -3.0, 40.0])
    target = s @ R.T + t
    # x' = R x + t in user units is x' -> R x + (R c + t - c) scale in model space.
    c, scale = normalisation(s)
    model = RigidFlow(R, (R @ c + t - c) * scale)
    r = register(s, target, model=model, rigid=True)
    np.testing.assert_allclose(r.R, R, atol=1e-6)
    np.testing.assert_allclose(r.t, t, atol=1e-3)
    np.testing.assert_allclose(r.transform[:3, :3], R, atol=1e-6)
    np.testing.assert_allclose(r.transform[3], [0, 0, 0, 1])
    assert r.residual < 1e-3 and r.rigid_rms < 1e-3 and r.warped_rms < 1e-3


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


def test_render_matplotlib(tmp_path):
    s, t = _clouds(200, 150)
    path = render_registration(s, t, s + 0.1, tmp_path / "pic.png", backend="matplotlib")
    assert path.stat().st_size > 10_000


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
    assert "rigid transform" in printed and "rigid residual" in printed
    warped = read_points(out)
    v = np.load(flow)
    assert v.shape == (300, 3) and v.dtype == np.float32
    np.testing.assert_allclose(warped["points"], s + v, atol=1e-5)
    np.testing.assert_allclose(warped["colors"], colors, atol=0.5 / 255 + 1e-6)
    matrix = np.loadtxt(T)
    assert matrix.shape == (4, 4) and np.allclose(matrix[3], [0, 0, 0, 1])
    np.testing.assert_allclose(matrix[:3, :3] @ matrix[:3, :3].T, np.eye(3), atol=1e-9)
    assert pic.stat().st_size > 10_000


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
    # The standalone entry point prints one line naming the file and exits with 2.
    assert (
        reg.main([str(tmp_path / "missing.ply"), str(tmp_path / "a.npy"), "--checkpoint", str(checkpoint)])
        == 2
    )
    assert "missing.ply does not exist" in capsys.readouterr().err


def test_no_warning_for_large_enough_clouds(tiny):
    s, t = _clouds(300, 200)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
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
