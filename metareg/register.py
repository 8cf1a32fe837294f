"""Register your own clouds: a rigid motion searched over SO(3), or a model's flow, in the input's units.

    result = register(source (N, 3), target (M, 3), rigid=True)
    result.R (3, 3), result.t (3,), result.warped (N, 3), result.quality.inlier_fraction

What happens between the user's arrays and the result:

1. Normalise. Both clouds are moved by ONE similarity transform x -> (x - c) * s, with c the
   source centroid and s from its robust radius (:func:`metareg.data.posed.register_frame`),
   the frame the tool model was trained in.
2. Sample (when a network takes part). The model takes ``config.train.num_points`` points per
   cloud; that many are drawn from each cloud (without repetition when there are enough, with
   repetition and a warning when not).
3. Flow mode (``rigid=False``): the flow predicted at the sampled source points is carried to
   every source point by inverse-distance weighting of its 3 nearest sampled points; several
   samplings are averaged for large clouds.
4. Rigid mode (``rigid=True``). The pose is searched over all of SO(3): 60 rotation hypotheses
   spread evenly over it (:func:`metareg.refine.rotation_grid`, every rotation within 44 degrees
   of one) and the four alignments of the clouds' principal axes, each with the centroids on each
   other, and the global stage's motions (``matching``, :func:`matched_hypotheses`: FPFH
   descriptors of both clouds, mutual matches, RANSAC among them; a pose found from local
   geometry needs no start, where the starts of the grid converge only when the overlapping
   parts dominate the nearest-neighbour matches, which two partial views break) are screened
   together by a short batched point-to-plane ICP on 128 points
   (:func:`metareg.refine.icp_batch`) and ranked by the robust cost
   (:class:`metareg.refine.AlignmentQuality`); the best three distinct ones, the centroids and
   the identity are the starts of the polish. Every start is polished briefly on a subset; of
   those whose robust cost is within 10 % of the lowest, the one nearest to the reference
   estimate is polished to the end, last with only the matches nearer than their median (on a
   symmetric shape several poses fit equally well);
   ``result.start`` says which it was, and a warning says when other poses fit as well.
   By default this runs without a network: on the registration benchmark the shipped tool
   model's network adds no accuracy to it and doubles the time (``results/register/README.md``).
   With the network (``network=True``, or a ``model`` / ``checkpoint`` passed) the network is
   iterated first and its result joins the starts and is the reference for ties: predict the
   flow of the source as it now lies, fit a rigid motion to it by robust Kabsch (points whose
   flow disagrees with the fit weigh less, :func:`metareg.refine.robust_kabsch`), move the
   source, and predict again, until the update is below ``tolerance_deg`` (and a matching
   translation) or ``iterations`` are used, starting with the centroids on each other
   (``NETWORK_STARTS`` > 0 also iterates it from the best hypotheses, in the same batches).
   ``refine='none'`` keeps the network's result alone. No per-point flow of a million-point
   cloud is ever computed: the motion is fitted on samples and applied to every point.
5. Quality, always: RMS distance of the moved source to the target, the share of source points
   within ``inlier_threshold`` of it (default: 5 % of the source's robust radius), the RMS of
   those and their distance to the target's surface; a warning when fewer than half the points
   are inliers, unless at least a fifth are and they lie on the target's surface (a partial
   overlap that fits, as two scans from different sides are). Huge clouds are measured on a
   seeded subset of ``max_points`` points (the count is reported).

Results are float64 in the user's units. The command line (``python -m metareg register``) is in
:mod:`metareg.register_cli`; the picture in :func:`metareg.viz.render_registration`.
"""

from __future__ import annotations

import math
import os
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from .data.posed import FRAME_RADIUS, register_frame
from .refine import (
    AlignmentQuality,
    alignment_quality,
    as_cloud,
    compose,
    estimate_normals,
    icp,
    icp_batch,
    principal_axes_starts,
    robust_kabsch,
    rotation_angle_deg,
    rotation_grid,
)

__all__ = [
    "DEFAULT_CHECKPOINT",
    "PAPER_CHECKPOINT",
    "RegistrationResult",
    "register",
    "normalisation",
    "default_inlier_threshold",
    "resolve_checkpoint",
    "uses_network",
    "matched_hypotheses",
    "POOR_INLIER_FRACTION",
]

_PRETRAINED = Path(__file__).resolve().parent / "pretrained"
#: The tool model, trained for users' poses (signed rotations, partial overlap, outliers, noise).
DEFAULT_CHECKPOINT = _PRETRAINED / "tool_synthshapes.pt"
#: The model of the paper's protocol (angles in [0, 45] degrees), selectable by --checkpoint: ours
#: of the `long` reproduction (Table 2, seed 0).
PAPER_CHECKPOINT = _PRETRAINED / "long" / "synthshapes40" / "meta_v128.pt"

