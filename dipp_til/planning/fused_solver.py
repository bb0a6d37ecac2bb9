"""Theseus dense solvers on the fused normal equations.

`FusedLinearization` is a `th.DenseLinearization` that, for an objective holding one `FusedTermsCost`,
takes AᵀA and Aᵀb from `FusedTermsCost.normal_equations()` instead of assembling A and multiplying
it out (any other objective falls back to the dense assembly). Theseus' dense solvers only accept
`DenseLinearization` itself, so `FusedLUSolver` / `FusedCholeskySolver` are those solvers with the
linearisation swapped in; the Gauss-Newton loop, step, convergence and backward modes are Theseus'.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from scipy.linalg import lapack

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
    """`th.LUDenseSolver` on a `FusedLinearization`."""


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


def lapack_upper_factor(matrix: torch.Tensor) -> torch.Tensor | None:
    """U (B, n, n) (upper triangle; the other one unspecified) with matrix = UᵀU, reading only the lower
    triangle of the symmetric matrix (B, n, n); None where this path does not apply: not a float32/64 CPU
    tensor, requires grad, or a factorisation torch must handle (not positive definite, not finite).

    scipy's LAPACK `?potrf`, matrix by matrix, on a row-major copy: each copy's transpose is the
    column-major matrix LAPACK reads, so there is no layout copy and no triangle mask (torch's
    `linalg.cholesky` makes both), about 2× faster for the planner's 100 × 100 matrices on this CPU."""
    potrf = _POTRF.get(matrix.dtype)
    if potrf is None or matrix.device.type != "cpu" or matrix.requires_grad or matrix.ndim != 3:
        return None
    work = np.array(matrix.detach().numpy(), order="C", copy=True)
    for m in work:
        factor, info = potrf(m.T, lower=0, clean=0, overwrite_a=1)
        if info != 0:
            return None
        if not np.shares_memory(factor, m):  # f2py made a copy after all
            m.T[...] = factor
    upper = torch.from_numpy(work).mT
    if not torch.isfinite(upper.diagonal(dim1=-2, dim2=-1)).all():
        return None
    return upper


_DENSE = {"lu": th.LUDenseSolver, "cholesky": th.CholeskyDenseSolver}
_FUSED = {"lu": FusedLUSolver, "cholesky": FusedCholeskySolver}


def linear_solver_class(jacobians: str, solver: str) -> type:
    """The Theseus linear solver for a planner path ("fused" or per-term) and a solver name."""
    if solver not in _DENSE:
        raise ValueError(f"solver must be one of {sorted(_DENSE)}, got {solver!r}")
    return (_FUSED if jacobians == "fused" else _DENSE)[solver]
