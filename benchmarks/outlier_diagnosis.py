"""What P.O. (148 uniform outliers in [-10, 10]^3 on source and target) does to a rigid-shape model.

For each checkpoint, on validation pairs (every 10th training shape, labels 0-19; never the test
split unless ``--split test``), with and without the outliers, both at the model's input size
(one-to-one pairs, so the outliers keep their share of 148 / 2196 there):

- centres: the share of set conv 1-4's farthest-point centres that are outliers (source and
  target; set convs 3-4 sample the source's set-conv-2 centres), and of the neighbours of the
  inlier centres, in their balls and in the flow embedding's frame-2 neighbours;
- EPE at the tenth of the inliers nearest to an outlier against the other nine tenths, with the
  outliers in the input and with them removed from both clouds (the same inlier points);
- batch norm in evaluation mode: how far the batch's per-channel mean and variance at every
  normalisation lie from the running statistics, on clean clouds and on clouds with outliers;
  and the EPE with batch statistics instead (a diagnosis, not a proposed evaluation);
- with ``--fe-nsample``, all of it with the flow embedding's k set to another value than the
  trained one (the long preset's models relate every source centre to all 64 target centres);
- ceilings: the EPE with the outliers removed after sub-sampling (the model sees the same 2048 /
  2196 share of inliers) and on the clean pairs; for ours also with theta_2 computed from the
  outlier-free clouds while the learner sees the outliers (how much of the damage enters
  through the task encoder).

    python benchmarks/outlier_diagnosis.py --data-root data \\
        --checkpoint metareg/pretrained/long/synthshapes40/f3d.pt \\
        --checkpoint metareg/pretrained/long/synthshapes40/meta_v128.pt --out outliers.json
"""

from __future__ import annotations

import argparse
import copy
import json
from pathlib import Path

import torch
from torch.utils.data import Subset

from metareg.core import ops
from metareg.core.layers import SetConv
from metareg.data import modelnet40_pairs
from metareg.data.named import VAL_EVERY, ensure_embedded
from metareg.engine.batching import eval_loader
from metareg.engine.checkpoint import load_model
from metareg.engine.provenance import provenance

NEAR_FRACTION = 0.1  # the tenth of the inliers nearest to an outlier


def pair_sets(root: str, split: str, limit: int):
    """(clean, with outliers) datasets of the same pairs (same shapes, motions and seeds)."""
    folder = ensure_embedded("synthshapes40", root)
    out = []
    for noise in (None, "po"):
        train, test = modelnet40_pairs(folder, setting="unseen", noise=noise)
        if split == "val":
            ds = Subset(train, [i for i in range(len(train)) if i % VAL_EVERY == VAL_EVERY - 1])
        else:
            ds = test
        out.append(Subset(ds, range(min(limit, len(ds)))))
    return out


def target_outliers(batch: dict) -> torch.Tensor:
    """(B, M) bool: target points that are the image of no kept source inlier."""
    flags = torch.ones(batch["target"].shape[:2], dtype=torch.bool)
    for b in range(flags.shape[0]):
        corr = batch["correspondence"][b][batch["mask"][b]]
        flags[b, corr] = False
    return flags


def _which(points: torch.Tensor, chosen: torch.Tensor) -> torch.Tensor:
    """(B, S) index into points (B, N, 3) of each chosen point (B, S, 3) (exact copies)."""
    d = torch.cdist(chosen.double(), points.double(), compute_mode="donot_use_mm_for_euclid_dist")
    return d.argmin(-1)


def _distinct_share(idx: torch.Tensor, flags: torch.Tensor, keep: torch.Tensor) -> float:
    """Share of outliers among the distinct neighbours (idx (B, S, K) into flags (B, N)) of
    the centres where keep (B, S) is True."""
    s, _ = idx.sort(-1)
    distinct = torch.ones_like(s, dtype=torch.bool)
    distinct[..., 1:] = s[..., 1:] != s[..., :-1]
    out = torch.gather(flags, 1, s.flatten(1)).view_as(s)
    sel = distinct & keep.unsqueeze(-1)
    return float((out & sel).sum() / sel.sum().clamp(min=1))


