"""Terms → `th.Objective`. Variable names and the weight-name rule are defined here, once.

The objective's weight names and order derive from the term list: term k gets one
`th.ScaleCostWeight` named `weight_name(term)`, fed from column k of the (1|B, K) weight tensor.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch

from dipp_til.choices import Jacobians
from dipp_til.planning.costs.base import Aux, CostTerm, LinearControlTerm, RolloutTerm
from dipp_til.planning.fast_costs import LinearControlCost, RolloutCost
from dipp_til.planning.jacobians import RolloutLinearization
from dipp_til.planning.names import AUX_NAMES, CONTROLS, CURRENT_STATE, PREDICTIONS, REF_LINE
from dipp_til.types import FUTURE_LEN, NUM_AGENTS, NUM_NEIGHBORS, REF_LINE_LEN
from dipp_til.warning_filters import theseus_import_quiet

with theseus_import_quiet():
    import theseus as th

# Per-sample shapes of the auxiliaries (batch dimension excluded).
AUX_SHAPES = {
    PREDICTIONS: (NUM_NEIGHBORS, FUTURE_LEN, 3),
    REF_LINE: (REF_LINE_LEN, 5),
    CURRENT_STATE: (NUM_AGENTS, 8),
}


def weight_name(term: CostTerm) -> str:
    """The Theseus variable name of a term's weight."""
    return f"{term.name}_weight"


def check_terms(terms: Sequence[CostTerm]) -> None:
    """Raise ValueError on duplicate names or auxiliaries outside AUX_NAMES."""
    names = [t.name for t in terms]
    if len(set(names)) != len(names) or not names:
        raise ValueError(f"cost terms must be a non-empty list with unique names, got {names}")
    for t in terms:
        unknown = set(t.aux_names) - set(AUX_NAMES)
        if unknown:
            raise ValueError(
                f"term {t.name!r} reads unknown auxiliaries {sorted(unknown)}; valid: {AUX_NAMES}"
            )
        if isinstance(t, RolloutTerm) and CURRENT_STATE not in t.aux_names:
            raise ValueError(f"rollout term {t.name!r} must list {CURRENT_STATE!r} in aux_names")


@dataclass
class BuiltObjective:
    objective: th.Objective
    linearization: RolloutLinearization | None  # the per-term fast path's shared cache (else None)
    input_names: tuple[str, ...]  # every name the objective must receive
    analytic: tuple[bool, ...]  # per term: built with an exact hand-written Jacobian

    def clear_caches(self) -> None:
        """Drop per-solve caches (rollout Jacobian, prepared constants) so no tensors outlive a solve."""
        if self.linearization is not None:
            self.linearization.clear()
        for cost in self.objective.cost_functions.values():
            clear = getattr(cost, "clear_cache", None)
            if clear is not None:
                clear()


def _autodiff_cost(term, controls, aux_vars, weight, mode) -> th.AutoDiffCostFunction:
    aux_names = list(aux_vars)

    def err_fn(optim_vars, aux_vars) -> torch.Tensor:
        u = optim_vars[0].tensor
        aux: Aux = {n: v.tensor for n, v in zip(aux_names, aux_vars)}
        return term.residual(u.view(u.shape[0], -1, 2), aux)

    return th.AutoDiffCostFunction(
        [controls],
        err_fn,
        term.error_dim,
        weight,
        list(aux_vars.values()),
        name=term.name,
        autograd_mode=mode,
    )


def build_objective(
    terms: Sequence[CostTerm],
    jacobians: str = Jacobians.ANALYTIC,
    autograd_mode: str = "vmap",
    dtype: torch.dtype = torch.float32,
    device: torch.device | str = "cpu",
) -> BuiltObjective:
    """One cost function per term in list order. jacobians: "analytic" | "autodiff" (all AutoDiff)."""
    check_terms(terms)
    controls = th.Vector(dof=2 * FUTURE_LEN, name=CONTROLS, dtype=dtype)
    used = [n for n in AUX_NAMES if any(n in t.aux_names for t in terms)]
    aux = {n: th.Variable(torch.zeros(1, *AUX_SHAPES[n], dtype=dtype), name=n) for n in used}
    objective = th.Objective(dtype=dtype)
    linearization = RolloutLinearization()
    analytic = []
    for term in terms:
        weight = th.ScaleCostWeight(th.Variable(torch.ones(1, 1, dtype=dtype), name=weight_name(term)))
        term_aux = {n: aux[n] for n in AUX_NAMES if n in term.aux_names}
        fast = jacobians == Jacobians.ANALYTIC and term.has_analytic_jacobian
        if fast and isinstance(term, LinearControlTerm):
            cost = LinearControlCost(term, controls, weight, name=term.name)
        elif fast and isinstance(term, RolloutTerm):
            cost = RolloutCost(term, controls, term_aux, weight, linearization, name=term.name)
        else:
            fast = False
            cost = _autodiff_cost(term, controls, term_aux, weight, autograd_mode)
        analytic.append(fast)
        objective.add(cost)
    objective.to(device=device, dtype=dtype)
    names = (CONTROLS, *used, *(weight_name(t) for t in terms))
    return BuiltObjective(objective, linearization, names, tuple(analytic))
