"""`python -m dipp_til.experiments` in-process on tiny frames: tables, resumability, step curves."""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import pytest
import torch

from dipp_til.config import ModelConfig
from dipp_til.data.frame_factory import write_turning_frames
from dipp_til.data.users import build_users
from dipp_til.experiments import grid, reproduce, runner
from dipp_til.experiments.__main__ import main
from dipp_til.learning.checkpoint import build_state, save_checkpoint
from dipp_til.model import DIPPPredictor


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("exp")
    write_turning_frames(root / "test", 8, seed=1)
    write_turning_frames(root / "train", 8, seed=2)
    build_users(str(root / "test"), str(root / "users"), num_users=3, frames_per_user=2, seed=3)
    torch.manual_seed(0)
    cfg = ModelConfig.small()
    save_checkpoint(root / "pre.pth", build_state(DIPPPredictor(cfg), config={"model": cfg.to_dict()}))
    return root


def _argv(root: Path, experiment: str, *extra: str) -> list[str]:
    return [
        experiment,
        "--pretrained",
        str(root / "pre.pth"),
        "--train_set",
        str(root / "train"),
        "--test_set",
        str(root / "test"),
        "--users",
        str(root / "users"),
        "--out",
        str(root / "runs"),
        "--quick",
        "--num_users",
        "1",
        "--steps",
        "1",
        "--batch_size",
        "2",
        "--max_frames",
        "4",
        "--planner_iterations",
        "1",
        "--no-progress",
        *extra,
    ]


def test_table_rows_are_resumable(data, monkeypatch):
    rows = ["NN: None", "NN&CF: CF / Human"]
    assert main(_argv(data, "table", "--rows", *rows)) == 0
    out = data / "runs" / "table"
    records = [json.loads(line) for line in (out / "cells.jsonl").read_text().splitlines()]
    assert len(records) == 2  # untrained rows: one cell each (user 0, compared with every user)
    assert all(r["command"] == "" and r["checkpoints"] == [str(data / "pre.pth")] for r in records)
    table = (out / "table.md").read_text()
    assert table.count("| ours |") == 2 and table.count("| paper |") == 2
    got = list(csv.DictReader((out / "table.csv").open()))
    assert [r["label"] for r in got] == ["None", "CF / Human"]
    assert float(got[1]["paper_collision"]) == 1.94 and got[1]["structure"] == "NN&CF"

    def fail(*_a, **_k):
        raise AssertionError("a finished cell was run again")

    monkeypatch.setattr(runner, "run_cell", fail)
    assert main(_argv(data, "table", "--rows", *rows)) == 0
    assert len((out / "cells.jsonl").read_text().splitlines()) == 2


def test_step_curves_figure(data):
    assert main(_argv(data, "steps", "--step_grid", "0", "1", "--curves", "(NN)/NN")) == 0
    out = data / "runs" / "steps"
    assert (out / "steps.png").read_bytes()[:4] == b"\x89PNG"
    pts = list(csv.DictReader((out / "steps.csv").open()))
    assert [(p["curve"], p["steps"]) for p in pts] == [("(NN)/NN", "0"), ("(NN)/NN", "1")]
    assert all(float(p["style_error_out"]) >= 0 for p in pts)
    records = [json.loads(line) for line in (out / "cells.jsonl").read_text().splitlines()]
    trained = next(r for r in records if r["row"]["x"] == 1)
    assert trained["command"].startswith("python finetune_til.py") and "--method til" in trained["command"]
    assert "--steps 1" in trained["command"] and all(Path(p).is_file() for p in trained["checkpoints"])


def test_bad_rows_exit_2(data):
    with pytest.raises(SystemExit) as exc:
        main(_argv(data, "table", "--rows", "NN: nope"))
    assert exc.value.code == 2


def test_bad_settings_exit_2_before_any_cell(data):
    with pytest.raises(SystemExit) as exc:
        main(_argv(data, "table", "--rows", "NN: None", "--lr", "0", "--out", str(data / "bad")))
    assert exc.value.code == 2 and not (data / "bad").exists()
    with pytest.raises(SystemExit) as exc:  # there is no user 4
        main(_argv(data, "table", "--rows", "NN: None", "--num_users", "4", "--out", str(data / "bad")))
    assert exc.value.code == 2 and not (data / "bad").exists()


