"""Fused path: one cost function from the term list equals the per-term reference."""

from __future__ import annotations

import shutil

import pytest
import torch

from dipp_til.config import PlannerConfig
from dipp_til.planning import MotionPlanner
from dipp_til.planning.costs import SpeedTerm, default_terms
from dipp_til.planning.costs.safety import KEY_STEPS, SafetyTerm, _safety_parts, neighbor_rows_and_offsets
from dipp_til.planning.fast_costs import PreparedCache
from dipp_til.planning.fused import FusedTermsCost, build_fused_objective
from dipp_til.planning.fused_solver import (
    FusedCholeskySolver,
    FusedGaussNewton,
    FusedLUSolver,
    lapack_solve,
    lapack_upper_factor,
)
from dipp_til.planning.jacobians import rollout_jacobian
from dipp_til.planning.kinematics import RolloutStart, bicycle_rollout
from dipp_til.planning.names import CURRENT_STATE, PREDICTIONS, REF_LINE
from dipp_til.planning.nearest import BlockedSearch, DenseSearch, dense_is_faster
from dipp_til.planning.objective import CONTROLS, build_objective, weight_name
from dipp_til.planning.reference import lateral_offset, lateral_table, nearest_index, pairwise_sq_dist
from dipp_til.planning.rollout_rows import RolloutRows
from dipp_til.planning.scenes import random_scene
from dipp_til.warning_filters import theseus_import_quiet

with theseus_import_quiet():
    import theseus as th

F64 = torch.float64
WEIGHTS = torch.tensor([[1.0, 1.0, 1.0, 1.0, 1.0, 10.0, 100.0, 10.0, 10.0]], dtype=F64)


def _inputs(scene: dict[str, torch.Tensor], weights: torch.Tensor, terms) -> dict[str, torch.Tensor]:
    out = {
        CONTROLS: scene["controls"].reshape(-1, 100),
        "predictions": scene["predictions"],
        "ref_line_info": scene["ref_line"],
        "current_state": scene["current_state"],
    }
    out.update({weight_name(t): weights[:, k : k + 1] for k, t in enumerate(terms)})
    return out


class CautiousSpeed(SpeedTerm):
    """A user term with only a residual (no analytic Jacobian): the fused path differentiates it."""

    name = "cautious_speed"

    def traj_residual(self, traj, aux):
        return traj[..., 3] - 0.8 * aux["ref_line_info"][..., 4].amax(dim=-1, keepdim=True)