#: Below this inlier share an alignment is reported as poor (a warning, never silence) ...
POOR_INLIER_FRACTION = 0.5
#: ... unless it is a partial overlap that fits: at least PARTIAL_INLIER_FRACTION inliers whose
#: distance to the target's surface (``AlignmentQuality.inlier_plane_rms``) is at most
#: PLANE_RMS_SHARE of the inlier threshold. Two views of an object from different sides share
#: only part of their surface; there the surfaces lie on each other, where a wrong pose only
#: crosses them (training-category pairs cut into half-space views 60 degrees apart,
#: ``benchmarks/registration.py --overlap-study``: 0.06-0.38 of the threshold in the true pose,
#: median 0.26-0.31; 0.32-0.51 at 15 degrees off, median 0.43-0.45).
PARTIAL_INLIER_FRACTION, PLANE_RMS_SHARE = 0.2, 0.35
#: The default inlier distance as a share of the source's robust radius.
INLIER_SHARE = 0.05
# Polish starts whose robust costs are within 10 % of the lowest fit equally well (see _choose; the
# margin was chosen on pairs of the training categories: benchmarks/registration.py --margin-study);
# fits more than 5 degrees apart are different poses.
TIE_MARGIN = 0.1
DISTINCT_DEG = 5.0
#: Source points the polish compares its starts on, and finishes the best start with.
SELECT_POINTS, POLISH_POINTS = 1000, 5000
#: ICP iterations at most for each start on the selection points, and the ICP tolerances
#: (radians, and the same share of the source's size) of the starts and of the final polish.
#: Chosen on pairs of the training categories (``benchmarks/registration.py --iterations-study``):
#: 1e-3 / 1e-4 gave the same shares under 2 and 5 degrees as 1e-6 / 1e-6 with a quarter fewer
#: ICP iterations; most starts stop at the 20-iteration cap either way.
SELECT_ITERATIONS, SELECT_TOLERANCE, POLISH_TOLERANCE = 20, 1e-3, 1e-4
#: Rotation hypotheses (the 60 of :func:`metareg.refine.rotation_grid` and four principal-axes
#: alignments) are screened by SCREEN_ITERATIONS of batched ICP on SCREEN_POINTS source points;
#: the SCREEN_KEEP best distinct ones join the polish's starts, and the network is iterated from
#: the first NETWORK_STARTS of them too.
SCREEN_POINTS, SCREEN_ITERATIONS, SCREEN_KEEP, NETWORK_STARTS = 128, 8, 3, 0
#: The screen's target: at most this many points of the polish's target (its normals come from all).
SCREEN_TARGET_POINTS = 4096
#: The global stage (:func:`matched_hypotheses`): seeded subsets of at most FEATURE_POINTS points
#: of each cloud, downsampled to cubes of FEATURE_VOXEL (model space: 5 % of the source's radius,
#: Open3D's tutorial setting), normals from NORMAL_NEIGHBOURS neighbours, FPFH within
#: FEATURE_RADIUS (five cubes, as there); RANSAC on RANSAC_TRIPLES triples of mutual matches, and
#: its RANSAC_KEEP best motions join the screen's hypotheses. Chosen on pairs of the training
#: categories (``benchmarks/registration.py``'s partial views, 20 pairs each): wider descriptors
#: (4 instead of 2.5), 5 kept, or the motions polished without the screen changed the share under
#: 2 degrees by at most a pair; 20,000 triples found a motion within 10 degrees in as many pairs.
FEATURE_POINTS, FEATURE_VOXEL, NORMAL_NEIGHBOURS, FEATURE_RADIUS = 5000, 0.5, 16, 2.5
RANSAC_TRIPLES, RANSAC_KEEP = 10000, 10
#: The last polish keeps the matches nearer than OVERLAP_TRIM times their median distance (or
#: the inlier distance, whichever is larger), after the usual 2.5 times.
OVERLAP_TRIM = 1.0

#: Model-space radius of the source (kept for older callers' arithmetic).
MODEL_RADIUS = FRAME_RADIUS

normalisation = register_frame


