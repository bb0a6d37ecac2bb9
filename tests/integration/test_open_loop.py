"""open_loop_test.py main() in-process on tiny hand-built frames (pretrained and fine-tuned models)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
import torch

import open_loop_test
from dipp_til.config import FinetuneConfig, ModelConfig, PlannerConfig
from dipp_til.data.frame_factory import write_turning_frames
from dipp_til.data.users import build_users
from dipp_til.evaluation.models import load_eval_model
from dipp_til.learning.checkpoint import build_state, load_checkpoint, save_checkpoint
from dipp_til.model import DIPPPredictor


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    root = tmp_path_factory.mktemp("ol")
    write_turning_frames(root / "test", 8, seed=1)
    write_turning_frames(root / "train", 8, seed=2)
    build_users(str(root / "test"), str(root / "users"), num_users=3, frames_per_user=2, seed=3)
    torch.manual_seed(0)
    cfg = ModelConfig.small()
    pre = save_checkpoint(root / "pre.pth", build_state(DIPPPredictor(cfg), config={"model": cfg.to_dict()}))
    from dipp_til.learning.finetune import run_finetuning

    ft = FinetuneConfig(
        pretrained=str(pre),
        train_set=str(root / "train"),
        users=str(root / "users"),
        user="1",
        structure="nn_cf",
        update="nn_cf",
        method="til",
        steps=0,
        batch_size=2,
        out=str(root / "ft"),
        planner=FinetuneConfig().planner,
    )
    (path,) = run_finetuning(ft, progress=False)
    state = load_checkpoint(path)  # give each class distinct learned-looking weights
    state["cost_weights"] = state["cost_weights"] * torch.tensor([[2.0], [3.0]])
    save_checkpoint(path, state)
    return root, pre


def _outputs(out: Path) -> tuple[list[dict], dict]:
    rows = list(csv.DictReader((out / "frames.csv").open()))
    report = json.loads((out / "summary.json").read_text())
    assert (out / "results.md").read_text().count("| paper |") == 1
    assert len(list(csv.DictReader((out / "results.csv").open()))) == 1
    header = "| model | frames | Collision % | Red light % | Off route % |"
    assert header in (out / "dipp_results.md").read_text()
    (dipp,) = list(csv.DictReader((out / "dipp_results.csv").open()))
    flags = [float(r["collision"]) for r in rows if r["domain"] == "out"]  # one per-frame definition,
    assert float(dipp["collision"]) == pytest.approx(100 * sum(flags) / len(flags))  # DIPP: frame mean
    assert int(dipp["frames"]) == report["summary"]["out"]["frames"] and report["nonfinite_plans"] == 0
    return rows, report


def test_pretrained_network_plan_with_render(setup, tmp_path):
    root, pre = setup
    out = tmp_path / "nn"
    rc = open_loop_test.main(
        [
            "--checkpoint",
            str(pre),
            "--test_set",
            str(root / "test"),
            "--users",
            str(root / "users"),
            "--out",
            str(out),
            "--structure",
            "nn",
            "--render",
            "2",
        ]
    )
    assert rc == 0
    rows, report = _outputs(out)
    out_rows = [r for r in rows if r["domain"] == "out"]
    in_rows = [r for r in rows if r["domain"] == "in"]
    assert len(out_rows) == 8 and report["stationary_frames"] == 0  # every test frame moves
    assert len(in_rows) == 3 * 2 * 2  # 3 users × 2 classes × 2 frames
    assert {r["user"] for r in in_rows} == {"1", "2", "3"} and {r["user"] for r in out_rows} == {"0"}
    assert {r["class"] for r in out_rows} == {"straight", "turn"}
    s = report["summary"]
    # out of domain: PP-TIL's per-batch cells (8 frames: batch 0 of 64)
    assert set(s["out"]["style_cells"]) == {f"u{u}/{c}/b0" for u in (1, 2, 3) for c in ("straight", "turn")}
    assert {r["test_batch"] for r in out_rows} == {"0"} and {r["test_batch"] for r in in_rows} == {"-1"}
    assert 0.0 <= report["row"]["collision"] <= 100.0 and report["row"]["style_error_in"] > 0
    assert len(list((out / "scenes").glob("*.png"))) == 2
    assert all(float(r["acc"]) >= 0 and r["finite_plan"] == "1" for r in out_rows)
    assert report["dipp_row"]["human_acc"] == pytest.approx(sum(float(r["human_acc"]) for r in out_rows) / 8)


def test_finetuned_run_dir_with_planner(setup, tmp_path):
    root, _ = setup
    out = tmp_path / "cf"
    rc = open_loop_test.main(
        [
            "--run_dir",
            str(root / "ft"),
            "--test_set",
            str(root / "test"),
            "--users",
            str(root / "users"),
            "--out",
            str(out),
            "--max_frames",
            "4",
            "--batch_size",
            "4",
            "--planner_iterations",
            "2",
            "--label",
            "NN&CF / TIL",
            "--classify_by",
            "plan",
        ]
    )
    assert rc == 0
    rows, report = _outputs(out)
    assert report["models"] == ["user1_rep0-user1"]
    assert {r["user"] for r in rows} == {"1"}
    assert report["row"]["structure"] == "NN&CF" and report["row"]["label"] == "NN&CF / TIL"
    assert len([r for r in rows if r["domain"] == "out"]) + report["stationary_frames"] == 4


def test_finetuned_checkpoint_keeps_its_class_weights(setup):
    root, pre = setup
    planner = PlannerConfig(test_iterations=1)
    ckpt = root / "ft" / "user1_rep0.pth"
    model = load_eval_model(ckpt, planner_config=planner)
    saved = load_checkpoint(ckpt)["cost_weights"]
    assert model.structure == "nn_cf" and model.user == 1
    assert torch.allclose(model.class_weights, saved) and not torch.allclose(saved[0], saved[1])
    human = load_eval_model(ckpt, cost_weights="human", planner_config=planner).class_weights
    assert torch.allclose(human[0], human[1]) and human[0, 0].item() == pytest.approx(0.1)
    assert load_eval_model(pre, planner_config=planner).structure == "nn"
    with pytest.raises(ValueError, match="disagrees.*speed,acceleration"):
        load_eval_model(ckpt, planner_config=planner, cost_terms=("speed", "safety"))


def test_nan_weight_model_is_not_a_success(setup, tmp_path, monkeypatch, capsys):
    """Issue 14: NaN plans used to score 0.00 % collision / red light / off route with exit code 0."""
    from dipp_til.evaluation import open_loop

    def nan_model(*args, **kwargs):
        model = load_eval_model(*args, **kwargs)
        with torch.no_grad():
            for p in model.predictor.parameters():
                p.fill_(float("nan"))
        return model

    monkeypatch.setattr(open_loop, "load_eval_model", nan_model)
    root, pre = setup
    out = tmp_path / "nan"
    argv = ["--checkpoint", str(pre), "--test_set", str(root / "test"), "--out", str(out)]
    assert open_loop_test.main([*argv, "--structure", "nn"]) == 3
    assert "8 plan(s) are non-finite" in capsys.readouterr().err
    report = json.loads((out / "summary.json").read_text())
    assert report["nonfinite_plans"] == 8
    assert all(report["row"][k] is None for k in ("collision", "red_light", "off_route"))
    plan_keys = ("collision", "red_light_dipp", "off_route_dipp", "acc", "jerk", "lat_acc", "plan_error_1s")
    assert all(report["dipp_row"][k] is None for k in plan_keys)
    assert report["dipp_row"]["human_acc"] is not None  # the logged future is still scored
    assert "| 8 | – | – | – | – | – | – |" in (out / "dipp_results.md").read_text()
    assert "| ours | – | – | – | – | – | – | – | – | – |" in (out / "results.md").read_text()


def test_bad_arguments_exit_2_and_write_nothing(setup, tmp_path):
    root, pre = setup
    for argv in (
        ["--checkpoint", str(pre), "--test_set", str(tmp_path / "none")],
        ["--checkpoint", str(tmp_path / "missing.pth"), "--test_set", str(root / "test")],
        ["--run_dir", str(tmp_path), "--test_set", str(root / "test")],
        ["--checkpoint", str(pre), "--test_set", str(root / "test"), "--batch_size", "0"],
    ):
        with pytest.raises(SystemExit) as exc:
            open_loop_test.main([*argv, "--out", str(tmp_path / "o")])
        assert exc.value.code == 2
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("progress", [True, False])
def test_progress_false_turns_the_test_bar_off(setup, tmp_path, capsys, progress):
    from dipp_til.evaluation.open_loop import OpenLoopConfig, run_open_loop

    root, pre = setup
    cfg = OpenLoopConfig(
        checkpoints=(str(pre),), test_set=str(root / "test"), out=str(tmp_path / "bar"), structure="nn"
    )
    report = run_open_loop(cfg, progress=progress)
    assert report["summary"]["out"]["frames"] == 8  # evaluated either way
    assert ("test " in capsys.readouterr().err) == progress
