"""Known-answer tests per cost term, each evaluated inside AutoDiffCostFunction in vmap mode."""

from __future__ import annotations

import pytest
import theseus as th
import torch

from dipp_til.planning.costs import (
    DEFAULT_TERM_NAMES,
    SafetyTerm,
    SpeedTerm,
    default_terms,
    get_term,
    register_term,
    safety_residual,
)
from dipp_til.planning.objective import build_objective
from dipp_til.planning.scenes import current_state, ref_line, static_predictions

B = 2
F64 = torch.float64


def _scene(speed: float = 5.0, neighbor_xy: torch.Tensor | None = None, ref: torch.Tensor | None = None):
    nxy = neighbor_xy if neighbor_xy is not None else torch.full((B, 10, 2), 0.0, dtype=F64)
    cs = current_state(B, speed, F64, nxy)
    if neighbor_xy is None:
        cs[:, 1:, 5:8] = 0.0  # no valid neighbours
    return {
        "control_variables": torch.zeros(B, 100, dtype=F64),
        "predictions": static_predictions(nxy),
        "ref_line_info": ref if ref is not None else ref_line(B),
        "current_state": cs,
    }


def _evaluate(name: str, inputs: dict[str, torch.Tensor]) -> torch.Tensor:
    """Residual of term `name` through AutoDiffCostFunction(autograd_mode="vmap"); checks its Jacobian."""
    built = build_objective([get_term(name)], jacobians="autodiff", dtype=F64)
    cost = built.objective.get_cost_function(name)
    assert isinstance(cost, th.AutoDiffCostFunction) and cost._autograd_mode == th.AutogradMode.VMAP
    built.objective.update({k: v for k, v in inputs.items() if k in built.input_names})
    (jac,), err = cost.jacobians()
    assert jac.shape == (B, cost.dim(), 100) and torch.isfinite(jac).all()
    return err


@pytest.mark.parametrize("name", ["acceleration", "jerk", "steering", "steering_change"])
def test_zero_controls_zero_comfort_residuals(name):
    err = _evaluate(name, _scene())
    assert err.shape == (B, get_term(name).error_dim)
    assert torch.count_nonzero(err) == 0


def test_comfort_residual_values():
    inputs = _scene()
    controls = torch.zeros(B, 50, 2, dtype=F64)
    controls[:, 10, 0], controls[:, 20, 1] = 2.0, 0.1
    inputs["control_variables"] = controls.reshape(B, 100)
    assert _evaluate("acceleration", inputs)[0, 10] == 2.0
    torch.testing.assert_close(_evaluate("jerk", inputs)[0, 9:11], torch.tensor([20.0, -20.0], dtype=F64))
    torch.testing.assert_close(
        _evaluate("steering_change", inputs)[0, 19:21], torch.tensor([1.0, -1.0], dtype=F64)
    )


def test_speed_at_limit_is_zero_and_below_is_negative():
    assert torch.allclose(_evaluate("speed", _scene(speed=10.0)), torch.zeros(B, 50, dtype=F64))
    torch.testing.assert_close(_evaluate("speed", _scene(speed=4.0)), torch.full((B, 50), -6.0, dtype=F64))


def test_on_reference_line_zero_lane_residuals():
    for name in ("lane_xy", "lane_theta"):
        torch.testing.assert_close(
            _evaluate(name, _scene()), torch.zeros(B, get_term(name).error_dim, dtype=F64), atol=1e-9, rtol=0
        )


def test_lateral_offset_lane_residual():
    inputs = _scene()
    inputs["current_state"][:, 0, 1] = 1.0  # 1 m left of the line, parallel to it
    err = _evaluate("lane_xy", inputs)
    torch.testing.assert_close(err[:, 25:], torch.ones(B, 25, dtype=F64))
    assert err[:, :25].abs().max() < 0.051  # x error bounded by half the 0.1 m row spacing


def test_red_light_zero_without_light_or_behind():
    assert torch.count_nonzero(_evaluate("red_light", _scene(speed=10.0))) == 0
    ref = ref_line(B)
    ref[:, 100:104, 4] = 0.0  # red light 10 m behind the ego
    assert torch.count_nonzero(_evaluate("red_light", _scene(speed=10.0, ref=ref))) == 0


