"""Linear comfort terms on the raw controls (upstream DIPP model/planner.py, terms 2–5)."""

from __future__ import annotations

from dipp_til.planning.costs.base import LinearControlTerm


class AccelerationTerm(LinearControlTerm):
    """r_t = a_t (m/s²), t = 0…49."""

    name = "acceleration"
    group = "style"
    head_scale = 1.0
    equal_weight = 0.5
    human_weight = 0.5
    error_dim = 50
    channel = 0
    order = 0


class JerkTerm(LinearControlTerm):
    """r_t = (a_{t+1} − a_t)/dt (m/s³), t = 0…48."""

    name = "jerk"
    group = "style"
    head_scale = 1.0
    equal_weight = 0.5
    human_weight = 0.1
    error_dim = 49
    channel = 0
    order = 1


class SteeringTerm(LinearControlTerm):
    """r_t = δ_t (rad), t = 0…49."""

    name = "steering"
    group = "style"
    head_scale = 1.0
    equal_weight = 0.5
    human_weight = 0.01
    error_dim = 50
    channel = 1
    order = 0


class SteeringChangeTerm(LinearControlTerm):
    """r_t = (δ_{t+1} − δ_t)/dt (rad/s), t = 0…48."""

    name = "steering_change"
    group = "style"
    head_scale = 1.0
    equal_weight = 0.5
    human_weight = 0.5
    error_dim = 49
    channel = 1
    order = 1
