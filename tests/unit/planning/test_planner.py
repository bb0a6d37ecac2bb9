"""MotionPlanner: solving, gradients, swappable terms, strict names, checkpoint term lists."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest
import torch

import dipp_til.planning
from dipp_til.config import PlannerConfig
from dipp_til.planning import MotionPlanner, check_term_names, term_signature
from dipp_til.planning.costs import SpeedTerm, default_terms
from dipp_til.planning.kinematics import DT
from dipp_til.planning.objective import CONTROLS
from dipp_til.planning.scenes import random_scene

WEIGHTS = torch.tensor([[1.0, 1.0, 1.0, 1.0, 1.0, 10.0, 100.0, 10.0, 10.0]])


def _scene(batch: int = 3, seed: int = 0, dtype: torch.dtype = torch.float32):
    scene = {k: v.to(dtype) for k, v in random_scene(batch, seed).items()}
    return scene


def _args(scene):
    return scene["predictions"], scene["ref_line"], scene["current_state"]


def test_train_solve_lowers_objective_and_passes_gradients():
    scene = _scene()
    planner = MotionPlanner()
    init = scene["controls"].clone().requires_grad_(True)
    weights = WEIGHTS.clone().requires_grad_(True)
    out = planner(init, *_args(scene), weights)
    assert out.controls.shape == (3, 50, 2) and out.trajectory.shape == (3, 50, 4) and out.cost.shape == (3,)
    aux = {
        "predictions": scene["predictions"],
        "ref_line_info": scene["ref_line"],
        "current_state": scene["current_state"],
    }
    start_cost = planner.objective_cost(scene["controls"], aux, WEIGHTS)
    assert torch.all(out.cost < start_cost)
    (out.trajectory[..., :2].square().mean() + planner.plan_cost(out)).backward()
    for grad in (weights.grad, init.grad):
        assert torch.isfinite(grad).all() and grad.abs().sum() > 0


@pytest.mark.parametrize("mode", ["train", "test"])
def test_singular_system_raises_linalg_error(mode):
    """All-zero weights make the Gauss-Newton system singular. With autograd on, Theseus re-raises the
    solver's LinAlgError as a plain RuntimeError; the planner raises it as LinAlgError again (the one
    error a training step skips), with Theseus's message and the original as its cause."""
    scene = _scene()
    planner = MotionPlanner(mode=mode)
    init = scene["controls"].clone().requires_grad_(True)
    with pytest.raises(torch.linalg.LinAlgError, match="error while running the linear optimizer") as exc:
        planner(init, *_args(scene), torch.zeros_like(WEIGHTS))
    assert isinstance(exc.value.__cause__.__context__, torch.linalg.LinAlgError)


def test_only_a_wrapped_linalg_error_counts_as_a_solver_failure():
    from dipp_til.planning.planner import _wrapped_solver_failure

    def raised(inner: BaseException | None) -> RuntimeError:
        try:
            try:
                if inner is not None:
                    raise inner
            finally:
                raise RuntimeError("There was an error while running the linear optimizer.")
        except RuntimeError as exc:
            return exc

    assert _wrapped_solver_failure(raised(torch.linalg.LinAlgError("singular")))
    assert not _wrapped_solver_failure(raised(RuntimeError("mat1 and mat2 shapes cannot be multiplied")))
    assert not _wrapped_solver_failure(raised(None))
    assert not _wrapped_solver_failure(torch.linalg.LinAlgError("already the right type"))


def test_test_mode_returns_best_solution():
    scene = _scene(seed=2)
    planner = MotionPlanner(config=PlannerConfig(test_iterations=10), mode="test")
    with torch.no_grad():
        out = planner(scene["controls"], *_args(scene), WEIGHTS)
    torch.testing.assert_close(out.controls.reshape(3, 100), out.info.best_solution[CONTROLS])
    # Theseus reports 0.5·Σ(w r)² for the best error; our cost is Σ(w r)².
    torch.testing.assert_close(out.cost, 2 * out.info.best_err, rtol=1e-4, atol=1e-3)
    aux = {
        "predictions": scene["predictions"],
        "ref_line_info": scene["ref_line"],
        "current_state": scene["current_state"],
    }
    assert torch.all(out.cost <= planner.objective_cost(scene["controls"], aux, WEIGHTS))


