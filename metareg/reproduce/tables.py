"""The paper's tables, one function each: the runs a table needs, its rows and its notes."""

from __future__ import annotations

import dataclasses
import time

from ..core.config import Config
from ..engine.evaluate import model_predictor
from .paper import NOISE_LABEL, TABLES
from .runner import Reproduction


def table1_specs(r: Reproduction, latents=(32, 64, 128, 256, 512)) -> list[tuple[str, str, Config]]:
    """Table 1's (run, dataset, config) for each latent size v (a driver training some of them
    trains exactly these)."""
    return [(f"meta_v{v}", r.p.shapes, r.config(meta=True, latent_dim=v)) for v in latents]


def _table1(r: Reproduction, started):
    rows, ds = {}, r.p.shapes
    specs = table1_specs(r)
    for (_, _, cfg), model in zip(specs, r.models(specs)):
        rows[f"ours v={cfg.meta.latent_dim}"] = r.evaluate(model_predictor(model), ds, cfg)
    notes = [f"data: {ds}, trained on labels 0-19 (train split), tested on labels 20-39 (test split)", _PAIRS]
    return r.write("table1", rows, notes, started)


#: How the 2048-point test pairs meet the models' input size.
_PAIRS = (
    "test pairs reduced to the model's input size one-to-one: one random subset of the source, and "
    "the target the same points moved (shuffled), as the paper's G = R S + t"
)


def _seed_run(name: str, seed: int) -> str:
    return name if seed == 0 else f"{name}_seed{seed}"


def _table2_models(r: Reproduction, seeds: int = 1):
    """Per seed, (F3D config, model) and (ours config, model); seed 0's ours is Table 1's v = 128 run."""
    ds = r.p.shapes
    specs = []
    for seed in range(seeds):
        f3d_cfg, meta_cfg = r.config(meta=False, seed=seed), r.config(meta=True, seed=seed)
        meta_run = f"meta_v{meta_cfg.meta.latent_dim}"  # shared with Table 1's run of the same v
        specs += [(_seed_run("f3d", seed), ds, f3d_cfg), (_seed_run(meta_run, seed), ds, meta_cfg)]
    models = r.models(specs)
    pairs = [((specs[i][2], models[i]), (specs[i + 1][2], models[i + 1])) for i in range(0, len(specs), 2)]
    return ds, specs, pairs


def _mean_rows(per_seed: list[dict]) -> dict:
    first = per_seed[0]
    keys = [k for k, v in first.items() if isinstance(v, (int, float))]
    # counts (pairs evaluated, pairs ignored) are the same for every seed: kept as counts, not means
    return {
        k: first[k]
        if all(isinstance(r[k], int) and r[k] == first[k] for r in per_seed)
        else sum(r[k] for r in per_seed) / len(per_seed)
        for k in keys
    }


def _spread_notes(epe: dict[str, list[float]]) -> list[str]:
    """Seed-to-seed spread of the EPE of each model and the verdict on the paper's claim."""
    import statistics

    notes = []
    for name, values in epe.items():
        sd = statistics.stdev(values) if len(values) > 1 else float("nan")
        notes.append(
            f"{name}: EPE over {len(values)} seeds {', '.join(f'{v:.4f}' for v in values)}; mean "
            f"{statistics.mean(values):.4f}, standard deviation {sd:.4f}, "
            f"range {max(values) - min(values):.4f}"
        )
    gap = statistics.mean(epe["F3D"]) - statistics.mean(epe["ours"])
    spread = max(max(v) - min(v) for v in epe.values())
    separated = max(epe["ours"]) < min(epe["F3D"])
    verdict = (
        "ours beats F3D by more than the seed-to-seed spread (every seed of ours below every seed of F3D)"
        if gap > spread and separated
        else "the difference is not larger than the seed-to-seed spread: this run does not support the claim"
        if gap > 0
        else "ours is not better than F3D here"
    )
    notes.append(
        f"verdict: mean EPE F3D - ours = {gap:.4f} against a largest seed-to-seed range of "
        f"{spread:.4f}; {verdict}"
    )
    return notes


def _seed_rows(per_seed: dict[str, list[dict]], also: str = "") -> tuple[dict, list[str]]:
    """Rows and notes of models evaluated with several seeds ({name: [row of seed 0, 1, ...]}): one
    seed's row as it is; else the mean, one row per seed below it, and the spread's notes (``also``
    ends the note that says so)."""
    seeds = len(next(iter(per_seed.values())))
    if seeds == 1:
        return {name: values[0] for name, values in per_seed.items()}, []
    rows = {name: _mean_rows(values) for name, values in per_seed.items()}
    for name, values in per_seed.items():
        rows.update({f"{name} (seed {s})": v for s, v in enumerate(values)})
    notes = [f"rows F3D and ours: the mean over seeds 0-{seeds - 1}; one row per seed below them{also}"]
    notes += _spread_notes({name: [v["epe"] for v in values] for name, values in per_seed.items()})
    return rows, notes


