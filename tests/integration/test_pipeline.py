"""The whole chain in-process on a tiny synthetic set (dipp_til.demo with shrunken sizes)."""

from __future__ import annotations

import csv
import json

import pytest

from dipp_til import demo


@pytest.mark.slow
def test_demo_chain_writes_every_output(tmp_path):
    out = tmp_path / "demo"
    argv = [
        "--out",
        str(out),
        "--scenarios",
        "6",
        "--scenarios_per_file",
        "1",
        "--test_fraction",
        "0.5",
        "--pretrain_epochs",
        "1",
        "--pretrain_steps",
        "2",
        "--pretrain_batch",
        "4",
        "--num_users",
        "1",
        "--frames_per_user",
        "2",
        "--finetune_steps",
        "1",
        "--finetune_batch",
        "2",
        "--step_grid",
        "0",
        "1",
        "--test_frames",
        "4",
        "--planner_iterations",
        "1",
        "--render",
        "1",
        "--workers",
        "1",
        "--closed_loop_scenarios",
        "1",
        "--closed_loop_horizon",
        "2",
    ]
    assert demo.main(argv) == 0
    results = list(csv.DictReader((out / "results.csv").open()))
    assert [(r["structure"], r["label"]) for r in results] == [tuple(x) for x in demo.DEMO_ROW_LABELS]
    for r in results:
        assert 0.0 <= float(r["collision"]) <= 100.0 and float(r["style_error_out"]) >= 0.0
        assert r["paper_collision"]  # the paper's numbers sit next to ours
    md = (out / "results.md").read_text()
    assert md.count("| ours |") == len(results) == md.count("| paper |")
    dipp = list(csv.DictReader((out / "dipp_results.csv").open()))  # same evaluations, DIPP's metrics
    assert [r["label"] for r in dipp] == [f"{s}: {label}" for s, label in demo.DEMO_ROW_LABELS]
    for ours, theirs in zip(results, dipp):
        # one per-frame collision test; DIPP averages frames, PP-TIL its (batch, class) groups
        assert 0.0 <= float(theirs["collision"]) <= 100.0 and float(ours["collision"]) >= 0.0
        assert float(theirs["acc"]) >= 0.0 and float(theirs["human_acc"]) > 0.0
    assert "| Collision % | Red light % |" in (out / "dipp_results.md").read_text()
    styles = list(csv.DictReader((out / "style_expectations.csv").open()))
    assert styles and all(len(row) == 9 for row in styles)
    steps = list(csv.DictReader((out / "steps.csv").open()))
    assert sorted({s["curve"] for s in steps}) == sorted(demo.DEMO_STEP_CURVES)
    assert {s["steps"] for s in steps} == {"0", "1"}
    for png in [out / "steps.png", *sorted((out / "scenes").glob("*.png"))]:
        assert png.read_bytes()[:4] == b"\x89PNG"
    assert len(list((out / "scenes").glob("*.png"))) == 1
    closed = (out / "closed_loop.md").read_text()  # pretrained and user 1's NN&CF / TIL model
    assert closed.count("\n| ") == 2 and "user1" in closed
    assert (out / "closed_loop.gif").read_bytes()[:3] == b"GIF"
    summary = json.loads((out / "demo_summary.json").read_text())
    assert set(summary["stage_seconds"]) >= {
        "synthesise",
        "process",
        "pretrain",
        "users",
        "finetune+evaluate",
    }
    for cell in (out / "experiments").rglob("eval"):
        json.loads((cell / "summary.json").read_text())
        assert list(csv.DictReader((cell / "frames.csv").open()))
    # a rerun reuses every stage's outputs and finished cells
    assert demo.main(argv) == 0
    cached = json.loads((out / "demo_summary.json").read_text())["cached_stages"]
    assert cached == ["synthesise", "process", "pretrain", "users"]
