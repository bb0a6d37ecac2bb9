"""Scenarios and scripted policies for the closed-loop tests (imported by name)."""

from __future__ import annotations

import numpy as np
import torch

from dipp_til.data.synth.convert import to_proto
from dipp_til.data.synth.scenario import generate
from dipp_til.simulation.policies import PolicyPlan, controls_from_path
from dipp_til.types import DT, ScenarioBatch
from tests.unit.data.frames.frame_scenes import add_track, straight_scenario

EGO_SPEED = 10.0  # m/s of the logged ego in `road_scenario` (x = 10 + 10·t along y = 0)
EGO_X0 = 10.0


def road_scenario(stopped_at: float | None = None, num_steps: int = 91):
    """frame_scenes' straight road with the ego at EGO_SPEED; optionally a vehicle (4.5 × 2 m) standing
    at (stopped_at, 0) in the ego's lane for the whole log."""
    sc = straight_scenario(num_steps, EGO_SPEED)
    if stopped_at is not None:
        add_track(sc, np.tile([stopped_at, 0.0], (num_steps, 1)), 0.0, 0.0)
    return sc


def synthetic(index: int, seed: int = 0):
    return to_proto(generate(seed, index, 20.0))


class ConstantControls:
    """Keeps speed and steering: a = 0, δ = 0 at every step."""

    name = "constant"

    def __call__(self, batch: ScenarioBatch) -> PolicyPlan:
        return PolicyPlan(torch.zeros(len(batch), 50, 2))


class Drift:
    """Drives straight at `offset` rad to the left of the ref line's direction at the ego, same speed."""

    name = "drift"

    def __init__(self, offset: float):
        self.offset = offset

    def __call__(self, batch: ScenarioBatch) -> PolicyPlan:
        ref = batch.ref_line.double()
        nearest = ref[..., :2].norm(dim=-1).argmin(dim=-1)
        yaw = ref[torch.arange(len(batch)), nearest, 2] + self.offset
        speed = torch.hypot(batch.current_state[:, 0, 3], batch.current_state[:, 0, 4]).double()
        k = torch.arange(1, 51, dtype=torch.float64)
        dist = speed[:, None] * DT * k
        path = torch.stack([dist * torch.cos(yaw)[:, None], dist * torch.sin(yaw)[:, None]], dim=-1)
        return PolicyPlan(controls_from_path(path, batch.current_state[:, 0].double()).float())
