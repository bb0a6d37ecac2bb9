"""Theseus variable names, defined once: the contract between planner inputs, objective and terms."""

from __future__ import annotations

CONTROLS = "control_variables"  # (B, 2T) interleaved [a_0, δ_0, a_1, …]
PREDICTIONS = "predictions"  # (B, 10, 50, 3) neighbours' x, y, θ
REF_LINE = "ref_line_info"  # (B, 1200, 5)
CURRENT_STATE = "current_state"  # (B, 11, 8)
AUX_NAMES = (PREDICTIONS, REF_LINE, CURRENT_STATE)
