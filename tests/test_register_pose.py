"""metareg.register in any pose: the rotation hypotheses over SO(3), their screen and the warning
when even the best of them fits poorly."""

import argparse
import warnings

import numpy as np
import pytest
import torch
from torch import nn

import metareg.register as reg
from metareg.core.config import preset
from metareg.data.modelnet import euler_to_matrix
from metareg.refine import estimate_normals, icp_batch, rotation_angle_deg, rotation_grid
from metareg.register import register
from metareg.register_cli import EXIT_POOR, add_parser, run

pytestmark = pytest.mark.usefixtures("one_thread")


class ZeroFlow(nn.Module):
    """A model that predicts no motion: whatever register finds, its hypotheses and polish found."""

    def __init__(self):
        super().__init__()
        self.config = preset("tiny")
        self.dummy = nn.Parameter(torch.zeros(1))

    def forward(self, source, target):
        return {"flow": torch.zeros_like(source)}


def _boxes(n, rng, parts, normals=False):
    """Points (n, 3) uniform on the surfaces of boxes (size (3,), centre (3,)) pieced together;
    with ``normals`` also every point's outward face normal (n, 3)."""
    sizes = np.array([p[0] for p in parts], dtype=float)
    areas = 2 * (sizes[:, 0] * sizes[:, 1] + sizes[:, 1] * sizes[:, 2] + sizes[:, 0] * sizes[:, 2])
    which = rng.choice(len(parts), n, p=areas / areas.sum())
    out, normal = np.empty((n, 3)), np.zeros((n, 3))
    for k, (size, centre) in enumerate(parts):
        m = which == k
        size = np.asarray(size, dtype=float)
        faces = np.array([size[1] * size[2], size[0] * size[2], size[0] * size[1]]).repeat(2)
        face = rng.choice(6, m.sum(), p=faces / faces.sum())
        p = rng.uniform(-0.5, 0.5, (m.sum(), 3)) * size
        axis = face // 2
        p[np.arange(m.sum()), axis] = np.where(face % 2, 0.5, -0.5) * size[axis]
        out[m] = p + centre
        normal[np.flatnonzero(m), axis] = np.where(face % 2, 1.0, -1.0)
    return (out, normal) if normals else out


# A block with a tab on one corner and a post under another: no rotation maps it onto itself.
LOPSIDED = [((40.0, 20.0, 10.0), (0.0, 0.0, 0.0)), ((10.0, 10.0, 15.0), (15.0, 5.0, 12.5)),
            ((6.0, 6.0, 6.0), (-12.0, -7.0, -8.0))]  # fmt: skip


def _lopsided_pair(R, seed=0, n=(800, 1200)):
    g = np.random.default_rng(seed)
    t = np.array([120.0, -40.0, 75.0])
    return _boxes(n[0], g, LOPSIDED), _boxes(n[1], g, LOPSIDED) @ R.T + t, t


def test_rotation_grid_covers_so3():
    grid = rotation_grid()
    assert grid.shape == (60, 3, 3)
    np.testing.assert_allclose(grid[0], np.eye(3), atol=1e-12)
    np.testing.assert_allclose(
        np.einsum("hji,hjk->hik", grid, grid), np.broadcast_to(np.eye(3), grid.shape), atol=1e-9
    )
    assert np.allclose(np.linalg.det(grid), 1.0)
    # Every rotation within 44.3 degrees of a grid rotation: a sample of random ones.
    q = np.random.default_rng(0).normal(size=(2000, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    X = np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], 1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], 1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], 1),
        ],
        1,
    )
    cos = (np.einsum("aij,bij->ab", X, grid).max(axis=1) - 1) / 2
    assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 44.5
    turned = rotation_grid(turned=True)
    cos = (np.einsum("aij,bij->ab", X, np.concatenate([grid, turned])).max(axis=1) - 1) / 2
    assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 40.0


def test_icp_batch_matches_one_start_at_a_time():
    from scipy.spatial import cKDTree

    from metareg.refine import icp

    R = euler_to_matrix(*np.radians([10.0, -8.0, 6.0]))
    s, target, t = _lopsided_pair(R)
    tree = cKDTree(target)
    normals = estimate_normals(target, tree=tree)
    starts = np.stack([np.eye(3), euler_to_matrix(0.1, 0.0, 0.0)])
    t0 = np.stack([t, t + 1.0])
    Rb, tb = icp_batch(s, starts, t0, tree, normals, iterations=5)
    for h in range(2):
        R1, t1, _ = icp(s, target, starts[h], t0[h], max_iterations=5, tolerance=0.0, target_tree=tree,
                        target_normals=normals)  # fmt: skip
        np.testing.assert_allclose(Rb[h], R1, atol=1e-9)
        np.testing.assert_allclose(tb[h], t1, atol=1e-7)


