"""Planning: the one bicycle model, reference-line helpers, cost terms and the Theseus planner.

Imports nothing from `dipp_til.model` or `dipp_til.learning`.
"""

from dipp_til.planning.planner import MotionPlanner, check_term_names, term_signature

__all__ = ["MotionPlanner", "check_term_names", "term_signature"]