def test_rollout_rows_equal_the_rollout_jacobian():
    scene = random_scene(5, 2)
    controls = scene["controls"] * 3.0  # clipped steering / acceleration
    controls[0, :, 0] -= 3.0  # the speed reaches 0 and stays clamped
    ego = scene["current_state"][:, 0]
    steps = torch.arange(50).repeat_interleave(5)
    grads = torch.eye(5, dtype=F64).repeat(50, 1).expand(5, -1, -1)
    rows = RolloutRows(controls, ego).rows(steps, grads).view(5, 50, 5, 100)
    full = rollout_jacobian(controls, ego).flatten(-2)
    torch.testing.assert_close(rows, full, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("seed", [0, 3])
def test_fused_error_jacobian_and_normal_equations_equal_autodiff(seed):
    scene = random_scene(4, seed)
    terms = default_terms()
    weights = WEIGHTS * torch.rand(4, 9, dtype=F64, generator=torch.Generator().manual_seed(seed)) + 0.1
    fused = build_fused_objective(terms, dtype=F64)
    ref = build_objective(terms, "autodiff", dtype=F64)
    assert all(fused.analytic) and len(fused.objective.cost_functions) == 1
    assert fused.input_names == ref.input_names
    for built in (fused, ref):
        built.objective.update(_inputs(scene, weights, terms))
    torch.testing.assert_close(fused.objective.error(), ref.objective.error(), rtol=1e-10, atol=1e-10)
    (cost,) = fused.objective.cost_functions.values()
    (jac,), err = cost.weighted_jacobians_error()
    ref_jac = torch.cat(
        [c.weighted_jacobians_error()[0][0] for c in ref.objective.cost_functions.values()], 1
    )
    torch.testing.assert_close(jac, ref_jac, rtol=1e-9, atol=1e-9)
    ata, atb = cost.normal_equations()
    torch.testing.assert_close(ata, ref_jac.transpose(1, 2) @ ref_jac, rtol=1e-9, atol=1e-8)
    torch.testing.assert_close(atb, -(ref_jac.transpose(1, 2) @ err[..., None]), rtol=1e-9, atol=1e-8)


def _solve(config: PlannerConfig, scene, terms=None, weights=WEIGHTS, mode="train"):
    planner = MotionPlanner(terms, config=config, mode=mode)
    dtype = scene["controls"].dtype
    init = scene["controls"].clone().requires_grad_(True)
    w = weights.to(dtype).expand(init.shape[0], -1).clone().requires_grad_(True)
    preds = scene["predictions"].clone().requires_grad_(True)
    ref_line = scene["ref_line"].clone().requires_grad_(True)
    state = scene["current_state"].clone().requires_grad_(True)
    out = planner(init, preds, ref_line, state, w)
    (out.trajectory[..., :2].square().mean() + planner.plan_cost(out)).backward()
    return out, (init.grad, w.grad, preds.grad, ref_line.grad, state.grad)


def _assert_grads_close(grads, ref_grads, rtol):
    for g, r in zip(grads, ref_grads):
        assert torch.isfinite(g).all() and r.abs().sum() > 0
        torch.testing.assert_close(g, r, rtol=rtol, atol=rtol * r.abs().max().item())


@pytest.mark.parametrize("seed", [0, 1])
def test_fused_planner_equals_reference_float64(seed):
    scene = random_scene(4, seed)
    scene["controls"] = scene["controls"] * 0.5
    fused, g_fused = _solve(PlannerConfig(jacobians="fused"), scene)
    ref, g_ref = _solve(PlannerConfig(jacobians="autodiff"), scene)
    torch.testing.assert_close(fused.controls, ref.controls, rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(fused.cost, ref.cost, rtol=1e-9, atol=1e-9)
    _assert_grads_close(g_fused, g_ref, 1e-6)


def test_fused_planner_equals_reference_float32_train_and_test():
    scene = {k: v.float() for k, v in random_scene(4, 4).items()}
    scene["controls"] = scene["controls"] * 0.5
    fused, g_fused = _solve(PlannerConfig(jacobians="fused"), scene)
    ref, g_ref = _solve(PlannerConfig(jacobians="autodiff"), scene)
    torch.testing.assert_close(fused.controls, ref.controls, rtol=0, atol=1e-4)
    _assert_grads_close(g_fused, g_ref, 1e-3)
    with torch.no_grad():
        outs = [
            MotionPlanner(config=PlannerConfig(jacobians=j, test_iterations=5), mode="test")(
                scene["controls"],
                scene["predictions"],
                scene["ref_line"],
                scene["current_state"],
                WEIGHTS.float(),
            )
            for j in ("fused", "autodiff")
        ]
    torch.testing.assert_close(outs[0].controls, outs[1].controls, rtol=0, atol=1e-4)


def test_swapped_terms_in_the_fused_path():
    """Replace a term by a user term without an analytic Jacobian and drop another: still the reference."""
    terms = [CautiousSpeed() if t.name == "speed" else t for t in default_terms() if t.name != "lane_theta"]
    weights = torch.cat([WEIGHTS[:, :6], WEIGHTS[:, 7:]], dim=1)
    built = build_fused_objective(terms, dtype=F64)
    assert built.analytic == (False, *[True] * 7)
    scene = random_scene(3, 5)
    fused, g_fused = _solve(PlannerConfig(jacobians="fused"), scene, terms, weights)
    ref, g_ref = _solve(PlannerConfig(jacobians="autodiff"), scene, terms, weights)
    torch.testing.assert_close(fused.controls, ref.controls, rtol=1e-9, atol=1e-9)
    _assert_grads_close(g_fused, g_ref, 1e-6)


def test_one_evaluation_per_point():
    """Train mode, 2 iterations: the initial point and the two retracted points; linearisations reuse them."""
    planner = MotionPlanner(config=PlannerConfig(jacobians="fused"), mode="train")
    scene = random_scene(2, 0)
    init = scene["controls"].clone().requires_grad_(True)
    planner(init, scene["predictions"], scene["ref_line"], scene["current_state"], WEIGHTS)
    built, _layer = planner._built[(F64, torch.device("cpu"))]
    (cost,) = built.objective.cost_functions.values()
    assert isinstance(cost, FusedTermsCost) and cost.evaluations == 3
    assert cost._point is None  # caches dropped after the solve


def test_blocked_nearest_index_equals_the_dense_search():
    gen = torch.Generator().manual_seed(0)
    points = torch.randn(3, 700, 2, generator=gen) * 30  # 3 × 700 × 1200 > one block: several blocks
    ref = random_scene(3, 1)["ref_line"].float()
    torch.testing.assert_close(nearest_index(points, ref), pairwise_sq_dist(points, ref).argmin(dim=-1))


def test_blocked_search_equals_the_dense_search():
    ref = random_scene(4, 2)["ref_line"].float()
    gen = torch.Generator().manual_seed(1)
    near = ref[:, 5::40, :2] + 0.3 * torch.randn(4, 30, 2, generator=gen)  # pruned path
    far = torch.randn(4, 30, 2, generator=gen) * 40  # mostly the wider window
    on_rows = ref[:, 7::40, :2]  # exact hits, ties between duplicate rows resolve to the first
    search = BlockedSearch(ref)
    for points in (near, far, on_rows):
        torch.testing.assert_close(search.index(points), pairwise_sq_dist(points, ref).argmin(dim=-1))
    assert search.fallbacks < 4 * 30
    # Centres of circular arcs: every row about equally near, no window is enough (dense search).
    angle = torch.linspace(0.0, 3.0, 1200)
    arc = torch.zeros(2, 1200, 5)
    arc[..., 0], arc[..., 1] = 50.0 * angle.cos(), 50.0 * angle.sin()
    centres = 0.01 * torch.randn(2, 5, 2, generator=gen)
    search = BlockedSearch(arc)
    torch.testing.assert_close(search.index(centres), pairwise_sq_dist(centres, arc).argmin(dim=-1))
    assert search.fallbacks == 2 * 5
    # Non-finite points and ref-line rows: the dense search's rows too (NaN bounds are never safe).
    bad = near.clone()
    bad[0, 3], bad[1, 4, 0] = float("nan"), float("inf")
    holes = ref.clone()
    holes[2, 500, 0], holes[1, 20, 1] = float("nan"), float("nan")
    for line in (ref, holes):
        torch.testing.assert_close(BlockedSearch(line).index(bad), pairwise_sq_dist(bad, line).argmin(dim=-1))
    odd = ref[:, :1195]  # not a whole number of blocks: dense search
    torch.testing.assert_close(BlockedSearch(odd).index(near), pairwise_sq_dist(near, odd).argmin(dim=-1))


@pytest.mark.parametrize("dtype", [torch.float32, F64])
def test_rollout_rows_trajectory_is_the_rollout(dtype):
    """The fused path's shared rollout: the same operations as `bicycle_rollout`, bit for bit."""
    scene = random_scene(3, 4)
    controls = (scene["controls"] * 3.0).to(dtype)  # clipped steering / acceleration
    controls[0, :, 0] -= 3.0  # the speed reaches 0 and stays clamped
    ego = scene["current_state"][:, 0].to(dtype)
    assert torch.equal(RolloutRows(controls, ego).trajectory, bicycle_rollout(controls, ego))


def test_rollout_rows_from_a_rollout_start_is_the_rollout_with_its_gradients():
    """`RolloutRows` from a `RolloutStart` (made once per solve by the fused path): the trajectory bit for
    bit, and the gradients w.r.t. the controls and the ego state, as from the ego state row."""
    scene = random_scene(3, 6)
    controls = (scene["controls"] * 3.0).requires_grad_(True)
    ego = scene["current_state"][:, 0].clone().requires_grad_(True)
    trajs = [RolloutRows(controls, ego).trajectory, RolloutRows(controls, RolloutStart.of(ego)).trajectory]
    assert torch.equal(trajs[0], bicycle_rollout(controls, ego)) and torch.equal(trajs[1], trajs[0])
    grads = [torch.autograd.grad(t.square().sum(), (controls, ego)) for t in trajs]
    for a, b in zip(*grads):
        assert torch.equal(a, b)
    assert bool((grads[0][1][:, 3] != 0).all())  # through v0 = hypot(vx, vy)
    start = RolloutStart.of(torch.tensor([[1.0, 2.0, 0.3, 3.0, -4.0, 9.0]], dtype=F64))  # known answer
    assert [v.tolist() for v in start] == [[[1.0]], [[2.0]], [[0.3]], [[5.0]]]


def test_rollout_start_is_made_once_per_solve_and_carries_the_current_state_gradient(monkeypatch):
    """Train mode evaluates three points from one `RolloutStart`, in grad mode: the gradient w.r.t. the
    current state equals the all-AutoDiff reference's (float64)."""
    made = []
    of = RolloutStart.of.__func__
    monkeypatch.setattr(RolloutStart, "of", classmethod(lambda cls, state: made.append(1) or of(cls, state)))
    scene = random_scene(3, 7)
    scene["controls"] = scene["controls"] * 0.5
    grads = []
    for jacobians in ("fused", "autodiff"):
        planner = MotionPlanner(config=PlannerConfig(jacobians=jacobians), mode="train")
        state = scene["current_state"].clone().requires_grad_(True)
        init = scene["controls"].clone().requires_grad_(True)  # as from the network: every point in grad mode
        made.clear()
        out = planner(init, scene["predictions"], scene["ref_line"], state, WEIGHTS)
        if jacobians == "fused":
            assert len(made) == 1  # three points, one start (the plan's trajectory is the cached rollout)
        (out.trajectory[..., :2].square().mean() + planner.plan_cost(out)).backward()
        grads.append(state.grad)
    assert grads[1][:, 0, :5].abs().sum() > 0
    torch.testing.assert_close(grads[0], grads[1], rtol=1e-6, atol=1e-6 * grads[1].abs().max().item())


@pytest.mark.parametrize("kind", ["fused", "analytic"])
def test_caches_notice_requires_grad_switched_on_between_evaluations(kind):
    """The per-solve caches (rollout start, prepared constants, rollout) key tensors by identity, version
    and `requires_grad`: switching it on (the version unchanged) between two evaluations of one objective
    gives the gradients a fresh objective gives, not cached values without a graph."""
    terms = default_terms()

    def build():
        return (
            build_fused_objective(terms, dtype=F64)
            if kind == "fused"
            else build_objective(terms, kind, dtype=F64)
        )

    scene = random_scene(2, 4)
    scene["current_state"], scene["ref_line"] = scene["current_state"].clone(), scene["ref_line"].clone()
    reused = build()
    reused.objective.update(_inputs(scene, WEIGHTS, terms))
    reused.objective.error()  # caches filled from tensors that do not require grad
    for name in ("current_state", "ref_line"):
        scene[name].requires_grad_(True)
    scene["controls"] = scene["controls"] + 0.01  # a new point
    grads = []
    for built in (reused, build()):
        built.objective.update(_inputs(scene, WEIGHTS, terms))
        err = built.objective.error().square().sum()
        grads.append(torch.autograd.grad(err, (scene["current_state"], scene["ref_line"]), allow_unused=True))
    for a, b in zip(*grads):
        assert a is not None and b.abs().sum() > 0
        torch.testing.assert_close(a, b, rtol=1e-12, atol=0)
    assert bool((grads[0][0][:, 0, 5] != 0).all())  # the ego length (the safety term's prepared reach)


def test_lateral_offset_from_the_prepared_table_is_bit_for_bit():
    """`reference.lateral_offset` with the ref line's `lateral_table` (made once per solve) and without it:
    the same values; signed left positive (a known answer on a straight line)."""
    ref = random_scene(4, 8)["ref_line"]
    gen = torch.Generator().manual_seed(8)
    points = ref[:, 100:1100:40, :2] + torch.randn(4, 25, 2, generator=gen, dtype=F64) * 3
    rows = nearest_index(points, ref)
    plain = lateral_offset(points, ref, rows)
    assert torch.equal(lateral_offset(points, ref, rows, lateral_table(ref)), plain)
    at = torch.gather(ref, 1, rows[..., None].expand(-1, -1, 5))  # the formula, written out
    dx, dy, yaw = points[..., 0] - at[..., 0], points[..., 1] - at[..., 1], at[..., 2]
    formula = torch.sign(dy * torch.cos(yaw) - dx * torch.sin(yaw)) * torch.sqrt(dx * dx + dy * dy + 1e-12)
    assert torch.equal(plain, formula)
    assert bool((plain > 0).any() and (plain < 0).any())
    line = torch.zeros(1, 1200, 5, dtype=F64)
    line[..., 0] = torch.arange(1200, dtype=F64) * 0.1  # along +x, yaw 0
    left_right = torch.tensor([[[30.0, 2.0], [40.0, -1.5]]], dtype=F64)
    offsets = lateral_offset(left_right, line, nearest_index(left_right, line), lateral_table(line))
    torch.testing.assert_close(offsets, torch.tensor([[2.0, -1.5]], dtype=F64))


def test_rollout_rows_normal_equations_equal_the_rows():
    """JᵀJ and −Jᵀr from the suffix sums equal the weighted rows' products (unsorted, repeated steps)."""
    scene = random_scene(3, 5)
    gen = torch.Generator().manual_seed(5)
    controls = scene["controls"] * 2.0
    steps = torch.randint(0, 50, (70,), generator=gen)
    grads = torch.randn(3, 70, 5, generator=gen, dtype=F64)
    weights = torch.rand(1, 70, generator=gen, dtype=F64) * 10
    residual = torch.randn(3, 70, generator=gen, dtype=F64)
    rollout = RolloutRows(controls, scene["current_state"][:, 0])
    rows = rollout.rows(steps, grads) * weights[..., None]
    ata, atb = rollout.normal_equations(steps, grads, weights, residual)
    torch.testing.assert_close(ata, rows.transpose(1, 2) @ rows, rtol=1e-10, atol=1e-10)
    torch.testing.assert_close(
        atb, -(rows.transpose(1, 2) @ (weights * residual)[..., None]), rtol=1e-10, atol=1e-10
    )


def test_fused_cholesky_solver_in_train_mode_equals_reference_float64():
    """The fused Cholesky solver (transpose view, full matrix under autograd) differentiated in train mode."""
    scene = random_scene(4, 2)
    scene["controls"] = scene["controls"] * 0.5
    fused, g_fused = _solve(PlannerConfig(jacobians="fused", train_solver="cholesky"), scene)
    ref, g_ref = _solve(PlannerConfig(jacobians="autodiff", train_solver="cholesky"), scene)
    torch.testing.assert_close(fused.controls, ref.controls, rtol=1e-9, atol=1e-9)
    _assert_grads_close(g_fused, g_ref, 1e-6)


def test_cholesky_reads_only_the_lower_triangle():
    """The assumption behind `lower_only`: torch's Cholesky factorisation ignores the upper triangle."""
    gen = torch.Generator().manual_seed(0)
    a = torch.randn(3, 12, 12, generator=gen, dtype=F64)
    spd = a @ a.transpose(1, 2) + torch.eye(12, dtype=F64)
    garbage = spd.tril() + 100.0 * torch.randn(3, 12, 12, generator=gen, dtype=F64).triu(1)
    assert torch.equal(torch.linalg.cholesky(spd), torch.linalg.cholesky(garbage))


@pytest.mark.parametrize("dtype", [torch.float32, F64])
def test_lapack_upper_factor_equals_torch_reading_only_the_lower_triangle(dtype):
    """The test-mode factorisation (scipy's ?potrf per matrix) gives torch's factor, reads AᵀA's lower
    triangle only, and torch's `cholesky_solve` reads the factor's upper triangle only."""
    gen = torch.Generator().manual_seed(0)
    a = torch.randn(4, 30, 40, generator=gen, dtype=F64)
    spd = (a @ a.transpose(1, 2) + torch.eye(30, dtype=F64)).to(dtype)
    garbage = spd.tril() + 100.0 * torch.randn(4, 30, 30, generator=gen, dtype=F64).triu(1).to(dtype)
    upper = lapack_upper_factor(garbage)
    assert upper is not None and upper.dtype == dtype
    assert torch.equal(upper.triu(), lapack_upper_factor(spd).triu())  # type: ignore[union-attr]
    tol = {"rtol": 1e-5, "atol": 1e-5} if dtype == torch.float32 else {"rtol": 1e-12, "atol": 1e-12}
    torch.testing.assert_close(upper.triu(), torch.linalg.cholesky(spd.mT, upper=True), **tol)
    rhs = torch.randn(4, 30, 1, generator=gen, dtype=F64).to(dtype)
    solution = torch.cholesky_solve(rhs, upper, upper=True)
    assert torch.equal(solution, torch.cholesky_solve(rhs, upper.triu(), upper=True))
    torch.testing.assert_close(spd @ solution, rhs, **tol)


def test_lapack_upper_factor_leaves_the_rest_to_torch():
    """Where it does not apply it returns None: torch factorises, and raises as it does."""
    gen = torch.Generator().manual_seed(1)
    a = torch.randn(2, 6, 8, generator=gen, dtype=F64)
    spd = a @ a.transpose(1, 2) + torch.eye(6, dtype=F64)
    assert lapack_upper_factor(spd.clone().requires_grad_(True)) is None
    assert lapack_upper_factor(spd.to(torch.bfloat16)) is None
    indefinite = spd.clone()
    indefinite[1, 2, 2] = -1.0
    assert lapack_upper_factor(indefinite) is None
    nan = spd.clone()
    nan[0, 4, 1] = float("nan")
    assert lapack_upper_factor(nan) is None
    solver = FusedCholeskySolver.__new__(FusedCholeskySolver)  # `_solve_sytem` uses no solver state
    with pytest.raises(torch.linalg.LinAlgError):
        solver._solve_sytem(torch.ones(2, 6, 1, dtype=F64), indefinite)
    solution = solver._solve_sytem(torch.ones(2, 6, 1, dtype=F64), spd)
    torch.testing.assert_close(solution, torch.linalg.solve(spd, torch.ones(2, 6, 1, dtype=F64))[..., 0])


@pytest.mark.parametrize("symmetric", [True, False])
def test_lapack_solve_equals_torch_solve_with_its_gradients(symmetric):
    """The train-mode solve (scipy's ?getrf / ?getrs per matrix, own backward) against
    `torch.linalg.solve`: solutions and gradients w.r.t. matrix and right-hand side (float32 and float64,
    symmetric like AᵀA or general), and `gradcheck` in float64."""
    gen = torch.Generator().manual_seed(2)
    a = torch.randn(3, 20, 30, generator=gen, dtype=F64)
    matrix = a @ a.transpose(1, 2) + torch.eye(20, dtype=F64)
    if not symmetric:
        matrix = matrix + 2.0 * torch.randn(3, 20, 20, generator=gen, dtype=F64)
    rhs = torch.randn(3, 20, 1, generator=gen, dtype=F64)
    upstream = torch.randn(3, 20, 1, generator=gen, dtype=F64)
    for dtype, tol in ((F64, 1e-10), (torch.float32, 2e-4)):
        results = []
        for solve in (lapack_solve, torch.linalg.solve):
            m = matrix.to(dtype, copy=True).requires_grad_(True)
            b = rhs.to(dtype, copy=True).requires_grad_(True)
            x = solve(m, b)
            (x * upstream.to(dtype)).sum().backward()
            results.append((x.detach(), m.grad, b.grad))
        for ours, theirs in zip(*results):
            assert ours is not None and ours is not theirs
            torch.testing.assert_close(ours, theirs, rtol=tol, atol=tol)
    small = (matrix[:2, :6, :6].clone().requires_grad_(True), rhs[:2, :6].clone().requires_grad_(True))
    assert torch.autograd.gradcheck(lapack_solve, small)


def test_lapack_solve_leaves_the_rest_to_torch():
    """Singular or non-finite systems and other dtypes go to `torch.linalg.solve` (which raises)."""
    gen = torch.Generator().manual_seed(3)
    matrix = torch.randn(2, 5, 5, generator=gen, dtype=F64) + 5.0 * torch.eye(5, dtype=F64)
    rhs = torch.randn(2, 5, 1, generator=gen, dtype=F64)
    singular = matrix.clone()
    singular[1, 3] = 0.0
    nan = matrix.clone()
    nan[0, 1, 2] = float("nan")
    assert lapack_solve(singular, rhs) is None and lapack_solve(nan, rhs) is None
    assert lapack_solve(matrix, rhs.float()) is None and lapack_solve(matrix.to(torch.bfloat16), rhs) is None
    solver = FusedLUSolver.__new__(FusedLUSolver)  # `_solve_sytem` uses no solver state
    with pytest.raises(torch.linalg.LinAlgError):
        solver._solve_sytem(rhs, singular)
    torch.testing.assert_close(solver._solve_sytem(rhs, matrix), torch.linalg.solve(matrix, rhs)[..., 0])


def test_lower_only_normal_equations_and_the_cholesky_solve():
    """`lower_only` leaves AᵀA's lower triangle and Aᵀb as they are; the test-mode Cholesky solve uses it
    and gives the same solution as with the full matrix; with autograd the matrix stays full."""
    scene = random_scene(3, 5)
    gen = torch.Generator().manual_seed(5)
    steps = torch.randint(0, 50, (70,), generator=gen)
    grads = torch.randn(3, 70, 5, generator=gen, dtype=F64)
    weights = torch.rand(1, 70, generator=gen, dtype=F64) * 10
    residual = torch.randn(3, 70, generator=gen, dtype=F64)
    rollout = RolloutRows(scene["controls"] * 2.0, scene["current_state"][:, 0])
    full, atb = rollout.normal_equations(steps, grads, weights, residual)
    low, atb_low = rollout.normal_equations(steps, grads, weights, residual, lower_only=True)
    assert torch.equal(low.tril(), full.tril()) and torch.equal(atb_low, atb)
    assert not torch.equal(low, full)  # the upper triangle really is left out

    scene["controls"] = scene["controls"] * 0.5
    args = (scene["controls"], scene["predictions"], scene["ref_line"], scene["current_state"], WEIGHTS)
    planner = MotionPlanner(config=PlannerConfig(jacobians="fused", test_iterations=5), mode="test")
    linearization = planner._layer(F64, torch.device("cpu"))[1].optimizer.linear_solver.linearization
    assert linearization.lower_only
    with torch.no_grad():
        lower = planner(*args).controls
        assert not torch.equal(linearization.AtA, linearization.AtA.transpose(1, 2))
        linearization.lower_only = False
        reference = planner(*args).controls
        assert torch.equal(linearization.AtA, linearization.AtA.transpose(1, 2))
    torch.testing.assert_close(lower, reference, rtol=1e-10, atol=1e-10)
    linearization.lower_only = True
    with torch.enable_grad():  # differentiated: the full matrix
        planner(scene["controls"].clone().requires_grad_(True), *args[1:])
    assert torch.equal(linearization.AtA, linearization.AtA.transpose(1, 2))


@pytest.mark.parametrize("batch", [6, 1])  # 60 points: the pruned search; 10 at B = 1: the dense one
def test_pruned_neighbor_rows_and_offsets_equal_the_dense_search(batch):
    scene = random_scene(batch, 3)
    scene["predictions"][0, 2] += 60.0  # far from the line: the dense fallback of the pruned search
    steps = torch.tensor(KEY_STEPS) if batch > 1 else torch.tensor(KEY_STEPS[:1])
    args = (scene["predictions"], scene["ref_line"], steps)
    for dense, pruned in zip(neighbor_rows_and_offsets(*args), neighbor_rows_and_offsets(*args, pruned=True)):
        assert torch.equal(dense, pruned)


def test_dense_search_is_nearest_index_bit_for_bit():
    """The eager fused path's dense case: the same rows as `nearest_index`, ties and non-finite included."""
    ref = random_scene(3, 4)["ref_line"].float()
    ref[1, 300:303, :2] = ref[1, 299, :2]  # duplicate rows: ties resolve to the first
    ref[2, 40, 0] = float("nan")
    gen = torch.Generator().manual_seed(2)
    points = torch.cat(
        [ref[:, 5::40, :2] + 0.3 * torch.randn(3, 30, 2, generator=gen), ref[:, 299:300, :2]], 1
    )
    points[0, 4, 1] = float("inf")
    search = DenseSearch(ref)
    assert torch.equal(search.index(points), nearest_index(points, ref))
    shared = points[:1]  # one point set against every line: `nearest_index`'s broadcasting
    assert torch.equal(search.index(shared), nearest_index(shared, ref))


def test_safety_prepared_constants_leave_the_residual_parts_unchanged():
    """`SafetyTerm.prepare` constants (Frenet of the neighbours, validity, lateral gaps, steps, the ref
    line's lateral table, the neighbours' s_eps), made by `PreparedCache` inside `no_grad` as in Theseus'
    first error evaluation, give the unprepared parts bit for bit, and the same gradients w.r.t. the
    trajectory, the predictions and the current state (s_eps: half the lengths)."""
    scene = random_scene(4, 5)
    scene["current_state"][1, 3, 7] = 0.0  # an invalid neighbour (height 0)
    traj = bicycle_rollout(scene["controls"], scene["current_state"][:, 0]).requires_grad_(True)
    preds = scene["predictions"].clone().requires_grad_(True)
    state = scene["current_state"].clone().requires_grad_(True)
    term = SafetyTerm()
    aux = {"predictions": preds, "current_state": state, "ref_line_info": scene["ref_line"]}
    with torch.no_grad():
        prepared = {**aux, **PreparedCache().get(term, aux)}
    plain = _safety_parts(traj, preds, state, scene["ref_line"], KEY_STEPS)
    fast = term._parts(traj, prepared)
    for a, b in zip(plain, fast):
        assert torch.equal(a, b)
    assert bool((plain[0] > 0).any())  # some neighbour is close enough to count
    grads = [torch.autograd.grad(parts[0].square().sum(), (traj, preds, state)) for parts in (plain, fast)]
    for a, b in zip(*grads):
        assert torch.equal(a, b)
    assert bool((grads[0][2][..., 5] != 0).any())  # through s_eps


def _have_cxx_compiler() -> bool:
    """torch.compile's CPU backend (inductor) builds its kernels with a C++ compiler."""
    return any(shutil.which(c) for c in ("g++", "c++", "clang++"))


@pytest.mark.skipif(not _have_cxx_compiler(), reason="torch.compile on the CPU needs a C++ compiler")
def test_compiled_kernels_equal_the_eager_fused_path():
    """`PlannerConfig.compile`: solutions and gradients equal the eager fused path's (float32), and so do
    the terms' per-solve constants. Train at B = 1 (29 points: the dense search inside the kernel), test at
    B = 4 (116 points: the pruned search between two graphs, `nearest.dense_is_faster`)."""
    from torch._dynamo.utils import counters

    (cost,) = build_fused_objective(default_terms()).objective.cost_functions.values()
    points = cost._union_steps.numel()  # rollout points searched per scene
    assert dense_is_faster(points) and not dense_is_faster(4 * points)
    scene = {k: v.float() for k, v in random_scene(1, 6).items()}
    scene["controls"] = scene["controls"] * 0.5
    graphs = counters["stats"]["unique_graphs"]
    compiled, g_compiled = _solve(PlannerConfig(compile=True), scene)
    assert counters["stats"]["unique_graphs"] > graphs  # the kernels ran compiled, not eagerly
    eager, g_eager = _solve(PlannerConfig(), scene)
    torch.testing.assert_close(compiled.controls, eager.controls, rtol=0, atol=1e-4)
    _assert_grads_close(g_compiled, g_eager, 1e-3)

    scene = {k: v.float() for k, v in random_scene(4, 7).items()}
    scene["controls"] = scene["controls"] * 0.5
    configs = (PlannerConfig(compile=True), PlannerConfig())
    planners = [MotionPlanner(config=cfg, mode="test") for cfg in configs]
    names = ("controls", "predictions", "ref_line", "current_state")
    with torch.no_grad():
        outs = [p(*(scene[n] for n in names), WEIGHTS.float()) for p in planners]
    torch.testing.assert_close(outs[0].controls, outs[1].controls, rtol=0, atol=1e-4)
    # The terms' per-solve constants from the compiled kernel (the neighbours' pruned search, 400 points,
    # eager between its graphs) equal the eager ones: rows and masks exactly, the rest to float32 rounding.
    (cost,) = next(iter(planners[0]._built.values()))[0].objective.cost_functions.values()
    by_name = dict(zip((PREDICTIONS, REF_LINE, CURRENT_STATE), (scene[n] for n in names[1:])))
    aux = {n: by_name[n] for n in cost._aux_names}  # as the solve passes them
    assert not dense_is_faster(scene["predictions"].shape[:2].numel() * len(KEY_STEPS))  # neighbours' points
    graphs = counters["stats"]["unique_graphs"]
    with torch.inference_mode():  # as the no-grad solve ran
        compiled_prepared, eager_prepared = cost._prepare_kernel(aux), cost._prepare_terms(aux)
    assert counters["stats"]["unique_graphs"] == graphs  # compiled in the solve, reused here
    assert getattr(cost._prepare_kernel, "__wrapped__", None) == cost._prepare_terms  # through torch.compile
    assert compiled_prepared.keys() == eager_prepared.keys() and any(compiled_prepared.values())
    for k, constants in eager_prepared.items():
        for name, value in constants.items():
            if value.is_floating_point():
                torch.testing.assert_close(compiled_prepared[k][name], value, rtol=0, atol=1e-5)
            else:
                assert torch.equal(compiled_prepared[k][name], value), name


def test_compile_is_an_option_of_the_fused_path_only():
    with pytest.raises(ValueError, match="compile"):
        PlannerConfig(jacobians="analytic", compile=True)


@pytest.mark.parametrize("step_size, tolerance", [(0.2, 1e-2), (1.0, 1e-2), (1.0, 5.0)])
def test_fused_gauss_newton_info_equals_theseus(monkeypatch, step_size, tolerance):
    """`FusedGaussNewton`'s leaner bookkeeping: the same solution, best solution / error / iteration,
    converged iterations and statuses as `th.GaussNewton`, including early convergence and a best
    iterate before the last one."""
    import dipp_til.planning.planner as planner_module

    cfg = PlannerConfig(jacobians="fused", test_step_size=step_size, abs_err_tolerance=tolerance)
    scene = random_scene(6, 7)
    args = (scene["controls"], scene["predictions"], scene["ref_line"], scene["current_state"], WEIGHTS)
    planners = {"ours": MotionPlanner(config=cfg, mode="test")}
    out = {"ours": planners["ours"](*args)}  # the layer (and its optimiser) is built on the first call
    monkeypatch.setattr(planner_module, "optimizer_class", lambda jacobians: th.GaussNewton)
    planners["stock"] = MotionPlanner(config=cfg, mode="test")
    out["stock"] = planners["stock"](*args)
    kinds = {name: type(p._built[(F64, torch.device("cpu"))][1].optimizer) for name, p in planners.items()}
    assert kinds == {"ours": FusedGaussNewton, "stock": th.GaussNewton}
    ours, stock = out["ours"], out["stock"]
    assert torch.equal(ours.controls, stock.controls)
    for name in ("best_err", "best_iter", "converged_iter", "last_err"):
        assert torch.equal(getattr(ours.info, name), getattr(stock.info, name)), name
    assert torch.equal(ours.info.best_solution[CONTROLS], stock.info.best_solution[CONTROLS])
    assert list(ours.info.status) == list(stock.info.status)
    if step_size == 1.0:
        assert (ours.info.best_iter < 49).any()  # a best iterate before the last
    if tolerance > 1:
        assert (ours.info.converged_iter >= 0).any()  # some samples converged early


def test_rollout_steps_are_concatenated_once_per_solve():
    """The terms' steps are cached constants, so the fused cost concatenates them once: the same tensor
    at every point until the cache is dropped; the values are the terms' steps in row order."""
    scene = random_scene(2, 1)
    terms = default_terms()
    fused = build_fused_objective(terms, dtype=F64)
    inputs = _inputs(scene, WEIGHTS, terms)
    fused.objective.update(inputs)
    (cost,) = fused.objective.cost_functions.values()
    cost.error()
    first = cost._point.steps
    fused.objective.update({CONTROLS: inputs[CONTROLS] + 0.01})
    cost.error()
    assert cost.evaluations == 2 and cost._point.steps is first
    controls = inputs[CONTROLS].view(2, -1, 2)
    traj = bicycle_rollout(controls, scene["current_state"][:, 0])
    prepared = cost._prepare_terms(cost._aux())
    expected = [terms[k].traj_residual_grad(traj, {**cost._aux(), **prepared[k]})[1] for k in cost._rollout]
    assert torch.equal(first, torch.cat(expected))
    cost.clear_cache()
    cost.error()
    assert cost._point.steps is not first and torch.equal(cost._point.steps, first)


@pytest.mark.parametrize("step_size", [0.2, 1.0])
def test_solution_rollout_and_cost_reuse_the_last_evaluation(step_size):
    """The plan's trajectory and cost at the solution come from the cached last evaluation where the
    solution is the last iterate (no extra evaluation), and equal a fresh rollout and cost bit for bit;
    where the best iterate is an earlier one (step 1.0 here) they are computed for it."""
    scene = random_scene(6, 7)
    args = (scene["controls"], scene["predictions"], scene["ref_line"], scene["current_state"], WEIGHTS)
    planner = MotionPlanner(config=PlannerConfig(jacobians="fused", test_step_size=step_size), mode="test")
    with torch.no_grad():
        out = planner(*args)
    built, _layer = planner._built[(F64, torch.device("cpu"))]
    (cost,) = built.objective.cost_functions.values()
    last_is_best = bool((out.info.best_iter == 49).all())
    assert last_is_best == (step_size == 0.2)
    assert cost.evaluations == (51 if last_is_best else 52)  # the initial point, 50 iterates (+ the best)
    assert torch.equal(out.trajectory, bicycle_rollout(out.controls, scene["current_state"][:, 0]))
    fresh = build_fused_objective(default_terms(), dtype=F64)
    fresh.objective.update(
        {**_inputs(scene, WEIGHTS, default_terms()), CONTROLS: out.controls.reshape(6, -1)}
    )
    assert torch.equal(out.cost, fresh.objective.error().square().sum(dim=-1))


def test_trajectory_at_only_for_the_current_point():
    """`trajectory_at` hands back the cached rollout only for the tensor the point was evaluated at, with
    unchanged aux tensors; otherwise (another tensor of the same values, new aux, no point) None."""
    scene = random_scene(2, 1)
    terms = default_terms()
    fused = build_fused_objective(terms, dtype=F64)
    inputs = _inputs(scene, WEIGHTS, terms)
    fused.objective.update(inputs)
    (cost,) = fused.objective.cost_functions.values()
    cost.error()
    u = cost.controls.tensor
    traj = cost.trajectory_at(u)
    assert torch.equal(traj, bicycle_rollout(u.view(2, -1, 2), scene["current_state"][:, 0]))
    assert cost.trajectory_at(u.clone()) is None
    fused.objective.update({"predictions": inputs["predictions"].clone()})
    assert cost.trajectory_at(u) is None
    cost.clear_cache()
    assert cost.trajectory_at(u) is None


def test_prepared_cache_builds_once_per_aux_tensors_with_grad_where_one_requires_it():
    """`PreparedCache.build`: the function runs again only when an aux tensor changes (another tensor, an
    in-place change, requires_grad switched on), with autograd where an aux tensor requires grad."""
    calls = []

    def fn(aux):
        calls.append(torch.is_grad_enabled())
        return {"sum": aux["a"] * 2 + aux["b"]}

    cache = PreparedCache()
    a, b = torch.ones(3), torch.zeros(3)
    with torch.no_grad():
        first = cache.build({"a": a, "b": b}, fn)
        assert cache.build({"a": a, "b": b}, fn) is first and calls == [False]
        b.add_(1.0)  # in place: a new version
        assert torch.equal(cache.build({"a": a, "b": b}, fn)["sum"], torch.full((3,), 3.0))
        a.requires_grad_(True)
        with_grad = cache.build({"a": a, "b": b}, fn)  # built with grad although the caller has none
    assert calls == [False, False, True] and with_grad["sum"].requires_grad
    assert cache.build({"a": a, "b": b}, fn) is with_grad and len(calls) == 3
    assert cache.build({"a": a, "b": b.clone()}, fn) is not with_grad and len(calls) == 4
    cache.clear()
    cache.build({"a": a, "b": b}, fn)
    assert len(calls) == 5
