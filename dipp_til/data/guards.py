"""Checks on untrusted scenarios before any work proportional to their declared sizes.

A scenario id becomes a file name (`{scenario_id}_{t}.npz`), so it must be a plain name: letters,
digits, `_` and `-` only (WOMD ids are 16 hex digits), never a path. Track arrays are dense
(tracks × steps), so absurd sizes are rejected from the protobuf's counts before they are allocated.
"""

from __future__ import annotations

import re

SCENARIO_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]{0,127}")
MAX_STEPS = 1000  # steps per track (WOMD: 91; 100 s at 10 Hz)
MAX_TRACKS = 5000  # tracks per scenario (WOMD: a few hundred)
MAX_TRACK_CELLS = 1_000_000  # tracks × steps of the dense state arrays (WOMD: < 100,000)

BAD_ID = "bad_scenario_id"
TOO_LARGE = "too_large"


def safe_scenario_id(scenario_id: str) -> bool:
    """Whether `scenario_id` is a plain file-name stem (no separators, dots, or control characters)."""
    return SCENARIO_ID.fullmatch(scenario_id) is not None


def scenario_rejection(scenario) -> tuple[str, str] | None:
    """(reason, detail) when `scenario` must not be processed, else None. Reads only counts."""
    sid = scenario.scenario_id
    if not safe_scenario_id(sid):
        return BAD_ID, f"scenario id {sid[:80]!r} is not a plain name (letters, digits, '_', '-')"
    tracks = len(scenario.tracks)
    steps = max((len(tr.states) for tr in scenario.tracks), default=0)
    if tracks > MAX_TRACKS or steps > MAX_STEPS or tracks * steps > MAX_TRACK_CELLS:
        return TOO_LARGE, (f"scenario {sid}: {tracks} tracks x {steps} steps exceeds the limits "
                           f"({MAX_TRACKS} tracks, {MAX_STEPS} steps, {MAX_TRACK_CELLS} cells)")  # fmt: skip
    return None
