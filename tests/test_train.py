"""Training, resume, faults, distributed training, evaluation and the commands around them."""

import dataclasses
import math
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import torch

from metareg.core.config import preset
from metareg.data import RigidPairs
from metareg.engine.batching import StepBatches, eval_loader, step_loader
from metareg.engine.checkpoint import load_checkpoint, load_model
from metareg.engine.evaluate import evaluate, model_predictor
from metareg.engine.train import NonFiniteLossError, Trainer, training_seconds


def _clouds(n=12, points=160, seed=0):
    g = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        p = g.normal(size=(points, 3))
        radius = g.uniform(0.5, 1, (points, 1))
        out.append((p / np.linalg.norm(p, axis=1, keepdims=True) * radius).astype(np.float32))
    return out


def _config(steps=6, **train):
    cfg = preset("tiny")
    return dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, steps=steps, batch_size=2, **train))


def _params(model):
    return {k: v.clone() for k, v in model.state_dict().items()}


def test_step_batches_are_a_function_of_the_step():
    a = list(StepBatches(10, 3, 0, 8, seed=1))
    b = list(StepBatches(10, 3, 5, 8, seed=1))
    assert a[5:] == b  # a resumed sampler continues exactly
    seen = [i for batch in a[:4] for i, _ in batch][:10]
    assert sorted(seen) == list(range(10))  # one epoch is a permutation
    r0 = list(StepBatches(10, 2, 0, 3, seed=1, rank=0, world=2))
    r1 = list(StepBatches(10, 2, 0, 3, seed=1, rank=1, world=2))
    assert not {s for b in r0 for _, s in b} & {s for b in r1 for _, s in b}  # disjoint positions


def test_batches_do_not_depend_on_worker_count():
    data = RigidPairs(_clouds(), train=True)
    one = [b["source"] for b in step_loader(data, 128, 64, 2, 0, 4, seed=3)]
    two = [b["source"] for b in step_loader(data, 128, 64, 2, 0, 4, seed=3, num_workers=2)]
    assert all(torch.equal(x, y) for x, y in zip(one, two))
    assert one[0].shape == (2, 128, 3)  # sub-sampled to the model's input size


def _lrs(run):
    import csv

    return {int(r["step"]): float(r["lr"]) for r in csv.DictReader((run / "train.csv").open())}


