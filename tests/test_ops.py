"""Point ops against slow, obviously-correct loop references, and their gradients."""

import pytest
import torch

from metareg.core import ops


def _cloud(B, N, seed, scale=1.0, dtype=torch.float32):
    g = torch.Generator().manual_seed(seed)
    return (torch.rand(B, N, 3, generator=g, dtype=dtype) * 2 - 1) * scale


# ---------------------------------------------------------------- slow references (plain loops)
def fps_reference(xyz, npoint):
    B, N, _ = xyz.shape
    out = []
    for b in range(B):
        chosen = [0]
        dist = [float("inf")] * N
        for _ in range(1, npoint):
            last = xyz[b, chosen[-1]]
            for j in range(N):
                d = float(((xyz[b, j] - last) ** 2).sum())
                dist[j] = min(dist[j], d)
            best = max(range(N), key=lambda j: (dist[j], -j))  # farthest, lowest index on ties
            chosen.append(best)
        out.append(chosen)
    return torch.tensor(out)


def ball_query_reference(query, points, radius, nsample):
    B, S, _ = query.shape
    N = points.shape[1]
    out = torch.zeros(B, S, nsample, dtype=torch.long)
    for b in range(B):
        for s in range(S):
            hits = [j for j in range(N) if float(((points[b, j] - query[b, s]) ** 2).sum()) < radius**2]
            if not hits:  # documented fallback: the nearest point
                d = ((points[b] - query[b, s]) ** 2).sum(-1)
                hits = [int(d.argmin())]
            hits = hits[:nsample]
            hits += [hits[0]] * (nsample - len(hits))
            out[b, s] = torch.tensor(hits)
    return out


def knn_reference(query, points, k):
    B, S, _ = query.shape
    out = torch.zeros(B, S, k, dtype=torch.long)
    for b in range(B):
        for s in range(S):
            d = [(float(((points[b, j] - query[b, s]) ** 2).sum()), j) for j in range(points.shape[1])]
            out[b, s] = torch.tensor([j for _, j in sorted(d)[:k]])
    return out


def interpolate_reference(query, points, values):
    B, S, _ = query.shape
    out = torch.zeros(B, S, values.shape[-1], dtype=values.dtype)
    for b in range(B):
        for s in range(S):
            d = ((points[b] - query[b, s]) ** 2).sum(-1).sqrt()
            idx = d.argsort()[:3]
            w = 1.0 / d[idx].clamp_min(1e-10)
            w = w / w.sum()
            out[b, s] = (values[b, idx] * w[:, None]).sum(0)
    return out


# ---------------------------------------------------------------- comparisons
@pytest.mark.parametrize("B,N,npoint", [(1, 1, 1), (2, 37, 11), (3, 64, 64)])
def test_fps_matches_reference(B, N, npoint):
    xyz = _cloud(B, N, seed=N)
    assert torch.equal(ops.farthest_point_sample(xyz, npoint), fps_reference(xyz, npoint))


def test_fps_breaks_ties_by_lowest_index():
    # Integer coordinates make many squared distances exactly equal.
    g = torch.Generator().manual_seed(5)
    xyz = torch.randint(0, 4, (2, 50, 3), generator=g).float()
    assert torch.equal(ops.farthest_point_sample(xyz, 20), fps_reference(xyz, 20))


def test_fps_torch_loop_matches_reference():
    # The loop that runs on GPUs runs on the CPU for half-precision clouds; integer coordinates
    # are exact in bfloat16, so its indices must equal the reference's (ties included).
    g = torch.Generator().manual_seed(6)
    xyz = torch.randint(0, 4, (2, 50, 3), generator=g).float()
    assert torch.equal(ops.farthest_point_sample(xyz.bfloat16(), 20), fps_reference(xyz, 20))


def test_fps_selects_distinct_points_and_spreads():
    xyz = _cloud(2, 200, seed=1)
    idx = ops.farthest_point_sample(xyz, 50)
    for b in range(2):
        assert len(set(idx[b].tolist())) == 50


@pytest.mark.parametrize("radius,nsample", [(0.3, 8), (0.6, 5), (2.0, 16), (0.05, 4)])
def test_ball_query_matches_reference(radius, nsample):
    points = _cloud(2, 60, seed=3)
    query = points[:, :10] + 0.01  # near but not on the cloud: some balls are sparse
    got = ops.ball_query(query, points, radius, nsample)
    assert torch.equal(got, ball_query_reference(query, points, radius, nsample))


def test_ball_query_first_in_index_order_not_nearest():
    # Points along a line: the nearest to the query is index 3, but index 0 comes first.
    points = torch.tensor([[[0.0, 0, 0], [0.5, 0, 0], [0.9, 0, 0], [1.0, 0, 0], [5.0, 0, 0]]])
    query = torch.tensor([[[1.0, 0, 0]]])
    got = ops.ball_query(query, points, radius=1.1, nsample=2)
    assert got.tolist() == [[[0, 1]]]
    padded = ops.ball_query(query, points, radius=0.2, nsample=3)  # hits: 2 (0.9), 3 (1.0)
    assert padded.tolist() == [[[2, 3, 2]]]


