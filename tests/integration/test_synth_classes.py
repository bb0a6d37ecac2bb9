"""Over 50 scenarios the three frame classes (README "Users") all occur; the ego never collides and moves
kinematically consistently (bounded acceleration and jerk, heading along the motion)."""

from __future__ import annotations

import logging

import numpy as np
import pytest
import torch

from dipp_til.data.synth import generate
from dipp_til.data.synth.checks import ego_collisions, ego_kinematics
from dipp_til.data.synth.styles import EMERGENCY_DECEL, EMERGENCY_JERK, PROFILES
from dipp_til.types import FrameClass

LOG = logging.getLogger(__name__)
SEED, N = 11, 50

pytestmark = pytest.mark.slow


def frame_classes(sc) -> np.ndarray:
    """Rule-based class of the ego's 5-s future at t = 20, 30, ... (frame-invariant, from the raw tracks)."""
    from dipp_til.style.classify import classify

    r = sc.result
    fut = [
        np.concatenate(
            [r.xy[0, t + 1 : t + 51], r.heading[0, t + 1 : t + 51, None], r.vel[0, t + 1 : t + 51]], axis=1
        )
        for t in range(20, sc.num_steps - 50, 10)
    ]
    return classify(torch.tensor(np.array(fut), dtype=torch.float32)).numpy()


@pytest.fixture(scope="module")
def sample():
    return [generate(SEED, i) for i in range(N)]


def test_all_three_frame_classes_occur_at_least_ten_percent(sample):
    classes = np.concatenate([frame_classes(sc) for sc in sample])
    assert len(classes) == 14 * N  # t = 20 … 150
    shares = {c.name: float(np.mean(classes == c)) for c in FrameClass}
    LOG.info("frame class shares over %d scenarios: %s", N, shares)
    assert min(shares.values()) >= 0.10, shares


def test_no_ego_caused_collision(sample):
    hits = {i: ego_collisions(sc, shrink=0.1, caused_only=True) for i, sc in enumerate(sample[:20])}
    assert not any(hits.values()), {i: h[:3] for i, h in hits.items() if h}
    every = sum(bool(ego_collisions(sc, shrink=0.1)) for sc in sample[:20])
    LOG.info("scenarios with any ego contact (incl. hit while standing): %d / 20", every)
    assert every <= 2


def test_ego_kinematics_are_bounded_and_consistent(sample):
    for sc in sample:
        k = ego_kinematics(sc)
        assert k["max_accel"] <= EMERGENCY_DECEL + 1e-6 and k["max_jerk"] <= EMERGENCY_JERK + 1e-6, k
        assert k["max_heading_error"] < 0.05, k  # heading follows the velocity
        assert k["max_speed_step_error"] < 0.05, k  # no teleports: displacement matches the speed
        r = sc.result
        speed = np.linalg.norm(r.vel[0], axis=1)
        assert (np.diff(speed) / 0.1).max() <= PROFILES["assertive"].accel * 1.5  # acceleration within style


def test_ego_manoeuvres_and_profiles_all_drawn(sample):
    assert {sc.ego_move for sc in sample} == {"left", "straight", "right"}
    assert {sc.ego_profile for sc in sample} == set(PROFILES)
    assert {sc.situation for sc in sample} == {"flow", "stop", "queued"}
