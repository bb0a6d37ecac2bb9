"""One synthetic scenario: layout, signal timing around the ego's arrival, traffic, simulation.

The ego (SDC) drives one junction manoeuvre (left / straight / right) with a style drawn from the three
latent profiles. Its arrival at the stop line is planned at `t_arrive` and the signal cycle is shifted
so that it flows through on green, meets a red, or waits at red from the start (`situation`), which
makes stationary, straight and turning frames all common. Everything is drawn from
`numpy.random.default_rng` seeded by
(seed, index), so a scenario depends on nothing else.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dipp_til.data.synth.builder import Movement, Scene, build_scene
from dipp_til.data.synth.peds import PedestrianSet, pedestrians
from dipp_til.data.synth.population import RouteCache, background, vehicle_size
from dipp_til.data.synth.signals import PHASES, SignalPlan, lane_states, sample_plan
from dipp_til.data.synth.sim import DT, AgentSpec, SimResult, simulate
from dipp_til.data.synth.styles import DriverStyle, ego_style
from dipp_til.data.synth.templates import sample_layout
from dipp_til.types import ObjectType

WARM_S = 5.0  # s simulated before the first recorded step
MOVE_WEIGHTS = {"left": 0.35, "straight": 0.3, "right": 0.35}
SITUATIONS = {"flow": 0.35, "stop": 0.3, "queued": 0.35}  # green on arrival / red on arrival / waiting at t=0
QUEUED_GREEN_S = (7.0, 13.0)  # s, when the light turns green for an ego waiting from the start
ARRIVE_S = (2.0, 8.0)  # s, planned ego arrival at the stop line
WAIT_S = (4.0, 10.0)  # s, red time left when the ego arrives (situation "stop")


@dataclass
class SynthScenario:
    scenario_id: str
    scene: Scene
    plan: SignalPlan
    agents: list[AgentSpec]  # vehicles and cyclists; index 0 is the ego
    result: SimResult  # recorded steps only
    peds: PedestrianSet
    ped_valid: np.ndarray  # (M, T) recorded steps
    signal_states: np.ndarray  # (T, n_signals) WOMD codes at the recorded steps
    ego_profile: str
    ego_style: DriverStyle
    ego_move: str
    situation: str  # "flow" | "stop" | "queued"
    num_steps: int


def _pick_move(scene: Scene, rng: np.random.Generator) -> Movement:
    kind = str(rng.choice(list(MOVE_WEIGHTS), p=list(MOVE_WEIGHTS.values())))
    options = [m for m in scene.movements if m.kind == kind]
    return options[int(rng.integers(len(options)))]


def _time_signals(plan: SignalPlan, phase: str, t_green: float) -> SignalPlan:
    """Shift the cycle so that `phase` turns green at `t_green` [s]."""
    k = PHASES.index(phase)
    start = sum(plan.green[:k]) + sum(plan.yellow[:k]) + k * plan.all_red
    return SignalPlan(plan.green, plan.yellow, plan.all_red, float((start - t_green) % plan.cycle))


def _ego(scene: Scene, cache: RouteCache, rng: np.random.Generator, duration: float, profile: str | None):
    """Ego spec, profile, move, situation and the signal plan timed around its arrival."""
    move = _pick_move(scene, rng)
    route = cache.get(move.lanes)
    profile, style = ego_style(rng, profile)
    v_des = style.speed_factor * float(route.limit[0])
    out_len = route.length - route.stop_s
    lo = max(ARRIVE_S[0], duration - (out_len - 60.0) / v_des)  # never run out of road
    t_arrive = float(rng.uniform(lo, max(lo + 0.5, ARRIVE_S[1] * duration / 20.0)))
    s0 = float(max(route.stop_s - v_des * (t_arrive + WARM_S) * 0.95, 0.0))
    plan = sample_plan(rng, tuple(r.lanes == 1 for r in scene.params.roads))
    size, _ = vehicle_size(np.random.default_rng(rng.integers(1 << 32)))
    size = (min(size[0], 5.2), min(size[1], 2.1), min(size[2], 1.9))  # the ego is a car
    phase = scene.roadmap.signals[route.signal].group
    k = PHASES.index(phase)
    situation = str(rng.choice(list(SITUATIONS), p=list(SITUATIONS.values())))
    v0 = v_des * float(rng.uniform(0.85, 1.0))
    if situation == "stop":
        t_green = t_arrive + rng.uniform(*WAIT_S)
    elif situation == "flow":
        t_green = t_arrive - rng.uniform(0.5, max(plan.green[k] - 3.0, 1.0))
    else:  # already stopped at (or queued behind) the stop line
        t_green, v0 = rng.uniform(*QUEUED_GREEN_S), 0.0
        s0 = float(max(route.stop_s - 0.5 * size[0] - rng.uniform(2.0, 30.0), 0.0))
    plan = _time_signals(plan, phase, t_green)
    spec = AgentSpec(route, style, size, int(ObjectType.VEHICLE), s0, v0)
    return spec, profile, style, move.kind, situation, plan


def generate(seed: int, index: int, duration: float = 20.0, profile: str | None = None) -> SynthScenario:
    """Generate scenario `index` of the dataset with master `seed` (10 Hz, duration·10 + 1 steps).

    `profile` forces the ego's latent style profile; everything else (map, traffic, timing, the style
    noise) is drawn exactly as without it, so the same (seed, index) differs only in the ego's style.
    """
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), int(index)]))
    scenario_id = f"{rng.integers(1 << 63):016x}"
    scene = build_scene(sample_layout(rng))
    cache = RouteCache(scene)
    ego, profile, style, move, situation, plan = _ego(scene, cache, rng, duration, profile)
    warm = int(round(WARM_S / DT))
    num_steps = int(round(duration / DT)) + 1
    total = warm + num_steps
    times = (np.arange(total) - warm) * DT
    agents = [ego] + background(scene, cache, rng, ego, total)
    peds = pedestrians(scene, plan, rng, times)
    sig = scene.roadmap.signals
    states = lane_states(plan, [s.group for s in sig], [s.arrow for s in sig], times)
    result = simulate(agents, peds.obstacles, states, warm, scene.side_stop)
    return SynthScenario(
        scenario_id,
        scene,
        plan,
        agents,
        result,
        peds,
        peds.obstacles.valid[:, warm:],
        states[warm:],
        profile,
        style,
        move,
        situation,
        num_steps,
    )
