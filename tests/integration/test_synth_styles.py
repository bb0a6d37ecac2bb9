"""The three latent ego profiles differ measurably on the same scenarios (paired: only the style changes)."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from dipp_til.data.synth import generate
from dipp_til.data.synth.sim import DT
from dipp_til.data.synth.styles import PROFILE_NAMES

LOG = logging.getLogger(__name__)
SEED, INDICES = 3, range(8)
CORNER_CURVATURE = 0.03  # 1/m


def ego_metrics(sc) -> dict[str, float]:
    """Cruise speed / limit (90th percentile), peak longitudinal acceleration [m/s²], cornering
    speed [m/s]."""
    r, route = sc.result, sc.agents[0].route
    speed = np.linalg.norm(r.vel[0], axis=1)
    idx = np.linalg.norm(route.points[None] - r.xy[0][:, None], axis=2).argmin(axis=1)
    corner = route.curvature[idx] > CORNER_CURVATURE
    return {
        "speed_ratio": float(np.percentile(speed / route.limit[idx], 90)),
        "peak_accel": float((np.diff(speed) / DT).max()),
        "corner_speed": float(speed[corner & (speed > 0.5)].mean())
        if (corner & (speed > 0.5)).any()
        else np.nan,
    }


@pytest.fixture(scope="module")
def metrics():
    out = {p: {"speed_ratio": [], "peak_accel": [], "corner_speed": []} for p in PROFILE_NAMES}
    for i in INDICES:
        for p in PROFILE_NAMES:
            sc = generate(SEED, i, profile=p)
            assert sc.ego_profile == p
            for k, v in ego_metrics(sc).items():
                out[p][k].append(v)
    return {p: {k: np.array(v) for k, v in m.items()} for p, m in out.items()}


def test_forcing_a_profile_changes_only_the_ego_style():
    a, b = generate(SEED, 0, profile="cautious"), generate(SEED, 0, profile="assertive")
    assert a.scenario_id == b.scenario_id and a.ego_move == b.ego_move and a.situation == b.situation
    assert a.agents[0].route.lane_ids == b.agents[0].route.lane_ids
    assert a.scene.params == b.scene.params and len(a.agents) == len(b.agents)
    assert a.ego_style.speed_factor < b.ego_style.speed_factor


@pytest.mark.parametrize("metric", ["speed_ratio", "peak_accel", "corner_speed"])
def test_profiles_are_ordered_and_separated(metrics, metric):
    means = {p: float(np.nanmean(metrics[p][metric])) for p in PROFILE_NAMES}
    cautious, moderate, assertive = (means[p] for p in ("cautious", "moderate", "assertive"))
    report = (
        f"{metric}: cautious {cautious:.3f}, moderate {moderate:.3f}, assertive {assertive:.3f}; "
        f"moderate/cautious {moderate / cautious - 1:+.0%}, "
        f"assertive/moderate {assertive / moderate - 1:+.0%}"
    )
    LOG.info(report)
    print(report)
    assert cautious < moderate < assertive, report
    assert moderate / cautious > 1.08 and assertive / moderate > 1.08, report  # at least 8 % apart
    hi, lo = metrics["assertive"][metric], metrics["cautious"][metric]
    both = np.isfinite(hi) & np.isfinite(lo)  # corner speed exists only for turning egos
    paired = float(np.mean(hi[both] > lo[both]))
    assert paired >= 0.75, f"{report}; assertive > cautious in only {paired:.0%} of paired scenarios"
