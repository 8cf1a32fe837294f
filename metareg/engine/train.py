"""Training: Adam with the paper's step schedule, logging, validation, atomic checkpoints, resume.

    trainer = Trainer(config, train_set, out_dir="runs/x", val_set=val_set)
    trainer.fit()                      # or Trainer(..., resume=True) to continue runs/x

Files in ``out_dir``: ``checkpoint.pt`` (the latest state, written atomically), ``config.yaml``
(the resolved configuration), ``train.csv`` (step, lr, loss terms, EPE of the batch) and
``val.csv`` (validation metrics). TensorBoard events go to ``out_dir/tb`` when tensorboard is
installed.

Resuming is exact: the checkpoint holds the model, the optimiser, the scheduler, the step and
torch's random state, and every batch is a function of (seed, step) (see
:mod:`metareg.engine.batching`), so on CPU an interrupted run ends with bit-identical parameters to an
uninterrupted one.

Distributed training: run the same command under ``torchrun --nproc_per_node K``; each rank
takes its own sample positions, gradients are averaged by DistributedDataParallel, and only
rank 0 logs and writes checkpoints.
"""

from __future__ import annotations

import contextlib
import csv
import math
import os
import time
from pathlib import Path

import torch
from torch import nn

from ..core.config import Config, save_config
from ..core.losses import registration_loss
from ..core.meta import MetaRegistration
from ..core.metrics import flow_metrics
from .batching import batch_features, step_loader, with_pairing
from .checkpoint import load_checkpoint, model_from_checkpoint, save_checkpoint
from .provenance import provenance

__all__ = [
    "Trainer",
    "TrainingStep",
    "NonFiniteLossError",
    "make_optimizer",
    "keep_freed_memory",
    "training_seconds",
]


class NonFiniteLossError(FloatingPointError):
    """The loss became NaN or Inf; the last good checkpoint is left as it was."""


class TrainingStep(nn.Module):
    """The whole loss of one batch as one module call, so that DistributedDataParallel sees the
    forward pass and the cycle-consistency pass as a single forward."""

    def __init__(self, model: MetaRegistration):
        super().__init__()
        self.model = model

    def forward(self, batch: dict):
        source_features, target_features = batch_features(batch, self.model.config)
        return registration_loss(
            self.model,
            batch["source"],
            batch["target"],
            batch.get("flow"),
            batch.get("mask"),
            source_features=source_features,
            target_features=target_features,
        )


def training_seconds(rows: list[dict]) -> list[float]:
    """The whole run's training seconds at every row of a train.csv (rows as dicts, in order).

    Older logs restarted their clock at 0 each time their run was resumed; where the seconds
    drop, the part of the run before is added (up to its last row kept, the checkpoint's step:
    the log is cut back to it on resume). Logs that count the whole run pass through.
    """
    out, offset, previous = [], 0.0, None
    for row in rows:
        s = float(row["seconds"])
        if previous is not None and s + offset < previous:
            offset = previous
        previous = s + offset
        out.append(previous)
    return out


def make_optimizer(model: nn.Module, lr: float) -> torch.optim.Adam:
    """The paper's Adam, fused: one pass over each parameter's value, gradient and moments
    instead of one per arithmetic op. At the paper width the factorized hypernetwork holds 67 M
    basis weights, and the unfused update of those alone took 0.23 s of a step (fused 0.04 s)."""
    return torch.optim.Adam(model.parameters(), lr=lr, fused=True)


def keep_freed_memory() -> bool:
    """Make glibc's malloc keep freed memory for reuse instead of returning it to the system.

    Why: glibc serves every block above 32 MB with its own mmap and unmaps it when freed, so a
    training step at the paper width, whose activations are such blocks, page-faulted 2.5
    million fresh pages (about 10 GB) every step, and the faults cost as much as the arithmetic
    (an F3D step on 2 cores: 11-12 s, with this setting 5.6-6 s). With it the process keeps its
    peak footprint between steps. The setting is process-wide, so the command-line entry points
    call it (and so should a script that trains); it returns False where the C library is not
    glibc and nothing changed.
    """
    import ctypes
    import ctypes.util
    import platform

    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        return False
    libc = ctypes.CDLL(ctypes.util.find_library("c"))
    m_trim_threshold, m_mmap_max = -1, -4  # mallopt parameters, <malloc.h>
    # No mmap-served blocks (everything from the heap), and never trim the heap's free top.
    return bool(libc.mallopt(m_mmap_max, 0)) and bool(libc.mallopt(m_trim_threshold, 2**31 - 1))