@dataclass
class RegistrationResult:
    """What :func:`register` returns; every array is float64 in the input's units.

    Attributes:
        flow: (N, 3) displacement of every source point (rigid mode: R x + t - x).
        warped: (N, 3) source + flow.
        center: (3,) and scale: the normalisation x -> (x - center) * scale applied to both clouds
            before the model saw them.
        num_points: points per cloud fed to the model; samplings: samplings averaged (flow mode).
        quality: :class:`metareg.refine.AlignmentQuality` of ``warped`` against the target.
        warped_rms: ``quality.rms`` (kept for callers of the flow mode).
        R (3, 3), t (3,), transform (4, 4): rigid mode, the motion x -> R x + t.
        iterations: rigid mode, network applications used; converged: whether the last update was
            below the tolerance.
        network_R, network_t: rigid mode, the motion after the network iterations alone (without
            the network: the centroids on each other, where its iterations would have started).
        refine: 'icp' or 'none'; start: which start the kept polish came from ('network',
            'centroids', 'identity', a screened hypothesis 'rotation k' / 'principal axes k' /
            'matched k' (the global stage's k-th motion), or
            'network from ...' one of them); icp_iterations: ICP iterations of the kept polish.
        candidates: rigid mode with the polish, every start after its brief polish: dicts of
            'start', 'robust_cost' (:attr:`metareg.refine.AlignmentQuality.robust_cost` on the
            subset), 'inlier_fraction', 'R' (3, 3) and 'icp_iterations' (of that brief polish).
        alternatives: how many of those fit at least as well as the kept one (robust cost within
            ``TIE_MARGIN`` of its own, or lower) in a pose more than ``DISTINCT_DEG`` away from
            it: a symmetric shape, whose true pose the clouds alone cannot tell. A warning says so.
        seconds: wall-clock time of the registration (reading files excluded).
        history: rigid mode, the rotation angle (degrees) of every network update.
    """

    flow: np.ndarray
    warped: np.ndarray
    center: np.ndarray
    scale: float
    num_points: int
    samplings: int
    quality: AlignmentQuality
    warped_rms: float
    R: np.ndarray | None = None
    t: np.ndarray | None = None
    transform: np.ndarray | None = None
    iterations: int = 0
    converged: bool | None = None
    network_R: np.ndarray | None = None
    network_t: np.ndarray | None = None
    refine: str | None = None
    start: str | None = None
    icp_iterations: int = 0
    candidates: list = field(default_factory=list)
    alternatives: int | None = None
    seconds: float = 0.0
    history: list = field(default_factory=list)

    @property
    def poor(self) -> bool:
        """Whether fewer than :data:`POOR_INLIER_FRACTION` of the source points landed on the
        target, and the inliers are not a partial overlap that fits (see
        :data:`PARTIAL_INLIER_FRACTION`)."""
        q = self.quality
        partial_fit = (
            q.inlier_fraction >= PARTIAL_INLIER_FRACTION
            and q.inlier_plane_rms <= PLANE_RMS_SHARE * q.threshold
        )
        return q.inlier_fraction < POOR_INLIER_FRACTION and not partial_fit


# --------------------------------------------------------------------------------------------------
# Checks and helpers
# --------------------------------------------------------------------------------------------------
def _sample_indices(n: int, k: int, rng: np.random.Generator) -> np.ndarray:
    """k indices into n points: distinct when n >= k, otherwise every point once plus random repeats."""
    if n >= k:
        return rng.choice(n, k, replace=False)
    return rng.permutation(np.concatenate([np.arange(n), rng.choice(n, k - n, replace=True)]))


def _subset(x: np.ndarray, max_points: int, rng: np.random.Generator) -> np.ndarray:
    return x if len(x) <= max_points else x[rng.choice(len(x), max_points, replace=False)]


def uses_network(network: bool | None, rigid: bool, refine: str, model_given: bool) -> bool:
    """Whether a registration uses the network: ``network`` when given, else exactly when a model
    or checkpoint is given (``model_given``) or the mode needs one (flow mode, ``refine='none'``)."""
    if network is not None:
        return bool(network)
    return model_given or not (rigid and refine == "icp")


def resolve_checkpoint(checkpoint: str | os.PathLike | None = None) -> Path:
    """The checkpoint to use: the one given, else the shipped default, else a clear error."""
    if checkpoint is not None:
        path = Path(checkpoint)
        if not path.is_file():
            raise FileNotFoundError(f"Checkpoint {path} does not exist.")
        return path
    if DEFAULT_CHECKPOINT.is_file():
        return DEFAULT_CHECKPOINT
    raise FileNotFoundError(
        f"No checkpoint was given (--checkpoint / checkpoint=) and none is shipped yet "
        f"({DEFAULT_CHECKPOINT} does not exist); train a model or pass a checkpoint file."
    )


def _features(x, n: int, channels: int, name: str) -> np.ndarray:
    f = np.asarray(x, dtype=np.float32)
    if f.shape != (n, channels):
        raise ValueError(f"{name} must have shape ({n}, {channels}), got {f.shape}.")
    return f


