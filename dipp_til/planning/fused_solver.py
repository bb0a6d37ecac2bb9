"""Theseus dense solvers on the fused normal equations.

`FusedLinearization` is a `th.DenseLinearization` that, for an objective holding one `FusedTermsCost`,
takes AᵀA and Aᵀb from `FusedTermsCost.normal_equations()` instead of assembling A and multiplying
it out (any other objective falls back to the dense assembly). Theseus' dense solvers only accept
`DenseLinearization` itself, so `FusedLUSolver` / `FusedCholeskySolver` are those solvers with the
linearisation swapped in; the Gauss-Newton loop, step, convergence and backward modes are Theseus'.
`FusedGaussNewton` is `th.GaussNewton` with the bookkeeping after each step (`_update_info`) in fewer
tensor operations, the same values; the fused planner path uses it.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from scipy.linalg import lapack
from torch.autograd.function import once_differentiable

from dipp_til.planning.fused import FusedTermsCost
from dipp_til.warning_filters import theseus_import_quiet

with theseus_import_quiet():
    import theseus as th
    from theseus.optimizer import DenseLinearization


class FusedLinearization(DenseLinearization):
    """`lower_only`: AᵀA may have an unspecified upper triangle where nothing differentiates through it
    (`FusedTermsCost.normal_equations`); only for a solver that reads the lower triangle alone."""

    def __init__(self, objective: th.Objective, ordering=None, lower_only: bool = False, **kwargs):
        super().__init__(objective, ordering, **kwargs)
        costs = list(objective.cost_functions.values())
        single = len(costs) == 1 and isinstance(costs[0], FusedTermsCost) and len(self.var_dims) == 1
        self._fused: FusedTermsCost | None = costs[0] if single else None  # type: ignore[assignment]
        self.lower_only = lower_only

    def _linearize_hessian_impl(self, _detach_hessian: bool = False) -> None:
        if self._fused is None:
            super()._linearize_hessian_impl(_detach_hessian)
            return
        ata, atb = self._fused.normal_equations(lower_only=self.lower_only)
        self.A = self.b = None  # type: ignore[assignment]  # built only if `Av` asks
        self._AtA = ata.detach() if _detach_hessian else ata
        self._Atb = atb

    def Av(self, v: torch.Tensor) -> torch.Tensor:
        if self.A is None:
            self._linearize_jacobian_impl()
        return super().Av(v)


class _FusedSolverMixin:
    reads_lower_triangle = False  # the factorisation reads AᵀA's lower triangle only

    def __init__(
        self,
        objective: th.Objective,
        linearization_cls: Any = None,
        linearization_kwargs: dict[str, Any] | None = None,
        check_singular: bool = False,
    ):
        super().__init__(objective, DenseLinearization, linearization_kwargs, check_singular)  # type: ignore[call-arg]
        # The singularity check factorises the full matrix (LU), so it needs both triangles.
        lower_only = self.reads_lower_triangle and not check_singular
        kwargs = linearization_kwargs or {}
        self.linearization = FusedLinearization(objective, lower_only=lower_only, **kwargs)


class FusedLUSolver(_FusedSolverMixin, th.LUDenseSolver):
    """`th.LUDenseSolver` on a `FusedLinearization`. On the CPU its solve x = (AᵀA)⁻¹ Aᵀb is `lapack_solve`
    (LAPACK's LU through scipy, with torch's gradient formulas); elsewhere, or where that factorisation
    fails, torch's own `linalg.solve` (which raises as torch does)."""

    def _solve_sytem(self, Atb: torch.Tensor, AtA: torch.Tensor) -> torch.Tensor:
        x = lapack_solve(AtA, Atb)
        return (torch.linalg.solve(AtA, Atb) if x is None else x).squeeze(2)