def test_red_light_ahead_penalises_passing_the_stop_margin():
    ref = ref_line(B)
    ref[:, 300:304, 4] = 0.0  # stop row 10 m ahead of the ego (row 200)
    err = _evaluate("red_light", _scene(speed=10.0, ref=ref))
    s = torch.arange(1, 51, dtype=F64)  # 10 m/s → 1 m per step
    expected = torch.where(s > 7.0, s - 7.0, torch.zeros_like(s))
    torch.testing.assert_close(err, expected.expand(B, -1), atol=1e-9, rtol=0)


def _one_neighbor(x: float, y: float, valid: bool = True) -> dict[str, torch.Tensor]:
    nxy = torch.zeros(B, 10, 2, dtype=F64)
    nxy[:, :, 0] = 500.0  # the others far away
    nxy[:, 0] = torch.tensor([x, y], dtype=F64)
    inputs = _scene(speed=5.0, neighbor_xy=nxy)
    if not valid:
        inputs["current_state"][:, 1, 7] = 0.0
    return inputs


@pytest.mark.parametrize("xy", [(60.0, 0.0), (4.0, 3.5), (-6.0, 0.0)], ids=["far", "next_lane", "behind"])
def test_far_or_non_interacting_neighbor_zero_safety(xy):
    assert torch.count_nonzero(_evaluate("safety", _one_neighbor(*xy))) == 0


def test_invalid_neighbor_ignored():
    assert torch.count_nonzero(_evaluate("safety", _one_neighbor(6.0, 0.0, valid=False))) == 0


def test_neighbor_ahead_inside_gap_positive_safety():
    err = _evaluate("safety", _one_neighbor(6.0, 0.0))
    # step 0: ego at x = 0.5 m, gap d = 5.5 m, s_eps = (4.5 + 4.5)/2 + 5 = 9.5 m → r = 4.0 m
    torch.testing.assert_close(err[:, 0], torch.full((B,), 4.0, dtype=F64))
    torch.testing.assert_close(err[:, 3], torch.full((B,), 8.5, dtype=F64))  # t = 9: x = 5 m, d = 1 m
    assert torch.all(err[:, :4] > 0)
    assert torch.count_nonzero(err[:, 4:]) == 0  # by t = 14 the ego has passed the static neighbour


def test_safety_residual_shared_function_custom_steps():
    inputs = _one_neighbor(6.0, 0.0)
    traj = torch.zeros(B, 50, 2, dtype=F64)
    traj[..., 0] = torch.arange(50, dtype=F64) * 0.1
    r = safety_residual(
        traj, inputs["predictions"], inputs["current_state"], inputs["ref_line_info"], steps=(0, 2, 46)
    )
    torch.testing.assert_close(r, torch.tensor([[3.5, 3.7, 8.1]] * B, dtype=F64))


def test_default_terms_order_and_metadata():
    terms = default_terms()
    assert [t.name for t in terms] == list(DEFAULT_TERM_NAMES)
    assert [t.error_dim for t in terms] == [50, 50, 49, 50, 49, 50, 25, 50, 10]
    assert [t.group for t in terms] == ["style"] * 7 + ["constraint"] * 2
    assert all(t.has_analytic_jacobian for t in terms)
    assert set(SafetyTerm.aux_names) == {"predictions", "current_state", "ref_line_info"}


def test_registry_duplicates_and_misses():
    class OtherSpeed(SpeedTerm):
        name = "speed"

    with pytest.raises(ValueError, match="already registered"):
        register_term(OtherSpeed)
    register_term(SpeedTerm)  # re-registering the same class is a no-op
    with pytest.raises(KeyError, match="valid names.*acceleration"):
        get_term("sped")


def test_neighbor_abreast_is_not_ahead():
    """A neighbour abreast (its nearest ref-line row is the ego's: s equal) is not "ahead" (strict); one
    row further on it is."""
    inputs = _one_neighbor(6.0, 0.5)
    traj = torch.zeros(B, 50, 2, dtype=F64)
    traj[:, :2, 0] = torch.tensor([6.0, 5.9], dtype=F64)  # step 0 abreast, step 1 one row behind
    r = safety_residual(
        traj, inputs["predictions"], inputs["current_state"], inputs["ref_line_info"], steps=(0, 1)
    )
    # step 1: d = √(0.1² + 0.5²), s_eps = (4.5 + 4.5)/2 + 5 = 9.5 m
    expected = torch.tensor([0.0, 9.5 - (0.1**2 + 0.5**2) ** 0.5], dtype=F64)
    torch.testing.assert_close(r, expected.expand(B, -1))
