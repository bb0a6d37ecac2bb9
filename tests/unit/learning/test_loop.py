"""The shared training step: solver-failure / NaN / inf guard, abort, clipping, counters; seeding."""

from __future__ import annotations

import random

import numpy as np
import pytest
import torch

from dipp_til.learning.loop import (
    RunningMeans,
    StepRunner,
    TrainingDivergedError,
    derive_seed,
    make_trainables,
    seed_everything,
)


def _problem(lr: float = 0.1, clip: float = 5.0, max_bad: int = 3, train: bool = True):
    torch.manual_seed(0)
    model = torch.nn.Linear(3, 1)
    x = torch.randn(32, 3)
    y = x @ torch.tensor([[1.0], [-2.0], [0.5]]) + 0.3
    opt = torch.optim.SGD(model.parameters(), lr=lr) if train else None
    return model, x, y, StepRunner(opt, model.parameters(), grad_clip=clip, max_bad_steps=max_bad)


def _mse(model, x, y, scale: float = 1.0):
    """A forward for the runner: (loss, output)."""
    return lambda: ((((model(x) - y) ** 2).mean()) * scale, "out")


def _singular():
    raise torch.linalg.LinAlgError("linalg.solve: The solver failed because the input matrix is singular.")


def _params(model: torch.nn.Module) -> torch.Tensor:
    return torch.cat([p.detach().flatten() for p in model.parameters()]).clone()


def test_finite_steps_reduce_the_loss():
    model, x, y, step = _problem()
    first = None
    for _ in range(50):
        result = step(_mse(model, x, y))
        assert result.ok and result.output == "out"
        first = result.loss if first is None else first
    assert result.loss < 0.1 * first
    assert step.steps == 50 and step.skipped == 0


def test_injected_nan_is_skipped_counted_and_leaves_weights_unchanged():
    model, x, y, step = _problem()
    step(_mse(model, x, y))
    before = _params(model)
    result = step(_mse(model, x, y, scale=float("nan")))
    assert not result.ok and "non-finite loss" in result.reason
    assert result.output == "out"  # the forward's output is still handed back (for logging)
    assert step.skipped == 1 and step.consecutive_bad == 1
    torch.testing.assert_close(_params(model), before)
    assert step(_mse(model, x, y)).ok
    assert step.consecutive_bad == 0 and step.skipped == 1  # a good step resets the streak only


def test_solver_failure_is_skipped_and_counted():
    model, x, y, step = _problem()
    before = _params(model)
    result = step(_singular)
    assert not result.ok and result.reason == "forward failed" and result.output is None
    assert step.skipped == 1 and step.consecutive_bad == 1 and step.steps == 0
    torch.testing.assert_close(_params(model), before)


@pytest.mark.parametrize("train", [True, False])
def test_other_errors_propagate_and_are_not_counted(train):
    model, x, y, step = _problem(train=train)

    def wrong_dtype():
        return model(x.double()).mean(), None  # RuntimeError: mat1 and mat2 must have the same dtype

    with pytest.raises(RuntimeError, match="dtype") as exc:
        step(wrong_dtype)
    assert not isinstance(exc.value, torch.linalg.LinAlgError)
    with pytest.raises(RuntimeError, match="shape"):
        step(lambda: (model(x[:, :2]).mean(), None))  # RuntimeError: shapes cannot be multiplied

    def bad_value():
        raise ValueError("bad value")

    with pytest.raises(ValueError, match="bad value"):
        step(bad_value)
    assert step.skipped == 0 and step.consecutive_bad == 0


def test_infinite_gradient_with_finite_loss_is_skipped():
    model, x, y, step = _problem()
    before = _params(model)

    def forward():
        return ((model(x) - y) ** 2).mean() + (model.weight * 0.0).abs().sqrt().sum(), None  # d√0 = inf

    result = step(forward)
    assert not result.ok and "gradient" in result.reason
    torch.testing.assert_close(_params(model), before)


