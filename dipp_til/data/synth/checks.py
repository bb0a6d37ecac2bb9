"""Physical checks on simulated tracks: oriented-box overlaps and ego kinematics (used by tests and the
benchmark's summary)."""

from __future__ import annotations

import numpy as np

from dipp_til.data.synth.scenario import SynthScenario
from dipp_til.data.synth.sim import DT


def _corners(xy: np.ndarray, heading: float, length: float, width: float) -> np.ndarray:
    c, s = np.cos(heading), np.sin(heading)
    u, v = np.array([c, s]) * length / 2, np.array([-s, c]) * width / 2
    return np.stack([xy + u + v, xy + u - v, xy - u - v, xy - u + v])


def boxes_overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """Separating-axis test for two convex quadrilaterals (4, 2)."""
    for poly in (a, b):
        for k in range(4):
            edge = poly[(k + 1) % 4] - poly[k]
            axis = np.array([-edge[1], edge[0]])
            pa, pb = a @ axis, b @ axis
            if pa.max() < pb.min() or pb.max() < pa.min():
                return False
    return True


def ego_collisions(
    sc: SynthScenario, shrink: float = 0.0, caused_only: bool = False
) -> list[tuple[int, int]]:
    """(step, agent) pairs where the ego's box overlaps a vehicle / cyclist / pedestrian box.

    `shrink` [m] is removed from every box dimension (tolerance for touching boxes). With `caused_only`,
    only contacts the ego causes are kept: the ego moves (> 0.5 m/s) and the other agent's centre is
    ahead of the ego's centre (being hit from behind or walked into while standing does not count).
    """
    r, hits = sc.result, []
    ego_l, ego_w = sc.agents[0].size[0] - shrink, sc.agents[0].size[1] - shrink
    peds = sc.peds.obstacles.xy[:, -sc.num_steps :]
    for t in range(sc.num_steps):
        ego = _corners(r.xy[0, t], r.heading[0, t], ego_l, ego_w)
        others = [
            (i, r.xy[i, t], r.heading[i, t], sc.agents[i].size)
            for i in range(1, len(sc.agents))
            if r.valid[i, t]
        ]
        others += [
            (len(sc.agents) + j, peds[j, t], 0.0, sc.peds.sizes[j])
            for j in range(len(peds))
            if sc.ped_valid[j, t]
        ]
        for i, xy, h, size in others:
            if np.linalg.norm(xy - r.xy[0, t]) < 8.0 and boxes_overlap(
                ego, _corners(xy, h, size[0] - shrink, size[1] - shrink)
            ):
                ahead = (xy - r.xy[0, t]) @ np.array([np.cos(r.heading[0, t]), np.sin(r.heading[0, t])]) > 0
                if not caused_only or (ahead and np.linalg.norm(r.vel[0, t]) > 0.5):
                    hits.append((t, i))
    return hits


def ego_kinematics(sc: SynthScenario) -> dict[str, float]:
    """Max |acceleration| [m/s²] and max |jerk| [m/s³] while moving (> 0.5 m/s) from the recorded speeds,
    the max misalignment [rad] between heading and the direction of motion (at speeds > 1 m/s), and the
    max difference [m/s] between displacement / dt and the mean recorded speed of each step."""
    r = sc.result
    speed = np.linalg.norm(r.vel[0], axis=1)
    acc = np.diff(speed) / DT
    moving = (speed[1:-1] > 0.5) & (speed[:-2] > 0.5) & (speed[2:] > 0.5)  # jerk while moving
    jerk = np.diff(acc)[moving] / DT
    step = np.diff(r.xy[0], axis=0)
    moving = np.linalg.norm(step, axis=1) > 1.0 * DT
    motion_dir = np.arctan2(step[:, 1], step[:, 0])
    mis = np.abs((motion_dir - r.heading[0, :-1] + np.pi) % (2 * np.pi) - np.pi)[moving]
    return {
        "max_accel": float(np.abs(acc).max()),
        "max_jerk": float(np.abs(jerk).max()) if jerk.size else 0.0,
        "max_heading_error": float(mis.max()) if mis.size else 0.0,
        "max_speed_step_error": float(
            np.abs(np.linalg.norm(step, axis=1) / DT - 0.5 * (speed[1:] + speed[:-1])).max()
        ),
    }