class FusedCholeskySolver(_FusedSolverMixin, th.CholeskyDenseSolver):
    """`th.CholeskyDenseSolver` on a `FusedLinearization`; where nothing is differentiated, AᵀA's upper
    triangle is not filled in (the factorisation reads the lower one).

    The factorisation is AᵀA = UᵀU of AᵀA's transpose view (upper=True): the same matrix (symmetric; its
    lower triangle read as the view's upper one), whose row-major storage is the column-major layout
    LAPACK works in. Where nothing is differentiated on the CPU, `lapack_upper_factor` factorises it
    (about half of torch's time here); otherwise, or where that factorisation fails, torch's own
    `linalg.cholesky` does (and raises as torch does)."""

    reads_lower_triangle = True

    def _solve_sytem(self, Atb: torch.Tensor, AtA: torch.Tensor) -> torch.Tensor:
        upper = lapack_upper_factor(AtA)
        if upper is None:
            upper = torch.linalg.cholesky(AtA.mT, upper=True)
        return torch.cholesky_solve(Atb, upper, upper=True).squeeze(2)


_POTRF = {torch.float32: lapack.spotrf, torch.float64: lapack.dpotrf}
_GETRF = {torch.float32: lapack.sgetrf, torch.float64: lapack.dgetrf}
_GETRS = {torch.float32: lapack.sgetrs, torch.float64: lapack.dgetrs}


def _lapack_applies(*tensors: torch.Tensor) -> bool:
    """CPU float32/64 batches of matrices (B, n, m), one dtype: what the scipy LAPACK paths take."""
    return all(t.device.type == "cpu" and t.dtype in _GETRF and t.ndim == 3 for t in tensors) and (
        len({t.dtype for t in tensors}) == 1
    )


def _factorise_each(matrix: torch.Tensor, routine, **kwargs) -> tuple[np.ndarray, list] | None:
    """A row-major copy of matrix (B, n, n) with each matrix factorised in place by the scipy LAPACK
    `routine` (returning (factors, *extras, info)) as the transpose view of its copy, which is the
    column-major layout LAPACK reads (no layout copy): (copy, the extras per matrix), or None where one
    factorisation fails."""
    work = np.array(matrix.detach().numpy(), order="C", copy=True)
    extras = []
    for m in work:
        factors, *extra, info = routine(m.T, overwrite_a=1, **kwargs)
        if info != 0:
            return None
        if not np.shares_memory(factors, m):  # f2py made a copy after all
            m.T[...] = factors
        extras.append(extra)
    return work, extras


def lapack_upper_factor(matrix: torch.Tensor) -> torch.Tensor | None:
    """U (B, n, n) (upper triangle; the other one unspecified) with matrix = UᵀU, reading only the lower
    triangle of the symmetric matrix (B, n, n); None where this path does not apply: not a float32/64 CPU
    tensor, requires grad, or a factorisation torch must handle (not positive definite, not finite).

    scipy's LAPACK `?potrf` per matrix (`_factorise_each`; the lower triangle of a row-major matrix is
    the upper one of its column-major transpose): no layout copy and no triangle mask, which torch's
    `linalg.cholesky` makes, about 2× faster for the planner's 100 × 100 matrices on this CPU."""
    if not _lapack_applies(matrix) or matrix.requires_grad:
        return None
    done = _factorise_each(matrix, _POTRF[matrix.dtype], lower=0, clean=0)
    if done is None:
        return None
    upper = torch.from_numpy(done[0]).mT
    if not torch.isfinite(upper.diagonal(dim1=-2, dim2=-1)).all():
        return None
    return upper


def lapack_solve(matrix: torch.Tensor, rhs: torch.Tensor) -> torch.Tensor | None:
    """x (B, n, k) with matrix x = rhs for matrix (B, n, n), rhs (B, n, k) (CPU, float32/64, one dtype),
    differentiable in both like `torch.linalg.solve`; None where this path does not apply (another
    device or dtype, or a factorisation or solution torch must handle: singular, not finite).

    scipy's LAPACK `?getrf` / `?getrs`, matrix by matrix. Each matrix is factorised as the transpose view
    of its row-major copy (LU of Mᵀ, no layout copy) and solved with `trans=1` (Mᵀ's transpose is M);
    the backward pass solves Mᵀ y = ∂x with the same factors (`trans=0`) and gives ∂M = −y xᵀ, ∂rhs = y,
    torch's formulas. For the planner's symmetric AᵀA, Mᵀ holds the same numbers as M. About 2× faster
    than torch's `linalg.solve` for the 100 × 100 train-mode systems on this CPU, forward and backward."""
    if not _lapack_applies(matrix, rhs) or rhs.shape[:2] != matrix.shape[:2]:
        return None
    done = _factorise_each(matrix, _GETRF[matrix.dtype])
    if done is None:
        return None
    work, extras = done
    x = _LapackSolve.apply(matrix, rhs, (work, [piv for (piv,) in extras]))
    return x if bool(torch.isfinite(x).all()) else None