@pytest.mark.slow
def test_resume_across_learning_rate_decays_gives_bit_identical_parameters(tmp_path):
    # Decay x0.5 every 2 steps; the checkpoint at step 3 falls between two decays, so a resumed
    # scheduler that restarted its count (or an optimiser back at the initial lr) would decay at
    # steps 5 and 7 instead of 4 and 6, and train steps 4-7 with other rates.
    cfg = _config(7, lr=1e-3, lr_decay=0.5, lr_decay_steps=2)
    data = RigidPairs(_clouds(), train=True)
    full = Trainer(cfg, data, tmp_path / "full", ckpt_every=3, log_every=1, progress=False)
    full.fit()
    part = Trainer(cfg, data, tmp_path / "part", ckpt_every=3, log_every=1, progress=False)
    part.fit(3)
    resumed = Trainer(cfg, data, tmp_path / "part", ckpt_every=3, log_every=1, progress=False, resume=True)
    assert resumed.step == 3
    resumed.fit()
    # The rate logged after step s is the one step s + 1 uses: 1e-3 * 0.5 ** (s // 2), by hand.
    by_hand = {s: 1e-3 * 0.5 ** (s // 2) for s in range(1, 8)}
    assert _lrs(tmp_path / "full") == pytest.approx(by_hand, rel=1e-12)
    assert _lrs(tmp_path / "part") == pytest.approx(by_hand, rel=1e-12)
    assert resumed.optimizer.param_groups[0]["lr"] == pytest.approx(1e-3 * 0.5**3, rel=1e-12)
    a, b = _params(full.model), _params(resumed.model)
    assert a.keys() == b.keys()
    assert all(torch.equal(a[k], b[k]) for k in a), [k for k in a if not torch.equal(a[k], b[k])][:3]
    # The logs of the resumed run hold each step once.
    steps = [line.split(",")[0] for line in (tmp_path / "part" / "train.csv").read_text().splitlines()[1:]]
    assert steps == sorted(set(steps), key=int)
    # Its clock goes on from the checkpoint: the logged seconds never drop at the resume.
    import csv

    rows = list(csv.DictReader((tmp_path / "part" / "train.csv").open()))
    seconds = [float(r["seconds"]) for r in rows]
    assert seconds == sorted(seconds)  # the checkpoint is saved after the last row is logged:
    assert load_checkpoint(tmp_path / "part" / "checkpoint.pt")["seconds"] >= seconds[-1] > 0
    assert training_seconds(rows) == seconds


def test_training_seconds_sums_the_processes_of_old_logs():
    # Logs from before the clock was kept in the checkpoint restart at 0 in every process of a resumed run.
    rows = [{"seconds": s} for s in (10.0, 20.0, 30.0, 4.0, 8.0, 2.0)]
    assert training_seconds(rows) == [10.0, 20.0, 30.0, 34.0, 38.0, 40.0]


def _running_means(model):
    return {k: v.clone() for k, v in model.state_dict().items() if k.endswith("running_mean")}


@pytest.mark.slow
def test_batch_norm_freezes_at_its_step_and_resumes_exactly(tmp_path):
    data = RigidPairs(_clouds(), train=True)
    two = Trainer(_config(2, bn_freeze_step=2), data, tmp_path / "two", progress=False)
    two.fit()
    full = Trainer(_config(5, bn_freeze_step=2), data, tmp_path / "full", ckpt_every=3, progress=False)
    full.fit()
    # Up to the freeze the statistics move as usual; after it they stay, while the weights train on.
    before, after = _running_means(two.model), _running_means(full.model)
    assert all(torch.equal(before[k], after[k]) for k in before)
    assert any(not torch.equal(v, _params(full.model)[k]) for k, v in _params(two.model).items())
    bn = [m for m in full.model.modules() if isinstance(m, torch.nn.BatchNorm1d)]
    assert bn and not any(m.training for m in bn) and full.model.learner.sa1.training
    part = Trainer(_config(5, bn_freeze_step=2), data, tmp_path / "part", ckpt_every=3, progress=False)
    part.fit(3)
    resumed = Trainer(_config(5, bn_freeze_step=2), data, tmp_path / "part", progress=False, resume=True)
    resumed.fit()
    for k, v in full.model.state_dict().items():
        assert torch.equal(v, resumed.model.state_dict()[k]), k
    with pytest.raises(ValueError, match="train.bn_freeze_step must be >= 0"):
        _config(2, bn_freeze_step=-1).validate()


def test_theta2_warmup_keeps_the_hypernetwork_still_while_off_and_resumes_exactly(tmp_path):
    data = RigidPairs(_clouds(), train=True)
    cfg = _config(6)
    cfg = dataclasses.replace(cfg, meta=dataclasses.replace(cfg.meta, theta2_warmup=2))
    start = Trainer(cfg, data, tmp_path / "off", progress=False)
    f2 = {k: v.clone() for k, v in start.model.hyper.state_dict().items()}
    start.fit(2)  # steps 0 and 1: theta_2 off, so no gradient reaches f2 (Adam then moves nothing)
    assert all(torch.equal(v, start.model.hyper.state_dict()[k]) for k, v in f2.items())
    assert start.model.theta2_scale == 1.0  # a trained model is used with its full theta_2
    start.fit()  # steps 2-5: ramped up, then full
    assert any(not torch.equal(v, start.model.hyper.state_dict()[k]) for k, v in f2.items())
    part = Trainer(cfg, data, tmp_path / "part", ckpt_every=3, progress=False)
    part.fit(3)
    resumed = Trainer(cfg, data, tmp_path / "part", progress=False, resume=True)
    resumed.fit()
    for k, v in start.model.state_dict().items():
        assert torch.equal(v, resumed.model.state_dict()[k]), k


@pytest.mark.slow
def test_resume_refuses_another_configuration(tmp_path):
    data = RigidPairs(_clouds(), train=True)
    Trainer(_config(2), data, tmp_path, progress=False).fit()
    with pytest.raises(ValueError, match="different configuration"):
        Trainer(_config(2, lr=5e-4), data, tmp_path, progress=False, resume=True)


class _PoisonedPairs(torch.utils.data.Dataset):
    """Rigid pairs whose ground truth (or, with poisoned='source', input) turns to NaN."""

    def __init__(self):
        self.pairs = RigidPairs(_clouds(), train=True)
        self.poisoned = False

    def __len__(self):
        return len(self.pairs)

    def __getitem__(self, i):
        item = self.pairs[i]
        if self.poisoned:
            key = "source" if self.poisoned == "source" else "flow"
            item[key] = item[key] * float("nan")
        return item


@pytest.mark.slow
def test_nan_loss_stops_training_and_keeps_the_last_good_checkpoint(tmp_path):
    data = _PoisonedPairs()
    trainer = Trainer(_config(8), data, tmp_path, ckpt_every=2, progress=False)
    trainer.fit(4)
    data.poisoned = True
    with pytest.raises(NonFiniteLossError, match="step 4"):
        trainer.fit()
    state = load_checkpoint(tmp_path / "checkpoint.pt")
    assert state["step"] == 4
    assert all(torch.isfinite(v).all() for v in state["model"].values() if v.is_floating_point())
    data.poisoned = "source"  # bad input data: refused before it reaches the loss
    with pytest.raises(ValueError, match="step 4.*NaN"):
        Trainer(_config(8), data, tmp_path, progress=False, resume=True).fit()
    data.poisoned = False
    resumed = Trainer(_config(8), data, tmp_path, progress=False, resume=True)
    assert resumed.step == 4
    resumed.fit()
    assert resumed.step == 8


@pytest.mark.slow
def test_evaluation_is_deterministic_and_reports_rigid_errors(tmp_path):
    cfg = _config(2)
    trainer = Trainer(cfg, RigidPairs(_clouds(), train=True), tmp_path, progress=False)
    trainer.fit()
    model, _ = load_model(tmp_path / "checkpoint.pt")
    test = RigidPairs(_clouds(5, seed=9), train=False)
    a = evaluate(model_predictor(model), test, cfg, batch_size=2)
    b = evaluate(model_predictor(model), test, cfg, batch_size=2)
    assert a == b
    assert a["num_samples"] == 5 and {"epe", "acc_0.05", "chamfer", "rot_err_deg", "outliers3d"} <= set(a)
    # The ground truth itself scores perfectly.
    perfect = evaluate(lambda batch: batch["flow"], test, cfg, batch_size=2)
    assert perfect["epe"] == 0 and perfect["acc_0.05"] == 1 and perfect["rot_err_deg"] < 1e-3


def test_eval_loader_subsamples_with_a_seed_per_index():
    test = RigidPairs(_clouds(4), train=False)
    a = [b["source"] for b in eval_loader(test, 100, 64, 2)]
    b = [b["source"] for b in eval_loader(test, 100, 64, 3)]
    assert torch.equal(torch.cat(a), torch.cat(b))  # batch size changes nothing


@pytest.mark.slow
def test_distributed_training_on_two_gloo_processes_keeps_ranks_identical(tmp_path):
    script = tmp_path / "ddp.py"
    script.write_text(
        textwrap.dedent(
            f"""
            import dataclasses, sys, torch
            sys.path.insert(0, {os.path.dirname(__file__)!r})
            from test_train import _clouds, _config
            from metareg.data import RigidPairs
            from metareg.engine.train import Trainer
            data = RigidPairs(_clouds(), train=True)
            t = Trainer(_config(3), data, {str(tmp_path / "run")!r}, progress=False)
            t.fit()
            params = {{k: v for k, v in t.model.named_parameters()}}
            torch.save(params, {str(tmp_path)!r} + f"/rank{{t.rank}}.pt")
            """
        )
    )
    # The rendezvous store is this process's, on a port it binds itself and holds until both
    # ranks are done (as torchrun's agent does): no port is picked here and bound by another.
    store = torch.distributed.TCPStore("127.0.0.1", 0, is_master=True, wait_for_workers=False)
    procs = []
    for rank in range(2):
        env = dict(os.environ, WORLD_SIZE="2", RANK=str(rank), MASTER_ADDR="127.0.0.1")
        env.update(MASTER_PORT=str(store.port), TORCHELASTIC_USE_AGENT_STORE="True", OMP_NUM_THREADS="1")
        procs.append(subprocess.Popen([sys.executable, str(script)], env=env))
    try:
        assert all(p.wait(timeout=300) == 0 for p in procs)
        assert store.num_keys() > 0  # the ranks met in this store
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
        del store
    r0, r1 = (torch.load(tmp_path / f"rank{r}.pt") for r in range(2))
    assert r0.keys() == r1.keys() and all(torch.equal(r0[k], r1[k]) for k in r0)
    single = Trainer(_config(3), RigidPairs(_clouds(), train=True), tmp_path / "single", progress=False)
    single.fit()
    # Two ranks see twice the data of one process: the result must differ from a 1-process run.
    assert any(not torch.equal(r0[k], p) for k, p in single.model.named_parameters())
    assert load_checkpoint(tmp_path / "run" / "checkpoint.pt")["step"] == 3  # written by rank 0


@pytest.mark.slow
def test_fp16_needs_cuda_and_bf16_trains_on_a_cpu(tmp_path):
    with pytest.raises(ValueError, match="--amp fp16 needs a CUDA device; on a CPU use --amp bf16"):
        Trainer(_config(1), RigidPairs(_clouds(), train=True), tmp_path, amp="fp16", progress=False)
    torch.manual_seed(0)
    bf16 = Trainer(
        _config(2), RigidPairs(_clouds(), train=True), tmp_path / "bf16", amp="bf16", progress=False
    )
    fp32 = Trainer(_config(2), RigidPairs(_clouds(), train=True), tmp_path / "fp32", progress=False)
    a, b = bf16.fit(), fp32.fit()
    assert math.isfinite(a["loss"]) and math.isfinite(b["loss"])
    # Autocast really ran the MLPs in bfloat16 (8 significant bits): the losses differ.
    assert a["loss"] != b["loss"]


@pytest.mark.slow
def test_train_and_evaluate_commands(tmp_path, capsys):
    from metareg.cli import main
    from metareg.data import generate_synthshapes40

    root = tmp_path / "data"
    generate_synthshapes40(root / "synthshapes40", n_train=2, n_test=1, workers=1)
    (root / "synthshapes40" / ".complete").write_text("2 1\n")
    run = tmp_path / "run"
    args = ["--preset", "tiny", "--dataset", "synthshapes40", "--data-root", str(root), "--out", str(run)]
    assert main(["train", *args, "--steps", "2", "--val-every", "1", "--val-limit", "4"]) == 0
    assert (run / "config.yaml").exists() and (run / "val.csv").exists()
    capsys.readouterr()
    out_json = tmp_path / "metrics.json"
    cmd = ["evaluate", "--checkpoint", str(run / "checkpoint.pt"), "--data-root", str(root), "--limit", "4"]
    assert main([*cmd, "--json", str(out_json)]) == 0
    printed = capsys.readouterr().out
    assert "EPE" in printed and out_json.exists()
    assert main([*cmd, "--noise", "po"]) == 0
    epe = float(printed.split("\n")[2].split("|")[2])
    assert math.isfinite(epe)


def test_train_takes_an_embedded_set_of_given_sizes(tmp_path, monkeypatch, capsys):
    # --sizes reads (and generates) the stand-in of those sizes, as reproduce's presets do: the long
    # preset's scene models trained on 2000 scenes, not on the default folder's 200.
    from metareg.cli import main
    from metareg.data import named

    asked = []

    def splits(name, root, num_points=2048, sizes=None, **kw):
        asked.append((name, sizes))
        raise RuntimeError("stop here")

    monkeypatch.setattr(named, "splits", splits)
    args = ["train", "--preset", "tiny", "--dataset", "flyingshapes3d", "--out", str(tmp_path / "run")]
    with pytest.raises(RuntimeError, match="stop here"):
        main([*args, "--sizes", "2000", "50"])
    with pytest.raises(RuntimeError, match="stop here"):
        main(args)
    assert asked == [("flyingshapes3d", (2000, 50)), ("flyingshapes3d", None)]
    # a real dataset has no sizes to choose: one sentence says so
    real = ["train", "--dataset", "modelnet40", "--sizes", "2", "1", "--out", str(tmp_path / "r")]
    assert main(real) == 2
    assert "--sizes applies to the embedded stand-ins, not to modelnet40" in capsys.readouterr().err


def test_evaluate_names_a_checkpoint_by_its_model():
    # An EM or LM checkpoint has the meta-learner off like F3D; its row must not be called F3D.
    from metareg.cli import model_name

    cfg = preset("tiny")
    off = dataclasses.replace(cfg.meta, enabled=False)
    assert model_name(cfg) == "ours"
    assert model_name(dataclasses.replace(cfg, meta=off)) == "F3D"
    for arch, name in (("early_mixture", "FlowNet3D EM"), ("late_mixture", "FlowNet3D LM")):
        learner = dataclasses.replace(cfg.learner, architecture=arch)
        assert model_name(dataclasses.replace(cfg, meta=off, learner=learner)) == name