def test_reproduce_quick_writes_every_output(tmp_path, monkeypatch):
    """The whole study at --quick sizes: synth → process → pretrain → users → cells → intervals → findings."""
    out = tmp_path / "study"
    assert main(["reproduce", "--quick", "--out", str(out), "--no-progress"]) == 0
    for name in ("table", "ablation_alpha", "ablation_proportion", "steps"):
        rows = list(csv.DictReader((out / f"{name}.csv").open()))
        assert rows and all(float(r["style_error_out_low"]) <= float(r["style_error_out"]) for r in rows)
        assert all(float(r["style_error_out"]) <= float(r["style_error_out_high"]) for r in rows)
        assert int(rows[0]["units"]) >= 1
    table = list(csv.DictReader((out / "table.csv").open()))
    assert [(r["structure"], r["label"]) for r in table][:3] == [
        ("NN", "None"),
        ("NN", "NN / IL"),
        ("NN", "NN / TIL"),
    ]
    assert int(next(r for r in table if r["label"] == "NN / TIL")["units"]) == 2  # 1 user × 2 repeats
    assert "[" in (out / "table.md").read_text() and (out / "steps.png").read_bytes()[:4] == b"\x89PNG"
    lines = [x for x in (out / "findings.md").read_text().splitlines() if x.startswith("- **")]
    verdicts = ("holds", "does not hold", "inconclusive", "not run")
    assert len(lines) == 13 and all(any(f"**{v}**" in x for v in verdicts) for x in lines)
    results = json.loads((out / "results.json").read_text())
    assert {r["part"] for r in results} == {"table", "alpha", "proportion", "steps"}
    recovery = json.loads((out / "user_recovery.json").read_text())
    assert set(recovery) == {"straight", "turn"} and all(
        -1 <= r["ari"]["value"] <= 1 for r in recovery.values()
    )
    assert "adjusted Rand" in (out / "user_recovery.md").read_text()
    summary = json.loads((out / "summary.json").read_text())
    assert {"synthesise", "process", "pretrain", "users", "cells", "report"} <= set(summary["stage_seconds"])
    assert set(json.loads((out / "cell_times.json").read_text())) == {"nn", "nn_cf"}

    def fail(*_a, **_k):
        raise AssertionError("a finished cell was run again")

    monkeypatch.setattr(runner, "run_cell", fail)  # resumed: every stage and cell is done
    assert main(["reproduce", "--quick", "--out", str(out), "--no-progress"]) == 0
    assert main(["reproduce", "--quick", "--out", str(out), "--estimate"]) == 0

    # finished work carried through a bundle: exported, pretraining and cells removed, imported, nothing
    # run again, and the report computed from the imported records is the same, interval for interval
    before = {name: (out / name).read_text() for name in ("table.csv", "results.json", "findings.md")}
    bundle = tmp_path / "bundle"
    assert main(["reproduce", "--quick", "--out", str(out), "--export-cells", str(bundle)]) == 0
    exported = (bundle / "cells.jsonl").read_text().splitlines()
    assert exported and len(list((bundle / "frames").glob("*.npz"))) == len(exported)
    shutil.rmtree(out / "cells" / "cells")
    (out / "cells" / "cells.jsonl").unlink()
    shutil.rmtree(out / "pretrain")
    monkeypatch.setattr(reproduce, "pretrain_early_stopping", fail)
    argv = ["reproduce", "--quick", "--out", str(out), "--no-progress", "--import-cells", str(bundle)]
    assert main(argv) == 0
    assert {name: (out / name).read_text() for name in before} == before
    assert main([*argv[:-1], str(tmp_path / "none")]) == 2  # not a bundle
    study = json.loads((bundle / "study.json").read_text())
    study["users/user_expectations.json"] = "0" * 40  # a bundle of other users
    (bundle / "study.json").write_text(json.dumps(study))
    assert main(argv) == 2


def test_reproduce_rejects_bad_settings_before_running(tmp_path):
    for bad in (["--lr", "0"], ["--repeats", "0"], ["--model_config", "huge"], ["--scenarios", "0"]):
        with pytest.raises(SystemExit) as exc:
            main(["reproduce", "--quick", "--out", str(tmp_path / "r"), *bad])
        assert exc.value.code == 2 and not (tmp_path / "r").exists(), bad


def _settings(root: Path, out: str, **changes) -> runner.ExperimentSettings:
    s = runner.ExperimentSettings(out=str(root / out), progress=False).tuned(
        dict(pretrained=str(root / "pre.pth"), train_set=str(root / "train"), users=str(root / "users"),
             num_users=1), dict(test_set=str(root / "test")))  # fmt: skip
    return s.quick().tuned(dict(steps=2, batch_size=2), dict(max_frames=4, planner_iterations=1), **changes)


def _close(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return (a != a and b != b) or abs(a - b) <= 1e-5 * max(1.0, abs(b))
    return a == b


def _rows(records: dict[str, dict]) -> dict[str, str]:
    return {cid: json.dumps(r["row"], sort_keys=True) for cid, r in records.items()}  # NaN-safe equality


def test_cells_differing_in_steps_share_one_run_and_match_separate_runs(data):
    """A 2-step table cell and a 4-step curve cell: one fine-tuning run (4 steps, snapshot at 2), each
    cell recorded under its own key with the numbers of its own run; jobs = 2 gives the same records."""
    table = grid.build_cells("table", 1, 2, ("NN: NN / IL",))
    curve = grid.build_cells("steps", 1, 2, step_grid=(0, 2, 4), curves=("NN / IL",))
    four = [c for c in curve if c.x == 4.0]
    alone = {
        **runner.run_cells(table, _settings(data, "alone2")),
        **runner.run_cells(four, _settings(data, "alone4")),
    }
    s = _settings(data, "shared")
    shared = runner.run_cells(table + curve, s)
    assert _rows({c.id: shared[c.id] for c in table + four}) == _rows(alone)
    assert shared[curve[1].id]["key"] == shared[table[0].id]["key"]  # the 2-step curve point is the table's
    assert shared[table[0].id]["finetune_run"] == shared[four[0].id]["key"] == runner.cell_key(four[0], s)
    assert all("/step2/" in p and Path(p).is_file() for p in shared[table[0].id]["checkpoints"])
    assert len(list((data / "shared" / "cells").glob("*/finetune"))) == 1  # one fine-tuning run
    assert len((data / "shared" / runner.CELLS_FILE).read_text().splitlines()) == 3  # None, 2 and 4 steps
    parallel = runner.run_cells(table + curve, _settings(data, "jobs2", jobs=2))
    assert parallel.keys() == shared.keys()
    for cid, r in parallel.items():  # equal up to float32 rounding (worker processes: not bit-identical)
        a, b = r["row"], shared[cid]["row"]
        assert a.keys() == b.keys() and all(_close(a[k], b[k]) for k in a), cid
    assert {r["key"] for r in runner.load_done(data / "jobs2").values()} == {
        r["key"] for r in shared.values()
    }
