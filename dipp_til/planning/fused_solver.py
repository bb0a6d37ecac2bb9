"""Theseus dense solvers on the fused normal equations.

`FusedLinearization` is a `th.DenseLinearization` that, for an objective holding one `FusedTermsCost`,
takes AᵀA and Aᵀb from `FusedTermsCost.normal_equations()` instead of assembling A and multiplying
it out (any other objective falls back to the dense assembly). Theseus' dense solvers only accept
`DenseLinearization` itself, so `FusedLUSolver` / `FusedCholeskySolver` are those solvers with the
linearisation swapped in; the Gauss-Newton loop, step, convergence and backward modes are Theseus'.
"""

from __future__ import annotations

from typing import Any

import torch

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
    LAPACK works in, so it is factorised without a transposing copy (factorisation + solve at B = 128 on
    this CPU, min of 20: 7.6–10.1 ms against 10.2–10.9 ms)."""

    reads_lower_triangle = True

    def _solve_sytem(self, Atb: torch.Tensor, AtA: torch.Tensor) -> torch.Tensor:
        upper = torch.linalg.cholesky(AtA.mT, upper=True)
        return torch.cholesky_solve(Atb, upper, upper=True).squeeze(2)


_DENSE = {"lu": th.LUDenseSolver, "cholesky": th.CholeskyDenseSolver}
_FUSED = {"lu": FusedLUSolver, "cholesky": FusedCholeskySolver}


def linear_solver_class(jacobians: str, solver: str) -> type:
    """The Theseus linear solver for a planner path ("fused" or per-term) and a solver name."""
    if solver not in _DENSE:
        raise ValueError(f"solver must be one of {sorted(_DENSE)}, got {solver!r}")
    return (_FUSED if jacobians == "fused" else _DENSE)[solver]