class _Predictor:
    """The model on sampled pairs in model space: (B, k, 3) sources, (B, k, 3) targets -> (B, k, 3)
    flows, all B in one batch (``feats`` hold one pair's (1, k, C) features, repeated B times)."""

    def __init__(self, model, feats: dict):
        self.model, self.feats = model, feats
        self.device = next(model.parameters()).device

    @torch.no_grad()
    def __call__(self, src: np.ndarray, tgt: np.ndarray) -> np.ndarray:
        s = torch.from_numpy(src.astype(np.float32)).to(self.device)
        t = torch.from_numpy(tgt.astype(np.float32)).to(self.device)
        feats = {name: f.expand(len(s), -1, -1) for name, f in self.feats.items()}
        return self.model(s, t, **feats)["flow"].double().cpu().numpy()


# --------------------------------------------------------------------------------------------------
# The function
# --------------------------------------------------------------------------------------------------
def register(
    source,
    target,
    model=None,
    checkpoint: str | os.PathLike | None = None,
    rigid: bool = False,
    refine: str = "icp",
    iterations: int = 8,
    tolerance_deg: float = 1.0,
    inlier_threshold: float | None = None,
    device: str | torch.device = "cpu",
    seed: int = 0,
    samplings: int | None = None,
    source_features=None,
    target_features=None,
    progress: bool | None = None,
    max_points: int = 20000,
    network: bool | None = None,
    matching: bool = True,
) -> RegistrationResult:
    """Move ``source`` onto ``target``: a per-point flow, or with ``rigid`` a rigid motion.

    Args:
        source: (N, 3) array (numpy, tensor or nested lists), any units and position.
        target: (M, 3) array; M may differ from N.
        model: a :class:`metareg.core.meta.MetaRegistration`; if None it is loaded from ``checkpoint``
            (or the shipped default, see :func:`resolve_checkpoint`) onto ``device``.
        rigid: fit a rigid motion by iterating the network (see the module docstring).
        refine: rigid mode: 'icp' (point-to-plane polish, the default) or 'none'.
        iterations: rigid mode, at most this many network applications (>= 1).
        tolerance_deg: rigid mode, stop when an update rotates by less than this (and moves by
            less than the same share of the source's radius).
        inlier_threshold: distance (user units) within which a moved source point counts as on
            the target; default 5 % of the source's robust radius.
        seed: seed of every sampling; the same seed gives the same result.
        samplings: flow mode, independent samplings to average; default 1 when the source fits the
            model's input, else ceil(N / num_points) capped at 4.
        source_features, target_features: (N, C) / (M, C) per-point features (e.g. colours in
            [0, 1]), required exactly when the model was trained with C = learner.in_features > 0.
        progress: flow mode, True / False / None (a bar once the work takes more than 2 s).
        max_points: clouds larger than this are polished and measured on seeded subsets.
        network: whether the network takes part. By default (None) it does when a ``model`` or
            ``checkpoint`` is passed or the mode needs it (flow mode, ``refine='none'``); rigid
            mode with ``refine='icp'`` and neither given runs the search over rotation
            hypotheses and the polish alone, without loading a model: on the registration
            benchmark that is as accurate as with the shipped tool model's network, in about half
            the time (``results/register/README.md``). True adds the network's starts (loading
            the shipped model if none is passed); False refuses a mode that needs it.
        matching: rigid mode with the polish: also match local descriptors of the two clouds and
            add the motions RANSAC finds among the matches to the hypotheses (the global stage,
            :func:`matched_hypotheses`); False searches the rotation hypotheses alone.
    Returns:
        :class:`RegistrationResult`; a warning when the alignment looks poor.
    """
    from .core.ops import three_interpolate

    started = time.perf_counter()
    source = as_cloud(source, "source")
    target = as_cloud(target, "target")
    if refine not in ("icp", "none"):
        raise ValueError(f"refine must be 'icp' or 'none', got {refine!r}.")
    if int(iterations) < 1:
        raise ValueError(f"iterations must be at least 1, got {iterations}.")
    if inlier_threshold is not None and not inlier_threshold > 0:
        raise ValueError(f"inlier_threshold must be positive, got {inlier_threshold}.")
    network = uses_network(network, rigid, refine, model is not None or checkpoint is not None)
    if not network and not (rigid and refine == "icp"):
        raise ValueError(
            "network=False needs rigid=True and refine='icp': without the network only the search "
            "over rotation hypotheses and the polish fit a motion."
        )
    if not network:
        if model is not None or checkpoint is not None:
            raise ValueError("network=False uses no model: do not pass model or checkpoint with it.")
    elif model is None:
        from .engine.checkpoint import load_model

        model, _ = load_model(resolve_checkpoint(checkpoint), device=device)
    k = int(model.config.train.num_points) if model is not None else 0
    N, M = len(source), len(target)
    channels = int(model.config.learner.in_features) if model is not None else 0
    if not network and (source_features is not None or target_features is not None):
        raise ValueError(
            "source_features / target_features only feed the network, which this call does not use: "
            "pass network=True (or a model trained with them) or leave them out."
        )
    if channels > 0 and (source_features is None or target_features is None):
        raise ValueError(
            f"The model takes {channels} feature channels per point: "
            "pass both source_features and target_features."
        )
    if channels == 0 and (source_features is not None or target_features is not None):
        raise ValueError("The model was trained without per-point features; do not pass any.")
    if channels > 0:
        source_features = _features(source_features, N, channels, "source_features")
        target_features = _features(target_features, M, channels, "target_features")
    if samplings is None:
        samplings = 1 if N <= k or k == 0 else min(4, math.ceil(N / k))
    if int(samplings) < 1:
        raise ValueError(f"samplings must be at least 1, got {samplings}.")
    samplings = int(samplings)

    # 1. One similarity transform for both clouds (float64: user coordinates can be large).
    center, scale = normalisation(source)
    for name, n in (("source", N), ("target", M)):
        if n < k:
            warnings.warn(
                f"{name} has {n} points, fewer than the {k} the model takes; points are repeated to fill it.",
                stacklevel=2,
            )
    src_n = (source - center) * scale  # (N, 3) model space, float64
    tgt_n = (target - center) * scale  # (M, 3)
    threshold_n = FRAME_RADIUS * INLIER_SHARE if inlier_threshold is None else inlier_threshold * scale
    rng = np.random.default_rng(seed)
    was_training = model.training if model is not None else False
    if model is not None:
        model.eval()  # deterministic VAE codes (its mean), batch norm with running statistics
    try:
        if not rigid:
            flow_n = _flow_mode(
                model,
                src_n,
                tgt_n,
                k,
                samplings,
                rng,
                source_features,
                target_features,
                progress,
                three_interpolate,
            )
            fields: dict = {}
        else:
            flow_n, fields = _rigid_mode(
                _Predictor(model, {}) if model is not None else None,
                src_n,
                tgt_n,
                k,
                rng,
                refine,
                int(iterations),
                tolerance_deg,
                threshold_n,
                max_points,
                source_features,
                target_features,
                bool(matching),
            )
    finally:
        if model is not None:
            model.train(was_training)

    from scipy.spatial import cKDTree

    # 4. Back to the user's units: a displacement scales by 1 / scale and ignores the centre.
    flow = flow_n / scale
    warped = source + flow
    measured = np.random.default_rng([seed, 1])
    # A target subset ten times the measured source points: denser than the source, so that
    # subsampling it adds little to the distances, and a k-d tree built in well under a second.
    tgt_eval = _subset(target, 10 * max_points, measured)
    quality = alignment_quality(
        _subset(warped, max_points, measured),
        None,
        threshold_n / scale,
        target_tree=cKDTree(tgt_eval),
        plane=True,
    )
    if rigid:
        R, t_n = fields.pop("R"), fields.pop("t")
        # x -> c + (R (x - c) s + t_n) / s = R x + (c - R c + t_n / s)
        t = center - R @ center + t_n / scale
        transform = np.eye(4)
        transform[:3, :3], transform[:3, 3] = R, t
        net_R, net_t = fields.pop("network_R"), fields.pop("network_t")
        fields.update(
            R=R, t=t, transform=transform, network_R=net_R, network_t=center - net_R @ center + net_t / scale
        )
    result = RegistrationResult(
        flow=flow,
        warped=warped,
        center=center,
        scale=scale,
        num_points=k,
        samplings=1 if rigid else samplings,
        quality=quality,
        warped_rms=quality.rms,
        seconds=time.perf_counter() - started,
        **fields,
    )
    if result.poor:
        warnings.warn(
            f"the alignment looks poor: only {100 * quality.inlier_fraction:.1f} % of the source points lie "
            f"within {quality.threshold:.4g} of the target (RMS distance {quality.rms:.4g}), and they do not "
            f"lie on its surface as a partial overlap would; the clouds may overlap too little or show "
            f"different objects, or no rotation hypothesis came near the true pose.",
            stacklevel=2,
        )
    if result.alternatives and not result.poor:
        reference = "the network's estimate" if network else "the identity"
        warnings.warn(
            f"the pose is ambiguous: {result.alternatives} other pose(s) more than {DISTINCT_DEG:g} degrees "
            f"away fit the target as well or better (the shape may be symmetric); of the poses that fit "
            f"equally well, the one nearest to {reference} is kept (result.candidates lists them all).",
            stacklevel=2,
        )
    return result