def _table2(r: Reproduction, started):
    ds, specs, pairs = _table2_models(r, r.p.seeds)
    per_seed = {"F3D": [], "ours": []}
    for (fc, f3d), (mc, meta) in pairs:
        per_seed["F3D"].append(r.evaluate(model_predictor(f3d), ds, fc))
        per_seed["ours"].append(r.evaluate(model_predictor(meta), ds, mc))
    notes = [f"data: {ds}, trained on labels 0-19 (train split), tested on labels 20-39 (test split)", _PAIRS]
    rows, seed_notes = _seed_rows(per_seed)
    notes += seed_notes
    r.ship_runs(specs)  # every seed, so that the table comes back by evaluation alone
    return r.write("table2", rows, notes, started)


def _table3(r: Reproduction, started):
    ds, specs, pairs = _table2_models(r, r.p.seeds)
    r.ship_runs(specs)  # Table 2's models: shippable before Table 2 itself is written
    per_seed: dict[str, list[dict]] = {}
    for (fc, f3d), (mc, meta) in pairs:
        for noise, label in NOISE_LABEL.items():
            per_seed.setdefault(f"F3D + {label}", []).append(
                r.evaluate(model_predictor(f3d), ds, fc, noise=noise)
            )
            per_seed.setdefault(f"ours + {label}", []).append(
                r.evaluate(model_predictor(meta), ds, mc, noise=noise)
            )
    if len(pairs) == 1:
        rows = {name: values[0] for name, values in per_seed.items()}
        models = "models: the Table 2 models (seed 0), no retraining"
    else:
        rows = {name: _mean_rows(values) for name, values in per_seed.items()}
        for name, values in per_seed.items():
            rows.update({f"{name} (seed {s})": v for s, v in enumerate(values)})
        models = (
            f"models: the Table 2 models of seeds 0-{len(pairs) - 1}, no retraining; the rows without a "
            "seed are the mean over the seeds, one row per seed below them"
        )
    notes = [
        f"data: {ds} unseen categories 20-39 with noise on source and target of the 2048-point pair: "
        "G.D. Gaussian std 0.05; D.I. a random source point and its moved position, the source keeping "
        "its 1536 points nearest to the first and the target its 1536 nearest to the second (the "
        "paper's 'a point ... from both the source and target'); D.I. (two centres) 1536 nearest "
        "points of a random source point and of an independent random target point; P.O. 148 uniform "
        "outliers in [-10, 10]^3",
        models,
        "clouds larger than the model's input size are then sub-sampled to it (seeded per pair), one-to-"
        "one: the target keeps the images of the kept source points (filled with points that are the "
        "image of none: outliers, the other crop's part)",
    ]
    if len(pairs) > 1:
        for label in NOISE_LABEL.values():
            epe = {m: [v["epe"] for v in per_seed[f"{m} + {label}"]] for m in ("F3D", "ours")}
            listed = {m: ", ".join(f"{v:.4f}" for v in e) for m, e in epe.items()}
            ranges = {m: max(e) - min(e) for m, e in epe.items()}
            gap = sum(epe["F3D"]) / len(epe["F3D"]) - sum(epe["ours"]) / len(epe["ours"])
            notes.append(
                f"{label}: EPE per seed F3D {listed['F3D']} (range {ranges['F3D']:.4f}), ours "
                f"{listed['ours']} (range {ranges['ours']:.4f}); mean F3D - ours {gap:.4f}"
            )
    return r.write("table3", rows, notes, started)


def _scene_models(r: Reproduction, seeds: int = 1):
    """Table 4's models as {row name: (config, model)}: EM, LM, F3D and ours of seed 0, and F3D and
    ours of seeds 1 .. seeds - 1 (rows 'F3D (seed s)', 'ours (seed s)'; runs 'f3d_seed<s>', ...)."""
    ds = r.p.scenes
    configs = {
        "FlowNet3D EM": r.config(meta=False, architecture="early_mixture", task="scenes"),
        "FlowNet3D LM": r.config(meta=False, architecture="late_mixture", task="scenes"),
        "F3D": r.config(meta=False, task="scenes"),
        "ours": r.config(meta=True, task="scenes"),
    }
    runs = {
        "FlowNet3D EM": "em",
        "FlowNet3D LM": "lm",
        "F3D": "f3d",
        "ours": f"meta_v{configs['ours'].meta.latent_dim}",
    }
    for seed in range(1, seeds):
        for name, meta in (("F3D", False), ("ours", True)):
            configs[f"{name} (seed {seed})"] = r.config(meta=meta, task="scenes", seed=seed)
            runs[f"{name} (seed {seed})"] = _seed_run(runs[name], seed)
    specs = [(runs[name], ds, cfg) for name, cfg in configs.items()]
    models = r.models(specs)
    r.ship_runs(specs)  # every seed, so that the table comes back by evaluation alone
    return ds, {name: (cfg, model) for (name, cfg), model in zip(configs.items(), models)}


