"""Nested experiment settings: cells override the fine-tuning / evaluation templates, and the cells' keys
are those the flat settings of commit 89f0bf6 gave (so finished cells of earlier studies are reused)."""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest

from dipp_til import demo
from dipp_til.config import PlannerConfig
from dipp_til.evaluation.tables import DEMO_ROW_LABELS
from dipp_til.experiments import presets, report, reproduce
from dipp_til.experiments.grid import build_cells
from dipp_til.experiments.settings import ExperimentSettings, cell_key, eval_config, finetune_config

# 74 "cell-id key" lines (demo table + step curves, default reproduce preset), computed on 89f0bf6 with the
# flat ExperimentSettings from the same inputs (relative paths, pre.pth = b"fixed weights"). A change here
# means every finished cell of an earlier study is recomputed: change it only on purpose.
KEYS_89F0BF6 = (74, "c17cc94a03caa287941d64762ea8d7dad55abacf")
# The default preset as of 89f0bf6 (its step curves have since been shortened to the table's 100 steps).
PRESET_89F0BF6 = presets.DEFAULT.replace(step_grid=(0, 50, 100, 150, 200))


def _cells_and_keys() -> list[str]:
    a = demo.build_parser().parse_args([])
    s = demo.experiment_settings(a, "pre.pth", Path("frames"), Path("users"), Path("out") / "experiments")
    rows = tuple(f"{st}: {label}" for st, label in DEMO_ROW_LABELS)
    cells = [(c, s) for c in build_cells("table", a.num_users, a.finetune_steps, rows)]
    one = s.tuned({"num_users": 1})
    steps = build_cells("steps", 1, a.finetune_steps, (), tuple(a.step_grid), demo.DEMO_STEP_CURVES)
    cells += [(c, one) for c in steps]
    study = reproduce.settings(PRESET_89F0BF6, Path("study"), Path("pre.pth"), "cpu", False)
    cells += [(c, study) for c in report.study_cells(PRESET_89F0BF6)]
    return [f"{c.id} {cell_key(c, st)}" for c, st in cells]


def test_demo_and_default_preset_keys_are_unchanged(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    Path("pre.pth").write_bytes(b"fixed weights")
    lines = _cells_and_keys()
    assert lines[0] == "table/nn-none/u0 nn-none-equal/u0/57c0035d24"
    assert (len(lines), hashlib.sha1("\n".join(lines).encode()).hexdigest()) == KEYS_89F0BF6


def test_cells_override_the_templates():
    s = ExperimentSettings().tuned(
        {"lr_step": 7, "users": "U", "pretrained": "P"}, {"test_set": "T", "max_frames": 9}, jobs=2
    )
    til, none = [build_cells("table", 3, 5, (r,))[i] for r, i in (("NN: NN / TIL", 1), ("NN: None", 0))]
    ft = finetune_config(til, s, Path("run"))
    assert (ft.steps, ft.user, ft.method, ft.out, ft.lr_step, ft.repeats) == (5, "2", "til", "run", 7, 3)
    ev = eval_config(none, s, ("P",), "e")
    assert (ev.checkpoints, ev.users, ev.test_set, ev.max_frames, ev.planner_iterations) == (
        ("P",), "U", "T", 9, 50
    )  # fmt: skip
    assert ev.eval_users == (1, 2, 3) and ev.cost_weights == "equal" and ev.label == "None"
    assert s.quick().finetune.steps == 2 and s.quick().evaluation.max_frames == 16


def test_template_values_are_validated():
    with pytest.raises(ValueError, match="lr must be > 0"):
        ExperimentSettings().tuned({"lr": 0.0})
    with pytest.raises(ValueError, match="planner_iterations"):
        ExperimentSettings().tuned(evaluation={"planner_iterations": 0})
    with pytest.raises(ValueError, match="one user folder"):
        ExperimentSettings().tuned({"users": "a"}, {"users": "b"})


def test_a_compiled_planner_is_another_cell_and_the_default_keeps_the_key():
    """`PlannerConfig.compile` (added after 89f0bf6) changes a training cell's key only when it is on."""
    s = ExperimentSettings()
    (til,) = [c for c in build_cells("table", 1, 5, ("NN: NN / TIL",)) if c.trains]
    default = cell_key(til, s)
    assert cell_key(til, s.tuned({"planner": PlannerConfig(compile=False)})) == default
    assert cell_key(til, s.tuned({"planner": PlannerConfig(compile=True)})) != default
