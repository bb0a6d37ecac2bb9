"""One log-replay closed-loop episode (DIPP's `utils/simulator.py`, upstream DIPP utils/simulator.py).

Reset at step 19 with the logged ego history; every step the plan (ego frame, bicycle rollout) moves
the ego: position = the plan's first point, velocity = (new − old)/0.1, heading = old + θ[0] clipped
to ±0.1 rad, size kept. The other agents replay the log (non-reactive). The next observation comes
from the frame-extraction code of `process` with the simulated ego history (`with_ego_history`): the
10 nearest neighbours valid at t, their lanes and crosswalks, the logged route's ref line cropped at
the simulated pose, all normalised to it. The episode ends (in this order) when that frame cannot be
built (its skip reason, e.g. `no_route`), on a collision (the new ego pose against the logged boxes at
t of the neighbours selected in the previous observation), off route (> 5 m from the new ref line),
when t > 19 + horizon (upstream's test: 151 steps for the 15-s horizon) or at the end of the log.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch

from dipp_til.config import ConfigBase, DataConfig
from dipp_til.data.frames.agents import history, select_neighbors
from dipp_til.data.frames.extract import TOO_SHORT, frame_at, scenario_context, with_ego_history
from dipp_til.evaluation import metrics
from dipp_til.types import DT, AgentCol

COLLISION, OFF_ROUTE, HORIZON, END_OF_LOG = "collision", "off_route", "horizon", "end_of_log"


@dataclass(frozen=True)
class SimConfig(ConfigBase):
    """start_step: reset step (DIPP: 19); horizon: steps after which the episode stops (DIPP's
    Simulator(150), ending once t > start_step + horizon); off_route_distance: m; heading_clip: rad."""

    start_step: int = 19
    horizon: int = 150
    off_route_distance: float = metrics.OFF_ROUTE_DISTANCE
    heading_clip: float = 0.1

    def __post_init__(self) -> None:
        if self.start_step < 19 or self.horizon < 1:
            raise ValueError("start_step must be >= 19 (a full history) and horizon >= 1")


@dataclass
class StepLog:
    """One simulated step: t after the step; plan (50, 2) and predictions (10, 50, 2) world frame
    (predictions None for a policy without them); neighbours: selected track indices used for the
    collision check; ms: time spent on this step (observation + this episode's share of the policy)."""

    t: int
    plan: np.ndarray
    predictions: np.ndarray | None
    neighbors: np.ndarray
    ms: float


@dataclass
class Episode:
    """State of one scenario's closed-loop run (build with `Episode.start`).

    state: (8,) world-frame ego [x, y, θ, vx, vy, l, w, h]; hist: (20, 8) simulated ego history;
    driven: (n+1, 8) ego states from the reset step on; obs: frame arrays at t (None once done);
    windows: observations kept every 50 steps from the reset (for the style error of the driven path)."""

    scenario_id: str
    sim: SimConfig
    data: DataConfig
    ctx: object = None
    t: int = 0
    state: np.ndarray | None = None
    hist: np.ndarray | None = None
    driven: list[np.ndarray] = field(default_factory=list)
    obs: dict[str, np.ndarray] | None = None
    neighbors: np.ndarray | None = None
    steps: list[StepLog] = field(default_factory=list)
    windows: dict[int, dict[str, np.ndarray]] = field(default_factory=dict)
    end_reason: str | None = None
    collision: bool = False
    off_route: bool = False

    @property
    def done(self) -> bool:
        return self.end_reason is not None

    @classmethod
    def start(cls, scenario, sim: SimConfig = SimConfig(), data: DataConfig = DataConfig()) -> Episode:
        """Reset at `sim.start_step` with the logged ego; a scenario that cannot start is done at once."""
        ep = cls(str(scenario.scenario_id), sim, data)
        ctx = scenario_context(scenario, data, "sdc")
        if isinstance(ctx, str):
            ep.end_reason = ctx
            return ep
        ep.ctx, ep.t = ctx, sim.start_step
        if ctx.tracks.num_steps <= sim.start_step + 1:
            ep.end_reason = TOO_SHORT
            return ep
        ep.hist = history(ctx.tracks, ctx.ego, ep.t, data).copy()
        ep.state = ep.hist[-1].copy()
        ep.driven.append(ep.state.copy())
        ep._observe(ctx)
        return ep

    def _observe(self, ctx) -> None:
        arrays = frame_at(ctx, self.t, self.data)
        if isinstance(arrays, str):
            self.end_reason, self.obs = arrays, None
            return
        self.obs = arrays
        self.neighbors = select_neighbors(ctx.tracks, ctx.ego, self.t, self.data.num_neighbors)
        k = self.t - self.sim.start_step
        if k % self.data.future_len == 0:
            self.windows[k] = arrays

    def step(self, plan: np.ndarray, predictions: np.ndarray | None = None) -> None:
        """Advance one step with an ego-frame plan (50, ≥3) [x, y, θ] and predictions (10, 50, ≥2) or None."""
        if self.done:
            raise RuntimeError(f"episode {self.scenario_id} is over ({self.end_reason})")
        old = self.state
        world = to_world(plan[:, :2], old)
        pred_world = None if predictions is None else to_world(predictions[..., :2], old)
        heading = old[AgentCol.HEADING] + float(
            np.clip(plan[0, 2], -self.sim.heading_clip, self.sim.heading_clip)
        )
        heading = math.atan2(math.sin(heading), math.cos(heading))
        velocity = (world[0] - old[:2]) / DT
        self.state = np.concatenate([world[0], [heading], velocity, old[5:8]])
        self.hist = np.concatenate([self.hist[1:], self.state[None]])
        self.driven.append(self.state.copy())
        selected, self.t = self.neighbors, self.t + 1
        self._observe(with_ego_history(self.ctx, self.t, self.hist))
        self.steps.append(StepLog(self.t, world, pred_world, selected, 0.0))  # ms: set by the driver
        if self.done:
            return
        self.collision = collides(self.state, self.ctx.tracks, selected, self.t)
        self.off_route = bool(np.hypot(*self.obs["ref_line"][:, :2].T).min() > self.sim.off_route_distance)
        if self.collision:
            self.end_reason = COLLISION
        elif self.off_route:
            self.end_reason = OFF_ROUTE
        elif self.t > self.sim.start_step + self.sim.horizon:
            self.end_reason = HORIZON
        elif self.t >= self.ctx.tracks.num_steps - 1:
            self.end_reason = END_OF_LOG
        if self.done:
            self.obs = None


def to_world(xy: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """Ego-frame points (..., 2) → world frame of pose (≥3,) [x, y, θ]."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    x, y = xy[..., 0], xy[..., 1]
    return np.stack([pose[0] + c * x - s * y, pose[1] + s * x + c * y], axis=-1)


def collides(ego: np.ndarray, tracks, neighbors: np.ndarray, t: int) -> bool:
    """DIPP's disk test (`metrics.collision`) of the ego state (8,) against the logged boxes at t of
    the selected neighbour tracks (invalid ones skipped); world frame, float64."""
    n = len(neighbors)
    if n == 0:
        return False
    nbr = np.where(tracks.valid[neighbors, t, None], tracks.states[neighbors, t], 0.0)  # (n, 8)
    current = torch.zeros((1, 1 + n, 8), dtype=torch.float64)
    current[0, 0] = torch.from_numpy(ego)
    current[0, 1:] = torch.from_numpy(nbr)
    gt = torch.zeros((1, 1 + n, 1, 5), dtype=torch.float64)
    gt[0, 1:, 0] = torch.from_numpy(nbr[:, :5])
    traj = torch.from_numpy(ego[None, None, :3].copy())
    return bool(metrics.collision(traj, current, gt).value[0] > 0)
