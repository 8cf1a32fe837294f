"""The runner of one ``reproduce`` invocation: its trainings, evaluations and results.

:class:`Reproduction` builds the configurations of a preset, trains the runs a table needs (or
reuses or resumes them; missing runs train side by side in a pool of processes), evaluates them
and writes ``results/<preset>/<table>.md`` and ``.json`` (:meth:`Reproduction.write`).
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import multiprocessing
import os
import time
from pathlib import Path

import torch

from ..core.config import Config, LossConfig, MetaConfig, config_from_dict
from ..data.named import EMBEDDED_SIZES, splits
from ..engine import provenance as _provenance
from ..engine.checkpoint import load_checkpoint, model_from_checkpoint
from ..engine.evaluate import evaluate, format_table, write_json
from ..engine.provenance import config_digest, cpu_name, provenance, provenance_line, shown_path
from .paper import PAPER
from .presets import REPRO_PRESETS

#: Where shipped weights live: metareg/pretrained/<preset's shipped>/<dataset>/<run>.pt.
PRETRAINED = Path(__file__).resolve().parents[1] / "pretrained"


def config_difference(a: Config, b: Config) -> str:
    """The fields in which two configurations differ, 'train.pairing independent, not one_to_one'."""

    def flat(d, prefix=""):
        for k, v in d.items():
            if isinstance(v, dict):
                yield from flat(v, f"{prefix}{k}.")
            else:
                yield f"{prefix}{k}", v

    fa, fb = dict(flat(a.to_dict())), dict(flat(b.to_dict()))
    return ", ".join(f"{k} {fa[k]}, not {fb[k]}" for k in fa if fa[k] != fb[k]) or "none"


def _count(n: int, one: str, many: str | None = None) -> str:
    """'1 thread', '2 threads'."""
    return f"{n} {one if n == 1 else many or one + 's'}"


def _logged_seconds(path: Path) -> float | None:
    """Wall-clock seconds of a run's training as its train.csv logged them (None if unknown)."""
    if not path.exists():
        return None
    import csv

    from ..engine.train import training_seconds

    rows = list(csv.DictReader(path.open()))
    return round(training_seconds(rows)[-1], 1) if rows else None


