"""Fixed-time four-phase signal plan: protected lefts (arrow heads) then through + right, per road;
single-lane roads use split phasing (each approach in turn, all its movements, ball heads).

Phase order A_left, A_through, B_left, B_through; each phase is green, then yellow, then all-red.
States follow WOMD's TrafficSignalLaneState.State: arrows 1/2/3 (stop/caution/go), balls 4/5/6.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dipp_til.data.schema import (
    SIGNAL_ARROW_CAUTION,
    SIGNAL_ARROW_GO,
    SIGNAL_ARROW_STOP,
    SIGNAL_CAUTION,
    SIGNAL_GO,
    SIGNAL_STOP,
)

PHASES = ("A_left", "A_through", "B_left", "B_through")  # on single-lane roads: approach 0/1 then 2/3
GREEN, YELLOW, RED = 0, 1, 2
_CODES = {
    True: (SIGNAL_ARROW_GO, SIGNAL_ARROW_CAUTION, SIGNAL_ARROW_STOP),
    False: (SIGNAL_GO, SIGNAL_CAUTION, SIGNAL_STOP),
}
STOP_STATES = (SIGNAL_ARROW_STOP, SIGNAL_STOP)
CAUTION_STATES = (SIGNAL_ARROW_CAUTION, SIGNAL_CAUTION)


@dataclass(frozen=True)
class SignalPlan:
    green: tuple[float, float, float, float]  # s per phase
    yellow: tuple[float, float, float, float]  # s
    all_red: float  # s
    offset: float  # s into the cycle at t = 0

    @property
    def cycle(self) -> float:
        return float(sum(self.green) + sum(self.yellow) + 4 * self.all_red)

    def aspect(self, phase: str, times: np.ndarray) -> np.ndarray:
        """GREEN / YELLOW / RED (int array like `times` [s]) of one phase group."""
        k = PHASES.index(phase)
        start = sum(self.green[:k]) + sum(self.yellow[:k]) + k * self.all_red
        local = (np.asarray(times) + self.offset - start) % self.cycle
        return np.where(
            local < self.green[k], GREEN, np.where(local < self.green[k] + self.yellow[k], YELLOW, RED)
        )

    def green_remaining(self, phase: str, times: np.ndarray) -> np.ndarray:
        """Seconds of green left for `phase` at `times` (0 when not green)."""
        k = PHASES.index(phase)
        start = sum(self.green[:k]) + sum(self.yellow[:k]) + k * self.all_red
        local = (np.asarray(times) + self.offset - start) % self.cycle
        return np.where(local < self.green[k], self.green[k] - local, 0.0)

    def time_to_green(self, phase: str, t: float) -> float:
        """Seconds from `t` until `phase` turns green (0 if green now)."""
        k = PHASES.index(phase)
        start = sum(self.green[:k]) + sum(self.yellow[:k]) + k * self.all_red
        local = (t + self.offset - start) % self.cycle
        return 0.0 if local < self.green[k] else self.cycle - local


def sample_plan(rng: np.random.Generator, split: tuple[bool, bool] = (False, False)) -> SignalPlan:
    """Random phase durations and cycle offset. Protected lefts get 5–9 s and throughs 11–20 s of green;
    a road with split phasing (`split[r]`: one slot per approach) gets 10–16 s per slot."""
    left, through = rng.uniform(5.0, 9.0, 2), rng.uniform(11.0, 20.0, 2)
    for r in (0, 1):
        if split[r]:
            left[r], through[r] = rng.uniform(10.0, 16.0, 2)
    green = (float(left[0]), float(through[0]), float(left[1]), float(through[1]))
    yellow = (2.0, float(rng.uniform(3.0, 4.0)), 2.0, float(rng.uniform(3.0, 4.0)))
    plan = SignalPlan(green, yellow, float(rng.uniform(2.0, 3.0)), 0.0)
    return SignalPlan(green, yellow, plan.all_red, float(rng.uniform(0.0, plan.cycle)))


def lane_states(plan: SignalPlan, groups: list[str], arrows: list[bool], times: np.ndarray) -> np.ndarray:
    """WOMD state codes (len(times), len(groups)) of each signal lane at each time."""
    out = np.zeros((len(times), len(groups)), dtype=np.int64)
    for j, (g, arrow) in enumerate(zip(groups, arrows)):
        out[:, j] = np.asarray(_CODES[arrow])[plan.aspect(g, times)]
    return out
