"""Reproduction study helpers: early stopping, presets, the cells of a preset."""

from __future__ import annotations

import math
import time

import pytest

from dipp_til.experiments.presets import DEFAULT, FULL, QUICK, Preset
from dipp_til.experiments.report import study_cells
from dipp_til.experiments.reproduce import Stages, early_stop


def _h(*ades):
    return [{"epoch": float(i + 1), "val-planningADE": a} for i, a in enumerate(ades)]


def test_early_stop_patience():
    assert early_stop([], 3) == (0, False)
    assert early_stop(_h(3.0, 2.0, 2.5, 2.4), 3) == (2, False)
    assert early_stop(_h(3.0, 2.0, 2.5, 2.4, 2.1), 3) == (2, True)
    assert early_stop(_h(3.0, 2.0, 1.9), 1) == (3, False)
    assert early_stop(_h(math.nan, 2.0, math.nan), 1) == (2, True)  # NaN never best


def test_stages_skip_done_and_add_up_a_rerun(tmp_path):
    calls = []
    st = Stages(tmp_path)
    assert st.run("a", lambda: False, calls.append, 1) is None and calls == [1]
    first = st.times["a"]
    assert first["runs"] == 1 and first["wall"] >= 0
    Stages(tmp_path).run("a", lambda: True, calls.append, 2)  # done: skipped, times kept
    assert calls == [1] and Stages(tmp_path).times["a"] == first
    again = Stages(tmp_path)  # output removed: run again, its time added to the first run's
    again.run("a", lambda: False, lambda: time.sleep(0.05))
    assert again.times["a"]["runs"] == 2
    assert Stages(tmp_path).times["a"]["wall"] >= first["wall"] + 0.04


def test_a_stage_stopped_part_way_leaves_its_time_for_the_run_that_finishes_it(tmp_path):
    import json

    path = tmp_path / "timings.json"

    def boom():
        time.sleep(0.05)
        raise RuntimeError("stopped")

    with pytest.raises(RuntimeError):
        Stages(tmp_path, heartbeat_s=60).run("a", lambda: False, boom)  # an error: its time is written
    left = json.loads(path.read_text())["a"]
    assert set(left) == {"unfinished"} and left["unfinished"]["invocations"] == 1
    assert left["unfinished"]["wall"] >= 0.05

    seen = []

    def watch():  # what a killed process would leave: the heartbeat's entry, written while it runs
        deadline = time.perf_counter() + 10
        while time.perf_counter() < deadline and not seen:
            entry = json.loads(path.read_text()).get("b", {})
            if "unfinished" in entry:
                seen.append(entry["unfinished"])
            time.sleep(0.01)

    Stages(tmp_path, heartbeat_s=0.02).run("b", lambda: False, watch)
    assert seen and seen[0]["invocations"] == 1 and seen[0]["wall"] >= 0
    assert "unfinished" not in json.loads(path.read_text())["b"]

    st = Stages(tmp_path)  # the next invocation finishes "a" and adds the unfinished part
    st.run("a", lambda: False, lambda: time.sleep(0.06))
    a = Stages(tmp_path).times["a"]
    assert "unfinished" not in a and a["runs"] == 1 and a["interrupted"] == 1
    assert a["wall"] >= 0.15  # 0.1 s unfinished (rounded) + 0.06 s


def test_presets_cover_the_findings():
    cells = study_cells(DEFAULT)
    labels = {(c.experiment, c.structure, c.label) for c in cells}
    for row in ("None", "NN / IL", "NN / TIL"):
        assert ("table", "NN", row) in labels
    for row in ("None", "CF / Human", "NN&CF / IL (DIPP)", "NN&CF / TIL"):
        assert ("table", "NN&CF", row) in labels
    assert {c.x for c in cells if c.experiment == "ablation-loss"} == {1.0, 100.0}
    assert {c.x for c in cells if c.experiment == "ablation-proportion"} == {0.0, 0.5, 1.0}
    assert {c.label for c in cells if c.experiment == "steps"} == {"NN / IL", "(NN)/NN"}
    assert all(
        c.options.get("steps", DEFAULT.steps) == 100 for c in cells if c.experiment == "table" and c.trains
    )
    full = study_cells(FULL)
    assert len({c.group for c in full if c.experiment == "table"}) == 15
    assert max(c.x for c in full if c.experiment == "steps") == 1000
    assert {c.x for c in full if c.experiment == "ablation-loss"} == {1.0, 10.0, 100.0, 1000.0}
    assert {c.structure for c in full if c.experiment == "ablation-proportion"} == {"NN", "NN&CF"}
    assert QUICK.steps < DEFAULT.steps and (DEFAULT.steps, DEFAULT.batch_size, DEFAULT.repeats) == (
        100,
        64,
        2,
    )


def test_preset_validation():
    with pytest.raises(ValueError):
        Preset(model_config="huge")
    with pytest.raises(ValueError):
        Preset(test_fraction=1.0)
    with pytest.raises(ValueError):
        Preset(ablation_structures=("CF",))


def test_estimate_counts_one_run_per_group_of_cells_differing_in_steps():
    from dipp_til.experiments.estimate import cell_plan
    from dipp_til.experiments.presets import DEFAULT

    plan = cell_plan(DEFAULT)
    runs = [r for r in plan if r["model_steps"]]
    # 3 users × 2 repeats × (NN IL and TIL, whose 100-step runs also give the curves' 25 / 50 / 75-step
    # snapshots, + NN&CF IL, TIL, α = 1, P = 0, P = 1), all at 100 steps
    assert len(runs) == 21 and sum(r["model_steps"] for r in runs) == 6 * 7 * 100
    # evaluated: 3 untrained + 2 × 3 users × 2 repeats × 4 for the NN curves' 25..100 points and the rest
    assert sum(r["models_evaluated"] for r in plan) == 3 + 2 * 6 * 4 + 5 * 6


def test_estimate_without_a_study_is_an_error(tmp_path):
    from dipp_til.experiments.reproduce_cli import main

    assert main(["--out", str(tmp_path / "none"), "--estimate"]) == 2


def test_estimate_total_with_jobs_spreads_only_the_cells(tmp_path):
    import json

    from dipp_til.experiments.estimate import estimate, run_seconds

    stages = {s: {"wall": 100.0, "cpu": 180.0} for s in ("synthesise", "synthesise_valid", "process",
                                                        "process_valid", "pretrain", "users")}  # fmt: skip
    (tmp_path / "timings.json").write_text(json.dumps(stages))
    (tmp_path / "pretrain").mkdir()
    epochs = [{"wall": 3600.0, "cpu": 7200.0}] * 2
    (tmp_path / "pretrain" / "epoch_times.jsonl").write_text("\n".join(json.dumps(e) for e in epochs))
    est = estimate(DEFAULT, DEFAULT, tmp_path)["cpu"]  # no cell measured: the documented CPU costs
    runs = run_seconds(DEFAULT, {}, "cpu")
    assert est["pretrain"] == 4.0 and est["data"] == 0.2 and est["users"] == 0.05
    assert abs(est["cells"] - sum(runs) / 3600) < 0.01
    assert abs(est["cells_jobs"] - max(sum(runs) / DEFAULT.jobs, max(runs)) / 3600) < 0.01
    assert abs(est["total_jobs"] - (4.25 + est["cells_jobs"])) < 0.02 < est["total"] - est["total_jobs"]