def test_trajectory_is_the_rollout_of_the_controls():
    scene = _scene(batch=2)
    out = MotionPlanner()(scene["controls"], *_args(scene), WEIGHTS)
    v0 = scene["current_state"][:, 0, 3:5].norm(dim=-1)
    a = out.controls[..., 0].clamp(-5, 5)
    torch.testing.assert_close(out.trajectory[..., 3], (v0[:, None] + torch.cumsum(a * DT, -1)).clamp(min=0))


def test_swapping_terms_changes_weight_count():
    class SlowerSpeed(SpeedTerm):
        """A user-defined speed term: track 80 % of the limit (no analytic Jacobian → autodiff)."""

        def traj_residual(self, traj, aux):
            return traj[..., 3] - 0.8 * aux["ref_line_info"][..., 4].amax(dim=-1, keepdim=True)

    terms = default_terms()
    terms[0] = SlowerSpeed()
    terms = [t for t in terms if t.name != "red_light"]
    planner = MotionPlanner(terms)
    assert planner.num_terms == 8 and "red_light" not in planner.term_names
    assert planner.style_mask.tolist() == [True] * 7 + [False]
    scene = _scene(batch=2)
    weights = torch.cat([WEIGHTS[:, :7], WEIGHTS[:, 8:]], dim=1)
    out = planner(scene["controls"], *_args(scene), weights)
    assert torch.isfinite(out.cost).all()
    with pytest.raises(ValueError, match="weights must be"):
        planner(scene["controls"], *_args(scene), WEIGHTS)


def test_strict_input_names():
    scene = _scene(batch=2)
    planner = MotionPlanner()
    inputs = {
        CONTROLS: scene["controls"].reshape(2, 100),
        "predictions": scene["predictions"],
        "ref_line_info": scene["ref_line"],
        "current_state": scene["current_state"],
    }
    inputs.update({f"{n}_weight": WEIGHTS[:, k : k + 1] for k, n in enumerate(planner.term_names)})
    assert torch.isfinite(planner.solve(inputs).cost).all()
    with pytest.raises(ValueError, match="unknown \\['ref_line'\\]"):
        planner.solve({**inputs, "ref_line": scene["ref_line"]})
    missing = dict(inputs)
    del missing["safety_weight"]
    with pytest.raises(ValueError, match="missing \\['safety_weight'\\]"):
        planner.solve(missing)
    with pytest.raises(ValueError, match="current_state must be"):
        planner.solve({**inputs, "current_state": scene["current_state"][:, :5]})


@pytest.mark.parametrize("jacobians", ["fused", "analytic", "autodiff"])
@pytest.mark.parametrize("name", ["predictions", "ref_line", "current_state"])
def test_a_scene_tensor_of_batch_one_is_shared_by_every_control_sequence(name, jacobians):
    """A scene tensor of batch 1 next to B control sequences: the plans of that scene repeated B times,
    and its gradient the sum over them (float64)."""
    scene = _scene(batch=3, seed=2, dtype=torch.float64)
    scene[name] = scene[name][:1]
    planner = MotionPlanner(config=PlannerConfig(jacobians=jacobians))
    plans, grads = [], []
    for shared in (True, False):
        tensor = scene[name] if shared else scene[name].repeat(3, *[1] * (scene[name].dim() - 1))
        tensor = tensor.clone().requires_grad_(True)
        args = {**scene, name: tensor}
        out = planner(args["controls"], *_args(args), WEIGHTS.double())
        (out.trajectory[..., :2].square().mean() + planner.plan_cost(out)).backward()
        plans.append(out.controls)
        grads.append(tensor.grad.sum(dim=0, keepdim=True))
    torch.testing.assert_close(plans[0], plans[1], rtol=1e-9, atol=1e-9)
    assert grads[1].abs().sum() > 0
    torch.testing.assert_close(grads[0], grads[1], rtol=1e-9, atol=1e-9 * grads[1].abs().max().item())