def _flow_mode(model, src_n, tgt_n, k, samplings, rng, source_features, target_features, progress, interp):
    """The per-point flow (N, 3) in model space, averaged over ``samplings`` samplings."""
    from tqdm import tqdm

    run_device = next(model.parameters()).device
    N, M = len(src_n), len(tgt_n)
    src32, tgt32 = src_n.astype(np.float32), tgt_n.astype(np.float32)
    # The carry-back searches in float64: float32 squared distances |a|^2 - 2ab + |b|^2 at radius 10
    # are off by ~1e-5, which would blur the exact flow of sampled points with their neighbours'.
    src_all = torch.from_numpy(src_n).to(run_device, torch.float64)[None]  # (1, N, 3)
    flow_n = torch.zeros(1, N, 3, dtype=torch.float64, device=run_device)
    bar = tqdm(
        total=samplings,
        desc="register",
        unit="sampling",
        disable=progress is False,
        delay=0 if progress else 2.0,
    )
    with torch.no_grad(), bar:
        for _ in range(samplings):
            si, ti = _sample_indices(N, k, rng), _sample_indices(M, k, rng)
            s = torch.from_numpy(src32[si]).to(run_device)[None]  # (1, k, 3)
            t = torch.from_numpy(tgt32[ti]).to(run_device)[None]
            feats = {}
            if source_features is not None:
                feats = {
                    "source_features": torch.from_numpy(source_features[si]).to(run_device)[None],
                    "target_features": torch.from_numpy(target_features[ti]).to(run_device)[None],
                }
            flow = model(s, t, **feats)["flow"]  # (1, k, 3)
            # Inverse-distance 3-NN from the sampled points; the sampled points keep their own flow.
            carried = interp(src_all, s.double(), flow.double(), chunk_bytes=model.config.chunk_bytes)
            carried[0, torch.from_numpy(si).to(run_device)] = flow[0].double()
            flow_n += carried
            bar.update(1)
    return (flow_n[0] / samplings).cpu().numpy()


