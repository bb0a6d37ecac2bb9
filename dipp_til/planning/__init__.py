"""Planning: the one bicycle model, reference-line helpers, cost terms and the Theseus planner.

Imports nothing from `dipp_til.model` or `dipp_til.learning`. The planner names are loaded on first
use (PEP 562), so `dipp_til.planning.costs` / `kinematics` can be imported without Theseus.
"""

from __future__ import annotations

import importlib
from typing import Any

_LAZY = {
    "MotionPlanner": "planner",
    "check_term_names": "planner",
    "make_planner": "planner",
    "term_signature": "planner",
    "NetworkPlan": "plan_head",
    "PlanHead": "plan_head",
    "PlanResult": "plan_head",
    "PlannerPlan": "plan_head",
    "make_plan_head": "plan_head",
}
__all__ = sorted(_LAZY)


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(f"dipp_til.planning.{_LAZY[name]}"), name)
    raise AttributeError(f"module 'dipp_til.planning' has no attribute {name!r}")
