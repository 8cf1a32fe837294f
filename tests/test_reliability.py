"""Bad input, interrupted work and untrusted files (the README's reliability section)."""

import dataclasses
import os
import signal
import subprocess
import sys

import numpy as np
import pytest
import torch

from metareg.core.config import preset
from metareg.core.meta import MetaRegistration
from metareg.data import RigidPairs
from metareg.engine.checkpoint import load_checkpoint, load_model, save_checkpoint
from metareg.engine.evaluate import evaluate


@pytest.fixture(scope="module")
def model():
    return MetaRegistration(preset("tiny")).eval()


def _pair(B=2, N=128, M=128):
    g = torch.Generator().manual_seed(0)
    return torch.randn(B, N, 3, generator=g) * 5, torch.randn(B, M, 3, generator=g) * 5


# ------------------------------------------------------------------ bad input: one clear sentence
@pytest.mark.parametrize(
    "make,message",
    [
        (lambda s, t: (s.index_fill(1, torch.tensor([3]), float("nan")), t), "source has 2 points with NaN"),
        (
            lambda s, t: (s, t.index_fill(1, torch.tensor([0, 1]), float("inf"))),
            "target has 4 points with NaN or Inf",
        ),
        (lambda s, t: (s[:, :0], t), "source is an empty cloud"),
        (lambda s, t: (s[..., :2], t), r"source must have shape \(B, N, 3\)"),
        (lambda s, t: (s.long(), t), "floating-point"),
        (lambda s, t: (s, t[:1]), "batch sizes differ"),
        (lambda s, t: (s[0], t), r"\(B, N, 3\)"),
    ],
)
def test_bad_clouds_are_refused_with_one_sentence(model, make, message):
    s, t = make(*_pair())
    with pytest.raises(ValueError, match=message):
        model(s, t)


def test_fewer_points_than_sampled_are_repeated_and_said_so(model):
    s, t = _pair(N=40, M=50)  # set conv 1 samples 64 centres
    with pytest.warns(UserWarning, match="repeating its points"):
        out = model(s, t)
    assert out["flow"].shape == (2, 40, 3) and torch.isfinite(out["flow"]).all()


def test_checkpoint_of_another_configuration_is_refused(tmp_path):
    tiny = MetaRegistration(preset("tiny"))
    path = tmp_path / "c.pt"
    save_checkpoint(path, {"config": tiny.config.to_dict(), "model": tiny.state_dict(), "step": 0})
    with pytest.raises(ValueError, match="different learner configuration"):
        load_model(path, expect=preset("cpu"))
    # weights that do not match the architecture the configuration describes
    cpu = MetaRegistration(preset("cpu"))
    save_checkpoint(path, {"config": tiny.config.to_dict(), "model": cpu.state_dict(), "step": 0})
    with pytest.raises(ValueError, match="wrong shape|does not match"):
        load_model(path)
    cfg = tiny.config.to_dict()
    cfg["learner"]["radius"] = [-1, 1, 1, 1]
    save_checkpoint(path, {"config": cfg, "model": tiny.state_dict(), "step": 0})
    with pytest.raises(ValueError, match="invalid configuration.*radius"):
        load_model(path)


def test_truncated_checkpoint_is_reported(tmp_path):
    tiny = MetaRegistration(preset("tiny"))
    path = tmp_path / "c.pt"
    save_checkpoint(path, {"config": tiny.config.to_dict(), "model": tiny.state_dict(), "step": 0})
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="truncated or not a PyTorch file"):
        load_checkpoint(path)


# ------------------------------------------------------------------ untrusted files
class _Payload:
    def __reduce__(self):
        return (os.system, ("touch PWNED",))