def _table4(r: Reproduction, started):
    from ..core.baselines import icp_predictor, neural_prior_predictor, zero_flow_predictor

    seeds = r.p.seeds
    ds, models = _scene_models(r, seeds)
    cfg = models["F3D"][0]
    # the zero flow: what a model that learned nothing scores (the mean length of the true flow)
    rows = {"zero flow (beyond the paper)": r.evaluate(zero_flow_predictor(), ds, cfg)}
    rows["ICP"] = r.evaluate(icp_predictor(), ds, cfg)
    evaluated = {name: r.evaluate(model_predictor(m), ds, c) for name, (c, m) in models.items()}
    rows["FlowNet3D EM"], rows["FlowNet3D LM"] = evaluated["FlowNet3D EM"], evaluated["FlowNet3D LM"]
    notes = [
        f"data: {ds} (FlowNet3D npz format), {cfg.train.num_points} points per frame (random for training, "
        "the first for testing), metrics over valid (non-occluded, in-view) points",
        f"NSFP-style prior: per-pair MLP, {r.p.nsfp_iterations} Adam iterations, no training data",
    ]
    per_seed = {
        name: [evaluated[name]] + [evaluated[f"{name} (seed {s})"] for s in range(1, seeds)]
        for name in ("F3D", "ours")
    }
    seed_rows, seed_notes = _seed_rows(per_seed, also="; EM and LM seed 0 only")
    rows.update(seed_rows)
    notes += seed_notes
    rows["NSFP-style prior (beyond the paper)"] = r.evaluate(
        neural_prior_predictor(iterations=r.p.nsfp_iterations), ds, cfg
    )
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


#: How frame 2 of each KITTI-style set is built (Table 5's notes) and the label of its rows where
#: it is not the preset's main set.
_LIDAR = {
    "kitti": ("frame 2 = frame 1's points moved by the true flow, from KITTI's disparity and flow", None),
    "kittilike": ("frame 2 = frame 1's points moved by the true flow, as in FlowNet3D's KITTI files", None),
    "kittilike_sweeps": (
        "frame 2 a second lidar sweep from the moved sensor, sharing no point with frame 1 (the same "
        "scenes and frame 1 as kittilike; harder than the paper's data)",
        "two lidar sweeps",
    ),
}


def _table5(r: Reproduction, started):
    from ..core.baselines import icp_predictor, zero_flow_predictor
    from ..core.meta import MetaRegistration

    ds_train, models = _scene_models(r)
    n = r.p.kitti_points
    kitti = {}
    for name in ("F3D", "ours"):
        cfg, model = models[name]
        big = MetaRegistration(kitti_config(cfg, n)).to(r.device)
        big.load_state_dict(model.state_dict())  # geometry changed, weights identical
        kitti[name] = (kitti_config(cfg, n), big)
    rows, notes = {}, []
    for ds in (r.p.lidar, *r.p.lidar_extra):
        built, label = _LIDAR.get(ds, ("", None))
        # rows of an extra set: '<method>, <label> (beyond the paper)'
        extra = ds != r.p.lidar
        suffix = f", {label or ds}" if extra else ""
        beyond = " (beyond the paper)" if extra else ""
        kcfg = kitti["F3D"][0]
        rows[f"zero flow{suffix} (beyond the paper)"] = r.evaluate(
            zero_flow_predictor(), ds, kcfg, num_points=n, batch=1
        )
        rows[f"ICP{suffix}{beyond}"] = r.evaluate(icp_predictor(), ds, kcfg, num_points=n, batch=1)
        for name, (cfg, model) in kitti.items():
            rows[f"{name}{suffix}{beyond}"] = r.evaluate(
                model_predictor(model), ds, cfg, num_points=n, batch=1
            )
        rows_of = f"rows '{label or ds}': " if extra else ""
        notes.append(
            f"{rows_of}data: {ds} (FlowNet3D kitti_rm_ground npz" + (f"; {built}" if built else "") + f"), "
            f"{n} points per frame, each frame sampled on its own (padded by repetition where a scan "
            "has fewer), batch 1, no fine-tuning"
        )
    notes.append(
        f"models: the Table 4 models (seed 0) trained on {ds_train}; set-conv centre counts scaled by the "
        "point count"
    )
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
