"""Point operations of the FlowNet3D family in plain PyTorch (any device, no compiled extension).

Conventions: clouds are ``(B, N, 3)``, features ``(B, N, C)``, neighbour indices ``(B, S, K)``
(int64) index into the N points of the same batch element.

Every search that needs pairwise distances works in chunks of query points so that at most
``chunk_bytes`` bytes of distances exist at once (per call, for the whole batch). A 16384-point
KITTI cloud would otherwise allocate a 16384 x 16384 float matrix (1 GiB) per batch element.
The default budget is :data:`DEFAULT_CHUNK_BYTES`; pass ``chunk_bytes`` to override it.

Neighbour *selection* carries no gradient (indices are discrete); gradients flow through
:func:`group` and :func:`three_interpolate`, which gather the differentiable coordinates and
features.
"""

from __future__ import annotations

import torch

__all__ = [
    "DEFAULT_CHUNK_BYTES",
    "square_distance",
    "farthest_point_sample",
    "ball_query",
    "knn",
    "group",
    "three_nn",
    "three_interpolate",
    "nearest_neighbor",
]

#: Distances materialised at once by one search call (bytes). 256 MiB keeps a KITTI-scale
#: (16384-point) search well inside a laptop's memory while leaving chunks large enough that the
#: per-chunk Python overhead is negligible.
DEFAULT_CHUNK_BYTES = 256 * 2**20


def _check_cloud(x: torch.Tensor, name: str) -> None:
    if x.dim() != 3 or x.shape[-1] != 3:
        raise ValueError(f"{name} must be a (B, N, 3) point cloud, got shape {tuple(x.shape)}.")


