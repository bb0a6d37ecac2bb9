"""Background traffic: vehicles on every approach and exit lane, arrivals during the scene, a side-street
vehicle at the stop sign, and cyclists riding near the curb of the rightmost lane."""

from __future__ import annotations

import numpy as np

from dipp_til.data.synth.builder import Scene
from dipp_til.data.synth.routes import Route, build_route
from dipp_til.data.synth.sim import DT, AgentSpec
from dipp_til.data.synth.styles import background_style
from dipp_til.types import ObjectType

CYCLIST_SIZE = (1.8, 0.7, 1.7)  # m
CYCLIST_OFFSET = -1.0  # m to the right of the lane centre


class RouteCache:
    def __init__(self, scene: Scene) -> None:
        self.scene, self._routes = scene, {}

    def get(self, lanes: list[int], lateral: float = 0.0) -> Route:
        key = (tuple(lanes), lateral)
        if key not in self._routes:
            self._routes[key] = build_route(self.scene, lanes, lateral)
        return self._routes[key]


def vehicle_size(rng: np.random.Generator) -> tuple[tuple[float, float, float], bool]:
    """(length, width, height) [m] of a car, or of a truck / bus (8 %), and whether it is heavy."""
    if rng.random() < 0.08:
        return (
            float(rng.uniform(7.5, 11.0)),
            float(rng.uniform(2.4, 2.6)),
            float(rng.uniform(2.8, 3.4)),
        ), True
    return (float(rng.uniform(4.2, 5.3)), float(rng.uniform(1.8, 2.1)), float(rng.uniform(1.4, 1.9))), False


def _vehicle(rng, route: Route, s0: float, spawn_step: int = 0) -> AgentSpec:
    size, heavy = vehicle_size(rng)
    style = background_style(rng, heavy=heavy)
    v0 = float(
        style.speed_factor * route.limit[min(int(s0 / 0.5), len(route.limit) - 1)] * rng.uniform(0.7, 1.0)
    )
    return AgentSpec(route, style, size, int(ObjectType.VEHICLE), s0, v0, spawn_step)


def _clear(route: Route, s0: float, taken: list[tuple[np.ndarray, float]], length: float) -> bool:
    xy = route.points[min(int(s0 / 0.5), len(route.points) - 1)]
    return all(np.linalg.norm(xy - p) > 0.5 * (length + q) + 7.0 for p, q in taken)


def background(
    scene: Scene, cache: RouteCache, rng: np.random.Generator, ego: AgentSpec, total_steps: int
) -> list[AgentSpec]:
    """Background agents (vehicles, side-street vehicle, cyclists) around an already placed ego."""
    density = rng.uniform(0.6, 1.4)
    clear_ahead = rng.random() < 0.5  # no initial queue ahead of the ego in its lane
    ego_xy = ego.route.points[int(ego.s0 / 0.5)]
    taken = [(ego_xy, ego.size[0] + 15.0)]
    agents: list[AgentSpec] = []

    def place(spec: AgentSpec) -> None:
        if spec.spawn_step > 0 or _clear(spec.route, spec.s0, taken, spec.size[0]):
            agents.append(spec)
            if spec.spawn_step == 0:
                taken.append((spec.route.points[int(spec.s0 / 0.5)], spec.size[0]))

    for arm in scene.arms:
        for lanes in arm.inbound:
            moves = [m for m in scene.movements if m.lanes[0] == lanes[0].id]
            routes = [cache.get(m.lanes) for m in moves]
            s0 = routes[0].stop_s - rng.uniform(2.0, 25.0)
            ego_lane = lanes[0].id == ego.route.lane_ids[0]
            while s0 > 5.0:
                if not (ego_lane and clear_ahead and s0 > ego.s0):
                    place(_vehicle(rng, routes[int(rng.integers(len(routes)))], s0))
                s0 -= rng.uniform(9.0, 45.0) / density
            t = rng.uniform(0.0, 8.0)
            while t < total_steps * DT:
                place(_vehicle(rng, routes[int(rng.integers(len(routes)))], 0.0, int(t / DT)))
                t += 2.0 + rng.exponential(9.0 / density)
        for lanes in arm.outbound:
            route = cache.get([x.id for x in lanes])
            s0 = rng.uniform(5.0, 30.0)
            while s0 < route.length - 20.0:
                place(_vehicle(rng, route, s0))
                s0 += rng.uniform(20.0, 70.0) / density
    if scene.side_routes and rng.random() < 0.75:
        route = cache.get(scene.side_routes[int(rng.integers(len(scene.side_routes)))])
        place(_vehicle(rng, route, float(rng.uniform(0.0, max(route.sign_s - 12.0, 1.0)))))
    for _ in range(int(rng.choice([0, 1, 1, 2]))):
        arm = scene.arms[int(rng.integers(4))]
        move = next(
            m
            for m in scene.movements
            if m.arm == arm.index and m.kind == "straight" and m.lanes[0] == arm.inbound[-1][0].id
        )
        if move.lanes[0] == ego.route.lane_ids[0]:
            continue  # keep the ego's own lane free of cyclists (it cannot overtake)
        route = cache.get(move.lanes, CYCLIST_OFFSET)
        style = background_style(rng, cyclist=True)
        s0 = float(rng.uniform(0.0, route.stop_s - 10.0))
        v0 = float(style.speed_factor * route.limit[0])
        place(AgentSpec(route, style, CYCLIST_SIZE, int(ObjectType.CYCLIST), s0, v0))
    return agents
