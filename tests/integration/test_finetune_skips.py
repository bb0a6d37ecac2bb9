"""Fine-tuning's guarded step: solver failures and non-finite losses are skipped and counted toward
`max_bad_steps` whatever `--update` (also `none`); every other error propagates."""

from __future__ import annotations

import dataclasses

import pytest
import theseus as th
import torch

from dipp_til.config import FinetuneConfig
from dipp_til.learning import finetune
from dipp_til.learning.finetune import FineTuner, load_inputs
from dipp_til.learning.finetune_data import expert_classes
from dipp_til.learning.finetune_model import make_cost_weights
from dipp_til.learning.loop import TrainingDivergedError
from dipp_til.planning import MotionPlanner, make_plan_head
from tests.integration.test_finetune import ws  # noqa: F401 - the module's fixture (tiny experts, users, checkpoints)

# Every step skipped: the LR schedule advances with no optimiser step, which PyTorch warns about.
SCHEDULER_ONLY = "ignore:Detected call of `lr_scheduler.step\\(\\)` before `optimizer.step\\(\\)`:UserWarning"


def _tuner(ws, tmp_path, update: str, steps: int = 1, max_bad_steps: int = 10) -> FineTuner:  # noqa: F811
    cfg = FinetuneConfig(pretrained=str(ws["pre"]), train_set=str(ws["train"]), users=str(ws["users"]),
                         user="1", structure="nn_cf", update=update, batch_size=2, steps=steps,
                         max_bad_steps=max_bad_steps, out=str(tmp_path))  # fmt: skip
    inputs = load_inputs(cfg)
    files, classes = expert_classes(cfg.train_set)
    model = inputs.pretrained.build_model()
    head = make_plan_head(cfg.structure, cfg.planner, "train")
    return FineTuner(
        cfg, model, make_cost_weights(cfg, model, head), head, inputs.users[1], files, classes, 0
    )


def _weights(tuner: FineTuner) -> list[torch.Tensor]:
    return [p.detach().clone() for p in [*tuner.model.parameters(), *tuner.cf.parameters()]]


def test_singular_solve_inside_the_planner_is_skipped_and_counted(ws, tmp_path, monkeypatch):  # noqa: F811
    """A LinAlgError from Theseus's linear solver (re-raised by Theseus as RuntimeError, by the planner as
    LinAlgError again) skips that class step; the next one trains."""
    real, calls = th.LUDenseSolver.solve, []

    def singular_once(self, *args, **kwargs):
        calls.append(1)
        if len(calls) == 1:
            raise torch.linalg.LinAlgError("linalg.solve: The solver failed because the input is singular.")
        return real(self, *args, **kwargs)

    monkeypatch.setattr(th.LUDenseSolver, "solve", singular_once)
    tuner = _tuner(ws, tmp_path, "nn_cf")
    rows = tuner.run(progress=False)
    assert [r["ok"] for r in rows] == [0.0, 1.0] and "loss" not in rows[0]
    assert tuner.train.runner.state_dict() == {"skipped": 1, "consecutive_bad": 0, "steps": 1}


@pytest.mark.filterwarnings(SCHEDULER_ONLY)
@pytest.mark.parametrize("update", ["none", "nn_cf"])
def test_non_finite_loss_is_skipped_and_counted(ws, tmp_path, monkeypatch, update):  # noqa: F811
    real = finetune.irl_loss
    monkeypatch.setattr(finetune, "irl_loss", lambda *a, **k: real(*a, **k) * float("nan"))
    tuner = _tuner(ws, tmp_path, update)
    before = _weights(tuner)
    rows = tuner.run(progress=False)
    assert [r["ok"] for r in rows] == [0.0, 0.0] and all(r["loss"] != r["loss"] for r in rows)  # NaN
    assert tuner.train.runner.skipped == 2
    assert all(torch.equal(a, b) for a, b in zip(before, _weights(tuner)))


@pytest.mark.filterwarnings(SCHEDULER_ONLY)
@pytest.mark.parametrize("update", ["none", "nn"])
def test_repeated_skips_abort_whatever_is_trained(ws, tmp_path, monkeypatch, update):  # noqa: F811
    def failing_solve(self, *args, **kwargs):
        raise torch.linalg.LinAlgError("singular system")

    monkeypatch.setattr(MotionPlanner, "forward", failing_solve)
    tuner = _tuner(ws, tmp_path, update, steps=5, max_bad_steps=3)
    with pytest.raises(TrainingDivergedError, match="3 consecutive bad steps.*forward failed"):
        tuner.run(progress=False)


@pytest.mark.parametrize("update", ["none", "nn_cf"])
def test_a_dtype_bug_propagates_and_is_not_counted(ws, tmp_path, monkeypatch, update):  # noqa: F811
    real = finetune.mixed_batch

    def float64_batch(*args, **kwargs):
        batch = real(*args, **kwargs)
        return dataclasses.replace(batch, map_lanes=batch.map_lanes.double())

    monkeypatch.setattr(finetune, "mixed_batch", float64_batch)
    tuner = _tuner(ws, tmp_path, update)
    with pytest.raises(RuntimeError, match="dtype") as exc:
        tuner.run(progress=False)
    assert not isinstance(exc.value, (torch.linalg.LinAlgError, TrainingDivergedError))
    assert tuner.train.runner.skipped == 0
