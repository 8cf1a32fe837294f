"""Reproduction bookkeeping: trainings side by side in processes give the models of a sequential run."""

import json

import pytest
import torch

from metareg.engine.checkpoint import load_checkpoint
from metareg.reproduce import reproduce


def _params(runs):
    paths = sorted(runs.glob("tiny/synthshapes40/*/checkpoint.pt"))
    return {p.parent.name: load_checkpoint(p)["model"] for p in paths}


@pytest.mark.slow
def test_parallel_trainings_match_sequential(tmp_path, monkeypatch):
    data = tmp_path / "data"
    paths = {"data_root": data, "progress": False}
    threads = torch.get_num_threads()
    monkeypatch.setattr(torch, "get_num_threads", lambda: 2)  # two workers with one thread each
    reproduce("table2", "tiny", runs=tmp_path / "par", results=tmp_path / "rp", jobs=2, **paths)
    monkeypatch.undo()
    torch.set_num_threads(1)  # the workers' thread count, so that both runs round alike
    try:
        reproduce("table2", "tiny", runs=tmp_path / "seq", results=tmp_path / "rs", jobs=1, **paths)
    finally:
        torch.set_num_threads(threads)
    par, seq = _params(tmp_path / "par"), _params(tmp_path / "seq")
    assert sorted(par) == ["f3d", "meta_v16"] and sorted(seq) == sorted(par)
    for run in par:
        for key, value in seq[run].items():
            if value.is_floating_point():
                torch.testing.assert_close(par[run][key], value, rtol=0, atol=1e-6, msg=f"{run} {key}")
    result = json.loads((tmp_path / "rp" / "tiny" / "table2.json").read_text())
    for info in result["runs"].values():  # trained in this invocation, not reported as reused
        assert info["steps"] == 6 and info["train_seconds"] > 0 and not info.get("reused")
    again = reproduce("table2", "tiny", runs=tmp_path / "par", results=tmp_path / "rp", jobs=2, **paths)
    assert all(info["reused"] for info in again["table2"]["runs"].values())


@pytest.mark.slow
def test_seeds_verdict_shipping_and_reuse_of_shipped_models(tmp_path, monkeypatch):
    import dataclasses

    import pytest

    from metareg.reproduce import REPRO_PRESETS

    shipped = tmp_path / "shipped"
    tiny = dataclasses.replace(REPRO_PRESETS["tiny"], seeds=2, shipped=str(shipped))
    monkeypatch.setitem(REPRO_PRESETS, "tinyseeds", tiny)
    common = {"data_root": tmp_path / "data", "progress": False, "jobs": 1, "results": tmp_path / "res"}
    first = reproduce("table2", "tinyseeds", runs=tmp_path / "runs", ship=True, **common)["table2"]
    rows = first["ours"]
    assert {"F3D", "ours", "F3D (seed 0)", "F3D (seed 1)", "ours (seed 0)", "ours (seed 1)"} <= set(rows)
    assert rows["F3D"]["epe"] == pytest.approx(
        (rows["F3D (seed 0)"]["epe"] + rows["F3D (seed 1)"]["epe"]) / 2
    )
    assert rows["F3D (seed 0)"]["epe"] != rows["F3D (seed 1)"]["epe"]  # the seed is really different
    # the mean row counts the pairs of one evaluation, as the seed rows do
    assert rows["F3D"]["num_samples"] == rows["F3D (seed 0)"]["num_samples"] == 8
    assert isinstance(rows["F3D"]["num_samples"], int)
    assert any(n.startswith("verdict: mean EPE F3D - ours") for n in first["notes"])
    # Every seed is shipped: weights only, with its configuration, logs and card.
    folder = shipped / "synthshapes40"
    names = sorted(p.name for p in folder.iterdir())
    runs = ("f3d", "meta_v16", "f3d_seed1", "meta_v16_seed1")
    assert names == sorted(
        f"{r}{ext}" for r in runs for ext in (".pt", ".yaml", ".train.csv", ".val.csv", ".md")
    )
    state = load_checkpoint(folder / "f3d.pt")
    assert "optimizer" not in state and state["step"] == 6 and state["extra"]["train_seconds"] > 0
    # where it came from travels with the weights, and the card says it
    assert state["provenance"]["started"]["pairing"] == "one_to_one"
    assert "started at commit" in (folder / "f3d.md").read_text()
    # the table's results record the run of the command that wrote them
    record = first["provenance"]
    assert (
        record["table"] == "table2"
        and record["reproduction"] == "tinyseeds"
        and record["pairing"] == "one_to_one"
    )
    assert len(record["shape_config_digest"]) == 12
    # A fresh runs folder gives the table back from the shipped runs by evaluation alone ...
    again = reproduce("table2", "tinyseeds", runs=tmp_path / "runs2", **common)["table2"]
    assert all(again["runs"][f"synthshapes40/{r}"]["reused"] == "shipped" for r in runs)
    assert again["ours"]["ours"]["epe"] == pytest.approx(rows["ours"]["epe"], abs=1e-6)
    again = again["runs"]
    # ... and so does Table 3, every seed under every noise, with the mean and the range
    noisy = reproduce("table3", "tinyseeds", runs=tmp_path / "runs2", **common)["table3"]
    assert {f"ours + G.D. (seed {s})" for s in (0, 1)} <= set(noisy["ours"])
    mean = (noisy["ours"]["F3D + P.O. (seed 0)"]["epe"] + noisy["ours"]["F3D + P.O. (seed 1)"]["epe"]) / 2
    assert noisy["ours"]["F3D + P.O."]["epe"] == pytest.approx(mean)
    assert any(n.startswith("P.O.: EPE per seed F3D") and "range" in n for n in noisy["notes"])
    # ... and with retrain, the shipped ones too.
    third = reproduce("table2", "tinyseeds", runs=tmp_path / "runs3", retrain=True, **common)["table2"][
        "runs"
    ]
    assert not any(info.get("reused") for info in third.values())