class Recorder:
    """Records every set conv's (cloud, centres, ball indices) of one forward pass."""

    def __init__(self, model):
        self.calls, self.convs = [], [m for m in model.modules() if isinstance(m, SetConv)]
        for conv in self.convs:
            conv.neighbourhoods = self._wrap(conv, conv.neighbourhoods)

    def _wrap(self, conv, original):
        def neighbourhoods(xyz, chunk_bytes=None):
            centres, idx = original(xyz, chunk_bytes)
            self.calls.append((conv, xyz, centres, idx))
            return centres, idx

        return neighbourhoods


def centre_shares(model, batch, acc: dict) -> None:
    """Add this batch's outlier shares per layer to acc (lists of floats)."""
    rec = Recorder(model)
    model(batch["source"], batch["target"])
    src_flags, tgt_flags = ~batch["mask"], target_outliers(batch)
    flags_of = {id(batch["source"]): src_flags, id(batch["target"]): tgt_flags}
    names = {id(c): f"sa{i + 1}" for i, c in enumerate(rec.convs)}
    seen = {}
    l2 = []
    for conv, xyz, centres, idx in rec.calls:
        flags = flags_of[id(xyz)]
        cflags = torch.gather(flags, 1, _which(xyz, centres))
        flags_of[id(centres)] = cflags
        name = names[id(conv)]
        frame = "target" if seen.get(name) else "source"
        seen[name] = True
        acc.setdefault(f"{name} {frame}: centres", []).append(float(cflags.float().mean()))
        acc.setdefault(f"{name} {frame}: ball neighbours of inlier centres", []).append(
            _distinct_share(idx, flags, ~cflags)
        )
        if name == "sa2":
            l2.append((centres, cflags))
    (c1, f1), (c2, f2) = l2[:2]
    k = min(model.learner.fe.nsample, c2.shape[1])
    fe_idx = ops.knn(c1, c2, k)
    acc.setdefault("flow embedding: frame-2 neighbours of inlier centres", []).append(
        _distinct_share(fe_idx, f2, ~f1)
    )
    for conv in rec.convs:  # back to the class's method
        del conv.neighbourhoods


def _epe(flow, truth):
    return (flow - truth).norm(dim=-1)