def default_inlier_threshold(source: np.ndarray) -> float:
    """The inlier distance ``register`` uses when none is given, in the source's units:
    :data:`INLIER_SHARE` of its robust radius (:func:`metareg.data.posed.register_frame`)."""
    return FRAME_RADIUS * INLIER_SHARE / normalisation(np.asarray(source, dtype=np.float64))[1]


def _choose(candidates: list[dict], network_R: np.ndarray, margin: float = TIE_MARGIN) -> dict:
    """The polished start to keep.

    Fits whose robust cost is within ``margin`` (default :data:`TIE_MARGIN`) of the lowest are
    equally good: on a
    symmetric shape (a vase, a table) another pose fits the surfaces as well as the true one, and
    which of them scores lowest is decided by sampling noise. Among those, the one nearest to
    ``network_R`` is kept: the network's estimate where it ran (it has learned which motions
    users' pairs have, which the surfaces alone cannot tell), else the identity, the smallest
    motion (:func:`_alternatives` counts the other poses that fit as well).
    """
    lowest = min(c["robust_cost"] for c in candidates)
    tied = [c for c in candidates if c["robust_cost"] <= (1.0 + margin) * lowest]
    return min(tied, key=lambda c: rotation_angle_deg(c["R"].T @ network_R))  # ties: the first


def _alternatives(candidates: list[dict], chosen: dict, margin: float = TIE_MARGIN) -> int:
    """How many candidates fit at least as well as ``chosen`` (robust cost within ``margin`` of
    its own, or lower) in a pose more than ``DISTINCT_DEG`` away from it."""
    return int(
        sum(
            c["robust_cost"] <= (1.0 + margin) * chosen["robust_cost"]
            and rotation_angle_deg(c["R"].T @ chosen["R"]) > DISTINCT_DEG
            for c in candidates
        )
    )


def _iterate(predict, s, tg, starts, iterations, tolerance_deg):
    """The network's iterations from several starts at once, one batch per application.

    Args:
        s, tg: (k, 3) sampled source and target (model space); starts: list of (R, t).
    Returns:
        per start: (R, t, applications used, converged, history of update angles).
    """
    R = np.stack([r for r, _ in starts])  # (B, 3, 3)
    t = np.stack([v for _, v in starts])  # (B, 3)
    B = len(starts)
    used, converged, history = np.zeros(B, int), np.zeros(B, bool), [[] for _ in range(B)]
    active = np.ones(B, bool)
    for _ in range(iterations):
        idx = np.flatnonzero(active)
        if len(idx) == 0:
            break
        moved = np.einsum("bij,nj->bni", R[idx], s) + t[idx, None]  # (b, k, 3)
        # The model's frame: each source as it now lies, centred (its size is unchanged by a motion).
        c = moved.mean(axis=1, keepdims=True)
        flow = predict(moved - c, tg[None] - c)
        for row, b in enumerate(idx):
            if not np.isfinite(flow[row]).all():
                active[b] = False  # keep the last estimate; the polish and the quality report judge it
                continue
            used[b] += 1
            dR, dt, _ = robust_kabsch(moved[row], moved[row] + flow[row])
            R[b], t[b] = compose(dR, dt, R[b], t[b])
            angle = rotation_angle_deg(dR)
            history[b].append(angle)
            if angle < tolerance_deg and np.linalg.norm(dt) < np.radians(tolerance_deg) * FRAME_RADIUS:
                converged[b], active[b] = True, False
    return [(R[b], t[b], int(used[b]), bool(converged[b]), history[b]) for b in range(B)]


