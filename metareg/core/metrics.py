"""Evaluation metrics for scene flow and rigid registration.

Everything here works on batched tensors:

* point clouds / flows: ``(B, N, 3)`` floating point,
* masks: ``(B, N)`` bool, ``True`` = the point is valid and counts,
* rotations: ``(B, 3, 3)``, translations: ``(B, 3)``.

Per-sample functions return ``dict[str, Tensor]`` whose values have shape ``(B,)``. They are meant for
evaluation (they are not written as training losses). :func:`summarize` / :class:`MetricAccumulator`
turn per-sample values into the numbers a paper table reports: first a value per sample, then the
mean over samples (the FlowNet3D convention), skipping samples whose value is NaN.

Two flow-accuracy conventions exist in the literature and both are provided (FACTS.md section 4):

* FlowNet3D (the paper's tables): ``epe``, ``acc_0.05``, ``acc_0.1`` with inclusive ``<=`` thresholds
  and the relative error ``err / ||gt||``.
* HPLFlowNet and later work: ``epe3d``, ``acc3d_strict``, ``acc3d_relax``, ``outliers3d`` with strict
  inequalities and ``rel = err / (||gt|| + 1e-4)``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import torch
from torch import Tensor

__all__ = [
    "FLOW_METRIC_KEYS",
    "MetricAccumulator",
    "euler_angles_xyz",
    "fit_rigid",
    "flow_metrics",
    "rigid_metrics",
    "rotation_error_deg",
    "summarize",
    "translation_error",
]

FLOW_METRIC_KEYS = (
    "epe",
    "acc_0.05",
    "acc_0.1",
    "epe3d",
    "acc3d_strict",
    "acc3d_relax",
    "outliers3d",
)

# HPLFlowNet adds this to ||gt|| in the relative error; kept as a named constant so it is not re-typed.
_HPL_EPS = 1e-4


# ----------------------------------------------------------------------------------------------------
# input checks
# ----------------------------------------------------------------------------------------------------
def _check_cloud(x: Tensor, name: str) -> None:
    if not isinstance(x, Tensor):
        raise ValueError(f"{name} must be a torch.Tensor of shape (B, N, 3), got {type(x).__name__}.")
    if x.dim() != 3 or x.shape[-1] != 3:
        raise ValueError(f"{name} must have shape (B, N, 3), got {tuple(x.shape)}.")
    if not x.is_floating_point():
        raise ValueError(f"{name} must be a floating-point tensor, got dtype {x.dtype}.")


def _check_same_shape(a: Tensor, b: Tensor, name_a: str, name_b: str) -> None:
    if a.shape != b.shape:
        raise ValueError(
            f"{name_a} and {name_b} must have the same shape, got {tuple(a.shape)} and {tuple(b.shape)}."
        )


def _check_mask(mask: Tensor, cloud: Tensor, name: str = "mask") -> None:
    expected = tuple(cloud.shape[:2])
    if not isinstance(mask, Tensor):
        raise ValueError(
            f"{name} must be a bool torch.Tensor of shape {expected}, got {type(mask).__name__}."
        )
    if tuple(mask.shape) != expected:
        raise ValueError(f"{name} must have shape (B, N) = {expected}, got {tuple(mask.shape)}.")
    if mask.dtype != torch.bool:
        # A float mask could silently be interpreted as weights; insist on bool so intent is explicit.
        raise ValueError(f"{name} must have dtype torch.bool, got {mask.dtype}.")


def _masked_mean(values: Tensor, mask: Tensor) -> Tensor:
    """Mean of ``values`` (B, N) over the ``True`` entries of ``mask`` (B, N) -> (B,); NaN if none.

    ``torch.where`` (not multiplication) so that NaN/inf on masked-out points (e.g. the FlyingThings3D
    file with NaNs) cannot leak into the result.
    """
    zeros = torch.zeros((), dtype=values.dtype, device=values.device)
    total = torch.where(mask, values, zeros).sum(dim=1)
    count = mask.sum(dim=1)
    # Divide by max(count, 1) and overwrite empty samples, so no 0/0 is ever evaluated.
    mean = total / count.clamp_min(1).to(values.dtype)
    return torch.where(count > 0, mean, torch.full_like(mean, float("nan")))


# ----------------------------------------------------------------------------------------------------
# scene-flow metrics
# ----------------------------------------------------------------------------------------------------
def flow_metrics(pred: Tensor, gt: Tensor, mask: Tensor | None = None) -> dict[str, Tensor]:
    """Per-sample scene-flow metrics over the valid points of each sample.

    Args:
        pred: predicted flow, (B, N, 3).
        gt: ground-truth flow, (B, N, 3).
        mask: (B, N) bool, ``True`` for points that count (e.g. FlyingThings3D ``valid_mask1``);
            ``None`` means every point counts. Values on masked-out points are never read into the
            result, even if they are NaN or inf.

    Returns:
        dict of (B,) tensors in the dtype of ``pred``/``gt``, with ``err = ||pred - gt||_2`` per point:

        * ``epe``: mean err (FlowNet3D).
        * ``acc_0.05``: fraction with ``err <= 0.05`` or ``err / ||gt|| <= 0.05`` (FlowNet3D). Where
          ``||gt|| == 0`` the relative error is taken as +inf (0 if ``err == 0``), so no NaN arises and
          only the absolute criterion can pass.
        * ``acc_0.1``: the same with 0.1.
        * ``epe3d``: mean err (HPLFlowNet name; equal to ``epe``).
        * ``acc3d_strict``: fraction with ``err < 0.05`` or ``rel < 0.05``, ``rel = err / (||gt|| + 1e-4)``.
        * ``acc3d_relax``: fraction with ``err < 0.1`` or ``rel < 0.1``.
        * ``outliers3d``: fraction with ``err > 0.3`` or ``rel > 0.1``.

        A sample with no valid point gets NaN for every value; :func:`summarize` skips such samples.
    """
    _check_cloud(pred, "pred")
    _check_cloud(gt, "gt")
    _check_same_shape(pred, gt, "pred", "gt")
    if mask is None:
        mask = torch.ones(pred.shape[:2], dtype=torch.bool, device=pred.device)
    else:
        _check_mask(mask, pred)

    err = torch.linalg.norm(pred - gt, dim=-1)  # (B, N)
    gt_norm = torch.linalg.norm(gt, dim=-1)  # (B, N)
    dtype = err.dtype

    # FlowNet3D relative error err/||gt||. Where ||gt|| == 0 the plain division would give inf or 0/0 =
    # NaN; define it as +inf (0 when err is 0 as well) and divide only by safe denominators.
    has_norm = gt_norm > 0
    safe_norm = torch.where(has_norm, gt_norm, torch.ones_like(gt_norm))
    rel_fn3d = torch.where(
        has_norm,
        err / safe_norm,
        torch.where(err == 0, torch.zeros_like(err), torch.full_like(err, float("inf"))),
    )
    rel_hpl = err / (gt_norm + _HPL_EPS)

    epe = _masked_mean(err, mask)
    return {
        "epe": epe,
        "acc_0.05": _masked_mean(((err <= 0.05) | (rel_fn3d <= 0.05)).to(dtype), mask),
        "acc_0.1": _masked_mean(((err <= 0.1) | (rel_fn3d <= 0.1)).to(dtype), mask),
        "epe3d": epe.clone(),
        "acc3d_strict": _masked_mean(((err < 0.05) | (rel_hpl < 0.05)).to(dtype), mask),
        "acc3d_relax": _masked_mean(((err < 0.1) | (rel_hpl < 0.1)).to(dtype), mask),
        "outliers3d": _masked_mean(((err > 0.3) | (rel_hpl > 0.1)).to(dtype), mask),
    }


# ----------------------------------------------------------------------------------------------------
# aggregation
# ----------------------------------------------------------------------------------------------------
class MetricAccumulator:
    """Accumulates per-sample metric values over many batches in constant memory.

    Only a running sum and a count of non-NaN samples are kept per key (plus two integers), so memory
    does not grow with the number of pairs. Sums are Python floats (float64) so that thousands of
    float32 batches do not lose precision.

    Every :meth:`update` must carry the same set of keys: merge dicts first, e.g.
    ``acc.update({**flow_metrics(...), **rigid_metrics(...)})``, so that ``num_samples`` counts each
    sample once.

    Example::

        acc = MetricAccumulator()
        for batch in loader:
            acc.update(flow_metrics(pred, gt, mask))
        table = acc.compute()  # same as summarize() on all per-sample values concatenated
    """

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """Forget everything accumulated so far."""
        self._sums: dict[str, float] = {}
        self._counts: dict[str, int] = {}
        self._keys: tuple[str, ...] | None = None
        self._num_samples = 0
        self._num_ignored = 0

    def update(self, per_sample: Mapping[str, Tensor]) -> MetricAccumulator:
        """Add one batch of per-sample values: a mapping key -> (B,) tensor/array/sequence.

        NaN values are skipped for their key; a sample with NaN in any key counts once in
        ``num_ignored``. Returns ``self`` so calls can be chained.
        """
        if not isinstance(per_sample, Mapping) or len(per_sample) == 0:
            raise ValueError("per_sample must be a non-empty mapping from metric name to per-sample values.")
        keys = tuple(sorted(per_sample))
        for reserved in ("num_samples", "num_ignored"):
            if reserved in per_sample:
                raise ValueError(f"'{reserved}' is reserved for the summary and cannot be a metric name.")
        if self._keys is not None and keys != self._keys:
            raise ValueError(
                f"every update must have the same metric keys; expected {list(self._keys)}, got {list(keys)}."
            )

        values = {}
        batch = None
        for key in keys:
            # float64 on CPU: exact enough for long sums and independent of the caller's device.
            v = torch.as_tensor(per_sample[key]).detach().to(device="cpu", dtype=torch.float64)
            if v.dim() != 1:
                raise ValueError(f"per-sample values for '{key}' must have shape (B,), got {tuple(v.shape)}.")
            if batch is None:
                batch = v.shape[0]
            elif v.shape[0] != batch:
                raise ValueError(
                    f"all per-sample values must have the same length; '{key}' has {v.shape[0]}, "
                    f"expected {batch}."
                )
            values[key] = v

        if self._keys is None:
            self._keys = keys
            self._sums = {k: 0.0 for k in keys}
            self._counts = {k: 0 for k in keys}

        any_nan = torch.zeros(batch, dtype=torch.bool)
        for key, v in values.items():
            nan = torch.isnan(v)
            any_nan |= nan
            self._sums[key] += float(v[~nan].sum())
            self._counts[key] += int((~nan).sum())
        self._num_samples += batch
        self._num_ignored += int(any_nan.sum())
        return self

    def compute(self) -> dict[str, float]:
        """Mean over non-NaN samples per key, plus ``num_samples`` and ``num_ignored``.

        ``num_samples`` is the total number of samples seen (ignored ones included); ``num_ignored`` is
        how many of them had NaN in at least one key (they are left out of that key's mean). A key with
        no non-NaN sample reports NaN.
        """
        out: dict[str, float] = {}
        for key in self._keys or ():
            n = self._counts[key]
            out[key] = self._sums[key] / n if n > 0 else math.nan
        out["num_samples"] = self._num_samples
        out["num_ignored"] = self._num_ignored
        return out


def summarize(per_sample: Mapping[str, Tensor]) -> dict[str, float]:
    """Average per-sample values (key -> (B,)) over samples, skipping NaN samples.

    Each sample weighs the same regardless of how many valid points it had (per sample, then averaged,
    as in FlowNet3D's evaluation). Returns key -> float mean, plus ``num_samples`` (all samples given)
    and ``num_ignored`` (samples with NaN in at least one key, e.g. an empty mask). Implemented with
    :class:`MetricAccumulator` so both give identical numbers.
    """
    return MetricAccumulator().update(per_sample).compute()


# ----------------------------------------------------------------------------------------------------
# rigid transforms
# ----------------------------------------------------------------------------------------------------
def fit_rigid(source: Tensor, moved: Tensor, weights: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """Weighted least-squares rigid transform (Kabsch / Umeyama without scale), batched.

    Finds the proper rotation ``R`` (det +1) and translation ``t`` minimising
    ``sum_i w_i ||R s_i + t - m_i||^2``, so that ``moved ≈ source @ R.transpose(-1, -2) + t[:, None]``.

    Args:
        source: (B, N, 3) points.
        moved: (B, N, 3) corresponding points (e.g. ``source + flow``).
        weights: (B, N) non-negative weights (a bool mask is accepted and used as 0/1); ``None`` means
            all ones. Only relative weights matter within a sample.

    Returns:
        ``R`` (B, 3, 3) and ``t`` (B, 3), in the dtype of ``source``.

    Differentiable through ``torch.linalg.svd``; gradients are undefined where the cross-covariance has
    repeated singular values (e.g. symmetric or degenerate point sets), and for collinear or fewer than
    three distinct points the rotation is not unique (some valid rotation is returned).

    Raises:
        ValueError: on wrong or mismatched shapes, negative or non-finite weights, or a sample whose
            weights sum to zero (no rotation can be fitted to it).
    """
    _check_cloud(source, "source")
    _check_cloud(moved, "moved")
    _check_same_shape(source, moved, "source", "moved")
    dtype = torch.promote_types(source.dtype, moved.dtype)
    source, moved = source.to(dtype), moved.to(dtype)
    if weights is None:
        weights = torch.ones(source.shape[:2], dtype=dtype, device=source.device)
    else:
        if not isinstance(weights, Tensor) or tuple(weights.shape) != tuple(source.shape[:2]):
            got = tuple(weights.shape) if isinstance(weights, Tensor) else type(weights).__name__
            raise ValueError(f"weights must have shape (B, N) = {tuple(source.shape[:2])}, got {got}.")
        weights = weights.to(dtype)
        if not bool(torch.isfinite(weights).all()) or bool((weights < 0).any()):
            raise ValueError("weights must be finite and non-negative.")

    total = weights.sum(dim=1)  # (B,)
    empty = (total <= 0).nonzero().flatten().tolist()
    if empty:
        raise ValueError(f"cannot fit a rigid transform: the weights of sample(s) {empty} sum to zero.")

    # Points with zero weight must not influence the fit even if they hold inf/NaN (0 * NaN = NaN).
    keep = (weights > 0).unsqueeze(-1)
    source = torch.where(keep, source, torch.zeros_like(source))
    moved = torch.where(keep, moved, torch.zeros_like(moved))
    w = (weights / total[:, None]).unsqueeze(-1)  # (B, N, 1), sums to 1 per sample
    src_mean = (w * source).sum(dim=1)  # (B, 3)
    mov_mean = (w * moved).sum(dim=1)
    src_c = source - src_mean[:, None]
    mov_c = moved - mov_mean[:, None]
    # Weighted cross-covariance H = sum_i w_i s_i m_i^T. If m = R s, H = C R^T with C the (PSD) source
    # covariance, and with H = U S V^T the optimum is R = V U^T.
    H = (w * src_c).transpose(1, 2) @ mov_c  # (B, 3, 3)
    U, _, Vh = torch.linalg.svd(H)
    V = Vh.transpose(1, 2)
    # V U^T can be a reflection (det -1), e.g. for mirrored or noisy near-planar data; flipping the
    # axis of the smallest singular value gives the best proper rotation (Umeyama 1991).
    det = torch.linalg.det(V @ U.transpose(1, 2))
    d = torch.where(det < 0, -torch.ones_like(det), torch.ones_like(det))
    D = torch.diag_embed(torch.stack([torch.ones_like(d), torch.ones_like(d), d], dim=-1))
    R = V @ D @ U.transpose(1, 2)
    t = mov_mean - (R @ src_mean.unsqueeze(-1)).squeeze(-1)
    return R, t


def _check_rotations(R: Tensor, name: str) -> None:
    if not isinstance(R, Tensor) or R.dim() != 3 or tuple(R.shape[1:]) != (3, 3):
        got = tuple(R.shape) if isinstance(R, Tensor) else type(R).__name__
        raise ValueError(f"{name} must have shape (B, 3, 3), got {got}.")


def rotation_error_deg(R_pred: Tensor, R_gt: Tensor) -> Tensor:
    """Geodesic angle between rotations, in degrees: (B, 3, 3), (B, 3, 3) -> (B,).

    ``arccos((trace(R_gt^T R_pred) - 1) / 2)``, the cosine clamped to [-1, 1] because round-off can push
    it just outside (which would give NaN at 0 and 180 degrees). Result is in [0, 180].

    Below 90 degrees the same angle comes from the chordal distance, 2 asin(|R_pred - R_gt|_F / sqrt(8)):
    arccos is ill-conditioned near 1, so in float32 it cannot resolve angles below ~0.02 degrees.
    """
    _check_rotations(R_pred, "R_pred")
    _check_rotations(R_gt, "R_gt")
    _check_same_shape(R_pred, R_gt, "R_pred", "R_gt")
    # trace(A^T B) = sum_ij A_ij B_ij, cheaper than forming the product.
    trace = (R_gt * R_pred).sum(dim=(1, 2))
    cos = ((trace - 1) / 2).clamp(-1.0, 1.0)
    chord = torch.linalg.matrix_norm(R_pred - R_gt) / math.sqrt(8.0)
    small = 2 * torch.asin(chord.clamp(max=1.0))
    return torch.rad2deg(torch.where(cos > 0, small, torch.arccos(cos)))


def translation_error(t_pred: Tensor, t_gt: Tensor) -> Tensor:
    """Euclidean distance between translations: (B, 3), (B, 3) -> (B,), in the data's units."""
    for t, name in ((t_pred, "t_pred"), (t_gt, "t_gt")):
        if not isinstance(t, Tensor) or t.dim() != 2 or t.shape[-1] != 3:
            got = tuple(t.shape) if isinstance(t, Tensor) else type(t).__name__
            raise ValueError(f"{name} must have shape (B, 3), got {got}.")
    _check_same_shape(t_pred, t_gt, "t_pred", "t_gt")
    return torch.linalg.norm(t_pred - t_gt, dim=-1)


def rigid_metrics(
    source: Tensor,
    flow_pred: Tensor,
    R_gt: Tensor,
    t_gt: Tensor,
    mask: Tensor | None = None,
) -> dict[str, Tensor]:
    """Rigid-registration errors of a predicted flow field.

    Fits ``R, t`` with :func:`fit_rigid` to ``(source, source + flow_pred)`` over the valid points and
    compares them with the ground truth (convention ``target ≈ source @ R_gt^T + t_gt``).

    Args:
        source: (B, N, 3) source cloud.
        flow_pred: (B, N, 3) predicted flow.
        R_gt: (B, 3, 3) ground-truth rotation. t_gt: (B, 3) ground-truth translation, in the same units
            as ``source`` (for ModelNet pairs rescaled x10, the translation is rescaled too).
        mask: (B, N) bool, points used in the fit; ``None`` = all. A sample with an empty mask raises
            ValueError (from :func:`fit_rigid`).

    Returns:
        ``rot_err_deg`` (B,) geodesic rotation error in degrees and ``trans_err`` (B,) translation error.
        For the DCP-style Euler-angle RMSE/MAE, call :func:`fit_rigid` and :func:`euler_angles_xyz`.
    """
    _check_cloud(source, "source")
    _check_cloud(flow_pred, "flow_pred")
    _check_same_shape(source, flow_pred, "source", "flow_pred")
    weights = None
    if mask is not None:
        _check_mask(mask, source)
        weights = mask.to(source.dtype)  # fit_rigid drops zero-weight points, NaN ones included
    R, t = fit_rigid(source, source + flow_pred, weights)
    return {
        "rot_err_deg": rotation_error_deg(R, R_gt.to(R.dtype)),
        "trans_err": translation_error(t, t_gt.to(t.dtype)),
    }


def euler_angles_xyz(R: Tensor) -> Tensor:
    """Euler angles in degrees, (..., 3, 3) -> (..., 3) ordered (x, y, z), for ``R = Rz @ Ry @ Rx``.

    Convention: extrinsic rotations about the fixed x, then y, then z axes (equivalently intrinsic
    z-y'-x''); the same as ``scipy.spatial.transform.Rotation.from_matrix(R).as_euler("xyz",
    degrees=True)``. Ranges: x, z in (-180, 180], y in [-90, 90]. Near y = ±90 degrees (gimbal lock)
    x and z are not separately determined; only their combination is.

    Note that DCP's own code builds ``R = Rx @ Ry @ Rz`` and reports scipy ``as_euler("zyx")``; the
    angles agree only if the data were generated with the matching composition order.
    """
    if not isinstance(R, Tensor) or R.dim() < 2 or tuple(R.shape[-2:]) != (3, 3):
        got = tuple(R.shape) if isinstance(R, Tensor) else type(R).__name__
        raise ValueError(f"R must have shape (..., 3, 3), got {got}.")
    # With R = Rz(c) Ry(b) Rx(a): R[2,0] = -sin b, R[2,1] = cos b sin a, R[2,2] = cos b cos a,
    # R[1,0] = sin c cos b, R[0,0] = cos c cos b. atan2 with the cos-b hypot keeps b accurate near ±90.
    x = torch.atan2(R[..., 2, 1], R[..., 2, 2])
    y = torch.atan2(-R[..., 2, 0], torch.hypot(R[..., 0, 0], R[..., 1, 0]))
    z = torch.atan2(R[..., 1, 0], R[..., 0, 0])
    return torch.rad2deg(torch.stack([x, y, z], dim=-1))
