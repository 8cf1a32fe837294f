"""Reproduction of the paper's tables: train what a table needs (or reuse it), evaluate, report.

    python -m metareg reproduce table2 --preset quick

Presets of a reproduction:
    quick  embedded synthetic data, the ``cpu`` model preset, a short schedule (Table 2 in about
           15 minutes on two CPU cores). What a laptop can check.
    paper  the real datasets, the ``paper`` model preset and its full schedule (for a GPU).
    tiny   the ``tiny`` model on a sliver of synthetic data: exercises every code path in
           seconds (tests and CI); its numbers mean nothing.

The trainings a table needs run side by side, in up to ``jobs`` processes (default: one per CPU
core, each with its share of the threads; 1 on a GPU): on two cores, two one-thread trainings
finish well before the same two trained one after the other on two threads.

Runs live in ``runs/<preset>/<dataset>/<model>`` and are reused when their checkpoint has the
same configuration and has finished (or resumed when it has not). Results go to
``results/<preset>/<table>.md`` and ``.json``: our numbers beside the paper's, with the
settings, data and compute used. Nothing here looks at the paper's numbers to choose anything.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import multiprocessing
import os
import platform
import time
from pathlib import Path

import torch

from ..core.config import Config, config_from_dict, preset
from ..data.named import splits
from ..engine.checkpoint import load_checkpoint, model_from_checkpoint
from ..engine.evaluate import evaluate, format_table, model_predictor, write_json

__all__ = ["PAPER", "TABLES", "ReproductionPreset", "REPRO_PRESETS", "reproduce"]

#: The paper's numbers (FACTS.md §6): table -> method -> metric.
PAPER = {
    "table1": {
        f"ours v={v}": {"epe": e, "acc_0.05": a5, "acc_0.1": a1, "chamfer": cd}
        for v, e, a5, a1, cd in [
            (32, 0.3003, 0.2143, 0.6223, 0.1291),
            (64, 0.2720, 0.2548, 0.6641, 0.1158),
            (128, 0.2342, 0.3401, 0.7556, 0.0949),
            (256, 0.2907, 0.2125, 0.6279, 0.1264),
            (512, 0.2994, 0.1928, 0.6061, 0.1290),
        ]
    },
    "table2": {
        "F3D": {"epe": 0.3648, "acc_0.05": 0.1001, "acc_0.1": 0.4518},
        "ours": {"epe": 0.2342, "acc_0.05": 0.3401, "acc_0.1": 0.7556},
    },
    "table3": {
        "F3D + G.D.": {"epe": 0.4392, "acc_0.05": 0.0675, "acc_0.1": 0.3447},
        "ours + G.D.": {"epe": 0.3128, "acc_0.05": 0.2092, "acc_0.1": 0.6130},
        "F3D + D.I.": {"epe": 0.3749, "acc_0.05": 0.1167, "acc_0.1": 0.4607},
        "ours + D.I.": {"epe": 0.2689, "acc_0.05": 0.2404, "acc_0.1": 0.6584},
        "F3D + P.O.": {"epe": 0.5738, "acc_0.05": 0.0481, "acc_0.1": 0.2405},
        "ours + P.O.": {"epe": 0.4156, "acc_0.05": 0.1049, "acc_0.1": 0.4091},
    },
    "table4": {
        "ICP": {"epe": 0.5019, "acc_0.05": 0.0762, "acc_0.1": 0.0762},
        "FlowNet3D EM": {"epe": 0.5807, "acc_0.05": 0.0264, "acc_0.1": 0.1221},
        "FlowNet3D LM": {"epe": 0.7876, "acc_0.05": 0.0027, "acc_0.1": 0.0183},
        "F3D": {"epe": 0.1694, "acc_0.05": 0.2537, "acc_0.1": 0.5785},
        "ours": {"epe": 0.1453, "acc_0.05": 0.2927, "acc_0.1": 0.6221},
    },
    "table5": {
        "F3D": {"epe": 0.2113, "acc_0.05": 0.0879, "acc_0.1": 0.3285},
        "ours": {"epe": 0.1755, "acc_0.05": 0.1127, "acc_0.1": 0.4325},
    },
}

TABLES = ("table1", "table2", "table3", "table4", "table5")
NOISE_LABEL = {"gd": "G.D.", "di": "D.I.", "po": "P.O."}


@dataclasses.dataclass(frozen=True)
class ReproductionPreset:
    model: str  # model preset
    steps: int
    lr_decay_steps: int
    shapes: str  # ModelNet-style dataset
    scenes: str  # FlyingThings3D-style dataset
    lidar: str  # KITTI-style dataset
    kitti_points: int
    sizes: dict | None = None  # embedded dataset sizes (None: defaults)
    eval_limit: int | None = None  # pairs per evaluation (None: the whole test split)
    nsfp_iterations: int = 300
    batch_size: int | None = None


REPRO_PRESETS = {
    "quick": ReproductionPreset("cpu", 600, 200, "synthshapes40", "flyingshapes3d", "kittilike", 8192),
    "paper": ReproductionPreset(
        "paper", 100_000, 20_000, "modelnet40", "flyingthings3d", "kitti", 16384, nsfp_iterations=1000
    ),
    "tiny": ReproductionPreset(
        "tiny",
        6,
        3,
        "synthshapes40",
        "flyingshapes3d",
        "kittilike",
        512,
        # at least 10 training scenes: every 10th is held out for validation
        sizes={"synthshapes40": (2, 1), "flyingshapes3d": (10, 3), "kittilike": (0, 2)},
        eval_limit=8,
        nsfp_iterations=5,
    ),
}


def _logged_seconds(path: Path) -> float | None:
    """Wall-clock seconds of a run's training as its train.csv logged them (None if unknown)."""
    if not path.exists():
        return None
    import csv

    rows = list(csv.DictReader(path.open()))
    return round(float(rows[-1]["seconds"]), 1) if rows else None


