"""Signal plan: phase order, durations, WOMD state codes."""

from __future__ import annotations

import numpy as np

from dipp_til.data.synth.signals import GREEN, PHASES, RED, YELLOW, SignalPlan, lane_states, sample_plan

PLAN = SignalPlan(green=(6.0, 15.0, 7.0, 12.0), yellow=(2.0, 3.0, 2.0, 3.5), all_red=2.0, offset=0.0)


def test_cycle_and_phase_order():
    assert PLAN.cycle == 6 + 15 + 7 + 12 + 2 + 3 + 2 + 3.5 + 8
    t = np.array([0.0, 5.9, 6.0, 7.9, 8.0, 9.9, 10.0])
    assert PLAN.aspect("A_left", t).tolist() == [GREEN, GREEN, YELLOW, YELLOW, RED, RED, RED]
    assert PLAN.aspect("A_through", t).tolist() == [RED] * 6 + [GREEN]  # after 2 s all-red
    assert PLAN.time_to_green("A_through", 0.0) == 10.0
    assert PLAN.time_to_green("A_left", PLAN.cycle + 1.0) == 0.0


def test_exactly_one_phase_green_or_yellow_at_a_time():
    t = np.arange(0, 2 * PLAN.cycle, 0.1)
    active = sum((PLAN.aspect(p, t) != RED).astype(int) for p in PHASES)
    assert active.max() == 1 and (active == 0).mean() > 0.05  # all-red intervals exist


def test_lane_state_codes_arrows_and_balls():
    t = np.array([0.0, 7.0, 9.0])
    states = lane_states(PLAN, ["A_left", "A_left"], [True, False], t)
    assert states[:, 0].tolist() == [3, 2, 1]  # arrow go / caution / stop
    assert states[:, 1].tolist() == [6, 5, 4]  # ball go / caution / stop


def test_sample_plan_is_seeded():
    a, b = sample_plan(np.random.default_rng(5)), sample_plan(np.random.default_rng(5))
    assert a == b and 0.0 <= a.offset < a.cycle
    split = sample_plan(np.random.default_rng(5), (True, False))
    assert split.green[0] >= 10.0