def _screen(src_s, centres, axes, tree, normals, threshold_n, keep, matched=()):
    """Rotation hypotheses over all of SO(3), screened by a short batched ICP.

    Each of the :func:`metareg.refine.rotation_grid` rotations starts with the centroids
    ``centres`` = (source's, target's) on each other, and so do the alignments of principal axes
    ``axes`` (list of (R, t)), and the motions ``matched`` (list of (R, t)) as they are; all are
    polished together for
    ``SCREEN_ITERATIONS`` on the few points ``src_s`` (S, 3) and ranked by the robust cost there.
    Returns the ``keep`` best whose rotations are more than ``DISTINCT_DEG`` apart, as dicts of
    'start' (name), 'R0' / 't0' (the hypothesis) and 'R' / 't' (after the screen), best first.
    """
    grid = rotation_grid()
    names = ["rotation 1 (identity)"] + [f"rotation {i + 1}" for i in range(1, len(grid))]
    R0 = np.concatenate([grid, np.stack([r for r, _ in axes])])
    names += [f"principal axes {i + 1}" for i in range(len(axes))]
    cs, ct = centres
    t0 = ct - R0[: len(grid)] @ cs
    t0 = np.concatenate([t0, np.stack([v for _, v in axes])])
    if len(matched):
        R0 = np.concatenate([R0, np.stack([r for r, _ in matched])])
        t0 = np.concatenate([t0, np.stack([v for _, v in matched])])
        names += [f"matched {i + 1}" for i in range(len(matched))]
    R, t = icp_batch(src_s, R0, t0, tree, normals, iterations=SCREEN_ITERATIONS, min_distance=threshold_n)
    d, _ = tree.query((src_s @ R.transpose(0, 2, 1) + t[:, None]).reshape(-1, 3), k=1)
    cost = np.mean(np.minimum(d.reshape(len(R), -1) / threshold_n, 1.0) ** 2, axis=1)
    kept: list[dict] = []
    for h in np.argsort(cost, kind="stable"):
        if all(rotation_angle_deg(R[h].T @ k["R"]) > DISTINCT_DEG for k in kept):
            kept.append({"start": names[h], "R0": R0[h], "t0": t0[h], "R": R[h], "t": t[h]})
        if len(kept) == keep:
            break
    return kept


def matched_hypotheses(src: np.ndarray, tgt: np.ndarray, rng: np.random.Generator) -> list:
    """Poses from local geometry alone (:mod:`metareg.descriptors`), in model space: FPFH of both
    clouds downsampled to FEATURE_VOXEL, mutual nearest descriptors, RANSAC on triples of them;
    the (R, t) that most matches agree with, most first."""
    from .descriptors import downsample, fpfh, match, oriented_normals, ransac

    src_d, tgt_d = downsample(src, FEATURE_VOXEL), downsample(tgt, FEATURE_VOXEL)
    if len(src_d) < 3 or len(tgt_d) < 3:
        return []
    fs = fpfh(src_d, oriented_normals(src_d, k=NORMAL_NEIGHBOURS), FEATURE_RADIUS)
    ft = fpfh(tgt_d, oriented_normals(tgt_d, k=NORMAL_NEIGHBOURS), FEATURE_RADIUS)
    pairs = match(fs, ft, mutual=True)
    found = ransac(
        src_d[pairs[:, 0]], tgt_d[pairs[:, 1]], 1.5 * FEATURE_VOXEL, rng, RANSAC_TRIPLES, RANSAC_KEEP
    )
    return [(R, t) for R, t, _ in found]


