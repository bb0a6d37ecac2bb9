"""Planner cost terms (README: cost terms): one class per term, a registry, and the default term list."""

from __future__ import annotations

from dipp_til.config import DEFAULT_COST_TERMS
from dipp_til.planning.costs.base import CostTerm, LinearControlTerm, RolloutTerm
from dipp_til.planning.costs.comfort import AccelerationTerm, JerkTerm, SteeringChangeTerm, SteeringTerm
from dipp_til.planning.costs.lane import LaneThetaTerm, LaneXYTerm
from dipp_til.planning.costs.red_light import RedLightTerm
from dipp_til.planning.costs.registry import get_term, register_term, registered_names
from dipp_til.planning.costs.safety import SafetyTerm, safety_residual
from dipp_til.planning.costs.speed import SpeedTerm
from dipp_til.planning.costs.term_list import (
    HeadLayout,
    add_cost_term_args,
    head_layout,
    import_cost_module,
    make_terms,
    objective_dim,
    parse_term_names,
    preset_weights,
    resolve_term_names,
    style_mask,
)

DEFAULT_TERM_NAMES = DEFAULT_COST_TERMS  # defined once, in the config (PlannerConfig.cost_terms)

for _cls in (
    SpeedTerm,
    AccelerationTerm,
    JerkTerm,
    SteeringTerm,
    SteeringChangeTerm,
    LaneXYTerm,
    LaneThetaTerm,
    RedLightTerm,
    SafetyTerm,
):
    register_term(_cls)


def default_terms() -> list[CostTerm]:
    """The nine DIPP terms in README "Swapping a planner cost term" order (new instances)."""
    return make_terms(DEFAULT_TERM_NAMES)


__all__ = [
    "AccelerationTerm",
    "CostTerm",
    "DEFAULT_TERM_NAMES",
    "HeadLayout",
    "JerkTerm",
    "LaneThetaTerm",
    "LaneXYTerm",
    "LinearControlTerm",
    "RedLightTerm",
    "RolloutTerm",
    "SafetyTerm",
    "SpeedTerm",
    "SteeringChangeTerm",
    "SteeringTerm",
    "add_cost_term_args",
    "default_terms",
    "get_term",
    "head_layout",
    "import_cost_module",
    "make_terms",
    "objective_dim",
    "parse_term_names",
    "preset_weights",
    "register_term",
    "registered_names",
    "resolve_term_names",
    "safety_residual",
    "style_mask",
]
