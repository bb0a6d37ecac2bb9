"""Planner cost terms (SPEC §7): one class per term, a registry, and the default term list."""

from __future__ import annotations

from dipp_til.planning.costs.base import CostTerm, LinearControlTerm, RolloutTerm
from dipp_til.planning.costs.comfort import AccelerationTerm, JerkTerm, SteeringChangeTerm, SteeringTerm
from dipp_til.planning.costs.lane import LaneThetaTerm, LaneXYTerm
from dipp_til.planning.costs.red_light import RedLightTerm
from dipp_til.planning.costs.registry import get_term, register_term, registered_names
from dipp_til.planning.costs.safety import SafetyTerm, safety_residual
from dipp_til.planning.costs.speed import SpeedTerm

DEFAULT_TERM_NAMES = (
    "speed",
    "acceleration",
    "jerk",
    "steering",
    "steering_change",
    "lane_xy",
    "lane_theta",
    "red_light",
    "safety",
)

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
    """The nine DIPP terms in SPEC §7 order (new instances)."""
    return [get_term(name) for name in DEFAULT_TERM_NAMES]


__all__ = [
    "AccelerationTerm",
    "CostTerm",
    "DEFAULT_TERM_NAMES",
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
    "default_terms",
    "get_term",
    "register_term",
    "registered_names",
    "safety_residual",
]