def _distributed() -> tuple[int, int]:
    """(rank, world size), initialising torch.distributed when launched by torchrun."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return 0, 1
    import torch.distributed as dist

    if not dist.is_initialized():
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    return dist.get_rank(), world


class Trainer:
    """Trains a :class:`MetaRegistration` (or the F3D baseline, meta.enabled = False).

    Args:
        config: model and optimisation settings (steps, batch, lr schedule, points, seed).
        train_set: pair dataset (items as in :mod:`metareg.data`), reduced to the input size under
            ``config.train.pairing`` (:func:`metareg.engine.batching.with_pairing`).
        out_dir: where checkpoints and logs go.
        val_set: held-out pairs for validation (never the test split).
        val_every: validate every this many steps (0: never); ckpt_every: checkpoint period.
        device: 'cpu' or 'cuda'; amp: None, 'bf16' (CPU or CUDA) or 'fp16' (CUDA only).
        resume: continue from ``out_dir/checkpoint.pt`` (its configuration must equal ``config``).
        val_limit: evaluate only the first this many validation pairs (None: all).
    """

    def __init__(
        self,
        config: Config,
        train_set,
        out_dir: str | Path,
        val_set=None,
        val_every: int = 0,
        ckpt_every: int = 500,
        log_every: int = 10,
        device: str = "cpu",
        amp: str | None = None,
        num_workers: int = 0,
        resume: bool = False,
        progress: bool = True,
        val_limit: int | None = None,
    ):
        self.config = config.validate()
        # validation keeps the protocol's one-to-one pairs whatever the training pairing
        self.train_set, self.val_set = with_pairing(train_set, self.config.train.pairing), val_set
        self.out_dir = Path(out_dir)
        self.val_every, self.ckpt_every, self.log_every = val_every, max(1, ckpt_every), max(1, log_every)
        self.device = torch.device(device)
        if amp not in (None, "bf16", "fp16"):
            raise ValueError(f"amp must be None, 'bf16' or 'fp16', got {amp!r}.")
        if amp == "fp16" and self.device.type != "cuda":
            # float16 needs a loss scaler and has no fast CPU kernels; bfloat16 runs on CPUs with
            # AMX / AVX-512-BF16 (see the README's performance section for what it measures).
            raise ValueError("--amp fp16 needs a CUDA device; on a CPU use --amp bf16.")
        self.amp, self.num_workers, self.progress, self.val_limit = amp, num_workers, progress, val_limit
        self.rank, self.world = _distributed()
        self.checkpoint_path = self.out_dir / "checkpoint.pt"

        torch.manual_seed(config.train.seed)
        self.step = 0
        # Where the run came from (metareg.engine.provenance): the first process's record, and one line
        # per process of a resumed run, so that a checkpoint names the commit and command that made it.
        current = provenance(self.config)
        self.provenance = {"started": current, "processes": []}
        # Training seconds before this process (a resumed run's earlier processes, up to the
        # checkpoint), so that the logged seconds count the whole run, not its last part.
        self._seconds_before, self._fit_started = 0.0, None
        if resume:
            if not self.checkpoint_path.is_file():
                raise FileNotFoundError(f"--resume given, but {self.checkpoint_path} does not exist.")
            state = load_checkpoint(self.checkpoint_path)
            model = model_from_checkpoint(state, self.checkpoint_path)
            if model.config != self.config:
                raise ValueError(
                    f"{self.checkpoint_path} was written with a different configuration than the one "
                    f"given; resume with the checkpoint's own configuration ({self.out_dir / 'config.yaml'})."
                )
        else:
            state = None
            model = MetaRegistration(self.config)
        self.model = model.to(self.device)
        self.optimizer = make_optimizer(self.model, config.train.lr)
        self.scheduler = torch.optim.lr_scheduler.StepLR(
            self.optimizer, step_size=config.train.lr_decay_steps, gamma=config.train.lr_decay
        )
        if state is not None:
            self.optimizer.load_state_dict(state["optimizer"])
            self.scheduler.load_state_dict(state["scheduler"])
            self.step = int(state["step"])
            self._seconds_before = float(state.get("seconds", 0.0))
            # a checkpoint written before provenance existed: where the run started is unknown
            self.provenance = state.get("provenance") or {"started": None, "processes": []}
            torch.set_rng_state(state["rng"]["torch"])
            if torch.cuda.is_available() and state["rng"].get("cuda"):
                torch.cuda.set_rng_state_all(state["rng"]["cuda"])
        self.provenance["processes"].append(
            {k: current[k] for k in ("commit", "tree_clean", "time_utc", "command")} | {"step": self.step}
        )
        self.step_module: nn.Module = TrainingStep(self.model)
        if self.world > 1:
            self.step_module = nn.parallel.DistributedDataParallel(
                self.step_module, device_ids=[self.device.index] if self.device.type == "cuda" else None
            )
        self.scaler = torch.amp.GradScaler("cuda") if amp == "fp16" else None
        self._writer = None

    # ------------------------------------------------------------------ bookkeeping
    @property
    def is_main(self) -> bool:
        return self.rank == 0

    def state(self) -> dict:
        rng = {"torch": torch.get_rng_state()}
        if torch.cuda.is_available():
            rng["cuda"] = torch.cuda.get_rng_state_all()
        return {
            "config": self.config.to_dict(),
            "model": self.model.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "step": self.step,
            "seconds": self.seconds,
            "rng": rng,
            "provenance": self.provenance,
        }

    @property
    def seconds(self) -> float:
        """Wall-clock seconds of training so far, over every process of a resumed run (the time
        of steps lost to an interruption after the last checkpoint is not counted)."""
        if self._fit_started is None:
            return self._seconds_before
        return self._seconds_before + time.perf_counter() - self._fit_started

    def save(self) -> None:
        if self.is_main:
            save_checkpoint(self.checkpoint_path, self.state())

    def _log(self, name: str, row: dict) -> None:
        if not self.is_main:
            return
        path = self.out_dir / name
        new = not path.exists()
        with open(path, "a", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(row))
            if new:
                writer.writeheader()
            writer.writerow(row)
        if self._writer is not None:
            for k, v in row.items():
                if k != "step" and isinstance(v, (int, float)):
                    self._writer.add_scalar(f"{name[:-4]}/{k}", v, row["step"])

    def _truncate_logs(self) -> None:
        """Drop log rows past the checkpoint's step (written after it by an interrupted run)."""
        for name in ("train.csv", "val.csv"):
            path = self.out_dir / name
            if not path.exists():
                continue
            with open(path, newline="") as f:
                rows = list(csv.reader(f))
            kept = [rows[0]] + [r for r in rows[1:] if r and int(r[0]) <= self.step]
            with open(path, "w", newline="") as f:
                csv.writer(f).writerows(kept)

    def _open_tensorboard(self) -> None:
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError:  # tensorboard is optional
            return
        self._writer = SummaryWriter(str(self.out_dir / "tb"))

    def _train_mode(self) -> None:
        """Training mode, with batch norm on its running statistics from train.bn_freeze_step on."""
        self.model.train()
        freeze = self.config.train.bn_freeze_step
        if freeze and self.step >= freeze:
            for m in self.model.modules():
                if isinstance(m, nn.modules.batchnorm._BatchNorm):
                    m.eval()

    def _set_theta2_scale(self) -> None:
        """theta_2's factor for the coming step (meta.theta2_warmup): 0, then a linear ramp, then 1."""
        if self.config.meta.enabled:
            self.model.theta2_scale = self.config.meta.theta2_scale(self.step)

    def _autocast(self):
        if self.amp is None:
            return contextlib.nullcontext()
        dtype = torch.bfloat16 if self.amp == "bf16" else torch.float16
        return torch.autocast(self.device.type, dtype=dtype)

    # ------------------------------------------------------------------ training
    def validate(self) -> dict:
        from .evaluate import evaluate, model_predictor

        summary = evaluate(
            model_predictor(self.model),
            self.val_set,
            self.config,
            batch_size=self.config.train.batch_size,
            device=self.device,
            limit=self.val_limit,
        )
        self._train_mode()
        return summary

    def fit(self, steps: int | None = None) -> dict:
        """Train until ``steps`` (default: config.train.steps) steps are done in total.

        Returns the last logged training row (and the last validation summary under 'val').
        """
        total = self.config.train.steps if steps is None else steps
        c = self.config
        if self.is_main:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            save_config(c, self.out_dir / "config.yaml")
            self._truncate_logs()
            self._open_tensorboard()
        loader = step_loader(
            self.train_set,
            c.train.num_points,
            c.learner.npoint[0],
            c.train.batch_size,
            self.step,
            total,
            c.train.seed,
            self.num_workers,
            self.rank,
            self.world,
        )
        bar = None
        if self.progress and self.is_main:
            from tqdm.auto import tqdm

            bar = tqdm(total=total, initial=self.step, desc="train", dynamic_ncols=True)
        self._train_mode()
        running, last, val = None, {}, None
        self._seconds_before, self._fit_started = self.seconds, time.perf_counter()  # a second fit() adds on
        for batch in loader:
            if self.step == c.train.bn_freeze_step > 0:
                self._train_mode()  # from here on batch norm uses (and keeps) its running statistics
            self._set_theta2_scale()
            batch = {k: v.to(self.device, non_blocking=True) for k, v in batch.items()}
            try:
                with self._autocast():
                    loss, terms, out = self.step_module(batch)
            except ValueError as err:
                raise ValueError(f"Training stopped at step {self.step}: {err}") from None
            if not torch.isfinite(loss):
                first = int(batch.get("label", torch.tensor([-1]))[0]) if "label" in batch else None
                raise NonFiniteLossError(
                    f"The loss is {loss.item()} at step {self.step} (batch {self.step} of the seeded "
                    f"order{'' if first is None else f', first label {first}'}); training stopped and "
                    f"the last good checkpoint {self.checkpoint_path} was left as it was."
                )
            self.optimizer.zero_grad(set_to_none=True)
            if self.scaler is not None:
                self.scaler.scale(loss).backward()
                self.scaler.step(self.optimizer)
                self.scaler.update()
            else:
                loss.backward()
                self.optimizer.step()
            self.scheduler.step()
            self.step += 1

            with torch.no_grad():
                epe = (
                    flow_metrics(out["flow"].float(), batch["flow"], batch.get("mask"))["epe"]
                    .nanmean()
                    .item()
                )
            running = epe if running is None or not math.isfinite(running) else 0.9 * running + 0.1 * epe
            if bar is not None:
                bar.update(1)
                bar.set_postfix(loss=f"{loss.item():.4f}", epe=f"{running:.4f}")
            if self.step % self.log_every == 0 or self.step == total:
                last = {
                    "step": self.step,
                    "lr": self.scheduler.get_last_lr()[0],
                    "loss": loss.item(),
                    **{k: v.item() for k, v in terms.items()},
                    "epe": epe,
                    "seconds": self.seconds,
                }
                self._log("train.csv", last)
            if self.val_set is not None and self.val_every and self.step % self.val_every == 0:
                self._set_theta2_scale()  # the model as it trains on from here
                val = self.validate()
                self._log("val.csv", {"step": self.step, **val})
            if self.step % self.ckpt_every == 0 or self.step == total:
                self.save()
        if bar is not None:
            bar.close()
        # The trained model as a checkpoint loads it: full theta_2 (Config.validate keeps the
        # warm-up shorter than half the steps, so training ends on it too).
        self.model.theta2_scale = 1.0
        if self._writer is not None:
            self._writer.close()
        if val is not None:
            last = {**last, "val": val}
        return last
