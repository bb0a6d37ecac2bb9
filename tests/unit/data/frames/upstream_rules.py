"""Upstream DIPP's rules where ours deliberately differ (README "Deviations"), for parity tests.

`upstream_rules()` patches them into our frame extraction inside a `with` block, so a test can compute
upstream's result with our code and compare (imported by name, like `frame_scenes`).
"""

from __future__ import annotations

from contextlib import contextmanager

import numpy as np
import pytest

from dipp_til.data.frames import lanes as lanes_mod
from dipp_til.data.frames import route as route_mod


def upstream_heading_difference(a, b) -> np.ndarray:
    """Upstream's direction difference: |a − b|, folded once to 2π − |a − b| where it exceeds π."""
    d = np.abs(np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64))
    return np.where(d > np.pi, 2.0 * np.pi - d, d)


@contextmanager
def upstream_rules(headings: bool = True, repeated_waypoints: bool = True):
    """Undo our fixes inside the block: upstream's heading fold and/or repeated route waypoints kept."""
    with pytest.MonkeyPatch.context() as mp:
        if headings:
            mp.setattr(lanes_mod, "heading_difference", upstream_heading_difference)
            mp.setattr(route_mod, "heading_difference", upstream_heading_difference)
        if repeated_waypoints:
            mp.setattr(route_mod, "merge_repeated", lambda waypoints: waypoints)
        yield