def test_duplicate_terms_rejected():
    with pytest.raises(ValueError, match="unique names"):
        MotionPlanner([SpeedTerm(), SpeedTerm()])


def test_checkpoint_term_names():
    names = term_signature(default_terms())
    assert names == MotionPlanner().term_names
    check_term_names(names, list(names))
    with pytest.raises(ValueError, match="saved with cost terms .*'safety'.* but the planner has"):
        check_term_names(names, names[:-1])


def test_plan_cost_normalisation():
    planner = MotionPlanner()
    assert planner.objective_dim == 383
    scene = _scene(batch=2)
    out = planner(scene["controls"], *_args(scene), WEIGHTS)
    torch.testing.assert_close(planner.plan_cost(out), out.cost.mean() / 383)


def test_planning_imports_no_model_or_learning():
    root = Path(dipp_til.planning.__file__).parent
    for path in root.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom | ast.Import):
                mods = (
                    [node.module or ""] if isinstance(node, ast.ImportFrom) else [a.name for a in node.names]
                )
                assert not any(m.startswith(("dipp_til.model", "dipp_til.learning")) for m in mods), path


def _solve_args(batch: int = 2, seed: int = 3):
    scene = random_scene(batch, seed)
    weights = torch.tensor([[1.0, 1.0, 1.0, 1.0, 1.0, 10.0, 100.0, 10.0, 10.0]], dtype=torch.float64)
    return scene, weights


@pytest.mark.parametrize("jacobians", ["fused", "analytic", "autodiff"])
def test_no_grad_solve_runs_in_inference_mode_and_returns_ordinary_tensors(jacobians):
    """Under no_grad the solve runs in inference mode (not the all-AutoDiff reference): the same values
    as with autograd on (nothing requires grad), and ordinary tensors back (writable in place, usable
    with autograd)."""
    scene, w = _solve_args()
    args = (scene["controls"], scene["predictions"], scene["ref_line"], scene["current_state"], w)
    planner = MotionPlanner(config=PlannerConfig(jacobians=jacobians), mode="test")
    seen = []
    original = planner._run
    planner._run = lambda *a: seen.append(torch.is_inference_mode_enabled()) or original(*a)
    with torch.no_grad():
        out = planner(*args)
    plain = planner(*args)  # autograd on, no input requires grad: no inference mode
    assert seen == [jacobians != "autodiff", False]
    for a, b in ((out.controls, plain.controls), (out.trajectory, plain.trajectory), (out.cost, plain.cost)):
        assert not a.is_inference() and torch.equal(a, b)
    assert not out.info.best_solution[CONTROLS].is_inference() and not out.info.best_err.is_inference()
    out.controls.add_(1.0)  # in place: not an inference tensor
    (out.trajectory * torch.ones_like(out.trajectory, requires_grad=True)).sum().backward()


def test_a_first_solve_in_inference_mode_leaves_later_differentiated_solves_working():
    """The layer and the module-level constants (masks, coefficient maps) are ordinary tensors even when
    they are first built during a no-grad solve, so a differentiated solve after it can backpropagate."""
    from dipp_til.planning.caching import clear_constants

    clear_constants()
    scene, w = _solve_args()
    planner = MotionPlanner(config=PlannerConfig(jacobians="fused"), mode="train")
    with torch.no_grad():
        planner(scene["controls"], scene["predictions"], scene["ref_line"], scene["current_state"], w)
    init = scene["controls"].clone().requires_grad_(True)
    weights = w.clone().requires_grad_(True)
    out = planner(init, scene["predictions"], scene["ref_line"], scene["current_state"], weights)
    (out.trajectory.square().mean() + planner.plan_cost(out)).backward()
    assert torch.isfinite(init.grad).all() and torch.isfinite(weights.grad).all()
    assert init.grad.abs().sum() > 0


