"""Why a scene-flow run sits at the zero flow: two checks on the `long` preset's scene models.

    python benchmarks/scene_diagnosis.py fit --data-root data [--steps 150] [--lr 1e-3] \
        [--resample] [section.field=value ...]
    python benchmarks/scene_diagnosis.py predict --data-root data \
        --checkpoint metareg/pretrained/long/flyingshapes3d/f3d.pt
    python benchmarks/scene_diagnosis.py occupancy --data-root data [--radius 1.5 3 6 12]
    python benchmarks/scene_diagnosis.py bounds --data-root data [--dataset synthshapes40] \
        [--split test]
    python benchmarks/scene_diagnosis.py pairs --data-root data \
        --checkpoint metareg/pretrained/long/flyingshapes3d/meta_v128.pt [--dataset synthshapes40_posed]
    python benchmarks/scene_diagnosis.py theta --data-root data \
        --checkpoint metareg/pretrained/long/flyingshapes3d/meta_v128.pt [--dataset synthshapes40]
    python benchmarks/scene_diagnosis.py curves --out curves.png \
        f3d=runs/long/flyingshapes3d/f3d ours=runs/long/flyingshapes3d/meta_v128
    python benchmarks/scene_diagnosis.py variant --data-root data --steps 300 \
        --out runs/scene_variants/no_cycle loss.cycle_weight=0

``fit``: a fresh F3D of the `long` scene configuration trained on four fixed *training* scenes
(the trainer's loss, Adam at lr 1e-3, one thread; ``--resample``: other random points of the
same four scenes every step, so that memorising point positions does not help). If its EPE on
them does not fall far below the zero flow, the loss, the mask or the flow head is broken; if
it does, the pipeline can represent scene flow and a plateau at the zero flow in a real run is
a matter of learning.

``predict``: a trained checkpoint on eight *validation* scenes: the mean length of its predicted
flow against the true one, the cosine between the two, and its EPE beside the zero flow's and
the project's ICP's. A model that learned nothing predicts a flow of near zero length.

``occupancy``: how many points each set conv's balls hold on eight training scenes (frame 1,
the training sampling), level by level with the model's own farthest-point sampling: a ball
holding only its centre gives the set conv no geometry to describe.

``bounds``: what one motion per scene explains, on the 20 validation scenes: the EPE of the
zero flow, of the best constant flow (the per-axis median of the true flow) and of the best
rigid motion (least-squares fit to the true flow), each over the valid points. A model that
only finds the scene's dominant motion reaches the middle number. Beside it, that constant
flow's training loss with the paper's cycle term: a model that does not yet tell the two frames
apart predicts the same c for (S + c, S), so v' = v = c and the term adds lambda |c + c| =
2 lambda |c| (the paper's lambda, 0.3) to the flow term's EPE; where that sum is not below the
zero flow's, the easiest partial solution gains nothing. ``--dataset synthshapes40``: the same on
the held-out training shapes. ``--split test``: the same on the test scenes, a reference beside
the zero flow and ICP for reported results (nothing is chosen on it).

``pairs``: a trained checkpoint on 16 validation scenes in one batch, in training mode (batch
statistics): for the input of every batch norm of the learner, each pair's spread over its
points (min / median / max over the pairs) and the share of the variance that lies between the
pairs. With per-pair weights (ours) one pair can scale its activations far above the others';
the shared statistics are then its own and the other pairs' features shrink towards a constant.

``curves``: the training EPE (means over 50 steps) and validation EPE of scene runs
(``NAME=FOLDER``, each holding train.csv and val.csv) against the step, in one picture.

``variant``: a fresh F3D of the `long` scene configuration with some settings changed
(``section.field=value``, YAML values) trained on the whole training split for ``--steps`` with
the trainer of ``reproduce`` (its log in ``--out``), then validated beside the zero flow and ICP
on the 20 validation scenes: does the change leave the zero-flow plateau?
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
import torch.nn.functional as F

from metareg.core.baselines import icp
from metareg.core.layers import MetaLinear
from metareg.core.meta import MetaRegistration
from metareg.core.metrics import flow_metrics
from metareg.engine.batching import collate_pairs, fit_point_count
from metareg.engine.checkpoint import load_model
from metareg.engine.train import TrainingStep, make_optimizer
from metareg.reproduce.runner import Reproduction


def _batch(dataset, count: int) -> dict:
    """The first ``count`` pairs as one batch; clouds of different sizes (a posed set's crops)
    are reduced to the batch's smallest by random subsets."""
    items = [dataset[i] for i in range(count)]
    n = min(min(it["source"].shape[0], it["target"].shape[0]) for it in items)
    rng = np.random.default_rng(0)
    return collate_pairs([fit_point_count(it, n, 0, rng) for it in items])


def _splits(data_root: str, config, dataset: str | None = None):
    """(name, (train, validation, test)) of ``dataset``, by default the long preset's scenes."""
    r = Reproduction("long", data_root=data_root, runs="/nonexistent", jobs=1)
    name = dataset or r.p.scenes
    return name, r.data(name, config)


def _epe(flow, batch) -> float:
    return float(flow_metrics(flow, batch["flow"], batch.get("mask"))["epe"].mean())


def _report(model, b: dict) -> str:
    """A model on a batch of scenes: the length of its flow and its cosine with the truth (valid
    points), and its EPE beside the zero flow's and the project's ICP's."""
    flow = model(b["source"], b["target"])["flow"]
    valid = b["mask"].bool()
    cosine = F.cosine_similarity(flow, b["flow"], dim=-1)[valid].mean()
    return (
        f"{len(flow)} validation scenes: predicted |flow| {flow.norm(dim=-1)[valid].mean():.4f}, "
        f"true {b['flow'].norm(dim=-1)[valid].mean():.4f}, cosine {cosine:.3f}; EPE: model "
        f"{_epe(flow, b):.4f}, zero flow {_epe(torch.zeros_like(flow), b):.4f}, "
        f"ICP {_epe(icp(b['source'], b['target'], 50)[0], b):.4f}"
    )


def _changed_config(r: Reproduction, changes: list[str]):
    """The `long` scene F3D configuration with ``section.field=value`` changes (YAML values)."""
    import yaml

    from metareg.core.config import config_from_dict

    base = r.config(meta=False, task="scenes").to_dict()
    for change in changes:
        key, _, value = change.partition("=")
        section, _, name = key.partition(".")
        if not (value and name):
            raise SystemExit(f"'{change}' is not section.field=value.")
        # config_from_dict rejects, by name, a section or field the configuration does not have
        base.setdefault(section, {})[name] = yaml.safe_load(value)
    return config_from_dict(base)


def fit(data_root: str, steps: int, changes: list[str], resample: bool, lr: float = 1e-3) -> None:
    r = Reproduction("long", data_root=data_root, runs="/nonexistent", jobs=1)
    config = _changed_config(r, changes)
    train, _, _ = r.data(r.p.scenes, config)
    fit_pairs(train, config, steps, resample, lr)


def fit_pairs(train, config, steps: int, resample: bool, lr: float = 1e-3, prepare=None) -> None:
    """A fresh model of ``config`` trained on the first four pairs of ``train`` (Adam at ``lr``,
    the trainer's loss), printing every 10 steps its loss and EPE on them and, for ours, the size
    of theta_2 against theta_1. ``prepare(model)``, if given, changes the model before training
    (an ad hoc variant, e.g. a frozen parameter)."""
    torch.manual_seed(0)
    batch = _batch(train, 4)
    torch.manual_seed(0)
    model = MetaRegistration(config)
    if prepare is not None:
        prepare(model)
    step, optimizer = TrainingStep(model), make_optimizer(model, lr)
    print(f"4 training pairs, zero-flow EPE {_epe(torch.zeros_like(batch['flow']), batch):.4f}")
    start = time.perf_counter()
    for i in range(steps + 1):
        model.train()
        if resample:  # the same four pairs, other random points of each frame every step
            batch = _batch(train, 4)
        loss, _, out = step(batch)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        if i % 10 == 0:
            extra = ""
            if "theta_2" in out:
                norm1, norm2 = _theta_sizes(model, {k: v.detach() for k, v in out["theta_2"].items()})
                extra = f", |theta_2| {norm2.median():.3f} = {norm2.median() / norm1:.3f} x |theta_1|"
            print(
                f"step {i}: loss {loss.item():.4f}, EPE {_epe(out['flow'].detach(), batch):.4f}, "
                f"{time.perf_counter() - start:.0f} s{extra}",
                flush=True,
            )


def _theta_sizes(model, theta_2) -> tuple[torch.Tensor, torch.Tensor]:
    """|theta_1| over the meta-learned layers (the learner's own weights) and |theta_2| of each
    pair over the same layers, (B,)."""
    keys = list(model.learner.meta_layer_shapes(model.config.meta.meta_layers))
    w1 = {m.key: m.weight.detach() for m in model.learner.modules() if isinstance(m, MetaLinear)}
    norm1 = torch.cat([w1[k].flatten() for k in keys]).norm()
    return norm1, torch.cat([theta_2[k].flatten(1) for k in keys], dim=1).norm(dim=1)


@torch.no_grad()
def predict(data_root: str, checkpoint: str) -> None:
    model, _ = load_model(checkpoint)
    model.eval()
    r = Reproduction("long", data_root=data_root, runs="/nonexistent", jobs=1)
    _, val, _ = r.data(r.p.scenes, model.config)
    print(_report(model, _batch(val, 8)), flush=True)


@torch.no_grad()
def occupancy(data_root: str, radius: list[float] | None) -> None:
    from metareg.core.ops import farthest_point_sample, group, square_distance

    r = Reproduction("long", data_root=data_root, runs="/nonexistent", jobs=1)
    config = r.config(meta=False, task="scenes")
    train, _, _ = r.data(r.p.scenes, config)
    torch.manual_seed(0)
    points = _batch(train, 8)["source"]  # (8, N, 3)
    radii = radius or list(config.learner.radius)
    print(f"{points.shape[1]} points per frame, radii {radii}, neighbours {list(config.learner.nsample)}")
    for level, (n, rad, k) in enumerate(zip(config.learner.npoint, radii, config.learner.nsample), 1):
        centres = group(points, farthest_point_sample(points, n))  # (8, n, 3)
        hits = (square_distance(centres, points) < rad * rad).sum(-1).float()  # (8, n)
        print(
            f"set conv {level}: {n} centres, radius {rad:g}: points per ball median "
            f"{hits.median():.0f}, {(hits >= k).float().mean():.0%} of balls hold the {k} neighbours"
        )
        points = centres


@torch.no_grad()
def pairs(data_root: str, checkpoint: str, count: int = 16, dataset: str | None = None) -> None:
    """The spread of each pair's batch-norm inputs in training mode (one pair taking over the
    shared statistics shows as a large max / median); ``dataset`` other than the scenes (e.g.
    synthshapes40_posed for the register tool model) is read by ``splits``."""
    model, _ = load_model(checkpoint)
    data_name, (train, val, _) = _splits(data_root, model.config, dataset)
    torch.manual_seed(0)
    b = _batch(val if dataset is None else train, count)
    seen: dict[str, tuple[torch.Tensor, float]] = {}

    def probe(name):
        def hook(module, inputs, output):
            if name in seen:  # the first call only: frame 1 of the set convs
                return
            x = inputs[0].reshape(count, -1, inputs[0].shape[-1])  # (P, C), pairs first -> (B, n, C)
            within = x.var(dim=1).mean(dim=0)  # (C,) variance over each pair's points, averaged
            between = x.mean(dim=1).var(dim=0)  # (C,) variance of the pairs' means
            seen[name] = (x.std(dim=1).mean(dim=-1), float((between / (between + within)).mean()))

        return hook

    for name, module in model.learner.named_modules():
        if isinstance(module, torch.nn.BatchNorm1d):
            module.register_forward_hook(probe(name))
    flow = model.train()(b["source"], b["target"])["flow"]
    valid = b["mask"].bool() if "mask" in b else torch.ones(flow.shape[:2], dtype=torch.bool)
    print(
        f"{checkpoint}, {count} {'training' if dataset else 'validation'} pairs of "
        f"{data_name}, training mode; spread of each pair's batch-norm input:"
    )
    for name, (std, share) in seen.items():
        print(
            f"  {name:18s} min {std.min():8.4f} median {std.median():8.4f} max {std.max():8.4f} "
            f"(max / median {std.max() / std.median():7.1f}); between pairs {share:.0%} of the variance"
        )
    lengths = ", ".join(f"{flow[i].norm(dim=-1)[valid[i]].mean():.3f}" for i in range(count))
    print(f"  predicted |flow| per pair: {lengths} (true {b['flow'].norm(dim=-1)[valid].mean():.3f})")


@torch.no_grad()
def theta(checkpoint: str, dataset: str | None, data_root: str, count: int = 16) -> None:
    """How large theta_2 is against theta_1 (the learner's own weights of the same layers), on
    ``count`` training pairs: with meta.pair_scale (and the batch norms) each pair's layer is
    blind to the scale of its effective weights theta_1 + theta_2, so nothing holds theta_2's
    norm back, and a large norm shrinks how far each step turns those weights."""
    model, _ = load_model(checkpoint)
    model.eval()
    name, (train, _, _) = _splits(data_root, model.config, dataset)
    b = _batch(train, count)
    es, eg = model.encoder(b["source"]), model.encoder(b["target"])
    norm1, norm2 = _theta_sizes(model, model.hyper(es["mean"], eg["mean"]))
    count_layers = len(model.learner.meta_layer_shapes(model.config.meta.meta_layers))
    print(
        f"{checkpoint} on {count} training pairs of {name}: task code |L| median "
        f"{es['mean'].norm(dim=1).median():.2f}; over the {count_layers} meta-learned layers "
        f"|theta_1| {norm1:.2f}, |theta_2| per pair median {norm2.median():.2f} "
        f"(min {norm2.min():.2f}, max {norm2.max():.2f}): {norm2.median() / norm1:.2f} x theta_1"
    )


def bounds(data_root: str, dataset: str | None = None, split: str = "val") -> None:
    from metareg.core.config import LossConfig
    from metareg.refine import kabsch

    r = Reproduction("long", data_root=data_root, runs="/nonexistent", jobs=1)
    name = dataset or r.p.scenes
    config = r.config(meta=False, task="scenes" if name == r.p.scenes else "shapes")
    _, val, test = r.data(name, config)
    # the test split only as a reference for reported results (as the zero flow and ICP are), never
    # for choosing anything
    items = test if split == "test" else val
    torch.manual_seed(0)
    zero, constant, rigid, cycled = [], [], [], []
    lam = LossConfig().cycle_weight  # the paper's lambda, whatever the preset trains with
    for i in range(len(items)):
        item = items[i]
        p, flow = (item[k][item["mask"]].double().numpy() for k in ("source", "flow"))
        zero.append(np.linalg.norm(flow, axis=1).mean())
        c = np.median(flow, axis=0)
        constant.append(np.linalg.norm(flow - c, axis=1).mean())
        cycled.append(constant[-1] + 2 * lam * np.linalg.norm(c))
        R, t = kabsch(p, p + flow)
        rigid.append(np.linalg.norm(p @ R.T + t - p - flow, axis=1).mean())
    mean = lambda v: float(np.mean(v))  # noqa: E731
    print(
        f"{name}, {len(items)} {'test' if split == 'test' else 'validation'} pairs, "
        f"{config.train.num_points} points: EPE of the zero flow "
        f"{mean(zero):.4f}, the best constant flow {mean(constant):.4f}, the best rigid motion "
        f"{mean(rigid):.4f}; the best constant flow's loss with the cycle term (lambda {lam}) "
        f"{mean(cycled):.4f}"
    )


def variant(data_root: str, steps: int, out: str, changes: list[str]) -> None:
    import dataclasses

    from metareg.engine.train import Trainer

    r = Reproduction("long", data_root=data_root, runs="/nonexistent", jobs=1)
    config = _changed_config(r, changes)
    config = dataclasses.replace(config, train=dataclasses.replace(config.train, steps=steps))
    train, val, _ = r.data(r.p.scenes, config)
    # validated five times (val.csv) for a learning curve; a checkpoint at each
    every = max(1, steps // 5)
    trainer = Trainer(
        config, train, out, val_set=val, val_every=every, ckpt_every=every, progress=False, val_limit=len(val)
    )
    trainer.fit()
    with torch.no_grad():
        report = _report(trainer.model.eval(), _batch(val, len(val)))
    print(f"{' '.join(changes) or 'unchanged'}, {steps} steps: {report}", flush=True)


def curves(out: str, runs: list[str]) -> None:
    import csv
    from pathlib import Path

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 5))
    for item in runs:
        name, _, folder = item.partition("=")
        if not folder:
            raise SystemExit(f"curves: '{item}' is not NAME=FOLDER.")
        rows = list(csv.DictReader((Path(folder) / "train.csv").open()))
        steps, epe = [int(r["step"]) for r in rows], [float(r["epe"]) for r in rows]
        w = 5  # rows are 10 steps apart: 50-step means
        means = [sum(epe[i : i + w]) / len(epe[i : i + w]) for i in range(0, len(epe), w)]
        (line,) = ax.plot(
            steps[w - 1 :: w][: len(means)], means[: len(steps[w - 1 :: w])], label=f"{name}: training"
        )
        val = Path(folder) / "val.csv"
        if val.exists():
            v = list(csv.DictReader(val.open()))
            ax.plot(
                [int(r["step"]) for r in v],
                [float(r["epe"]) for r in v],
                "o",
                color=line.get_color(),
                label=f"{name}: validation",
            )
    # measured by `bounds` and the ICP of `variant` on the 20 validation scenes at 2048 points
    ax.axhline(0.609, ls="--", color="grey", lw=1)
    ax.text(ax.get_xlim()[0], 0.609, " zero flow, validation 0.609", va="bottom", fontsize=8)
    ax.axhline(0.336, ls=":", color="grey", lw=1)
    ax.text(ax.get_xlim()[0], 0.336, " ICP, validation 0.336", va="bottom", fontsize=8)
    ax.set_xlabel("step (batch 16, 2048 points per frame)")
    ax.set_ylabel("EPE (m)")
    ax.set_title("FlyingShapes3D, scene runs of the long preset and its variants")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    print(f"wrote {out}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument(
        "check", choices=["fit", "predict", "pairs", "theta", "occupancy", "bounds", "curves", "variant"]
    )
    p.add_argument("--radius", type=float, nargs=4, help="occupancy: radii of set conv 1-4")
    p.add_argument("--data-root", default="data")
    p.add_argument(
        "--dataset", help="pairs, theta, bounds: a named dataset other than the long preset's scenes"
    )
    p.add_argument("--split", choices=["val", "test"], default="val", help="bounds: the split (val)")
    p.add_argument("--steps", type=int, default=150, help="fit: training steps (150)")
    p.add_argument("--lr", type=float, default=1e-3, help="fit: Adam's learning rate (1e-3)")
    p.add_argument("--checkpoint", help="predict, pairs: the scene model's checkpoint")
    p.add_argument("--out", help="variant: the run folder; curves: the picture")
    p.add_argument("--resample", action="store_true", help="fit: new random points every step")
    p.add_argument(
        "changes", nargs="*", help="fit, variant: settings changed, section.field=value; curves: NAME=FOLDER"
    )
    a = p.parse_intermixed_args()
    torch.set_num_threads(1)
    if a.check == "fit":
        fit(a.data_root, a.steps, a.changes, a.resample, a.lr)
    elif a.check == "curves":
        if not a.out:
            p.error("curves needs --out")
        curves(a.out, a.changes)
    elif a.check == "bounds":
        bounds(a.data_root, a.dataset, a.split)
    elif a.check == "occupancy":
        occupancy(a.data_root, a.radius)
    elif a.check == "variant":
        if not a.out:
            p.error("variant needs --out")
        variant(a.data_root, a.steps, a.out, a.changes)
    elif not a.checkpoint:
        p.error(f"{a.check} needs --checkpoint")
    elif a.check == "pairs":
        pairs(a.data_root, a.checkpoint, dataset=a.dataset)
    elif a.check == "theta":
        theta(a.checkpoint, a.dataset, a.data_root)
    else:
        predict(a.data_root, a.checkpoint)


if __name__ == "__main__":
    main()