def test_repeated_failures_abort_with_clear_error():
    model, x, y, step = _problem(max_bad=3)
    step(_mse(model, x, y, scale=float("nan")))
    step(_singular)  # a failed solve counts too
    with pytest.raises(TrainingDivergedError, match="3 consecutive bad steps"):
        step(_mse(model, x, y, scale=float("inf")))


def test_nothing_trained_still_counts_skips_and_aborts():
    """`--update none`: the forward runs without autograd, nothing changes, and skips still abort."""
    model, x, y, step = _problem(max_bad=2, train=False)
    before = _params(model)
    seen_grad = []

    def forward():
        seen_grad.append(torch.is_grad_enabled())
        return ((model(x) - y) ** 2).mean(), None

    result = step(forward)
    assert result.ok and np.isfinite(result.loss) and seen_grad == [False]
    assert not step(_singular).ok and step.skipped == 1
    assert step(forward).ok and step.consecutive_bad == 0  # a good step resets the streak
    step(_mse(model, x, y, scale=float("nan")))
    with pytest.raises(TrainingDivergedError, match="2 consecutive bad steps.*forward failed"):
        step(_singular)
    assert step.skipped == 3 and step.steps == 0
    torch.testing.assert_close(_params(model), before)


def test_non_consecutive_failures_do_not_abort():
    model, x, y, step = _problem(max_bad=2)
    for _ in range(5):
        step(_mse(model, x, y, scale=float("nan")))
        assert step(_mse(model, x, y)).ok
    assert step.skipped == 5


def test_gradient_norm_is_clipped():
    model, x, y, step = _problem(lr=1.0, clip=0.01)
    before = _params(model)
    result = step(_mse(model, x, y, scale=1000.0))
    assert result.grad_norm > 0.01  # reported before clipping
    assert float((_params(model) - before).norm()) == pytest.approx(0.01, rel=1e-4)  # SGD lr 1


def test_counters_round_trip():
    _, _, _, step = _problem()
    step.skipped, step.consecutive_bad, step.steps = 4, 1, 9
    _, _, _, other = _problem()
    other.load_state_dict(step.state_dict())
    assert other.state_dict() == {"skipped": 4, "consecutive_bad": 1, "steps": 9}


def test_make_trainables_groups_schedule_and_empty():
    a, b = torch.nn.Linear(2, 1), torch.nn.Linear(2, 1)
    groups = [{"params": list(a.parameters()), "lr": 0.5, "name": "nn"}, {"params": list(b.parameters())}]
    t = make_trainables(groups, 0.1, grad_clip=1.0, max_bad_steps=4, lr_step=2, lr_gamma=0.5)
    assert [g["lr"] for g in t.optimizer.param_groups] == [0.5, 0.1]  # a group's own lr wins
    assert t.runner.parameters == [*a.parameters(), *b.parameters()] and t.runner.max_bad_steps == 4
    for _ in range(2):
        t.optimizer.step()  # no gradients: a no-op, in the order the scheduler expects
        t.scheduler.step()
    assert [g["lr"] for g in t.optimizer.param_groups] == [0.25, 0.05]
    none = make_trainables([], 0.1, grad_clip=1.0, max_bad_steps=4, lr_step=2, lr_gamma=0.5)
    assert none.optimizer is None and none.scheduler is None and not none.runner.trains
    assert none.runner.max_bad_steps == 4


def test_derive_seed_is_deterministic_and_separates_parts():
    assert derive_seed(42, 3) == derive_seed(42, 3)
    seeds = {derive_seed(42, e, r) for e in range(5) for r in range(2)}
    assert len(seeds) == 10
    assert derive_seed(42, 1) != derive_seed(43, 1)


def test_seed_everything_reproduces_all_generators():
    seed_everything(7)
    a = (random.random(), np.random.rand(), torch.rand(1).item())
    seed_everything(7)
    assert (random.random(), np.random.rand(), torch.rand(1).item()) == a


def test_running_means_are_weighted():
    m = RunningMeans()
    m.add({"loss": 1.0}, weight=3)
    m.add({"loss": 3.0, "ade": 2.0}, weight=1)
    assert m.means() == {"loss": pytest.approx(1.5), "ade": pytest.approx(2.0)}