def test_a_solve_inside_the_callers_inference_mode():
    """A caller's own inference mode: the caches key inference tensors by identity; the same solution."""
    scene, w = _solve_args()
    args = (scene["controls"], scene["predictions"], scene["ref_line"], scene["current_state"], w)
    planner = MotionPlanner(config=PlannerConfig(jacobians="fused"), mode="test")
    with torch.no_grad():
        expected = planner(*args).controls
    with torch.inference_mode():
        got = planner(*args).controls
    assert torch.equal(got, expected)


@pytest.mark.parametrize("jacobians", ["fused", "analytic"])
def test_a_first_solve_inside_the_callers_inference_mode_leaves_differentiated_solves_working(jacobians):
    """The layer is built outside inference mode even when the planner's first call is inside the
    caller's own: a differentiated solve afterwards backpropagates."""
    scene, w = _solve_args()
    planner = MotionPlanner(config=PlannerConfig(jacobians=jacobians), mode="train")
    with torch.inference_mode():
        planner(scene["controls"], scene["predictions"], scene["ref_line"], scene["current_state"], w)
    init = scene["controls"].clone().requires_grad_(True)
    out = planner(init, scene["predictions"], scene["ref_line"], scene["current_state"], w)
    (out.trajectory.square().mean() + planner.plan_cost(out)).backward()
    assert torch.isfinite(init.grad).all() and init.grad.abs().sum() > 0


class _ResidualOnlySpeed(SpeedTerm):
    """A term without an analytic Jacobian: a Theseus autodiff cost on the analytic path."""

    name = "residual_only_speed"

    def traj_residual(self, traj, aux):
        return traj[..., 3] - 0.8 * aux["ref_line_info"][..., 4].amax(dim=-1, keepdim=True)


@pytest.mark.parametrize("autograd_mode", ["dense", "loop_batch", "vmap"])
def test_no_grad_solves_with_theseus_autodiff_costs_equal_the_grad_mode_solve(autograd_mode):
    """`torch.autograd.functional.jacobian` (Theseus' "dense" / "loop_batch" modes) gives zeros under
    inference mode, so such objectives solve outside it; "vmap" (torch.func) works inside it."""
    scene, w = _solve_args()
    terms = [*default_terms()[:-1], _ResidualOnlySpeed()]
    cfg = PlannerConfig(jacobians="analytic", autograd_mode=autograd_mode)
    planner = MotionPlanner(terms, config=cfg, mode="test")
    args = (scene["controls"], scene["predictions"], scene["ref_line"], scene["current_state"], w)
    seen = []
    original = planner._run
    planner._run = lambda *a: seen.append(torch.is_inference_mode_enabled()) or original(*a)
    with torch.no_grad():
        quiet = planner(*args)
    loud = planner(*args)
    assert seen == [autograd_mode == "vmap", False]
    torch.testing.assert_close(quiet.controls, loud.controls, rtol=0, atol=1e-12)


def test_a_failed_no_grad_solve_does_not_alias_the_initial_controls():
    """Zero weights: the linear solve fails, Theseus takes no step; the plan is still a copy."""
    scene, _ = _solve_args()
    init = scene["controls"].clone()
    planner = MotionPlanner(config=PlannerConfig(jacobians="fused"), mode="test")
    with torch.no_grad(), pytest.warns(RuntimeWarning):
        out = planner(
            init,
            scene["predictions"],
            scene["ref_line"],
            scene["current_state"],
            torch.zeros(1, 9, dtype=init.dtype),
        )
    assert out.controls.untyped_storage().data_ptr() != init.untyped_storage().data_ptr()
    out.controls.add_(1.0)
    assert torch.equal(init, scene["controls"])
