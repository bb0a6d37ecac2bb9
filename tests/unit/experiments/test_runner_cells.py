"""Runner cell records: settings-hashed keys, torn last lines, settings checked before any cell."""

from __future__ import annotations

import json

import pytest

from dipp_til.experiments import grid, runner
from dipp_til.experiments.runner import ExperimentSettings, cell_key, check_cells, load_done, run_cells


@pytest.fixture
def inputs(tmp_path):
    (tmp_path / "pre.pth").write_bytes(b"weights")
    for d in ("train", "test", "users"):
        (tmp_path / d).mkdir()
    for c in ("straight", "turn"):
        for u in (1, 2):
            (tmp_path / "users" / f"{c}_user{u}.npz").write_bytes(b"")
    return ExperimentSettings(out=str(tmp_path / "out"), progress=False).tuned(
        dict(pretrained=str(tmp_path / "pre.pth"), train_set=str(tmp_path / "train"), num_users=2,
             users=str(tmp_path / "users")),
        dict(test_set=str(tmp_path / "test")),
    )  # fmt: skip


def _til(num_users=2, steps=100):
    return [c for c in grid.build_cells("table", num_users, steps, ("NN: NN / TIL",)) if c.user == 1][0]


def test_key_changes_with_every_result_setting(inputs):
    cell = _til()
    base = cell_key(cell, inputs)
    changes = [({"steps": 5}, {}), ({"batch_size": 8}, {}), ({"repeats": 2}, {}), ({"lr": 1e-4}, {})]
    changes += [({"seed": 1}, {}), ({"lr_step": 50}, {}), ({}, {"max_frames": 16}), ({}, {"batch_size": 8})]
    changes += [({}, {"planner_iterations": 3}), ({}, {"device": "cuda"})]
    for ft, ev in changes:
        s = inputs.tuned(ft, ev)
        c = _til(steps=s.finetune.steps)
        assert cell_key(c, s) != base, (ft, ev)
    same = inputs.replace(progress=True, out="elsewhere", expert_cache="x.json")  # no effect on results
    assert cell_key(cell, same) == base


def test_key_changes_with_pretrained_bytes(inputs, tmp_path):
    base = cell_key(_til(), inputs)
    runner._file_digest.cache_clear()
    (tmp_path / "pre.pth").write_bytes(b"other weights")
    assert cell_key(_til(), inputs) != base
    runner._file_digest.cache_clear()


def test_same_settings_share_a_key_across_grids(inputs):
    table = _til()
    ablation = next(
        c
        for c in grid.build_cells("ablation-loss", 2, 100)
        if c.structure == "NN" and c.x == 100.0 and c.user == 1
    )
    assert table.id != ablation.id and cell_key(table, inputs) == cell_key(ablation, inputs)


def _fake_run_cell(calls):
    def run(cell, s, key=None, share=None):
        calls.append(cell.id)
        settings = json.loads(json.dumps(runner.cell_settings(cell, s)))
        row = {"label": cell.label, "collision": 1.0}
        return {"key": key, "id": cell.id, "group": cell.group, "row": row, "settings": settings}

    return run


def test_rerun_with_other_steps_recomputes(inputs, monkeypatch, caplog):
    calls = []
    monkeypatch.setattr(runner, "run_cell", _fake_run_cell(calls))
    cells = grid.build_cells("table", 2, 100, ("NN: NN / TIL",))
    run_cells(cells, inputs)
    assert len(calls) == 2
    run_cells(cells, inputs)
    assert len(calls) == 2  # nothing new
    s = inputs.tuned({"steps": 7})
    with caplog.at_level("INFO"):
        run_cells(grid.build_cells("table", 2, 7, ("NN: NN / TIL",)), s)
    assert len(calls) == 4
    assert "finetune.steps: 100 → 7" in caplog.text


def test_torn_last_line_is_skipped_and_recomputed(inputs, monkeypatch):
    calls = []
    monkeypatch.setattr(runner, "run_cell", _fake_run_cell(calls))
    cells = grid.build_cells("table", 2, 100, ("NN: NN / TIL",))
    run_cells(cells, inputs)
    path = inputs.out + "/" + runner.CELLS_FILE
    lines = open(path).read().splitlines()
    with open(path, "w") as fh:  # the run was killed while writing the second record
        fh.write(lines[0] + "\n" + lines[1][: len(lines[1]) // 2])
    assert len(load_done(inputs.out)) == 1
    records = run_cells(cells, inputs)
    assert len(calls) == 3 and calls[-1] == cells[1].id
    assert len(load_done(inputs.out)) == 2 and set(records) == {c.id for c in cells}


def test_bad_settings_rejected_before_any_cell(inputs, monkeypatch):
    calls = []
    monkeypatch.setattr(runner, "run_cell", _fake_run_cell(calls))
    cells = grid.build_cells("ablation-loss", 2, 100)
    bad = [c for c in cells if c.x == 1.0][-1]
    cells = [
        *cells,
        grid.Cell(bad.experiment, bad.structure, bad.label, {**bad.options, "alpha": -1.0}, 1, -1.0),
    ]
    with pytest.raises(ValueError, match="alpha must be >= 0"):
        run_cells(cells, inputs)
    assert calls == []
    with pytest.raises(ValueError, match="user sets missing"):
        check_cells(cells[:1], inputs.tuned({"num_users": 3}))
    with pytest.raises(ValueError, match="cf_lr must be > 0"):
        inputs.tuned({"cf_lr": 0.0})