@pytest.mark.slow
def test_a_resumed_run_reports_the_seconds_of_all_its_processes(tmp_path):
    # reproduce's tables print each run's training seconds; for a run resumed in this invocation
    # they are the whole run's (the logs' count), not only this process's part.
    from metareg.engine.checkpoint import save_checkpoint
    from metareg.engine.train import Trainer
    from metareg.reproduce.runner import Reproduction

    r = Reproduction("tiny", runs=tmp_path / "runs", data_root=tmp_path / "data", progress=False)
    config = r.config(meta=False)
    out = r.runs / r.p.shapes / "f3d"
    train, val, _ = r.data(r.p.shapes, config)
    Trainer(config, train, out, progress=False).fit(steps=config.train.steps - 2)  # an interrupted run
    state = load_checkpoint(out / "checkpoint.pt")
    state["seconds"] = 1e6  # as if the earlier processes had taken that long
    save_checkpoint(out / "checkpoint.pt", state)
    r.model("f3d", r.p.shapes, config)
    info = r.trained[f"{r.p.shapes}/f3d"]
    assert info["steps"] == config.train.steps and not info.get("reused")
    assert 1e6 < info["train_seconds"] < 1e6 + 600


def test_results_name_files_in_the_repository_relative_to_its_root(tmp_path):
    from metareg.reproduce.runner import PRETRAINED, shown_path

    shipped = PRETRAINED / "long" / "synthshapes40" / "meta_v128.pt"
    assert shown_path(shipped) == "metareg/pretrained/long/synthshapes40/meta_v128.pt"
    outside = tmp_path / "runs" / "checkpoint.pt"
    assert shown_path(outside) == str(outside)  # outside the repository: as given


def test_the_compute_note_counts_in_the_singular_and_the_plural():
    # tables used to say "1 threads"
    from metareg.reproduce.runner import _count

    assert _count(1, "thread") == "1 thread" and _count(2, "thread") == "2 threads"
    assert _count(1, "process", "processes") == "1 process"
    assert _count(4, "process", "processes") == "4 processes"


