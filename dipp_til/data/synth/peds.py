"""Pedestrians: crossers that wait at a crosswalk curb for the parallel green, and sidewalk walkers.

Tracks are precomputed over all simulated steps (pedestrians do not react to vehicles; vehicles yield).
A crosswalk across arm i is walked during the other road's through phase, started only with ≥ 5 s of
green left. Walkers enter the scene late (valid from their first step) or leave at the arm's end.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dipp_til.data.synth import geometry as geo
from dipp_til.data.synth.builder import Scene
from dipp_til.data.synth.signals import GREEN, SignalPlan
from dipp_til.data.synth.sim import DT, Obstacles

CURB_OFFSET = 1.6  # m beyond the outer road edge where crossers wait


@dataclass
class PedestrianSet:
    obstacles: Obstacles  # xy / vel / valid over all simulated steps
    sizes: np.ndarray  # (M, 3) length, width, height [m]


def _crosser(scene: Scene, plan: SignalPlan, rng, arm_i: int, times: np.ndarray):
    """One crossing pedestrian: (S, 2) positions, (S,) valid, (S,) on the roadway (crossing)."""
    arm = scene.arms[arm_i]
    phi = scene.params.angles[arm_i]
    center = scene.roadmap.areas[arm.crosswalk.id].polygon.mean(axis=0)
    side = rng.choice([-1.0, 1.0])
    across = geo.unit(phi + np.pi / 2)
    reach = arm.half_width + CURB_OFFSET
    start = center + side * reach * across + rng.uniform(-0.8, 0.8) * geo.unit(phi)
    goal = start - 2 * side * reach * across
    speed = rng.uniform(1.0, 1.6)
    group = "B_through" if arm_i % 2 == 0 else "A_through"
    ok_to_go = (plan.aspect(group, times) == GREEN) & (plan.green_remaining(group, times) > 5.0)
    xy, on_road = np.zeros((len(times), 2)), np.zeros(len(times), bool)
    pos, phase = start.copy(), 0  # 0 waiting, 1 crossing, 2 walking away along the sidewalk
    away = geo.unit(phi)  # after crossing, walk away from the junction
    for k in range(len(times)):
        xy[k] = pos
        if phase == 0 and ok_to_go[k]:
            phase = 1
        if phase == 1:
            step = goal - pos
            dist = np.linalg.norm(step)
            pos = goal.copy() if dist < speed * DT else pos + step / dist * speed * DT
            on_road[k] = True
            phase = 2 if dist < speed * DT else 1
        elif phase == 2:
            pos = pos + away * speed * DT
    enter = int(rng.integers(0, len(times) // 2)) if rng.random() < 0.3 else 0
    valid = np.arange(len(times)) >= enter
    return xy, valid, on_road & valid


def _walker(scene: Scene, rng, times: np.ndarray):
    """A sidewalk walker along a random arm, entering late or leaving at the arm's end."""
    arm_i = int(rng.integers(4))
    arm = scene.arms[arm_i]
    path = geo.offset(arm.center, rng.choice([-1.0, 1.0]) * (arm.half_width + 2.5))
    s_path = geo.arc_length(path)
    speed = rng.uniform(0.9, 1.6) * rng.choice([-1.0, 1.0])
    s = rng.uniform(5.0, min(150.0, s_path[-1] - 5.0)) + speed * DT * np.arange(len(times))
    valid = (s > 0) & (s < s_path[-1])
    if rng.random() < 0.4:
        valid &= np.arange(len(times)) >= rng.integers(0, len(times))
    s = np.clip(s, 0, s_path[-1])
    xy = np.stack([np.interp(s, s_path, path[:, 0]), np.interp(s, s_path, path[:, 1])], axis=1)
    return xy, valid, np.zeros(len(times), bool)


def pedestrians(scene: Scene, plan: SignalPlan, rng: np.random.Generator, times: np.ndarray) -> PedestrianSet:
    """2–8 crossers over the four crosswalks plus 2–6 sidewalk walkers for the simulated `times` [s]."""
    tracks = [_crosser(scene, plan, rng, int(rng.integers(4)), times) for _ in range(int(rng.integers(2, 9)))]
    tracks += [_walker(scene, rng, times) for _ in range(int(rng.integers(2, 7)))]
    xy = np.stack([t[0] for t in tracks])
    valid = np.stack([t[1] for t in tracks])
    vel = np.gradient(xy, DT, axis=1)
    sizes = np.stack(
        [
            rng.uniform(0.5, 0.9, len(tracks)),
            rng.uniform(0.5, 0.9, len(tracks)),
            rng.uniform(1.5, 1.9, len(tracks)),
        ],
        axis=1,
    )
    on_road = np.stack([t[2] for t in tracks])
    return PedestrianSet(Obstacles(xy, vel, valid, on_road), sizes)
