"""Hand-written Theseus cost functions with exact Jacobians (the fast path).

`LinearControlCost`: r = A·u with a constant matrix A (acceleration, jerk, steering, steering change).
`RolloutCost`: a rollout-based term whose Jacobian is (∂r/∂rollout)·(∂rollout/∂u), the second factor
shared by all rollout terms through one `RolloutLinearization` per objective (which also shares the
rollout between `error()` and `jacobians()` and the nearest ref-row searches between terms).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any, TypeVar

import torch

from dipp_til.planning.caching import tensor_state
from dipp_til.planning.costs.base import NEAREST_INDEX, LinearControlTerm, RolloutTerm
from dipp_til.planning.jacobians import RolloutLinearization
from dipp_til.planning.names import CURRENT_STATE, REF_LINE
from dipp_til.warning_filters import theseus_import_quiet

with theseus_import_quiet():
    import theseus as th

T = TypeVar("T")


class PreparedCache:
    """A term's `prepare(aux)` constants, recomputed when an aux tensor changes (identity, `tensor_state`).

    `prepare` runs with autograd where an aux tensor requires grad (whatever the caller's mode, so that
    one preparation serves a solve's no-grad error evaluations and its differentiated linearisations):
    constants that depend on such a tensor carry its gradient, as the residual computed without them
    does; others are made from detached tensors (see `RolloutTerm.prepare`). `build(aux, fn)` is the same
    for any function of the aux tensors (the fused path prepares all its terms in one call)."""

    def __init__(self) -> None:
        self._key: list | None = None
        self._value: Any = {}

    def get(self, term: RolloutTerm, aux: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        return self.build(aux, term.prepare)

    def build(self, aux: Mapping[str, torch.Tensor], fn: Callable[[Mapping[str, torch.Tensor]], T]) -> T:
        """`fn(aux)`, remembered until an aux tensor changes; with autograd where one requires grad. A
        constant made only from tensors that do not require grad has no graph either way, so one call for
        several terms gives the values of one call per term."""
        key = [(t, tensor_state(t)) for t in aux.values()]
        stale = self._key is None or len(key) != len(self._key)
        if stale or any(a is not b or va != vb for (a, va), (b, vb) in zip(self._key, key)):
            with torch.set_grad_enabled(any(t.requires_grad for t in aux.values())):
                self._value = fn(aux)
            self._key = key
        return self._value

    def clear(self) -> None:
        self._key, self._value = None, {}


class LinearControlCost(th.CostFunction):
    """r = u·Aᵀ for controls u (B, 2T) and the term's constant Jacobian A (E, 2T)."""

    def __init__(self, term: LinearControlTerm, controls: th.Vector, weight: th.CostWeight, name: str):
        super().__init__(weight, name=name)
        self.term = term
        self.controls = controls
        self.register_optim_vars(["controls"])
        horizon = controls.dof() // 2
        self._matrix = term.matrix(horizon, controls.dtype, controls.device)

    def error(self) -> torch.Tensor:
        return self.controls.tensor @ self._matrix.T

    def jacobians(self) -> tuple[list[torch.Tensor], torch.Tensor]:
        batch = self.controls.tensor.shape[0]
        return [self._matrix.expand(batch, *self._matrix.shape)], self.error()

    def dim(self) -> int:
        return self.term.error_dim

    def to(self, *args, **kwargs) -> None:
        super().to(*args, **kwargs)
        self._matrix = self._matrix.to(*args, **kwargs)

    def _copy_impl(self, new_name: str | None = None) -> LinearControlCost:
        return LinearControlCost(
            self.term, self.controls.copy(), self.weight.copy(), name=new_name or self.name
        )


class RolloutCost(th.CostFunction):
    """A `RolloutTerm` with the analytic rollout Jacobian from a shared `RolloutLinearization`."""

    def __init__(
        self,
        term: RolloutTerm,
        controls: th.Vector,
        aux_vars: Mapping[str, th.Variable],
        weight: th.CostWeight,
        linearization: RolloutLinearization,
        name: str,
    ):
        super().__init__(weight, name=name)
        self.term = term
        self.controls = controls
        self.register_optim_vars(["controls"])
        self._aux_names = list(aux_vars)  # keyed by the objective's variable names, not by position
        for i, var in enumerate(aux_vars.values()):
            setattr(self, f"aux_{i}", var)
        self.register_aux_vars([f"aux_{i}" for i in range(len(aux_vars))])
        self.linearization = linearization
        self._prepared = PreparedCache()

    def _aux(self) -> dict[str, torch.Tensor]:
        """Aux tensors by name plus the term's prepared constants (recomputed when an aux tensor changes)."""
        aux = {n: getattr(self, f"aux_{i}").tensor for i, n in enumerate(self._aux_names)}
        return {**aux, **self._prepared.get(self.term, aux)}

    def clear_cache(self) -> None:
        self._prepared.clear()

    def _with_nearest(self, traj: torch.Tensor, aux: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Add the shared nearest-row search of this rollout when the term declares its steps."""
        steps = self.term.nearest_steps
        if steps is not None and REF_LINE in aux:
            aux[NEAREST_INDEX] = self.linearization.nearest(traj, aux[REF_LINE], tuple(steps))
        return aux

    def error(self) -> torch.Tensor:
        aux = self._aux()
        traj = self.linearization.rollout(self.controls.tensor, aux[CURRENT_STATE])
        return self.term.traj_residual(traj, self._with_nearest(traj, aux))

    def jacobians(self) -> tuple[list[torch.Tensor], torch.Tensor]:
        aux = self._aux()
        traj, jac = self.linearization.get(self.controls.tensor, aux[CURRENT_STATE])
        r, steps, grad = self.term.traj_residual_grad(traj, self._with_nearest(traj, aux))
        rows = jac[:, steps]  # (B, E, 5, 2T)
        return [torch.einsum("bec,becn->ben", grad, rows)], r

    def dim(self) -> int:
        return self.term.error_dim

    def _copy_impl(self, new_name: str | None = None) -> RolloutCost:
        aux = {n: getattr(self, f"aux_{i}").copy() for i, n in enumerate(self._aux_names)}
        return RolloutCost(
            self.term,
            self.controls.copy(),
            aux,
            self.weight.copy(),
            RolloutLinearization(),
            name=new_name or self.name,
        )
