"""Fast path: analytic Jacobians equal autograd; the fast planner equals the reference planner."""

from __future__ import annotations

import pytest
import torch
from torch.func import jacrev

from dipp_til.config import PlannerConfig
from dipp_til.planning import MotionPlanner
from dipp_til.planning.costs import LaneXYTerm, default_terms
from dipp_til.planning.jacobians import rollout_jacobian
from dipp_til.planning.kinematics import DT, bicycle_rollout
from dipp_til.planning.objective import CONTROLS, build_objective
from dipp_til.planning.scenes import random_scene

F64 = torch.float64
WEIGHTS = torch.tensor([[1.0, 1.0, 1.0, 1.0, 1.0, 10.0, 100.0, 10.0, 10.0]], dtype=F64)


def _rel(a: torch.Tensor, b: torch.Tensor) -> float:
    return ((a - b).norm() / b.norm().clamp_min(1e-12)).item()


def _inputs(scene: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    return {
        "control_variables": scene["controls"].reshape(-1, 100),
        "predictions": scene["predictions"],
        "ref_line_info": scene["ref_line"],
        "current_state": scene["current_state"],
    }


def _extended(controls: torch.Tensor, ego: torch.Tensor) -> torch.Tensor:
    traj = bicycle_rollout(controls, ego)
    return torch.cat([traj, torch.cumsum(traj[..., 3:4] * DT, dim=-2)], dim=-1)


@pytest.mark.parametrize("seed", [0, 1])
def test_rollout_jacobian_matches_autograd(seed):
    scene = random_scene(6, seed)
    controls = scene["controls"] * 3.0  # some clipped steering/acceleration
    controls[0, :, 0] -= 3.0  # hard braking: the speed reaches 0 and stays clamped there
    ego = scene["current_state"][:, 0]
    assert (controls[..., 1].abs() > 0.6).any() and (bicycle_rollout(controls, ego)[..., 3] == 0).any()
    auto = torch.stack([jacrev(_extended)(controls[b], ego[b]) for b in range(6)])  # (B, T, 5, T, 2)
    assert _rel(rollout_jacobian(controls, ego), auto) < 1e-5


@pytest.mark.parametrize("seed", [0, 3])
def test_each_term_jacobian_matches_autodiff(seed):
    scene = random_scene(5, seed)
    inputs = _inputs(scene)
    fast = build_objective(default_terms(), "analytic", dtype=F64)
    ref = build_objective(default_terms(), "autodiff", dtype=F64)
    assert all(fast.analytic) and not any(ref.analytic)
    for built in (fast, ref):
        built.objective.update(inputs)
    for term in default_terms():
        (j_fast,), e_fast = fast.objective.get_cost_function(term.name).jacobians()
        (j_ref,), e_ref = ref.objective.get_cost_function(term.name).jacobians()
        torch.testing.assert_close(e_fast, e_ref, rtol=1e-10, atol=1e-10)
        if j_ref.abs().sum() > 0:
            assert _rel(j_fast, j_ref) < 1e-5, term.name
        else:
            assert j_fast.abs().sum() == 0, term.name
    assert fast.linearization.computations == 1  # one rollout Jacobian shared by the five rollout terms


def test_rollout_and_search_shared_between_error_and_jacobians():
    scene = random_scene(3, 1)
    fast = build_objective(default_terms(), "analytic", dtype=F64)
    ref = build_objective(default_terms(), "autodiff", dtype=F64)
    for built in (fast, ref):
        built.objective.update(_inputs(scene))
    lin = fast.linearization
    errors = fast.objective.error()
    for cost in fast.objective.cost_functions.values():
        cost.jacobians()
    torch.testing.assert_close(errors, ref.objective.error(), rtol=1e-10, atol=1e-10)
    # one rollout for all errors and Jacobians; one search for lane_xy + lane_theta, one for safety
    assert (lin.rollouts, lin.computations, lin.searches) == (1, 1, 2)
    moved = {CONTROLS: _inputs(scene)[CONTROLS] + 0.01}
    fast.objective.update(moved)
    torch.testing.assert_close(fast.objective.error(), ref.objective.error(moved), rtol=1e-10, atol=1e-10)
    assert (lin.rollouts, lin.computations, lin.searches) == (2, 1, 4)


def _solve(jacobians: str, scene: dict[str, torch.Tensor], mode: str = "train"):
    planner = MotionPlanner(config=PlannerConfig(jacobians=jacobians), mode=mode)
    init = scene["controls"].clone().requires_grad_(True)
    weights = WEIGHTS.expand(init.shape[0], -1).clone().requires_grad_(True)
    preds = scene["predictions"].clone().requires_grad_(True)
    out = planner(init, preds, scene["ref_line"], scene["current_state"], weights)
    loss = out.trajectory[..., :2].square().mean() + out.cost.mean() * 1e-3
    loss.backward()
    return out, init.grad, weights.grad, preds.grad


@pytest.mark.parametrize("seed", [0, 1])
def test_fast_planner_matches_reference_train_mode(seed):
    scene = random_scene(4, seed)
    scene["controls"] = scene["controls"] * 0.5
    fast, g_init_f, g_w_f, g_p_f = _solve("analytic", scene)
    ref, g_init_r, g_w_r, g_p_r = _solve("autodiff", scene)
    torch.testing.assert_close(fast.controls, ref.controls, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(fast.cost, ref.cost, rtol=1e-5, atol=1e-5)
    for g_f, g_r in ((g_init_f, g_init_r), (g_w_f, g_w_r), (g_p_f, g_p_r)):
        assert torch.isfinite(g_f).all() and g_r.abs().sum() > 0
        torch.testing.assert_close(g_f, g_r, rtol=1e-5, atol=1e-5 * g_r.abs().max().item())


def test_fast_planner_matches_reference_test_mode():
    scene = random_scene(2, 5)
    with torch.no_grad():
        outs = [
            MotionPlanner(config=PlannerConfig(jacobians=j, test_iterations=4), mode="test")(
                scene["controls"], scene["predictions"], scene["ref_line"], scene["current_state"], WEIGHTS
            )
            for j in ("analytic", "autodiff")
        ]
    torch.testing.assert_close(outs[0].controls, outs[1].controls, rtol=1e-5, atol=1e-5)


def test_user_term_without_analytic_jacobian_falls_back_to_autodiff():
    class WideLane(LaneXYTerm):
        """Overrides the residual but inherits LaneXYTerm's Jacobian: must not use the stale one."""

        name = "wide_lane"

        def traj_residual(self, traj, aux):
            return 0.5 * super().traj_residual(traj, aux)

    terms = [*default_terms()[:5], WideLane()]
    built = build_objective(terms, "analytic", dtype=F64)
    assert built.analytic == (True, True, True, True, True, False)
    built.objective.update({k: v for k, v in _inputs(random_scene(2, 0)).items() if k in built.input_names})
    (jac,), _ = built.objective.get_cost_function("wide_lane").jacobians()
    assert torch.isfinite(jac).all() and jac.abs().sum() > 0
