"""Evaluation: the paper's metrics (and HPLFlowNet's) over a dataset, for a model or a baseline.

A *predictor* maps a batch dict (see :mod:`metareg.engine.batching`) to a (B, N, 3) flow. Models and
baselines both become predictors, so every row of every table goes through the same code:

    summary = evaluate(model_predictor(model), test_set, config)

Evaluation is deterministic: test pairs are seeded per item by the datasets, sub-sampling to the
model's input size is seeded per index, and models run in eval mode (the VAE uses its mean).
Pairs with one-to-one points (ModelNet-style) keep them when sub-sampled, the paper's protocol;
``pairing='independent'`` sub-samples source and target separately instead
(:func:`metareg.engine.batching.fit_point_count`).
Memory stays flat over any number of pairs: metrics are accumulated as sums, not lists.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import torch

from ..core.config import Config
from ..core.losses import chamfer_distance
from ..core.metrics import MetricAccumulator, flow_metrics, rigid_metrics
from .batching import batch_features, eval_loader

__all__ = ["evaluate", "model_predictor", "format_table", "write_json", "TABLE_KEYS"]

Predictor = Callable[[dict], torch.Tensor]

#: Rows printed by :func:`format_table`: (key, label, is a percentage).
TABLE_KEYS = [
    ("epe", "EPE", False),
    ("acc_0.05", "ACC(0.05)", True),
    ("acc_0.1", "ACC(0.1)", True),
    ("chamfer", "C.D.", False),
    ("acc3d_strict", "Acc3DS", True),
    ("acc3d_relax", "Acc3DR", True),
    ("outliers3d", "Outliers3D", True),
    ("rot_err_deg", "rot. err (deg)", False),
    ("trans_err", "trans. err", False),
]


def model_predictor(model) -> Predictor:
    """A predictor from a :class:`metareg.core.meta.MetaRegistration` (put in eval mode)."""
    model.eval()

    def predict(batch: dict) -> torch.Tensor:
        source_features, target_features = batch_features(batch, model.config)
        return model(batch["source"], batch["target"], source_features, target_features)["flow"]

    return predict


@torch.no_grad()
def evaluate(
    predictor: Predictor,
    dataset,
    config: Config,
    batch_size: int = 16,
    device: str | torch.device = "cpu",
    limit: int | None = None,
    num_points: int | None = None,
    progress: bool = False,
    num_workers: int = 0,
    pairing: str = "one_to_one",
) -> dict:
    """Metrics of ``predictor`` over ``dataset``, per sample then averaged.

    Args:
        config: gives the input size (train.num_points, unless ``num_points``) and the minimum
            (learner.npoint[0]) clouds are brought to, and the chunk budget.
        limit: evaluate only the first ``limit`` items.
        pairing: 'one_to_one' (a pair's target keeps the images of the kept source points) or
            'independent' (each cloud sub-sampled by its own draw); see
            :data:`metareg.engine.batching.PAIRINGS`.
    Returns:
        {metric: mean over samples, 'num_samples': n, 'num_ignored': k}. 'chamfer' is the
        Chamfer distance between the warped source and the target (mean squared nearest-neighbour
        distance, both ways); rotation/translation errors appear for rigid datasets.
    """
    if limit is not None:
        dataset = torch.utils.data.Subset(dataset, range(min(limit, len(dataset))))
    if len(dataset) == 0:
        raise ValueError("The evaluation dataset is empty.")
    loader = eval_loader(
        dataset,
        num_points or config.train.num_points,
        config.learner.npoint[0],
        batch_size,
        0,
        num_workers,
        pairing,
    )
    acc = MetricAccumulator()
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(dataset), desc="evaluate", dynamic_ncols=True)
    for batch in loader:
        batch = {k: v.to(device) for k, v in batch.items()}
        flow = predictor(batch).float()
        mask = batch.get("mask")
        values = flow_metrics(flow, batch["flow"], mask)
        values["chamfer"] = chamfer_distance(
            batch["source"] + flow, batch["target"], mask_a=mask, chunk_bytes=config.chunk_bytes
        )
        if "rotation" in batch:
            values.update(rigid_metrics(batch["source"], flow, batch["rotation"], batch["translation"], mask))
        acc.update({k: v.detach().cpu() for k, v in values.items()})
        if bar is not None:
            bar.update(flow.shape[0])
    if bar is not None:
        bar.close()
    return acc.compute()


def format_table(rows: dict[str, dict], paper: dict[str, dict] | None = None) -> str:
    """A Markdown table: one row per method, columns from :data:`TABLE_KEYS` that any row has.

    ``paper`` optionally maps method -> {metric: the paper's value} to print beside ours.
    """
    keys = [k for k in TABLE_KEYS if any(k[0] in r for r in rows.values())]
    head = ["method", *(label for _, label, _ in keys), "pairs"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]

    def fmt(v, pct):
        if v is None or (isinstance(v, float) and v != v):
            return "–"
        return f"{100 * v:.2f}%" if pct else f"{v:.4f}"

    for name, r in rows.items():
        lines.append(
            "| "
            + " | ".join([name, *(fmt(r.get(k), pct) for k, _, pct in keys), str(r.get("num_samples", ""))])
            + " |"
        )
        if paper and name in paper:
            p = paper[name]
            lines.append(
                "| " + " | ".join([f"{name} (paper)", *(fmt(p.get(k), pct) for k, _, pct in keys), ""]) + " |"
            )
    return "\n".join(lines)


def write_json(path: str | Path, data: dict) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2, default=float))
