"""Provenance records and model cards: what a result file or a shipped model says about its origin."""

import dataclasses
import json
import re
import subprocess

import pytest

from metareg.core.config import config_from_dict, preset
from metareg.engine import provenance as prov


def _git(root, *args):
    subprocess.run(["git", "-C", str(root), *args], check=True, capture_output=True)


def test_git_state_names_the_commit_and_sees_a_modified_tracked_file(tmp_path):
    _git(tmp_path, "init", "-q")
    (tmp_path / "a.py").write_text("x = 1\n")
    _git(tmp_path, "add", "a.py")
    _git(tmp_path, "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-q", "-m", "one")
    head = subprocess.run(
        ["git", "-C", str(tmp_path), "rev-parse", "--short=7", "HEAD"], capture_output=True, text=True
    ).stdout.strip()
    (tmp_path / "untracked.csv").write_text("a run folder's log is not code\n")
    assert prov.git_state(tmp_path) == (head, True)
    (tmp_path / "a.py").write_text("x = 2\n")
    assert prov.git_state(tmp_path) == (head, False)
    assert prov.git_state(tmp_path / "missing") == (None, None)


def test_the_provenance_line_says_when_the_tree_was_not_clean():
    p = {"date": "2026-12-22", "cpu": "AMD EPYC", "cores": 2, "commit": "abc1234", "tree_clean": True}
    p |= {"torch": "2.13.0+cpu", "command": "python -m metareg reproduce table2 --preset long"}
    line = prov.provenance_line(p)
    assert line == (
        "Provenance: 2026-12-22, AMD EPYC (2 cores), commit abc1234, torch 2.13.0+cpu, "
        "`python -m metareg reproduce table2 --preset long`"
    )
    assert "commit abc1234 with uncommitted changes" in prov.provenance_line(p | {"tree_clean": False})
    assert "no git checkout" in prov.provenance_line(p | {"commit": None})


def test_the_command_names_no_folder_of_one_machine():
    main = str(prov.REPOSITORY / "metareg" / "__main__.py")
    inside = str(prov.REPOSITORY / "metareg" / "pretrained" / "long" / "synthshapes40" / "f3d.pt")
    argv = [main, "evaluate", "--checkpoint", inside, "--data-root", "/somewhere/else/data", "--limit", "4"]
    assert prov.shown_command(argv) == (
        "python -m metareg evaluate --checkpoint metareg/pretrained/long/synthshapes40/f3d.pt "
        "--data-root .../data --limit 4"
    )
    script = str(prov.REPOSITORY / "benchmarks" / "registration.py")
    assert prov.shown_command([script, "--pairs", "5"]) == "python benchmarks/registration.py --pairs 5"


def test_the_configuration_digest_tells_protocols_apart():
    c = preset("tiny")
    same = config_from_dict(c.to_dict())
    other = config_from_dict({**c.to_dict(), "train": {**c.to_dict()["train"], "pairing": "independent"}})
    assert prov.config_digest(c) == prov.config_digest(same) == prov.config_digest(c.to_dict())
    assert prov.config_digest(other) != prov.config_digest(c)
    record = prov.provenance(other, command="x", table="table2")
    assert record["pairing"] == "independent" and record["preset"] == "tiny" and record["table"] == "table2"
    assert record["config_digest"] == prov.config_digest(other)
    json.dumps(record)  # plain data
    # a field added later counts only away from its neutral value: recorded digests stay valid
    old = c.to_dict()
    for name in ("norm", "theta2_warmup"):
        del old["meta"][name]
    assert prov.config_digest(old) == prov.config_digest(c)
    grouped = dataclasses.replace(c, meta=dataclasses.replace(c.meta, norm="group"))
    assert prov.config_digest(grouped) != prov.config_digest(c)


def test_pairing_is_part_of_the_configuration():
    c = preset("tiny")
    assert c.train.pairing == "one_to_one"
    with pytest.raises(ValueError, match="train.pairing must be 'one_to_one' or 'independent'"):
        config_from_dict({**c.to_dict(), "train": {**c.to_dict()["train"], "pairing": "both"}}).validate()


def test_a_checkpoint_records_where_its_run_started_and_each_resume(tmp_path):
    from metareg.data import RigidPairs
    from metareg.engine.checkpoint import export_model, load_checkpoint
    from metareg.engine.train import Trainer
    from tests.test_train import _clouds, _config

    data = RigidPairs(_clouds(), train=True, seed=0)
    config = _config(steps=2)
    Trainer(config, data, tmp_path, ckpt_every=1, progress=False).fit()
    state = load_checkpoint(tmp_path / "checkpoint.pt")
    started = state["provenance"]["started"]
    assert re.fullmatch("[0-9a-f]{7}", started["commit"]), started  # this checkout's commit
    assert started["config_digest"] == prov.config_digest(config)
    assert [p["step"] for p in state["provenance"]["processes"]] == [0]
    Trainer(config, data, tmp_path, ckpt_every=1, progress=False, resume=True).fit(steps=4)
    state = load_checkpoint(tmp_path / "checkpoint.pt")
    assert state["provenance"]["started"] == started  # the run's start, not the resume's
    assert [p["step"] for p in state["provenance"]["processes"]] == [0, 2]
    shipped = export_model(tmp_path / "checkpoint.pt", tmp_path / "model.pt")
    assert load_checkpoint(shipped)["provenance"] == state["provenance"]


def test_a_model_card_is_written_from_the_files_beside_the_weights(tmp_path):
    from metareg.data import RigidPairs
    from metareg.engine.card import model_card, write_cards
    from metareg.engine.checkpoint import export_model
    from metareg.engine.train import Trainer
    from tests.test_train import _clouds, _config

    run = tmp_path / "run"
    Trainer(_config(steps=2), RigidPairs(_clouds(), train=True, seed=0), run, progress=False).fit()
    shipped = tmp_path / "synthshapes40"
    pt = export_model(run / "checkpoint.pt", shipped / "f3d.pt")
    (shipped / "f3d.val.csv").write_text("step,epe,num_samples\n2,1.2345,8\n")
    record = {
        "dataset": "synthshapes40",
        "noise": "po",
        "pairing": "one_to_one",
        "metrics": {"epe": 0.75, "num_samples": 8},
    }
    (shipped / "f3d.eval_unseen_po.json").write_text(json.dumps(record))
    card = model_card(pt)
    assert "pairing `one_to_one`" in card and "seed 0" in card and "2 steps" in card
    assert re.search("started at commit [0-9a-f]{7}", card)
    assert "EPE 1.2345 at step 2" in card
    assert "| `f3d.eval_unseen_po.json` | synthshapes40 | po | one_to_one | 8 | 0.7500 |" in card
    assert "--dataset synthshapes40 --data-root data --noise po --json f3d.eval_unseen_po.json" in card
    assert write_cards(tmp_path / "synthshapes40") == [shipped / "f3d.md"]


def test_every_shipped_model_has_an_up_to_date_card():
    from metareg.engine.card import model_card

    root = prov.REPOSITORY / "metareg" / "pretrained"
    for pt in sorted(root.rglob("*.pt")):
        card = pt.with_suffix(".md")
        assert card.is_file(), f"{pt.name} has no card: run python -m metareg.engine.card"
        # the commit line depends on the checkout's history; the rest is read from the files
        body = [line for line in model_card(pt).splitlines() if "committed to the repository" not in line]
        have = [line for line in card.read_text().splitlines() if "committed to the repository" not in line]
        assert have == body, f"{card} is stale: run python -m metareg.engine.card"