def test_icp_batch_keeps_a_start_whose_system_is_singular(monkeypatch):
    """One start whose 6 x 6 system cannot be solved (too few matches) must not stop the others:
    it stays where it is, the others move as they would alone."""
    from scipy.spatial import cKDTree

    import metareg.refine as refine

    R = euler_to_matrix(*np.radians([10.0, -8.0, 6.0]))
    s, target, t = _lopsided_pair(R)
    tree = cKDTree(target)
    normals = estimate_normals(target, tree=tree)
    starts, t0 = np.stack([np.eye(3), np.eye(3)]), np.stack([t, t + 1.0])
    expected = icp_batch(s, starts, t0, tree, normals, iterations=1)
    solve = np.linalg.solve

    def singular_second(a, b):
        if a.ndim == 3 or np.allclose(a, first_system[1]):
            raise np.linalg.LinAlgError("Singular matrix")
        return solve(a, b)

    moved = np.einsum("hij,nj->hni", starts, s) + t0[:, None]
    d, j = tree.query(moved.reshape(-1, 3))
    d, j = d.reshape(2, -1), j.reshape(2, -1)
    w = (d <= 2.5 * np.median(d, axis=1, keepdims=True)).astype(float)
    n = normals[j]
    A = np.concatenate([np.cross(moved, n), n], axis=2) * w[..., None]
    first_system = np.einsum(
        "hni,hnj->hij", A, np.concatenate([np.cross(moved, n), n], axis=2)
    ) + 1e-9 * np.eye(6)
    monkeypatch.setattr(refine.np.linalg, "solve", singular_second)
    Rb, tb = icp_batch(s, starts, t0, tree, normals, iterations=1)
    np.testing.assert_allclose(Rb[0], expected[0][0], atol=1e-9)
    np.testing.assert_allclose(Rb[1], np.eye(3))
    np.testing.assert_allclose(tb[1], t0[1])


@pytest.mark.parametrize(
    "axis, degrees", [((1.0, 0.0, 0.0), 170.0), ((0.0, 1.0, 0.0), 180.0), ((1.0, -1.0, 2.0), 150.0)]
)
def test_any_rotation_is_recovered(axis, degrees):
    """Turned by 150-180 degrees and moved far: the old starts (network, centroids, identity)
    all lie 150 degrees or more away; the hypotheses over SO(3) reach it."""
    from scipy.spatial.transform import Rotation

    R = Rotation.from_rotvec(np.radians(degrees) * np.asarray(axis) / np.linalg.norm(axis)).as_matrix()
    s, target, t = _lopsided_pair(R)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # neither poor nor ambiguous: a lopsided shape has one pose
        r = register(s, target, model=ZeroFlow(), rigid=True)
    assert rotation_angle_deg(r.R.T @ R) < 0.5, (r.start, rotation_angle_deg(r.R.T @ R))
    assert np.linalg.norm(r.t - t) < 0.5  # the object is 40 across
    assert r.quality.inlier_fraction > 0.8 and not r.poor and r.alternatives == 0
    assert r.start.startswith(("rotation", "principal axes", "matched", "network from"))


def _parse(argv):
    parser = argparse.ArgumentParser()
    add_parser(parser.add_subparsers(dest="command"))
    return parser.parse_args(["register", *argv])


@pytest.mark.parametrize("network", [False, True], ids=["default", "with-the-shipped-network"])
def test_cli_recovers_a_half_turn(tmp_path, capsys, network):
    if network and not reg.DEFAULT_CHECKPOINT.is_file():
        pytest.skip("the tool model is not shipped in this checkout")
    R = euler_to_matrix(np.pi, 0.3, -0.2)  # about 180 degrees
    s, target, t = _lopsided_pair(R, seed=3)
    np.save(tmp_path / "s.npy", s)
    np.save(tmp_path / "t.npy", target)
    argv = [str(tmp_path / "s.npy"), str(tmp_path / "t.npy"), "--rigid", "--out", str(tmp_path / "w.npy")]
    argv += ["--network"] if network else []
    assert run(_parse([*argv, "--transform", str(tmp_path / "T.txt"), "--min-inliers", "0.8"])) == 0
    T = np.loadtxt(tmp_path / "T.txt")
    assert rotation_angle_deg(T[:3, :3].T @ R) < 0.5
    printed = capsys.readouterr().out
    assert "warning" not in printed and ("network: " in printed) == network