def _rigid_mode(
    predict,
    src_n,
    tgt_n,
    k,
    rng,
    refine,
    iterations,
    tolerance_deg,
    threshold_n,
    max_points,
    source_features,
    target_features,
    matching,
):
    """Network iterations, then the polish; returns the flow (N, 3) in model space and result fields."""
    from scipy.spatial import cKDTree

    N, M = len(src_n), len(tgt_n)
    if predict is not None:
        si, ti = _sample_indices(N, k, rng), _sample_indices(M, k, rng)
        s, tg = src_n[si], tgt_n[ti]
    if source_features is not None:
        dev = predict.device
        predict.feats = {
            "source_features": torch.from_numpy(source_features[si]).to(dev)[None],
            "target_features": torch.from_numpy(target_features[ti]).to(dev)[None],
        }
    # The network's first start: the centroids on each other (users' clouds can lie in frames far
    # apart, while the model was trained on motions of up to about half the object's size).
    centroids = (np.eye(3), tgt_n.mean(axis=0) - src_n.mean(axis=0))
    starts = [centroids]
    if refine == "icp":
        polish_rng = np.random.default_rng(rng.integers(2**62))
        src_w = _subset(src_n, min(max_points, POLISH_POINTS), polish_rng)
        src_c = src_w[: min(len(src_w), SELECT_POINTS)]  # src_w is already in random order
        tgt_w = _subset(tgt_n, max_points, polish_rng)
        tree = cKDTree(tgt_w)
        normals = estimate_normals(tgt_w, tree=tree)
        polish = {"target_tree": tree, "target_normals": normals, "min_distance": threshold_n}
        # Poses anywhere in SO(3): the best few rotation hypotheses after a short batched ICP, and
        # the network started from the first NETWORK_STARTS of them (in the same batches as its
        # start from the centroids), where its trained range of motions reaches the truth.
        # The screen compares rough poses: a target of a few thousand points is enough, and a
        # small k-d tree answers its many queries faster (a large target is in random order).
        screen_tree, screen_normals = tree, normals
        if len(tgt_w) > SCREEN_TARGET_POINTS:
            screen_tree = cKDTree(tgt_w[:SCREEN_TARGET_POINTS])
            screen_normals = normals[:SCREEN_TARGET_POINTS]
        matched = []
        if matching:
            matched = matched_hypotheses(
                _subset(src_n, FEATURE_POINTS, polish_rng),
                _subset(tgt_n, FEATURE_POINTS, polish_rng),
                np.random.default_rng(polish_rng.integers(2**62)),
            )
        screened = _screen(
            src_w[: min(len(src_w), SCREEN_POINTS)],
            (src_n.mean(axis=0), tgt_n.mean(axis=0)),
            principal_axes_starts(src_n, tgt_n),
            screen_tree,
            screen_normals,
            threshold_n,
            SCREEN_KEEP,
            matched,
        )
        starts += [(h["R0"], h["t0"]) for h in screened[: NETWORK_STARTS if predict is not None else 0]]
    if predict is not None:
        runs = _iterate(predict, s, tg, starts, iterations, tolerance_deg)
    else:  # no network: its start stays where it is
        runs = [(R0, t0, 0, None, []) for R0, t0 in starts]
    R, t, used, converged, history = runs[0]
    fields = {
        "iterations": used,
        "converged": converged,
        "history": history,
        "refine": refine,
        "network_R": R,
        "network_t": t,
        "start": "network" if predict is not None else "centroids",
    }
    if refine == "icp":
        # Every start is polished on a few points; only the chosen one is then polished on all of them.
        choice = [("network", (R, t))] if predict is not None else []  # else it is the centroids
        choice += [("centroids", centroids), ("identity", (np.eye(3), np.zeros(3)))]
        choice += [(h["start"], (h["R"], h["t"])) for h in screened]
        choice += [(f"network from {h['start']}", run[:2]) for h, run in zip(screened, runs[1:])]
        candidates = []
        for start, (R0, t0) in choice:
            Rp, tp, its = icp(
                src_c, tgt_w, R0, t0, max_iterations=SELECT_ITERATIONS, tolerance=SELECT_TOLERANCE, **polish
            )
            q = alignment_quality(src_c @ Rp.T + tp, None, threshold_n, target_tree=tree)
            candidates.append(
                {
                    "start": start,
                    "robust_cost": q.robust_cost,
                    "inlier_fraction": q.inlier_fraction,
                    "R": Rp,
                    "t": tp,
                    "its": its,
                }
            )
        chosen = _choose(candidates, R)
        alternatives = _alternatives(candidates, chosen)
        fields["start"], R, t, its = chosen["start"], chosen["R"], chosen["t"], chosen["its"]
        fields["candidates"] = [
            {k: c[k] for k in ("start", "robust_cost", "inlier_fraction", "R")} | {"icp_iterations": c["its"]}
            for c in candidates
        ]
        fields["alternatives"] = alternatives
        R, t, more = icp(src_w, tgt_w, R, t, tolerance=POLISH_TOLERANCE, **polish)
        # Then only the matches nearer than their median (or the inlier distance): where the views
        # overlap in part, the points without a counterpart no longer pull the pose off.
        R, t, tight = icp(src_w, tgt_w, R, t, tolerance=POLISH_TOLERANCE, trim=OVERLAP_TRIM, **polish)
        more += tight
        fields["icp_iterations"] = its + more
    fields["R"], fields["t"] = R, t
    return src_n @ R.T + t - src_n, fields