def _query_chunk(batch: int, num_points: int, chunk_bytes: int | None, itemsize: int = 4) -> int:
    """Number of query points per chunk so that (batch, chunk, num_points) distances fit the budget."""
    budget = DEFAULT_CHUNK_BYTES if chunk_bytes is None else int(chunk_bytes)
    if budget <= 0:
        raise ValueError(f"chunk_bytes must be positive, got {chunk_bytes}.")
    # A few temporaries of the same size live at once (distances, mask, keys): count three.
    return max(1, budget // (3 * itemsize * max(1, batch) * max(1, num_points)))


def _expanded_distance(query: torch.Tensor, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The two parts of |q - p|^2 = (|p|^2 - 2 q.p) + |q|^2: (B, S, N) and (B, S, 1).

    Searches rank and threshold on the first part against the second instead of finishing the
    distances: adding a per-query constant and clamping are two more passes over (B, S, N)
    values, and ranks within a query do not depend on them.
    """
    # The matmul expansion is several times faster than materialising (B, S, N, 3) differences.
    # At least float32 and never under autocast: in bfloat16 (8 significant bits) |p|^2 - 2 q.p
    # of metre-scale coordinates loses the centimetres that decide which points are neighbours.
    # (Clouds can arrive in bfloat16 under autocast, e.g. the VAE's reconstruction.)
    dtype = torch.promote_types(torch.promote_types(query.dtype, points.dtype), torch.float32)
    query, points = query.to(dtype), points.to(dtype)
    with torch.autocast(query.device.type, enabled=False):
        partial = torch.baddbmm(
            (points * points).sum(-1).unsqueeze(1),  # (B, 1, N)
            query,
            points.transpose(1, 2),
            alpha=-2.0,
        )
    return partial, (query * query).sum(-1).unsqueeze(-1)


def square_distance(query: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Squared Euclidean distances between every query and every point.

    Args:
        query: (B, S, 3).
        points: (B, N, 3).
    Returns:
        (B, S, N) squared distances, clamped at 0 (the expansion |a|^2 - 2ab + |b|^2 can dip
        slightly negative through rounding).
    """
    partial, qq = _expanded_distance(query, points)
    return partial.add_(qq).clamp_min_(0.0)  # in place: no second S x N buffer


@torch.no_grad()
def farthest_point_sample(xyz: torch.Tensor, npoint: int) -> torch.Tensor:
    """Farthest point sampling, starting from index 0 as the CUDA kernels of PointNet++ do.

    Args:
        xyz: (B, N, 3) cloud.
        npoint: number of points to select, 1 <= npoint <= N.
    Returns:
        (B, npoint) int64 indices; the first is always 0, each next one is the point farthest
        from those already chosen (ties broken by the lowest index).
    """
    _check_cloud(xyz, "xyz")
    B, N, _ = xyz.shape
    if not 1 <= npoint <= N:
        raise ValueError(f"npoint must be between 1 and the number of points ({N}), got {npoint}.")
    if xyz.device.type == "cpu" and xyz.dtype in (torch.float32, torch.float64):
        return torch.from_numpy(_fps_numpy(xyz.detach().numpy(), npoint))
    # Other devices (and half-precision clouds, which numpy lacks): the same steps in torch.
    idx = torch.zeros(B, npoint, dtype=torch.long, device=xyz.device)
    min_d = torch.full((B, N), float("inf"), dtype=xyz.dtype, device=xyz.device)
    batch = torch.arange(B, device=xyz.device)
    last = torch.zeros(B, dtype=torch.long, device=xyz.device)
    # Coordinates as (B, 3, N): x, y and z are then three contiguous rows, added row by row
    # ((dx^2 + dy^2) + dz^2, the order of a sum over the last axis, so the same values) instead
    # of reducing a length-3 innermost axis. Buffers are reused across the npoint steps.
    planar = xyz.transpose(1, 2).contiguous()
    diff = torch.empty_like(planar)
    d = torch.empty_like(min_d)
    for i in range(1, npoint):
        centre = xyz[batch, last].unsqueeze(2)  # (B, 3, 1)
        torch.sub(planar, centre, out=diff).square_()
        torch.add(diff[:, 0], diff[:, 1], out=d).add_(diff[:, 2])  # (B, N)
        torch.minimum(min_d, d, out=min_d)
        # max(dim) returns the first maximal index like argmax, at a third of its CPU time.
        last = min_d.max(-1).indices
        idx[:, i] = last
    return idx


def _fps_numpy(xyz, npoint: int):
    """The CPU path of :func:`farthest_point_sample`: (B, N, 3) numpy array -> (B, npoint) int64.

    The same float operations in the same order as the device path ((dx^2 + dy^2) + dz^2 in the
    cloud's dtype, the first maximal index on ties), so the same indices. The npoint steps are
    sequential and each is a few ops on B x N values, where a torch op's dispatch costs several
    times a numpy ufunc's: the torch loop was 3-7x slower on a CPU (2.0 GHz Xeon, one thread,
    B = 1, N = 512, npoint = 256: 28 ms against 4 ms; B = 16: 79 ms against 28 ms). numpy runs
    these ufuncs on one thread, as steps this small should: splitting them costs a
    synchronisation per op that exceeds the work (5-10x slower on 2 cores when torch did).
    """
    import numpy as np

    B, N, _ = xyz.shape
    planar = np.ascontiguousarray(xyz.transpose(0, 2, 1))  # (B, 3, N)
    idx = np.zeros((B, npoint), dtype=np.int64)
    min_d = np.full((B, N), np.inf, dtype=xyz.dtype)
    diff, d = np.empty_like(planar), np.empty_like(min_d)
    batch, last = np.arange(B), np.zeros(B, dtype=np.int64)
    for i in range(1, npoint):
        np.subtract(planar, xyz[batch, last][:, :, None], out=diff)
        np.square(diff, out=diff)
        np.add(diff[:, 0], diff[:, 1], out=d)
        d += diff[:, 2]
        np.minimum(min_d, d, out=min_d)
        last = min_d.argmax(-1)
        idx[:, i] = last
    return idx


@torch.no_grad()
def ball_query(
    query: torch.Tensor,
    points: torch.Tensor,
    radius: float,
    nsample: int,
    chunk_bytes: int | None = None,
) -> torch.Tensor:
    """FlowNet3D's ball query: the FIRST ``nsample`` points in index order within ``radius``.

    Semantics of the CUDA kernel everyone used: neighbours are not the nearest but the lowest
    indices with ``|p - q| < radius``; a query with fewer hits is padded by repeating its first
    hit. A query with no hit at all (possible only when queries are not drawn from ``points``)
    falls back to its nearest point, where the CUDA kernel would return index 0 of the cloud.

    Args:
        query: (B, S, 3) ball centres.
        points: (B, N, 3) cloud searched.
        radius: ball radius (> 0).
        nsample: K, neighbours per query (>= 1; K > N pads like any sparse ball).
        chunk_bytes: distance-memory budget, see the module docstring.
    Returns:
        (B, S, K) int64 indices into ``points``.
    """
    _check_cloud(query, "query")
    _check_cloud(points, "points")
    if radius <= 0:
        raise ValueError(f"radius must be positive, got {radius}.")
    B, S, _ = query.shape
    N = points.shape[1]
    if nsample < 1:
        raise ValueError(f"nsample must be at least 1, got {nsample}.")
    r2 = radius * radius
    # Hit counts fit in int16 for any cloud below 32768 points: half the memory of int32.
    count_dtype = torch.int16 if N < 2**15 else torch.int32
    # Neighbour j (from 0) is the first point at which the running hit count reaches want[j] = j + 1.
    want = torch.arange(1, nsample + 1, dtype=count_dtype, device=points.device)
    out = []
    step = _query_chunk(B, N, chunk_bytes)
    for s in range(0, S, step):
        partial, qq = _expanded_distance(query[:, s : s + step], points)  # (B, s, N), (B, s, 1)
        inside = partial < r2 - qq  # |p - q|^2 < r^2, without finishing the distances
        count = inside.cumsum(-1, dtype=count_dtype)  # (B, s, N): hits among points 0..n
        # searchsorted finds, per ball, the first index with count >= want[j]: hit j in index
        # order, or N where the ball has fewer hits (CPU and CUDA take int16 sequences).
        first = torch.searchsorted(count, want.expand(*count.shape[:2], nsample).contiguous())
        head = first[..., :1]
        empty = head == N
        if empty.any():
            # The nearest point: ranking the partial distances ranks the distances.
            head = torch.where(empty, partial.argmin(-1, keepdim=True), head)
        out.append(torch.where(first == N, head, first))  # (B, s, K)
    return torch.cat(out, dim=1)


@torch.no_grad()
def knn(
    query: torch.Tensor,
    points: torch.Tensor,
    k: int,
    chunk_bytes: int | None = None,
    return_distance: bool = False,
):
    """The k nearest points of every query, nearest first.

    Args:
        query: (B, S, 3).
        points: (B, N, 3).
        k: neighbours per query (1 <= k <= N).
        chunk_bytes: distance-memory budget, see the module docstring.
        return_distance: also return the squared distances.
    Returns:
        (B, S, k) int64 indices, and with ``return_distance`` a (B, S, k) tensor of squared
        distances (no gradient: use :func:`group` on the indices to differentiate).
    """
    _check_cloud(query, "query")
    _check_cloud(points, "points")
    B, S, _ = query.shape
    N = points.shape[1]
    if not 1 <= k <= N:
        raise ValueError(f"k must be between 1 and the number of points ({N}), got {k}.")
    idx_out, d_out = [], []
    step = _query_chunk(B, N, chunk_bytes)
    for s in range(0, S, step):
        # Ranked on |p|^2 - 2 q.p; |q|^2 is added to the k chosen only (see _expanded_distance).
        partial, qq = _expanded_distance(query[:, s : s + step], points)
        if k == 1:  # min is 1.5x faster than topk for the nearest neighbour (Chamfer distances)
            dk, ik = (t.unsqueeze(-1) for t in partial.min(dim=-1))
        else:
            dk, ik = partial.topk(k, dim=-1, largest=False, sorted=True)
        idx_out.append(ik)
        if return_distance:
            d_out.append(dk.add_(qq).clamp_min_(0.0))
    idx = torch.cat(idx_out, dim=1)
    if return_distance:
        return idx, torch.cat(d_out, dim=1)
    return idx


def group(values: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """Gather per-point values by neighbour indices (differentiable in ``values``).

    Args:
        values: (B, N, C) coordinates or features.
        idx: (B, S, K) or (B, S) int64 indices into the N points.
    Returns:
        (B, S, K, C), or (B, S, C) for 2-D ``idx``.
    """
    B, N, C = values.shape
    if idx.shape[0] != B:
        raise ValueError(f"idx has batch size {idx.shape[0]} but values have {B}.")
    # One flat index_select over the whole batch is much faster than torch.gather with an
    # index expanded over C channels.
    offset = (torch.arange(B, device=idx.device) * N).view(B, *([1] * (idx.dim() - 1)))
    flat = (idx + offset).reshape(-1)
    return values.reshape(B * N, C).index_select(0, flat).view(*idx.shape, C)


@torch.no_grad()
def three_nn(query: torch.Tensor, points: torch.Tensor, chunk_bytes: int | None = None):
    """Three nearest points and inverse-distance weights, as in PointNet++ feature propagation.

    Args:
        query: (B, S, 3) points to interpolate at.
        points: (B, N, 3) points carrying the values, N >= 1.
    Returns:
        idx (B, S, 3) int64 and weights (B, S, 3) summing to 1 over the last axis, with
        w_i proportional to 1 / max(d_i, 1e-10) and d_i the Euclidean distance. With N < 3
        points the N distinct neighbours carry these weights and the slots left over repeat the
        nearest index with weight 0, so that a neighbour is never counted twice (two points:
        their midpoint gets 0.5 of each).
    """
    k = min(3, points.shape[1])
    idx, d2 = knn(query, points, k, chunk_bytes=chunk_bytes, return_distance=True)
    inv = 1.0 / d2.sqrt().clamp_min(1e-10)
    w = inv / inv.sum(-1, keepdim=True)
    if k < 3:
        # Fixed (B, S, 3) shapes for the callers; the padding slots add nothing to any sum.
        pad = 3 - k
        idx = torch.cat([idx, idx[..., :1].expand(*idx.shape[:-1], pad)], -1)
        w = torch.cat([w, w.new_zeros(*w.shape[:-1], pad)], -1)
    return idx, w


def three_interpolate(
    query: torch.Tensor, points: torch.Tensor, values: torch.Tensor, chunk_bytes: int | None = None
) -> torch.Tensor:
    """Inverse-distance interpolation of per-point values from the 3 nearest points.

    Args:
        query: (B, S, 3) where to interpolate.
        points: (B, N, 3) where the values live.
        values: (B, N, C).
    Returns:
        (B, S, C). Exact at query points that coincide with a point of ``points``, and exact for
        constant fields; a convex combination of the three neighbours' values otherwise.
    """
    idx, w = three_nn(query, points, chunk_bytes=chunk_bytes)
    return (group(values, idx) * w.unsqueeze(-1)).sum(2)  # (B, S, 3, C) -> (B, S, C)


def nearest_neighbor(
    query: torch.Tensor, points: torch.Tensor, chunk_bytes: int | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Nearest point of every query, with a differentiable squared distance.

    Args:
        query: (B, S, 3).
        points: (B, N, 3).
    Returns:
        squared distances (B, S), differentiable in both clouds, and indices (B, S) int64.
    """
    idx = knn(query, points, 1, chunk_bytes=chunk_bytes)[..., 0]  # (B, S)
    nearest = group(points, idx)  # (B, S, 3)
    return ((query - nearest) ** 2).sum(-1), idx
