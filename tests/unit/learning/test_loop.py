"""The shared optimisation step: NaN/inf guard, abort, clipping, counters; seeding utilities."""

from __future__ import annotations

import random

import numpy as np
import pytest
import torch

from dipp_til.learning.loop import (
    OptimStep,
    RunningMeans,
    TrainingDivergedError,
    derive_seed,
    seed_everything,
)


def _problem(lr: float = 0.1, clip: float = 5.0, max_bad: int = 3):
    torch.manual_seed(0)
    model = torch.nn.Linear(3, 1)
    x = torch.randn(32, 3)
    y = x @ torch.tensor([[1.0], [-2.0], [0.5]]) + 0.3
    opt = torch.optim.SGD(model.parameters(), lr=lr)
    return model, x, y, OptimStep(opt, model.parameters(), grad_clip=clip, max_bad_steps=max_bad)


def _params(model: torch.nn.Module) -> torch.Tensor:
    return torch.cat([p.detach().flatten() for p in model.parameters()]).clone()


def test_finite_steps_reduce_the_loss():
    model, x, y, step = _problem()
    first = None
    for _ in range(50):
        result = step(((model(x) - y) ** 2).mean())
        assert result.ok
        first = result.loss if first is None else first
    assert result.loss < 0.1 * first
    assert step.steps == 50 and step.skipped == 0


def test_injected_nan_is_skipped_counted_and_leaves_weights_unchanged():
    model, x, y, step = _problem()
    step(((model(x) - y) ** 2).mean())
    before = _params(model)
    bad = ((model(x) - y) ** 2).mean() * torch.tensor(float("nan"))
    result = step(bad)
    assert not result.ok and "non-finite loss" in result.reason
    assert step.skipped == 1 and step.consecutive_bad == 1
    torch.testing.assert_close(_params(model), before)
    assert step(((model(x) - y) ** 2).mean()).ok
    assert step.consecutive_bad == 0 and step.skipped == 1  # a good step resets the streak only


def test_infinite_gradient_with_finite_loss_is_skipped():
    model, x, y, step = _problem()
    before = _params(model)
    loss = ((model(x) - y) ** 2).mean() + (model.weight * 0.0).abs().sqrt().sum()  # d sqrt(0) = inf
    assert torch.isfinite(loss)
    result = step(loss)
    assert not result.ok and "gradient" in result.reason
    torch.testing.assert_close(_params(model), before)


def test_repeated_failures_abort_with_clear_error():
    model, x, y, step = _problem(max_bad=3)
    nan = torch.tensor(float("nan"), requires_grad=True)
    step(nan)
    step(None)  # a failed forward (e.g. solver error) counts too
    with pytest.raises(TrainingDivergedError, match="3 consecutive bad steps"):
        step(nan)


def test_non_consecutive_failures_do_not_abort():
    model, x, y, step = _problem(max_bad=2)
    nan = torch.tensor(float("nan"), requires_grad=True)
    for _ in range(5):
        step(nan)
        assert step(((model(x) - y) ** 2).mean()).ok
    assert step.skipped == 5


def test_gradient_norm_is_clipped():
    model, x, y, step = _problem(lr=1.0, clip=0.01)
    before = _params(model)
    result = step(((model(x) - y) ** 2).mean() * 1000.0)
    assert result.grad_norm > 0.01  # reported before clipping
    assert float((_params(model) - before).norm()) == pytest.approx(0.01, rel=1e-4)  # SGD lr 1


def test_counters_round_trip():
    _, _, _, step = _problem()
    step.skipped, step.consecutive_bad, step.steps = 4, 1, 9
    _, _, _, other = _problem()
    other.load_state_dict(step.state_dict())
    assert other.state_dict() == {"skipped": 4, "consecutive_bad": 1, "steps": 9}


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