class Reproduction:
    """Shared state of one ``reproduce`` invocation."""

    def __init__(
        self,
        name,
        data_root="data",
        runs="runs",
        results="results",
        device="cpu",
        progress=True,
        jobs=None,
        retrain=False,
        ship=False,
        command=None,
    ):
        if name not in REPRO_PRESETS:
            raise ValueError(
                f"Unknown reproduction preset '{name}'; expected one of {', '.join(REPRO_PRESETS)}."
            )
        self.name, self.p = name, REPRO_PRESETS[name]
        self.data_root, self.runs, self.results = Path(data_root), Path(runs) / name, Path(results) / name
        self.device, self.progress = device, progress
        # the command line its results record (None: the `reproduce` command of the table)
        self.command = command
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
        # The commit and tree state the invocation started from: what a table's provenance names,
        # since shipping models (--ship) changes the tree before the table is written.
        self.started_at = _provenance.git_state()
        self.trained: dict[str, dict] = {}
        # Shipped weights (metareg/pretrained/<shipped>/) stand in for runs not in the runs folder,
        # unless retrain: then every such run trains from scratch.
        self.retrain = retrain
        self.ship_trained = ship  # copy a table's main runs into the shipped folder (reproduce --ship)
        self.shipped = None if self.p.shipped is None else PRETRAINED / self.p.shipped

    # -------------------------------------------------------------- configuration
    def config(
        self,
        meta: bool = True,
        latent_dim: int | None = None,
        architecture: str = "flownet3d",
        task: str = "shapes",
        seed: int = 0,
    ) -> Config:
        """The configuration of one run: the model preset, the preset's overrides for ``task``
        ('shapes' or 'scenes'), its schedule, and the given meta-learner, architecture and seed."""
        overrides = self.p.shape_config if task == "shapes" else self.p.scene_config
        base = config_from_dict({"preset": self.p.model, **(overrides or {})})
        train = dataclasses.replace(
            base.train,
            steps=self.p.scene_steps if task == "scenes" and self.p.scene_steps else self.p.steps,
            lr_decay_steps=(
                self.p.scene_lr_decay_steps
                if task == "scenes" and self.p.scene_lr_decay_steps
                else self.p.lr_decay_steps
            ),
            lr_decay=self.p.lr_decay,
            batch_size=self.p.batch_size or base.train.batch_size,
            seed=seed,
        )
        # Fields that act only where there is a meta-learner stay at their defaults for F3D
        # (pair_scale, norm and theta2_warmup around theta_2, theta_weight penalising it, kl_weight
        # on the task encoder), so that tuning them leaves F3D's configuration, and with it its
        # trained runs, as they are.
        # meta_layers is left as the preset has it: the shipped F3D models were trained with it.
        m = dataclasses.replace(
            base.meta,
            enabled=meta,
            latent_dim=latent_dim or base.meta.latent_dim,
            pair_scale=base.meta.pair_scale and meta,
            norm=base.meta.norm if meta else MetaConfig().norm,
            theta2_warmup=base.meta.theta2_warmup if meta else MetaConfig().theta2_warmup,
        )
        loss = dataclasses.replace(
            base.loss,
            theta_weight=base.loss.theta_weight if meta else LossConfig().theta_weight,
            kl_weight=base.loss.kl_weight if meta else LossConfig().kl_weight,
        )
        learner = dataclasses.replace(base.learner, architecture=architecture)
        return dataclasses.replace(base, train=train, meta=m, learner=learner, loss=loss).validate()

    def _sizes(self, dataset):
        # Always explicit for the embedded sets, so that a data root holding another preset's set
        # of this name (the tiny preset's 10 scenes, say) is refused instead of silently used.
        return (self.p.sizes or {}).get(dataset) or EMBEDDED_SIZES.get(dataset)

    def data(self, dataset: str, config: Config, noise=None, num_points=None, test_only=False):
        return splits(
            dataset,
            self.data_root,
            noise=noise,
            num_points=num_points or config.train.num_points,
            sizes=self._sizes(dataset),
            test_only=test_only,
        )

    # -------------------------------------------------------------- training
    def shipped_model(self, run: str, dataset: str, config: Config) -> Path | None:
        """The shipped weights standing in for ``run``, if there are any with this configuration."""
        if self.shipped is None or self.retrain:
            return None
        path = self.shipped / dataset / f"{run}.pt"
        if not path.is_file():
            return None
        theirs = config_from_dict(load_checkpoint(path)["config"])
        if theirs != config:
            print(
                f"[{run}] the shipped {shown_path(path)} was trained with another configuration "
                f"({config_difference(theirs, config)}): not used",
                flush=True,
            )
            return None
        return path

    def model(self, run: str, dataset: str, config: Config):
        """A trained model for ``run``: reused (from the runs folder, else the shipped weights),
        resumed or trained from scratch."""
        from ..engine.train import Trainer

        out = self.runs / dataset / run
        ckpt = out / "checkpoint.pt"
        resume = False
        shipped = None if ckpt.exists() else self.shipped_model(run, dataset, config)
        if shipped is not None:
            state = load_checkpoint(shipped)
            if f"{dataset}/{run}" not in self.trained:
                print(f"[{run}] reusing the shipped model {shipped} ({state['step']} steps)", flush=True)
                self.trained[f"{dataset}/{run}"] = {
                    "steps": state["step"],
                    "checkpoint": shown_path(shipped),
                    "reused": "shipped",
                    "train_seconds": state.get("extra", {}).get("train_seconds"),
                }
            return model_from_checkpoint(state, shipped).to(self.device).eval()
        if ckpt.exists():
            state = load_checkpoint(ckpt)
            same = config_from_dict(state["config"]) == config
            if same and state["step"] >= config.train.steps:
                if f"{dataset}/{run}" not in self.trained:  # else models() trained it just now
                    print(f"[{run}] reusing {ckpt} ({state['step']} steps)", flush=True)
                    self.trained[f"{dataset}/{run}"] = {
                        "steps": state["step"],
                        "checkpoint": shown_path(ckpt),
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
        trainer = Trainer(
            config,
            train,
            out,
            val_set=val,
            # a long run is validated more often, for its learning curve
            val_every=max(1, config.train.steps // (12 if config.train.steps >= 3000 else 4)),
            ckpt_every=max(1, config.train.steps // 10),
            device=self.device,
            resume=resume,
            progress=self.progress,
            val_limit=self.p.eval_limit or 200,
        )
        last = trainer.fit()
        self.trained[f"{dataset}/{run}"] = {
            "steps": trainer.step,
            # the whole run's seconds, over every process of a resumed one (as the logs count them)
            "train_seconds": round(trainer.seconds, 1),
            "checkpoint": shown_path(ckpt),
            "final_train_row": {k: v for k, v in last.items() if k != "val"},
            "final_val": last.get("val"),
        }
        return trainer.model.eval()

    def _finished(self, run: str, dataset: str, config: Config) -> bool:
        ckpt = self.runs / dataset / run / "checkpoint.pt"
        if not ckpt.exists():
            return self.shipped_model(run, dataset, config) is not None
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
            print(f"training {names} in {jobs} processes, {_count(threads, 'thread')} each", flush=True)
            ctx = multiprocessing.get_context("spawn")
            with concurrent.futures.ProcessPoolExecutor(jobs, mp_context=ctx) as pool:
                futures = [
                    pool.submit(
                        _train_in_process,
                        self.name,
                        self.paths,
                        run,
                        dataset,
                        config.to_dict(),
                        threads,
                        self.retrain,
                    )
                    for run, dataset, config in todo
                ]
                for future in futures:
                    self.trained.update(future.result())
        return [self.model(*spec) for spec in specs]

    def ship_runs(self, specs) -> None:
        """With ``ship``, :meth:`ship` every (run, dataset, config) of ``specs``."""
        if self.ship_trained:
            for run, dataset, _ in specs:
                self.ship(run, dataset)

    def ship(self, run: str, dataset: str) -> Path | None:
        """Copy a finished run of the runs folder into the shipped folder: the weights alone (no
        optimiser state), the resolved configuration and the training and validation logs, as
        ``<shipped>/<dataset>/<run>.pt / .yaml / .train.csv / .val.csv``. Returns the .pt path,
        or None when the run was itself the shipped model."""
        import shutil

        from ..engine.checkpoint import export_model

        if self.shipped is None:
            raise ValueError(f"The reproduction preset '{self.name}' ships no models.")
        src = self.runs / dataset / run
        if not (src / "checkpoint.pt").exists():
            return None
        dst = self.shipped / dataset
        dst.mkdir(parents=True, exist_ok=True)
        seconds = _logged_seconds(src / "train.csv")
        out = export_model(src / "checkpoint.pt", dst / f"{run}.pt", extra={"train_seconds": seconds})
        shutil.copyfile(src / "config.yaml", dst / f"{run}.yaml")
        for log in ("train.csv", "val.csv"):
            if (src / log).exists():
                shutil.copyfile(src / log, dst / f"{run}.{log}")
        from ..engine.card import model_card

        # its card (rewrite it with `python -m metareg.engine.card` once evaluations join it)
        out.with_suffix(".md").write_text(model_card(out, dataset))
        print(f"[{run}] shipped as {out}", flush=True)
        return out

    # -------------------------------------------------------------- evaluation
    def evaluate(
        self, predictor, dataset: str, config: Config, noise=None, num_points=None, batch=None, limit=None
    ):
        # an evaluation needs no training scenes: with nothing to train, a table of the long
        # preset evaluates without generating its 2000-scene set
        _, _, test = self.data(dataset, config, noise=noise, num_points=num_points, test_only=True)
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

    def _schedule_note(self) -> str:
        """Steps, learning-rate decay and cycle-term weight of the rigid-shape and the scene-flow
        models, e.g. 'rigid shapes: 6000 training steps, lr x0.7 every 1000, cycle term lambda 0
        (the paper: 0.3); scene flow: ...'."""
        paper = LossConfig().cycle_weight
        parts = []
        for task, label in (("shapes", "rigid shapes"), ("scenes", "scene flow")):
            c = self.config(meta=False, task=task)
            t, lam = c.train, c.loss.cycle_weight
            parts.append(
                f"{label}: {t.steps} training steps, lr x{t.lr_decay} every {t.lr_decay_steps}, "
                f"cycle term lambda {lam:g}" + (f" (the paper: {paper:g})" if lam != paper else "")
            )
        return "; ".join(parts)

    def write(self, table: str, rows: dict, notes: list[str], started: float) -> dict:
        paper = PAPER.get(table, {})
        shapes = self.config(meta=True, task="shapes")
        prov = provenance(
            command=self.command or f"python -m metareg reproduce {table} --preset {self.name}",
            reproduction=self.name,
            table=table,
            # what every rigid-shape run of the table was trained and tested on (one protocol)
            pairing=shapes.train.pairing,
            shape_config_digest=config_digest(shapes),
            scene_config_digest=config_digest(self.config(meta=True, task="scenes")),
        )
        prov["commit"], prov["tree_clean"] = self.started_at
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
            f"- model preset `{self.p.model}`; " + self._schedule_note(),
            f"- compute: {self.device} ({cpu_name()}, "
            f"{_count(torch.get_num_threads(), 'thread')}, trainings in up to "
            f"{_count(self.jobs, 'process', 'processes')}), "
            f"torch {torch.__version__}, "
            f"{time.perf_counter() - started:.0f} s for this table in this invocation",
            *[
                f"- run `{name}`: {info['steps']} steps"
                + (f", {info['train_seconds']:.0f} s of training" if info.get("train_seconds") else "")
                + (
                    " (the shipped model, reused)"
                    if info.get("reused") == "shipped"
                    else " (trained earlier, reused)"
                    if info.get("reused")
                    else ""
                )
                for name, info in self.trained.items()
            ],
            "",
            provenance_line(prov),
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
            "provenance": prov,
        }
        self.results.mkdir(parents=True, exist_ok=True)
        (self.results / f"{table}.md").write_text("\n".join(md) + "\n")
        write_json(self.results / f"{table}.json", out)
        print("\n".join(md), flush=True)
        return out


def _train_in_process(name, paths, run, dataset, config, threads, retrain) -> dict:
    """Worker of :meth:`Reproduction.models`: train one run, return its bookkeeping."""
    from ..engine.train import keep_freed_memory

    keep_freed_memory()
    torch.set_num_threads(threads)
    r = Reproduction(name, **paths, progress=False, jobs=1, retrain=retrain)
    r.model(run, dataset, config_from_dict(config))
    return r.trained