def test_a_pair_that_fits_in_no_pose_warns_after_searching_all_of_them(tmp_path, capsys):
    """A block against a long rod: no rotation puts one on the other. All 64 hypotheses are
    screened and the best kept beside the three local starts, the best still fits poorly, and
    register says so; with --min-inliers the command fails."""
    g = np.random.default_rng(1)
    s = _boxes(800, g, LOPSIDED)
    rod = _boxes(1200, g, [((200.0, 4.0, 4.0), (0.0, 0.0, 0.0))])
    with pytest.warns(UserWarning, match="the alignment looks poor"):
        r = register(s, rod, model=ZeroFlow(), rigid=True)
    # (the three local starts, the screened hypotheses and the network's runs from them)
    assert r.poor and len(r.candidates) == 3 + reg.SCREEN_KEEP + reg.NETWORK_STARTS
    np.save(tmp_path / "s.npy", s)
    np.save(tmp_path / "rod.npy", rod)
    argv = [str(tmp_path / "s.npy"), str(tmp_path / "rod.npy"), "--rigid", "--out", str(tmp_path / "w.npy")]
    assert run(_parse([*argv, "--min-inliers", "0.5"])) == EXIT_POOR
    captured = capsys.readouterr()
    assert "warning: the alignment looks poor" in captured.out and "fewer than --min-inliers" in captured.err


def test_a_partial_overlap_that_fits_is_not_called_poor():
    """A scan of a whole object against a scan of one side of it: fewer than half of the source
    points have a counterpart, yet where they overlap the surfaces lie on each other. No
    warning when the pose is right; the same overlap in a wrong pose is poor."""
    from scipy.spatial.transform import Rotation

    from metareg.refine import alignment_quality

    g = np.random.default_rng(7)
    R = Rotation.from_rotvec(np.radians(120.0) * np.array([0.6, 0.0, 0.8])).as_matrix()
    s, whole_t = _boxes(3000, g, LOPSIDED), _boxes(4000, g, LOPSIDED)
    t = np.array([10.0, 20.0, -5.0])
    target = whole_t[whole_t[:, 1] > 3.0] @ R.T + t  # the block's back with the tab
    with warnings.catch_warnings():
        # (a block's faces slide along each other: the pose may be called ambiguous, never poor)
        warnings.filterwarnings("error", message="the alignment looks poor")
        r = register(s, target, model=ZeroFlow(), rigid=True)
    assert rotation_angle_deg(r.R.T @ R) < 1.0
    q = r.quality
    assert 0.2 < q.inlier_fraction < 0.5, q  # a partial overlap ...
    assert q.inlier_plane_rms < 0.2 * q.threshold and not r.poor  # ... that fits
    # The same source turned by 20 degrees about its centre: as few inliers, not on the surface.
    c = s.mean(axis=0)
    turn = Rotation.from_rotvec(np.radians(20.0) * np.array([0.0, 1.0, 0.0])).as_matrix()
    wrong = alignment_quality(((s - c) @ turn.T + c) @ r.R.T + r.t, target, q.threshold, plane=True)
    assert wrong.inlier_fraction < 0.5 and wrong.inlier_plane_rms > reg.PLANE_RMS_SHARE * q.threshold


def test_without_the_network_no_model_is_needed(tmp_path, capsys, monkeypatch):
    """Rigid mode's default reads no checkpoint: the shipped one is pointed at a missing file."""
    monkeypatch.setattr(reg, "DEFAULT_CHECKPOINT", tmp_path / "absent.pt")
    R = euler_to_matrix(2.8, -0.4, 1.1)  # about 160 degrees
    s, target, t = _lopsided_pair(R, seed=5)
    for r in (register(s, target, rigid=True), register(s, target, rigid=True, network=False)):
        assert rotation_angle_deg(r.R.T @ R) < 0.5 and r.iterations == 0 and r.history == []
        assert r.start != "network" and "network" not in {c["start"] for c in r.candidates}
    with pytest.raises(ValueError, match="network=False needs rigid=True and refine='icp'"):
        register(s, target, network=False)
    with pytest.raises(ValueError, match="network=False needs rigid=True and refine='icp'"):
        register(s, target, rigid=True, refine="none", network=False)
    with pytest.raises(ValueError, match="network=False uses no model"):
        register(s, target, model=ZeroFlow(), rigid=True, network=False)
    with pytest.raises(ValueError, match="only feed the network"):
        register(s, target, rigid=True, source_features=s, target_features=target)
    with pytest.raises(FileNotFoundError, match="absent.pt"):  # the network asked for: the model is read
        register(s, target, rigid=True, network=True)
    np.save(tmp_path / "s.npy", s)
    np.save(tmp_path / "t.npy", target)
    argv = [str(tmp_path / "s.npy"), str(tmp_path / "t.npy"), "--out", str(tmp_path / "w.npy")]
    assert run(_parse([*argv, "--transform", str(tmp_path / "T.txt")])) == 0
    assert rotation_angle_deg(np.loadtxt(tmp_path / "T.txt")[:3, :3].T @ R) < 0.5
    assert "no network;" in capsys.readouterr().out
    for extra in (["--rigid", "--network"], ["--rigid", "--checkpoint", str(tmp_path / "absent.pt")], []):
        with pytest.raises(FileNotFoundError):  # each of these uses the network
            run(_parse([*argv, *extra]))