def test_ball_query_empty_balls_and_more_neighbours_than_points():
    points = _cloud(2, 6, seed=8)
    query = torch.cat([points[:, :3], points[:, :2] + 5.0], dim=1)  # the last two balls are empty
    got = ops.ball_query(query, points, 0.9, 10)  # K = 10 > N = 6
    assert torch.equal(got, ball_query_reference(query, points, 0.9, 10))
    assert torch.equal(got[:, 3:, 0], ops.knn(query[:, 3:], points, 1)[..., 0])


@pytest.mark.parametrize(
    "device",
    ["cpu", pytest.param("cuda", marks=pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA"))],
)
def test_searches_ignore_bfloat16_autocast(device):
    # Mixed precision must not reach the distances: in bfloat16 a quarter of these balls and
    # 40 % of these kNN entries changed (on the CPU).
    points = _cloud(2, 2048, seed=9, scale=2.0).to(device)
    query = points[:, :256]
    exact = ops.ball_query(query, points, 0.5, 16), ops.knn(query, points, 8)
    with torch.autocast(device, dtype=torch.bfloat16):
        mixed = ops.ball_query(query, points, 0.5, 16), ops.knn(query, points, 8)
    assert all(torch.equal(a, b) for a, b in zip(exact, mixed))


def test_ball_query_chunking_changes_nothing():
    points = _cloud(2, 300, seed=4)
    query = points[:, :100]
    full = ops.ball_query(query, points, 0.4, 12)
    tiny_budget = ops.ball_query(query, points, 0.4, 12, chunk_bytes=300 * 4 * 2 * 3 * 7)  # 7 queries/chunk
    assert torch.equal(full, tiny_budget)


@pytest.mark.parametrize("k", [1, 4, 20])
def test_knn_matches_reference(k):
    points = _cloud(2, 40, seed=5)
    query = _cloud(2, 13, seed=6)
    assert torch.equal(ops.knn(query, points, k), knn_reference(query, points, k))
    chunked = ops.knn(query, points, k, chunk_bytes=40 * 4 * 2 * 3)  # one query per chunk
    assert torch.equal(chunked, knn_reference(query, points, k))


def test_knn_distances_are_squared_euclidean():
    points = _cloud(1, 30, seed=7, dtype=torch.float64)
    query = _cloud(1, 5, seed=8, dtype=torch.float64)
    idx, d2 = ops.knn(query, points, 3, return_distance=True)
    ref = ((ops.group(points, idx) - query.unsqueeze(2)) ** 2).sum(-1)
    torch.testing.assert_close(d2, ref)


def test_group_gathers_per_batch():
    values = torch.arange(2 * 5 * 2, dtype=torch.float32).view(2, 5, 2)
    idx = torch.tensor([[[4, 0]], [[1, 1]]])
    out = ops.group(values, idx)
    assert out.shape == (2, 1, 2, 2)
    assert torch.equal(out[0, 0, 0], values[0, 4]) and torch.equal(out[1, 0, 1], values[1, 1])


def test_group_gradient():
    values = torch.randn(2, 6, 3, dtype=torch.float64, requires_grad=True)
    idx = torch.randint(0, 6, (2, 4, 3))
    assert torch.autograd.gradcheck(lambda v: ops.group(v, idx), (values,))


def test_three_interpolate_matches_reference_and_gradient():
    points = _cloud(2, 25, seed=9, dtype=torch.float64)
    query = _cloud(2, 11, seed=10, dtype=torch.float64)
    values = torch.randn(2, 25, 4, dtype=torch.float64, requires_grad=True)
    torch.testing.assert_close(
        ops.three_interpolate(query, points, values), interpolate_reference(query, points, values)
    )
    assert torch.autograd.gradcheck(lambda v: ops.three_interpolate(query, points, v), (values,))


def test_three_interpolate_reproduces_linear_field():
    # Inverse-distance weights are a convex combination, so a linear field f(x) = A x + b is
    # reproduced exactly at the data points, and elsewhere within |A| * (distance to the
    # farthest of the 3 neighbours); constants are reproduced everywhere.
    g = torch.Generator().manual_seed(0)
    ax = torch.linspace(-1, 1, 9, dtype=torch.float64)
    grid = torch.stack(torch.meshgrid(ax, ax, ax, indexing="ij"), -1).view(1, -1, 3)
    A = torch.randn(3, 2, generator=g, dtype=torch.float64)
    b = torch.randn(2, generator=g, dtype=torch.float64)
    field = grid @ A + b
    at_points = ops.three_interpolate(grid[:, :50], grid, field)
    torch.testing.assert_close(at_points, field[:, :50])
    query = (torch.rand(1, 40, 3, generator=g, dtype=torch.float64) * 2 - 1) * 0.9
    err = (ops.three_interpolate(query, grid, field) - (query @ A + b)).norm(dim=-1)
    _, d2 = ops.knn(query, grid, 3, return_distance=True)
    bound = torch.linalg.matrix_norm(A, ord=2) * d2[..., -1].sqrt()
    assert (err <= bound + 1e-12).all()
    const = torch.full((1, grid.shape[1], 1), 3.25, dtype=torch.float64)
    torch.testing.assert_close(
        ops.three_interpolate(query, grid, const), torch.full((1, 40, 1), 3.25).double()
    )


def test_three_interpolate_with_fewer_than_three_points_weights_the_distinct_ones():
    # Two points at x = 0 and x = 1 carrying 0 and 1. By hand, inverse-distance weights: the
    # midpoint (distances 0.5, 0.5) gets 0.5 of each; x = 0.25 (distances 0.25, 0.75) gets
    # 4 / (4 + 4/3) = 0.75 of the near point and 0.25 of the far one, so the value 0.25. Counting
    # the nearest neighbour twice would give 1/3 and 1/7 of the far value instead.
    points = torch.tensor([[[0.0, 0, 0], [1.0, 0, 0]]], dtype=torch.float64)
    values = torch.tensor([[[0.0], [1.0]]], dtype=torch.float64)
    query = torch.tensor([[[0.5, 0, 0], [0.25, 0, 0], [0.75, 0, 0], [1.0, 0, 0]]], dtype=torch.float64)
    out = ops.three_interpolate(query, points, values)
    torch.testing.assert_close(out[0, :, 0], torch.tensor([0.5, 0.25, 0.75, 1.0], dtype=torch.float64))
    idx, w = ops.three_nn(query, points)
    assert idx.shape == w.shape == (1, 4, 3)
    torch.testing.assert_close(w[0, 0], torch.tensor([0.5, 0.5, 0.0], dtype=torch.float64))
    torch.testing.assert_close(w[0, 1], torch.tensor([0.75, 0.25, 0.0], dtype=torch.float64))
    # One point: every query takes its value whole.
    one = ops.three_interpolate(query, points[:, :1], torch.tensor([[[2.5]]], dtype=torch.float64))
    torch.testing.assert_close(one, torch.full((1, 4, 1), 2.5, dtype=torch.float64))
    _, w1 = ops.three_nn(query, points[:, :1])
    torch.testing.assert_close(w1[..., 0], torch.ones(1, 4, dtype=torch.float64))


def test_nearest_neighbor_gradient_matches_brute_force():
    a = _cloud(2, 9, seed=11, dtype=torch.float64).requires_grad_()
    b = _cloud(2, 7, seed=12, dtype=torch.float64).requires_grad_()
    d, _ = ops.nearest_neighbor(a, b)
    brute = ((a.unsqueeze(2) - b.unsqueeze(1)) ** 2).sum(-1).min(-1).values
    torch.testing.assert_close(d, brute)
    assert torch.autograd.gradcheck(lambda x, y: ops.nearest_neighbor(x, y)[0], (a, b))


def test_large_cloud_search_respects_memory_budget(monkeypatch):
    # 16384 points: a full distance matrix would be 1 GiB per batch element. Every search goes
    # through _expanded_distance; record the largest block it ever materialises.
    largest = []
    original = ops._expanded_distance

    def recording(query, points):
        partial, qq = original(query, points)
        largest.append(partial.numel() * partial.element_size())
        return partial, qq

    monkeypatch.setattr(ops, "_expanded_distance", recording)
    points = _cloud(2, 16384, seed=13, scale=10)
    budget = 32 * 2**20
    idx = ops.knn(points, points, 4, chunk_bytes=budget)
    ops.ball_query(points[:, :4096], points, 0.5, 8, chunk_bytes=budget)
    assert max(largest) <= budget, f"a search held {max(largest) / 2**20:.0f} MiB of distances"
    assert (idx[..., 0] == torch.arange(16384)).all()  # every point is its own nearest neighbour


def test_bad_arguments_raise_clear_errors():
    pts = _cloud(1, 10, seed=0)
    with pytest.raises(ValueError, match="npoint"):
        ops.farthest_point_sample(pts, 11)
    with pytest.raises(ValueError, match=r"\(B, N, 3\)"):
        ops.knn(pts[0], pts, 2)
    with pytest.raises(ValueError, match="radius"):
        ops.ball_query(pts, pts, -1.0, 4)
    with pytest.raises(ValueError, match="chunk_bytes"):
        ops.knn(pts, pts, 2, chunk_bytes=0)