class Reproduction:
    """Shared state of one ``reproduce`` invocation."""

    def __init__(
        self, name, data_root="data", runs="runs", results="results", device="cpu", progress=True, jobs=None
    ):
        if name not in REPRO_PRESETS:
            raise ValueError(
                f"Unknown reproduction preset '{name}'; expected one of {', '.join(REPRO_PRESETS)}."
            )
        self.name, self.p = name, REPRO_PRESETS[name]
        self.data_root, self.runs, self.results = Path(data_root), Path(runs) / name, Path(results) / name
        self.device, self.progress = device, progress
        # Trainings run side by side in `jobs` processes (CPU only): on two cores two one-thread
        # trainings finish sooner than the same two one after the other on two threads.
        if jobs is None:
            jobs = (os.cpu_count() or 1) if torch.device(device).type == "cpu" else 1
        if jobs < 1:
            raise ValueError(f"jobs must be at least 1, got {jobs}.")
        if jobs > 1 and torch.device(device).type != "cpu":
            raise ValueError("Parallel trainings (jobs > 1) are for CPU; on a GPU use jobs = 1.")
        self.jobs = jobs
        self.paths = {"data_root": str(data_root), "runs": str(runs), "results": str(results)}
        self.trained: dict[str, dict] = {}

    # -------------------------------------------------------------- configuration
    def config(
        self, meta: bool = True, latent_dim: int | None = None, architecture: str = "flownet3d"
    ) -> Config:
        base = preset(self.p.model)
        train = dataclasses.replace(
            base.train,
            steps=self.p.steps,
            lr_decay_steps=self.p.lr_decay_steps,
            batch_size=self.p.batch_size or base.train.batch_size,
        )
        m = dataclasses.replace(base.meta, enabled=meta, latent_dim=latent_dim or base.meta.latent_dim)
        learner = dataclasses.replace(base.learner, architecture=architecture)
        return dataclasses.replace(base, train=train, meta=m, learner=learner).validate()

    def _sizes(self, dataset):
        return None if self.p.sizes is None else self.p.sizes.get(dataset)

    def data(self, dataset: str, config: Config, noise=None, num_points=None):
        return splits(
            dataset,
            self.data_root,
            noise=noise,
            num_points=num_points or config.train.num_points,
            sizes=self._sizes(dataset),
        )

    # -------------------------------------------------------------- training
    def model(self, run: str, dataset: str, config: Config):
        """A trained model for ``run``: reused, resumed or trained from scratch."""
        from ..engine.train import Trainer

        out = self.runs / dataset / run
        ckpt = out / "checkpoint.pt"
        resume = False
        if ckpt.exists():
            state = load_checkpoint(ckpt)
            same = config_from_dict(state["config"]) == config
            if same and state["step"] >= config.train.steps:
                if f"{dataset}/{run}" not in self.trained:  # else models() trained it just now
                    print(f"[{run}] reusing {ckpt} ({state['step']} steps)", flush=True)
                    self.trained[f"{dataset}/{run}"] = {
                        "steps": state["step"],
                        "checkpoint": str(ckpt),
                        "reused": True,
                        "train_seconds": _logged_seconds(out / "train.csv"),
                    }
                return model_from_checkpoint(state, ckpt).to(self.device).eval()
            if same:
                resume = True
            else:
                raise ValueError(
                    f"{ckpt} was trained with another configuration; move it away or pass another "
                    f"--runs folder."
                )
        train, val, _ = self.data(dataset, config)
        print(f"[{run}] training on {dataset} for {config.train.steps} steps -> {out}", flush=True)
        t0 = time.perf_counter()
        trainer = Trainer(
            config,
            train,
            out,
            val_set=val,
            val_every=max(1, config.train.steps // 4),
            ckpt_every=max(1, config.train.steps // 10),
            device=self.device,
            resume=resume,
            progress=self.progress,
            val_limit=self.p.eval_limit or 200,
        )
        last = trainer.fit()
        self.trained[f"{dataset}/{run}"] = {
            "steps": trainer.step,
            "train_seconds": round(time.perf_counter() - t0, 1),
            "checkpoint": str(ckpt),
            "final_train_row": {k: v for k, v in last.items() if k != "val"},
            "final_val": last.get("val"),
        }
        return trainer.model.eval()

    def _finished(self, run: str, dataset: str, config: Config) -> bool:
        ckpt = self.runs / dataset / run / "checkpoint.pt"
        if not ckpt.exists():
            return False
        state = load_checkpoint(ckpt)
        return config_from_dict(state["config"]) == config and state["step"] >= config.train.steps

    def models(self, specs: list[tuple[str, str, Config]]) -> list:
        """Trained models for (run, dataset, config) specs; the missing ones are trained in up to
        ``jobs`` processes at once, each with its share of the intra-op threads."""
        # Only parallel training needs to know beforehand which runs are missing; with one job,
        # model() finds out itself and each checkpoint is read once.
        todo = [spec for spec in specs if not self._finished(*spec)] if self.jobs > 1 else []
        jobs = min(self.jobs, len(todo))
        if jobs > 1:
            for _, dataset, config in todo:  # generate data once, before the workers start
                self.data(dataset, config)
            threads = max(1, torch.get_num_threads() // jobs)
            names = ", ".join(run for run, _, _ in todo)
            print(f"training {names} in {jobs} processes, {threads} thread(s) each", flush=True)
            ctx = multiprocessing.get_context("spawn")
            with concurrent.futures.ProcessPoolExecutor(jobs, mp_context=ctx) as pool:
                futures = [
                    pool.submit(
                        _train_in_process, self.name, self.paths, run, dataset, config.to_dict(), threads
                    )
                    for run, dataset, config in todo
                ]
                for future in futures:
                    self.trained.update(future.result())
        return [self.model(*spec) for spec in specs]

    # -------------------------------------------------------------- evaluation
    def evaluate(
        self, predictor, dataset: str, config: Config, noise=None, num_points=None, batch=None, limit=None
    ):
        _, _, test = self.data(dataset, config, noise=noise, num_points=num_points)
        return evaluate(
            predictor,
            test,
            config,
            batch_size=batch or config.train.batch_size,
            device=self.device,
            limit=limit or self.p.eval_limit,
            num_points=num_points,
            progress=self.progress,
        )

    def write(self, table: str, rows: dict, notes: list[str], started: float) -> dict:
        paper = PAPER.get(table, {})
        md = [
            f"# {table} — reproduction preset `{self.name}`",
            "",
            format_table(rows, paper),
            "",
            "Rows marked (paper) are the paper's numbers; the others were measured by "
            f"`python -m metareg reproduce {table} --preset {self.name}`.",
            "",
            "## Settings",
            "",
            *[f"- {n}" for n in notes],
            f"- model preset `{self.p.model}`, {self.p.steps} training steps, lr decay x0.7 every "
            f"{self.p.lr_decay_steps} steps",
            f"- compute: {self.device} ({platform.processor() or platform.machine()}, "
            f"{torch.get_num_threads()} threads, trainings in up to {self.jobs} processes), "
            f"torch {torch.__version__}, "
            f"{time.perf_counter() - started:.0f} s for this table in this invocation",
            *[
                f"- run `{name}`: {info['steps']} steps"
                + (f", {info['train_seconds']:.0f} s of training" if info.get("train_seconds") else "")
                + (" (trained earlier, reused)" if info.get("reused") else "")
                for name, info in self.trained.items()
            ],
        ]
        out = {
            "table": table,
            "preset": self.name,
            "ours": rows,
            "paper": paper,
            "notes": notes,
            "runs": self.trained,
            "device": str(self.device),
            "torch": torch.__version__,
        }
        self.results.mkdir(parents=True, exist_ok=True)
        (self.results / f"{table}.md").write_text("\n".join(md) + "\n")
        write_json(self.results / f"{table}.json", out)
        print("\n".join(md), flush=True)
        return out


def _train_in_process(name, paths, run, dataset, config, threads) -> dict:
    """Worker of :meth:`Reproduction.models`: train one run, return its bookkeeping."""
    from ..engine.train import keep_freed_memory

    keep_freed_memory()
    torch.set_num_threads(threads)
    r = Reproduction(name, **paths, progress=False, jobs=1)
    r.model(run, dataset, config_from_dict(config))
    return r.trained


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
