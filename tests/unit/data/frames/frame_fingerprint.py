"""Compact fingerprints of frames, to check that a speed-up leaves the output unchanged (imported by name).

A fingerprint is, per frame array, [Σx, Σ|x|, Σ w·x] in float64 with fixed weights w = cos(0.7 k): any
changed element moves at least one of them, while last-bit differences of transcendental functions
across CPUs stay far below the comparison tolerance.
"""

from __future__ import annotations

import numpy as np

from dipp_til.config import DataConfig
from dipp_til.data.frames import scenario_frames


def fingerprint(arrays: dict[str, np.ndarray]) -> dict[str, list[float]]:
    out = {}
    for key in sorted(arrays):
        a = arrays[key].astype(np.float64).ravel()
        w = np.cos(0.7 * np.arange(a.size))
        out[key] = [float(a.sum()), float(np.abs(a).sum()), float(a @ w)]
    return out


def scenario_fingerprint(scenario, ego: str = "sdc") -> dict[str, object]:
    """frame id → skip reason or the frame's fingerprint."""
    return {
        fr.frame_id: fr.skip_reason if fr.arrays is None else fingerprint(fr.arrays)
        for fr in scenario_frames(scenario, DataConfig(), ego)
    }