def test_checkpoint_with_a_pickled_payload_is_refused_without_running_it(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    path = tmp_path / "evil.pt"
    torch.save({"format": "metareg-checkpoint-1", "config": {}, "model": {}, "x": _Payload()}, path)
    with pytest.raises(ValueError, match="refused without running it"):
        load_checkpoint(path)
    assert not (tmp_path / "PWNED").exists()


def test_nothing_downloads_at_import():
    code = (
        "import socket\n"
        "def refuse(*a, **k):\n    raise SystemExit('network used at import')\n"
        "socket.socket.connect = refuse\nsocket.create_connection = refuse\n"
        "import metareg, metareg.cli, metareg.data, metareg.engine.train, metareg.engine.evaluate\n"
        "import metareg.reproduce, metareg.register, metareg.io, metareg.core.baselines, metareg.data.named\n"
        "metareg.cli.build_parser()\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


# ------------------------------------------------------------------ interrupted work
def test_interrupted_checkpoint_write_keeps_the_previous_one(tmp_path, monkeypatch):
    tiny = MetaRegistration(preset("tiny"))
    path = tmp_path / "c.pt"
    save_checkpoint(path, {"config": tiny.config.to_dict(), "model": tiny.state_dict(), "step": 1})

    def dies_mid_write(obj, f, *a, **k):
        f.write(b"half a checkpoint")
        raise KeyboardInterrupt  # the process is stopped while writing

    monkeypatch.setattr(torch, "save", dies_mid_write)
    with pytest.raises(KeyboardInterrupt):
        save_checkpoint(path, {"config": tiny.config.to_dict(), "model": tiny.state_dict(), "step": 2})
    monkeypatch.undo()
    assert load_checkpoint(path)["step"] == 1
    assert [p.name for p in tmp_path.iterdir()] == ["c.pt"]  # no temporary file left behind


def _train_cmd(root, out, steps):
    return [
        sys.executable,
        "-m",
        "metareg",
        "train",
        "--preset",
        "tiny",
        "--dataset",
        "synthshapes40",
        "--data-root",
        str(root),
        "--out",
        str(out),
        "--steps",
        str(steps),
        "--ckpt-every",
        "1",
        "--val-every",
        "0",
    ]


#: Run in the process that is killed: the command line's training, whose checkpoint write at
#: KILL_STEP stops halfway through the file, says so on the pipe READY and waits to be killed.
_KILLED_MID_WRITE = """
import os, sys, threading, torch
import metareg.engine.checkpoint as checkpoint
from metareg.cli import main

save = torch.save

def save_or_stop_halfway(state, f, *args, **kwargs):
    if state.get("step") != KILL_STEP:
        return save(state, f, *args, **kwargs)
    import io
    whole = io.BytesIO()
    save(state, whole, *args, **kwargs)
    f.write(whole.getvalue()[: len(whole.getvalue()) // 2])
    f.flush()
    os.write(READY, b"half written")
    threading.Event().wait()  # until the kill

checkpoint.torch.save = save_or_stop_halfway
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.slow
def test_killed_training_process_resumes_to_the_same_parameters(tmp_path):
    import select

    from metareg.data import generate_synthshapes40

    root = tmp_path / "data"
    generate_synthshapes40(root / "synthshapes40", n_train=2, n_test=1, workers=1)
    (root / "synthshapes40" / ".complete").write_text("2 1\n")
    env = dict(os.environ, OMP_NUM_THREADS="1")
    steps, kill_step = 8, 4
    run = tmp_path / "killed"
    ready_r, ready_w = os.pipe()
    code = f"KILL_STEP, READY = {kill_step}, {ready_w}\n" + _KILLED_MID_WRITE
    train_args = _train_cmd(root, run, steps)[3:]  # after 'python -m metareg'
    proc = subprocess.Popen(
        [sys.executable, "-c", code, *train_args],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        pass_fds=(ready_w,),
    )
    os.close(ready_w)
    try:
        # Wait for the child's word (or its end), not for a time.
        readable, _, _ = select.select([ready_r], [], [], 300)
        said = os.read(ready_r, 64) if readable else b""
        assert said == b"half written", f"training did not reach step {kill_step}: {proc.poll()}"
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=60)
    finally:
        os.close(ready_r)
        if proc.poll() is None:
            proc.kill()
    # Killed with the step-4 checkpoint half written: the step-3 one is intact beside the torn
    # temporary file, and --resume goes on from it.
    ckpt = run / "checkpoint.pt"
    assert load_checkpoint(ckpt)["step"] == kill_step - 1
    assert [p.name.endswith(".tmp") for p in run.glob(".checkpoint.pt.*")] == [True]
    subprocess.run([*_train_cmd(root, run, steps), "--resume"], env=env, check=True, capture_output=True)
    straight = tmp_path / "straight"
    subprocess.run(_train_cmd(root, straight, steps), env=env, check=True, capture_output=True)
    a, b = load_checkpoint(ckpt), load_checkpoint(straight / "checkpoint.pt")
    assert a["step"] == b["step"] == steps
    assert all(torch.equal(a["model"][k], b["model"][k]) for k in a["model"])


# ------------------------------------------------------------------ load
def test_evaluation_memory_stays_flat_over_thousands_of_pairs(model):
    psutil = pytest.importorskip("psutil")
    g = np.random.default_rng(0)
    clouds = [g.normal(size=(128, 3)).astype(np.float32) * 0.3 for _ in range(3000)]
    data = RigidPairs(clouds, train=False)
    cfg = dataclasses.replace(preset("tiny"))
    proc = psutil.Process()
    rss = []

    def predictor(batch):
        rss.append(proc.memory_info().rss)
        return model(batch["source"], batch["target"])["flow"]

    summary = evaluate(predictor, data, cfg, batch_size=32)
    assert summary["num_samples"] == 3000
    quarter = len(rss) // 4
    growth = max(rss[quarter:]) - rss[quarter]
    assert growth < 64 * 2**20, f"memory grew by {growth / 2**20:.0f} MiB over {len(rss)} batches"