def _getrs(work: np.ndarray, pivots: list, rhs: torch.Tensor, trans: int) -> torch.Tensor:
    """Solve with each factor in `work` (LU of a matrix M's transpose): trans=1: M x = rhs; 0: Mᵀ x = rhs."""
    getrs = _GETRS[rhs.dtype]
    values = rhs.detach().numpy()
    out = np.empty(values.shape, dtype=values.dtype)
    for i, (m, piv) in enumerate(zip(work, pivots)):
        out[i], _ = getrs(m.T, piv, values[i], trans=trans)
    return torch.from_numpy(out)


class _LapackSolve(torch.autograd.Function):
    """x = M⁻¹ rhs from `_factorise_each`'s LU factors; its backward is not differentiable again (numpy)."""

    @staticmethod
    def forward(ctx, matrix, rhs, factors):  # type: ignore[override]
        x = _getrs(*factors, rhs, trans=1)
        ctx.factors = factors
        ctx.save_for_backward(x)
        return x

    @staticmethod
    @once_differentiable
    def backward(ctx, grad):  # type: ignore[override]
        (x,) = ctx.saved_tensors
        y = _getrs(*ctx.factors, grad.contiguous(), trans=0)  # Mᵀ y = ∂x
        grad_matrix = -(y @ x.mT) if ctx.needs_input_grad[0] else None
        return grad_matrix, y if ctx.needs_input_grad[1] else None, None


_DENSE = {"lu": th.LUDenseSolver, "cholesky": th.CholeskyDenseSolver}
_FUSED = {"lu": FusedLUSolver, "cholesky": FusedCholeskySolver}


def linear_solver_class(jacobians: str, solver: str) -> type:
    """The Theseus linear solver for a planner path ("fused" or per-term) and a solver name."""
    if solver not in _DENSE:
        raise ValueError(f"solver must be one of {sorted(_DENSE)}, got {solver!r}")
    return (_FUSED if jacobians == "fused" else _DENSE)[solver]


class FusedGaussNewton(th.GaussNewton):
    """`th.GaussNewton` whose per-step bookkeeping (`_update_info`) gives the same info in fewer tensor
    operations; everything else (loop, step, convergence test, backward modes) is Theseus'.

    Theseus 0.2.3's `_update_info` also runs the convergence test and marks converged samples, and its
    loop does both again at once with the same arguments (the error after the step and `info.last_err`,
    not yet replaced); here only the loop does. Best solutions are kept by `torch.where` on the batch
    (the values the masked in-place copies write). With error or state histories tracked, Theseus' own
    method runs. At B = 1 this is ~5 % of a 50-iteration test-mode solve."""

    def _update_info(
        self, info, current_iter: int, err: torch.Tensor, converged_indices: torch.Tensor
    ) -> None:
        if info.err_history is not None or info.state_history is not None:
            super()._update_info(info, current_iter, err, converged_indices)
            return
        info.converged_iter += 1 - converged_indices.long()
        if info.best_solution is None:
            return
        good = err < info.best_err
        info.best_iter = torch.where(good, current_iter, info.best_iter)
        for var in self.objective.optim_vars.values():
            best = info.best_solution[var.name]
            keep = good.to(best.device).view(-1, *([1] * (best.ndim - 1)))
            info.best_solution[var.name] = torch.where(keep, var.tensor.detach().to(best.device), best)
        info.best_err = torch.minimum(info.best_err, err)


def optimizer_class(jacobians: str) -> type:
    """The Theseus Gauss-Newton optimiser of a planner path: `FusedGaussNewton` for "fused", else Theseus'."""
    return FusedGaussNewton if jacobians == "fused" else th.GaussNewton
