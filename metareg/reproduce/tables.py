"""The paper's tables, one function each: the runs a table needs, its rows and its notes."""

from __future__ import annotations

import dataclasses
import time

from ..core.config import Config
from ..engine.evaluate import model_predictor
from .paper import NOISE_LABEL, TABLES
from .runner import Reproduction


def _table1(r: Reproduction, started):
    rows, ds = {}, r.p.shapes
    specs = [(f"meta_v{v}", ds, r.config(meta=True, latent_dim=v)) for v in (32, 64, 128, 256, 512)]
    for (_, _, cfg), model in zip(specs, r.models(specs)):
        rows[f"ours v={cfg.meta.latent_dim}"] = r.evaluate(model_predictor(model), ds, cfg)
    notes = [f"data: {ds}, trained on labels 0-19 (train split), tested on labels 20-39 (test split)"]
    return r.write("table1", rows, notes, started)


def _table2_models(r: Reproduction):
    ds = r.p.shapes
    f3d_cfg, meta_cfg = r.config(meta=False), r.config(meta=True)
    meta_run = f"meta_v{meta_cfg.meta.latent_dim}"  # shared with Table 1's run of the same v
    f3d, meta = r.models([("f3d", ds, f3d_cfg), (meta_run, ds, meta_cfg)])
    return ds, (f3d_cfg, f3d), (meta_cfg, meta)


def _table2(r: Reproduction, started):
    ds, (fc, f3d), (mc, meta) = _table2_models(r)
    rows = {
        "F3D": r.evaluate(model_predictor(f3d), ds, fc),
        "ours": r.evaluate(model_predictor(meta), ds, mc),
    }
    notes = [f"data: {ds}, trained on labels 0-19 (train split), tested on labels 20-39 (test split)"]
    return r.write("table2", rows, notes, started)


def _table3(r: Reproduction, started):
    ds, (fc, f3d), (mc, meta) = _table2_models(r)
    rows = {}
    for noise, label in NOISE_LABEL.items():
        rows[f"F3D + {label}"] = r.evaluate(model_predictor(f3d), ds, fc, noise=noise)
        rows[f"ours + {label}"] = r.evaluate(model_predictor(meta), ds, mc, noise=noise)
    notes = [
        f"data: {ds} unseen categories 20-39 with noise on source and target: G.D. Gaussian std 0.05, "
        "D.I. 1536 nearest points of a random point kept, P.O. 148 uniform outliers in [-10, 10]^3",
        "models: the Table 2 models, no retraining",
        "clouds larger than the model's input size are randomly sub-sampled to it (seeded per pair)",
    ]
    return r.write("table3", rows, notes, started)


def _scene_models(r: Reproduction):
    ds = r.p.scenes
    configs = {
        "FlowNet3D EM": r.config(meta=False, architecture="early_mixture"),
        "FlowNet3D LM": r.config(meta=False, architecture="late_mixture"),
        "F3D": r.config(meta=False),
        "ours": r.config(meta=True),
    }
    runs = {
        "FlowNet3D EM": "em",
        "FlowNet3D LM": "lm",
        "F3D": "f3d",
        "ours": f"meta_v{configs['ours'].meta.latent_dim}",
    }
    models = r.models([(runs[name], ds, cfg) for name, cfg in configs.items()])
    return ds, {name: (cfg, model) for (name, cfg), model in zip(configs.items(), models)}


def _table4(r: Reproduction, started):
    from ..core.baselines import icp_predictor, neural_prior_predictor

    ds, models = _scene_models(r)
    cfg = models["F3D"][0]
    rows = {"ICP": r.evaluate(icp_predictor(), ds, cfg)}
    for name, (c, m) in models.items():
        rows[name] = r.evaluate(model_predictor(m), ds, c)
    rows["NSFP-style prior (beyond the paper)"] = r.evaluate(
        neural_prior_predictor(iterations=r.p.nsfp_iterations), ds, cfg
    )
    notes = [
        f"data: {ds} (FlowNet3D npz format), {cfg.train.num_points} points per frame (random for training, "
        "the first for testing), metrics over valid (non-occluded, in-view) points",
        f"NSFP-style prior: per-pair MLP, {r.p.nsfp_iterations} Adam iterations, no training data",
    ]
    return r.write("table4", rows, notes, started)


def kitti_config(config: Config, num_points: int) -> Config:
    """The same weights at KITTI scale: centre counts scaled with the point count (as FlowNet3D's
    KITTI evaluation does); radii and neighbour counts kept."""
    factor = num_points / config.train.num_points
    npoint = tuple(max(1, int(round(n * factor))) for n in config.learner.npoint)
    learner = dataclasses.replace(config.learner, npoint=npoint)
    return dataclasses.replace(
        config, learner=learner, train=dataclasses.replace(config.train, num_points=num_points)
    )


def _table5(r: Reproduction, started):
    from ..core.meta import MetaRegistration

    ds_train, models = _scene_models(r)
    ds = r.p.lidar
    n = r.p.kitti_points
    rows = {}
    from ..core.baselines import icp_predictor

    rows["ICP"] = r.evaluate(icp_predictor(), ds, kitti_config(models["F3D"][0], n), num_points=n, batch=1)
    for name in ("F3D", "ours"):
        cfg, model = models[name]
        kcfg = kitti_config(cfg, n)
        big = MetaRegistration(kcfg).to(r.device)
        big.load_state_dict(model.state_dict())  # geometry changed, weights identical
        rows[name] = r.evaluate(model_predictor(big), ds, kcfg, num_points=n, batch=1)
    notes = [
        f"data: {ds} (FlowNet3D kitti_rm_ground npz), {n} points per frame, batch 1, no fine-tuning",
        f"models: the Table 4 models trained on {ds_train}; set-conv centre counts scaled by the point count",
    ]
    return r.write("table5", rows, notes, started)


_RUNNERS = {"table1": _table1, "table2": _table2, "table3": _table3, "table4": _table4, "table5": _table5}


def reproduce(table: str, preset_name: str = "quick", **kwargs) -> dict:
    """Run one table (or 'all') and return what was written to results/."""
    r = Reproduction(preset_name, **kwargs)
    tables = TABLES if table == "all" else (table,)
    for t in tables:
        if t not in _RUNNERS:
            raise ValueError(f"Unknown table '{t}'; expected one of {', '.join(TABLES)} or all.")
    out = {}
    for t in tables:
        out[t] = _RUNNERS[t](r, time.perf_counter())
    return out