@torch.no_grad()
def diagnose(path: str, clean_set, po_set, batch: int, fe_nsample: int | None = None) -> dict:
    model, _ = load_model(path)
    if fe_nsample is not None:  # a diagnosis: the trained weights with a more local flow embedding
        model.learner.fe.nsample = fe_nsample
    meta = model.config.meta.enabled
    n, npoint = model.config.train.num_points, model.config.learner.npoint[0]
    sums: dict[str, list[float]] = {}
    shares: dict[str, list[float]] = {}
    bn = {"clean": {}, "po": {}}

    def add(key, values):
        sums.setdefault(key, []).extend(float(v) for v in values)

    norms = {name: m for name, m in model.named_modules() if isinstance(m, torch.nn.BatchNorm1d)}

    def hook(name, store):
        def f(module, inputs, output):
            x = inputs[0].double()
            z = (x.mean(0) - module.running_mean) / (module.running_var + module.eps).sqrt()
            r = x.var(0) / (module.running_var + module.eps)
            store.setdefault(name, []).append((float(z.abs().mean()), float(r.mean())))

        return f

    # batch statistics instead of the running ones, without changing them (momentum 0)
    batch_bn = copy.deepcopy(model)
    for m in batch_bn.modules():
        if isinstance(m, torch.nn.BatchNorm1d):
            m.train()
            m.momentum = 0.0

    clean_batches = eval_loader(clean_set, n, npoint, batch)
    po_batches = eval_loader(po_set, n, npoint, batch)
    for clean, po in zip(clean_batches, po_batches):
        handles = [m.register_forward_hook(hook(k, bn["clean"])) for k, m in norms.items()]
        add("EPE clean pairs", _epe(model(clean["source"], clean["target"])["flow"], clean["flow"]).mean(1))
        for h in handles:
            h.remove()
        handles = [m.register_forward_hook(hook(k, bn["po"])) for k, m in norms.items()]
        flow = model(po["source"], po["target"])["flow"]
        for h in handles:
            h.remove()
        mask = po["mask"]
        err = _epe(flow, po["flow"])
        add("EPE P.O.", [(e[m]).mean() for e, m in zip(err, mask)])
        add(
            "EPE P.O., batch-norm batch statistics",
            [
                (e[m]).mean()
                for e, m in zip(_epe(batch_bn(po["source"], po["target"])["flow"], po["flow"]), mask)
            ],
        )
        add(
            "EPE clean, batch-norm batch statistics",
            _epe(batch_bn(clean["source"], clean["target"])["flow"], clean["flow"]).mean(1),
        )
        tflags = target_outliers(po)
        centre_shares(model, po, shares)
        for b in range(len(mask)):
            m, t = mask[b], ~tflags[b]
            src, tgt = po["source"][b : b + 1, m], po["target"][b : b + 1, t]
            alone = model(src, tgt)["flow"][0]
            e_alone = _epe(alone, po["flow"][b, m])
            e_with = err[b, m]
            d = torch.cdist(po["source"][b, m], po["source"][b, ~m]).min(1).values
            near = d <= d.quantile(NEAR_FRACTION)
            add("EPE P.O. outliers removed after sub-sampling", [e_alone.mean()])
            add("EPE P.O., inliers nearest an outlier", [e_with[near].mean()])
            add("EPE P.O., the other inliers", [e_with[~near].mean()])
            add("EPE outliers removed, inliers nearest an outlier", [e_alone[near].mean()])
            add("EPE outliers removed, the other inliers", [e_alone[~near].mean()])
            if meta:
                theta = model.encode_task(src, tgt)["theta_2"]
                f = model.learner(po["source"][b : b + 1], po["target"][b : b + 1], theta)[0]
                add("EPE P.O., theta_2 from the outlier-free clouds", [_epe(f[m], po["flow"][b, m]).mean()])
    result = {
        "checkpoint": path,
        "fe_nsample": model.learner.fe.nsample,
        "pairs": len(sums["EPE clean pairs"]),
        "epe": {k: sum(v) / len(v) for k, v in sums.items()},
        "outlier_share": {k: sum(v) / len(v) for k, v in shares.items()},
        "batch_norm": {
            cond: {
                name: {
                    "mean |batch mean - running mean| / running std": sum(a for a, _ in v) / len(v),
                    "mean batch var / running var": sum(b for _, b in v) / len(v),
                }
                for name, v in store.items()
            }
            for cond, store in bn.items()
        },
    }
    return result


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data-root", default="data")
    p.add_argument("--checkpoint", action="append", required=True, help="a rigid-shape model (repeatable)")
    p.add_argument("--split", choices=["val", "test"], default="val")
    p.add_argument("--pairs", type=int, default=200, help="pairs per condition (default: 200)")
    p.add_argument("--batch", type=int, default=16)
    p.add_argument(
        "--fe-nsample",
        type=int,
        help="evaluate with this flow-embedding k instead of the trained one (a diagnosis)",
    )
    p.add_argument("--out", type=Path, help="write the results to this JSON file")
    a = p.parse_args()
    clean_set, po_set = pair_sets(a.data_root, a.split, a.pairs)
    results = [diagnose(c, clean_set, po_set, a.batch, a.fe_nsample) for c in a.checkpoint]
    for r in results:
        print(f"\n{r['checkpoint']} ({r['pairs']} {a.split} pairs, flow-embedding k {r['fe_nsample']})")
        for k, v in {**r["epe"], **r["outlier_share"]}.items():
            print(f"  {k}: {v:.4f}")
        for cond in ("clean", "po"):
            z = [x["mean |batch mean - running mean| / running std"] for x in r["batch_norm"][cond].values()]
            q = [x["mean batch var / running var"] for x in r["batch_norm"][cond].values()]
            print(
                f"  batch norm, {cond}: |mean shift| / std {min(z):.2f}-{max(z):.2f}, "
                f"variance ratio {min(q):.2f}-{max(q):.2f} over {len(z)} layers"
            )
    if a.out:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(
            json.dumps({"split": a.split, "models": results, "provenance": provenance()}, indent=2)
        )


if __name__ == "__main__":
    main()