def test_table4_trains_every_seed_of_f3d_and_ours_and_reads_their_spread(tmp_path, monkeypatch):
    """With a preset's seeds > 1, Table 4 trains F3D and ours with each seed (EM and LM seed 0
    only), its F3D and ours rows are the means over the seeds, one row per seed below them, and its
    notes give the spread and the verdict as Table 2's do."""
    import dataclasses

    from metareg.reproduce import REPRO_PRESETS
    from metareg.reproduce.runner import Reproduction

    monkeypatch.setitem(REPRO_PRESETS, "tinyseeds", dataclasses.replace(REPRO_PRESETS["tiny"], seeds=3))
    trained = []

    def models(self, specs):
        trained.extend((run, cfg.train.seed, cfg.meta.enabled) for run, _, cfg in specs)
        return [torch.nn.Identity() for _ in specs]

    def evaluate(self, predictor, dataset, config, **kw):  # EPE by model and seed: ours 0.1 lower
        epe = 1.0 + 0.01 * config.train.seed - (0.1 if config.meta.enabled else 0.0)
        return {"epe": epe, "num_samples": 3}

    monkeypatch.setattr(Reproduction, "models", models)
    monkeypatch.setattr(Reproduction, "evaluate", evaluate)
    paths = {"runs": tmp_path / "runs", "results": tmp_path / "res", "data_root": tmp_path / "data"}
    out = reproduce("table4", "tinyseeds", progress=False, **paths)["table4"]
    meta = next(run for run, _, enabled in trained if enabled)
    assert trained == [
        ("em", 0, False),
        ("lm", 0, False),
        ("f3d", 0, False),
        (meta, 0, True),
        ("f3d_seed1", 1, False),
        (f"{meta}_seed1", 1, True),
        ("f3d_seed2", 2, False),
        (f"{meta}_seed2", 2, True),
    ]
    rows = out["ours"]
    assert rows["F3D"]["epe"] == pytest.approx(1.01) and rows["ours"]["epe"] == pytest.approx(0.91)
    assert [rows[f"ours (seed {s})"]["epe"] for s in range(3)] == pytest.approx([0.9, 0.91, 0.92])
    assert rows["F3D"]["num_samples"] == 3
    assert any(n.startswith("rows F3D and ours: the mean over seeds 0-2") for n in out["notes"])
    verdict = next(n for n in out["notes"] if n.startswith("verdict:"))
    assert "ours beats F3D by more than the seed-to-seed spread" in verdict


def test_table5_reports_both_kittilike_constructions(tmp_path, monkeypatch):
    """Table 5 evaluates every method on the main KITTI-like set (frame 2 = frame 1's points moved,
    the paper's data), beside the paper's rows, and again on the two-sweep scans in rows of their
    own; the paper's numbers sit beside the main set's rows only."""
    from metareg.core.meta import MetaRegistration
    from metareg.reproduce import tables
    from metareg.reproduce.runner import Reproduction

    def scene_models(r):
        cfg = r.config(meta=False, task="scenes")
        return r.p.scenes, {name: (cfg, MetaRegistration(cfg)) for name in ("F3D", "ours")}

    seen = []

    def evaluate(self, predictor, dataset, config, num_points=None, batch=None, **kw):
        seen.append((dataset, num_points, batch))
        return {"epe": 0.5, "num_samples": 2}

    monkeypatch.setattr(tables, "_scene_models", scene_models)
    monkeypatch.setattr(Reproduction, "evaluate", evaluate)
    paths = {"runs": tmp_path / "runs", "results": tmp_path / "res", "data_root": tmp_path / "data"}
    out = reproduce("table5", "tiny", progress=False, **paths)
    rows = list(out["table5"]["ours"])
    sweeps = ", two lidar sweeps (beyond the paper)"
    assert rows == [
        "zero flow (beyond the paper)",
        "ICP",
        "F3D",
        "ours",
        "zero flow, two lidar sweeps (beyond the paper)",
        *(name + sweeps for name in ("ICP", "F3D", "ours")),
    ]
    assert seen == [("kittilike", 512, 1)] * 4 + [("kittilike_sweeps", 512, 1)] * 4
    md = (tmp_path / "res" / "tiny" / "table5.md").read_text()
    assert "| F3D (paper) |" in md and f"F3D{sweeps} (paper)" not in md


def test_a_table_names_the_commit_and_tree_its_invocation_started_from(tmp_path, monkeypatch):
    # --ship writes the models into the tree before the table is written: the table's provenance
    # is still the state the command started from, not the tree it left.
    import time

    from metareg.engine import provenance as prov
    from metareg.reproduce import Reproduction

    states = iter([("abc1234", True)])
    monkeypatch.setattr(prov, "git_state", lambda *a, **k: next(states, ("abc1234", False)))
    r = Reproduction("tiny", data_root=tmp_path / "data", runs=tmp_path / "runs", results=tmp_path / "res")
    record = r.write("table2", {}, [], time.perf_counter())["provenance"]
    assert (record["commit"], record["tree_clean"]) == ("abc1234", True)
    assert "commit abc1234," in (tmp_path / "res" / "tiny" / "table2.md").read_text()
