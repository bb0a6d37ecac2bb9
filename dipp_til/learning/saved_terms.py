"""The planner term list a checkpoint was made with, and the PlannerConfig that rebuilds it.

Every checkpoint stores `cost_terms` (term names in weight order) and, for user terms, `cost_module`
(also inside its config's `planner`). Scripts rebuild the list from there; an explicit `--cost_terms`
that disagrees is an error naming both lists.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from dipp_til.config import DEFAULT_COST_TERMS, PlannerConfig
from dipp_til.planning.costs import import_cost_module, resolve_term_names


def saved_terms(state: Mapping[str, Any]) -> tuple[tuple[str, ...], str]:
    """(term names, cost module) of a loaded checkpoint (the nine defaults where none were stored)."""
    names = tuple(state.get("cost_terms") or ()) or DEFAULT_COST_TERMS
    planner = (state.get("config") or {}).get("planner") or {}
    module = state.get("cost_module") or planner.get("cost_module") or ""
    return names, str(module)


def planner_config_for(
    state: Mapping[str, Any],
    base: PlannerConfig = PlannerConfig(),
    cost_terms: Sequence[str] | None = None,
    cost_module: str = "",
    source: str | Path = "the checkpoint",
) -> PlannerConfig:
    """`base` with the checkpoint's term list (explicit `cost_terms` must agree) and cost module imported."""
    names, saved_module = saved_terms(state)
    module = cost_module or saved_module
    import_cost_module(module)
    resolved = resolve_term_names(cost_terms, names, str(source))
    return base.replace(cost_terms=resolved, cost_module=module)
