"""closed_loop_test.py main() in-process on synthetic 20-s scenarios (random small network)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
import torch

import closed_loop_test
from dipp_til.config import ModelConfig
from dipp_til.data.womd import write_scenarios
from dipp_til.learning.checkpoint import build_state, save_checkpoint
from dipp_til.model import DIPPPredictor
from tests.unit.simulation.sim_scenes import road_scenario, synthetic


@pytest.fixture(autouse=True)
def _single_thread(single_thread):
    """Every test here runs with the shared `single_thread` fixture (tests/conftest.py)."""


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    root = tmp_path_factory.mktemp("cl")
    # a scenario too short to start (recorded, not fatal) between two synthetic ones
    write_scenarios(root / "scen.tfrecord", [synthetic(0), road_scenario(num_steps=15), synthetic(1)])
    torch.manual_seed(0)
    cfg = ModelConfig.small()
    pre = save_checkpoint(root / "pre.pth", build_state(DIPPPredictor(cfg), config={"model": cfg.to_dict()}))
    return root, pre


def _rows(out: Path) -> list[dict]:
    return list(csv.DictReader((out / "scenarios.csv").open()))


def test_network_policy_outputs_and_render(setup, tmp_path):
    root, pre = setup
    argv = ["--name", "nn", "--test_set", str(root / "scen.tfrecord"), "--checkpoint", str(pre)]
    rc = closed_loop_test.main([*argv, "--horizon", "3", "--render", "1", "--out", str(tmp_path)])
    assert rc == 0
    out = tmp_path / "nn"
    rows = _rows(out)
    assert [r["end_reason"] for r in rows][1] == "too_short" and len(rows) == 3
    assert all(r["end_reason"] != "too_short" and int(float(r["steps"])) >= 1 for r in (rows[0], rows[2]))
    summary = json.loads((out / "summary.json").read_text())["summary"]["pre"]
    assert summary["scenarios"] == 3 and summary["end_reasons"]["too_short"] == 1
    assert "| pre | 3 |" in (out / "summary.md").read_text()
    gifs = sorted((out / "animations").glob("*"))
    assert [p.suffix for p in gifs] == [".gif", ".png"]


def test_planner_with_human_weights(setup, tmp_path):
    root, pre = setup
    rc = closed_loop_test.main(
        [
            "--name",
            "cf",
            "--test_set",
            str(root / "scen.tfrecord"),
            "--checkpoint",
            str(pre),
            "--structure",
            "nn_cf",
            "--cost_weights",
            "human",
            "--planner_iterations",
            "2",
            "--horizon",
            "2",
            "--max_scenarios",
            "1",
            "--out",
            str(tmp_path),
        ]
    )
    rows = _rows(tmp_path / "cf")
    assert rc == 0 and len(rows) == 1 and rows[0]["end_reason"] in ("horizon", "off_route", "collision")


def test_bad_arguments_exit_2(setup, tmp_path):
    root, pre = setup
    with pytest.raises(SystemExit) as exc:
        closed_loop_test.main(["--test_set", str(tmp_path / "none*"), "--checkpoint", str(pre)])
    assert exc.value.code == 2


def test_run_dir_and_user_pick_that_users_checkpoints(setup, tmp_path):
    root, _ = setup
    run = tmp_path / "run"
    run.mkdir()
    for name in ("user1_rep0.pth", "user1_rep1.pth", "user2_rep0.pth"):
        (run / name).write_bytes(b"")
    glob = str(root / "*.tfrecord")
    cfg = closed_loop_test.parse_config(["--test_set", glob, "--run_dir", str(run), "--user", "1"])
    assert [Path(c).name for c in cfg.checkpoints] == ["user1_rep0.pth", "user1_rep1.pth"]
    assert cfg.user == 1 and cfg.name == "Test1" and cfg.horizon == 150
    every = closed_loop_test.parse_config(["--test_set", glob, "--run_dir", str(run)])
    assert len(every.checkpoints) == 3


def test_disagreeing_cost_terms_exit_2_naming_both_lists(setup, tmp_path, capsys):
    from dipp_til.config import DEFAULT_COST_TERMS

    root, pre = setup
    argv = ["--name", "bad", "--test_set", str(root / "scen.tfrecord"), "--checkpoint", str(pre)]
    argv += ["--out", str(tmp_path)]
    with pytest.raises(SystemExit) as exc:
        closed_loop_test.main([*argv, "--cost_terms", "speed,safety"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "--cost_terms speed,safety disagrees" in err and ",".join(DEFAULT_COST_TERMS) in err
    assert not (tmp_path / "bad").exists()
    # the checkpoint's own list, given explicitly, is accepted
    cfg = closed_loop_test.parse_config([*argv, "--cost_terms", ",".join(DEFAULT_COST_TERMS)])
    closed_loop_test.check_checkpoints(cfg)
    assert cfg.cost_terms == DEFAULT_COST_TERMS
