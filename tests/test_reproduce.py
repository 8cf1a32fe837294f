"""Reproduction bookkeeping: trainings side by side in processes give the models of a sequential run."""

import json

import torch

from metareg.engine.checkpoint import load_checkpoint
from metareg.reproduce import reproduce


def _params(runs):
    paths = sorted(runs.glob("tiny/synthshapes40/*/checkpoint.pt"))
    return {p.parent.name: load_checkpoint(p)["model"] for p in paths}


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
