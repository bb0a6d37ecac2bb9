"""Vectorised 10-Hz traffic simulation: IDM car following along routes, signals, stop signs, yielding.

Vehicles and cyclists move along their route paths (arc length s, speed v ≥ 0); heading is the path
tangent and velocity = v · tangent, so motion is kinematically consistent. Per step, every active
agent gets an IDM acceleration whose free-road speed previews the route's speed cap (limit × style,
cornering, speed bumps) at its comfortable deceleration and whose leader is the nearest obstacle on
its path: another vehicle or cyclist, a pedestrian (current and 1-s predicted position), a red or
stoppable-yellow signal stop line, or an unserved stop sign. Acceleration is jerk-limited except in
emergencies. Pedestrian tracks are precomputed (they do not react to vehicles; vehicles yield).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dipp_til.data.synth.routes import DS, Route
from dipp_til.data.synth.signals import CAUTION_STATES, STOP_STATES
from dipp_til.data.synth.styles import EMERGENCY_DECEL, EMERGENCY_JERK, DriverStyle, style_arrays
from dipp_til.types import DT

LOOK_POINTS = 120  # route points searched for obstacles (60 m)
WINDOW = np.arange(0, LOOK_POINTS, 2)  # every second route point (1 m)
COARSE = np.arange(0, LOOK_POINTS + 1, 8)  # 4-m pre-filter: a path point within 5 m of the obstacle
PREVIEW = np.arange(0, 320, 4)  # route point offsets previewed for the free-road speed (160 m)
NEAR = 65.0  # m, obstacles farther than this are ignored
SIGN_WAIT_STEPS = 10  # standstill steps at a stop sign before proceeding
BIG = 1e4


@dataclass
class AgentSpec:
    route: Route
    style: DriverStyle
    size: tuple[float, float, float]  # length, width, height [m]
    object_type: int
    s0: float  # m along the route at the first simulated step
    v0: float  # m/s
    spawn_step: int = 0  # simulated step at which the agent enters (waits while its entry is occupied)


@dataclass
class Obstacles:
    """Precomputed non-reactive pedestrians over all S simulated steps: xy (M, S, 2), vel (M, S, 2),
    valid (M, S), on_road (M, S) — only pedestrians on the roadway (crossing) are yielded to."""

    xy: np.ndarray
    vel: np.ndarray
    valid: np.ndarray
    on_road: np.ndarray


@dataclass
class SimResult:
    """Per agent and recorded step: xy (N, T, 2), heading (N, T), vel (N, T, 2), valid (N, T), accel (N, T)
    [m, rad, m/s, -, m/s²]."""

    xy: np.ndarray
    heading: np.ndarray
    vel: np.ndarray
    valid: np.ndarray
    accel: np.ndarray


class _Fleet:
    """Padded route arrays and per-agent parameters."""

    def __init__(self, agents: list[AgentSpec]) -> None:
        n = len(agents)
        p = max(len(a.route.points) for a in agents) + LOOK_POINTS + PREVIEW[-1] + 2
        self.pts = np.zeros((n, p, 2))
        self.head = np.zeros((n, p))
        self.cap = np.zeros((n, p))
        for i, a in enumerate(agents):
            r, k = a.route, len(a.route.points)
            self.pts[i, :k], self.pts[i, k:] = (
                r.points,
                r.points[-1]
                + np.outer(np.arange(1, p - k + 1) * DS, [np.cos(r.heading[-1]), np.sin(r.heading[-1])]),
            )
            self.head[i, :k], self.head[i, k:] = np.unwrap(r.heading), np.unwrap(r.heading)[-1]
            self.cap[i, :k], self.cap[i, k:] = a.route.cap(a.style), a.route.cap(a.style)[-1]
        self.length = np.array([a.route.length for a in agents])
        self.size = np.array([a.size for a in agents])
        self.stop_s = np.array([a.route.stop_s for a in agents])
        self.signal = np.array([a.route.signal for a in agents])
        self.sign_s = np.array([a.route.sign_s for a in agents])
        self.st = style_arrays([a.style for a in agents])

    def pose(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions (N, 2) and headings (N,) at arc lengths s (N,)."""
        f = s / DS
        i0 = np.floor(f).astype(int)
        w = (f - i0)[:, None]
        rows = np.arange(len(s))
        xy = self.pts[rows, i0] * (1 - w) + self.pts[rows, i0 + 1] * w
        h = self.head[rows, i0] * (1 - w[:, 0]) + self.head[rows, i0 + 1] * w[:, 0]
        return xy, h


def _free_speed(fl: _Fleet, s: np.ndarray) -> np.ndarray:
    """Previewed desired speed (N,): min over the route ahead of sqrt(cap² + 2·brake·distance)."""
    i0 = np.floor(s / DS).astype(int)
    idx = i0[:, None] + PREVIEW[None, :]
    dist = np.maximum(idx * DS - s[:, None], 0.0)
    cap = fl.cap[np.arange(len(s))[:, None], idx]
    return np.maximum(np.sqrt(cap**2 + 2.0 * fl.st["brake"][:, None] * dist).min(axis=1), 0.1)


def _obstacle_gaps(fl, s, xy, head, v, active, obs_xy, obs_v, obs_h, obs_len, obs_wid, obs_owner, obs_ped):
    """Gap [m] to and speed [m/s] of the nearest in-path obstacle per agent (BIG / 0 when none)."""
    n = len(s)
    gap, lead_v = np.full(n, BIG), np.zeros(n)
    if len(obs_xy) == 0:
        return gap, lead_v
    dx = obs_xy[None, :, 0] - xy[:, None, 0]
    dy = obs_xy[None, :, 1] - xy[:, None, 1]
    c, sn = np.cos(head)[:, None], np.sin(head)[:, None]
    fwd, side = dx * c + dy * sn, dy * c - dx * sn
    close = active[:, None] & (fwd > -2.0) & (fwd < NEAR) & (np.abs(side) < 0.4 * NEAR + 2.0)
    close &= obs_owner[None, :] != np.arange(n)[:, None]
    ii, jj = np.nonzero(close)
    if len(ii) == 0:
        return gap, lead_v
    i0 = np.floor(s[ii] / DS).astype(int)
    coarse = fl.pts[ii[:, None], i0[:, None] + COARSE[None, :]]
    cdx, cdy = coarse[..., 0] - obs_xy[jj, 0][:, None], coarse[..., 1] - obs_xy[jj, 1][:, None]
    keep = (cdx * cdx + cdy * cdy).min(axis=1) < 25.0
    ii, jj, i0 = ii[keep], jj[keep], i0[keep]
    if len(ii) == 0:
        return gap, lead_v
    widx = i0[:, None] + WINDOW[None, :]
    win = fl.pts[ii[:, None], widx]
    dist = np.hypot(win[..., 0] - obs_xy[jj, 0][:, None], win[..., 1] - obs_xy[jj, 1][:, None])
    m = dist.argmin(axis=1)
    k = np.arange(len(ii))
    path_h = fl.head[ii, widx[k, m]]
    off = obs_xy[jj] - win[k, m]  # project onto the path tangent for a smooth gap
    tan_d = off[:, 0] * np.cos(path_h) + off[:, 1] * np.sin(path_h)
    lat = np.abs(off[:, 1] * np.cos(path_h) - off[:, 0] * np.sin(path_h))
    along = WINDOW[m] * DS + tan_d - (s[ii] - i0 * DS)
    rel = obs_h[jj] - path_h
    width_i = fl.size[ii, 1]
    cos_r, sin_r = np.abs(np.cos(rel)), np.abs(np.sin(rel))
    across = 0.5 * (obs_len[jj] * sin_r + obs_wid[jj] * cos_r)  # obstacle half-extent across our path
    lengthwise = 0.5 * (obs_len[jj] * cos_r + obs_wid[jj] * sin_r)
    thr = np.where(obs_ped[jj], 0.5 * width_i + 1.0, 0.5 * width_i + across + 0.3)
    ok = (lat < thr) & (along > 0)  # oncoming traffic in its own lane is farther than thr
    g = along - 0.5 * fl.size[ii, 0] - lengthwise
    # mutual conflicts between two vehicles: the one reaching the other later (time = gap / speed) yields
    owner = obs_owner[jj]
    veh = ok & (owner >= 0)
    if veh.any():
        ttc = g / np.maximum(v[ii], 0.5)
        seen = np.full((n, n), np.nan)
        seen[ii[veh], owner[veh]] = ttc[veh]
        back = seen[owner[veh], ii[veh]]
        closer = np.zeros_like(ok)
        # NaN (not mutual) compares False; a standing vehicle is always yielded to
        closer[np.nonzero(veh)[0]] = (ttc[veh] < back) & (obs_v[jj[veh]] > 0.5)
        ok &= ~closer
    ii, g, lv = (
        ii[ok],
        g[ok],
        np.where(obs_ped[jj[ok]], 0.0, np.maximum(obs_v[jj[ok]] * np.cos(rel[ok]), 0.0)),
    )
    order = np.argsort(g, kind="stable")
    first = np.unique(ii[order], return_index=True)[1]
    sel = order[first]
    gap[ii[sel]], lead_v[ii[sel]] = np.maximum(g[sel], 0.05), lv[sel]
    return gap, lead_v


def _signal_gap(fl, state, s, v, committed):
    """Gap to the signal stop line for agents that must stop (BIG otherwise); updates `committed`."""
    has = fl.signal >= 0
    dist = fl.stop_s - (s + 0.5 * fl.size[:, 0])
    red = ((state == STOP_STATES[0]) | (state == STOP_STATES[1])) & has
    yellow = ((state == CAUTION_STATES[0]) | (state == CAUTION_STATES[1])) & has
    committed &= red | yellow  # a go decision lasts until the next green
    can_stop = v**2 / (2.0 * np.maximum(dist, 0.1)) <= fl.st["yellow_decel"]
    committed |= yellow & ~can_stop & (dist > -0.3)
    stop = (red | yellow) & ~committed & (dist > -0.3)
    return np.where(stop, dist + 1.5, BIG)


def _sign_gap(fl, s, v, xy, head, active, served, wait, merge_xy):
    """Gap to an unserved stop sign's line (BIG otherwise); serves agents that stopped and see a gap."""
    has = np.isfinite(fl.sign_s) & ~served & active
    if not has.any():
        return np.full(len(s), BIG)
    dist = fl.sign_s - (s + 0.5 * fl.size[:, 0])
    wait[:] = np.where(has & (v < 0.2) & (dist < fl.st["min_gap"] + 2.5), wait + 1, 0)
    d = np.linalg.norm(xy - merge_xy, axis=1)
    to_merge = np.einsum("ij,ij->i", merge_xy - xy, np.stack([np.cos(head), np.sin(head)], axis=1))
    blocker = active & ~has & ((d < 8.0) | ((d < 45.0) & (v > 0.5) & (to_merge > 0)))
    served |= has & (wait >= SIGN_WAIT_STEPS) & (blocker.sum() == 0)
    return np.where(has & ~served, dist + 1.5, BIG)


def _idm(fl, v, a, v0, gap, lead_v):
    """Jerk-limited IDM acceleration (N,) [m/s²]."""
    st = fl.st
    s_star = st["min_gap"] + np.maximum(
        0.0, v * st["headway"] + v * (v - lead_v) / (2 * np.sqrt(st["accel"] * st["brake"]))
    )
    a_des = np.maximum(st["accel"] * (1.0 - (v / v0) ** 4), -st["brake"]) - st["accel"] * (s_star / gap) ** 2
    # jerk limit, relaxed smoothly towards EMERGENCY_JERK as the demand exceeds comfortable braking
    jerk = np.minimum(st["jerk"] * (1.0 + 4.0 * np.maximum(-a_des - st["brake"], 0.0)), EMERGENCY_JERK)
    a_new = np.clip(a_des, a - jerk * DT, a + st["jerk"] * DT)
    return np.clip(a_new, -EMERGENCY_DECEL, st["accel"])


def _admit(fl, pending, active, s, xy_all):
    """Activate pending agents whose entry point is free of active agents."""
    for i in np.nonzero(pending)[0]:
        if active.any():
            d = np.linalg.norm(xy_all[active] - xy_all[i], axis=1)
            need = 0.5 * (fl.size[active, 0] + fl.size[i, 0]) + 6.0
            if (d < need).any():
                continue
        active[i] = True


def simulate(
    agents: list[AgentSpec], peds: Obstacles, signal_states: np.ndarray, warm: int, merge_xy: np.ndarray
) -> SimResult:
    """Run `signal_states.shape[0]` steps; the last `steps - warm` are recorded (state before each update)."""
    fl, n, total = _Fleet(agents), len(agents), signal_states.shape[0]
    s = np.array([a.s0 for a in agents], dtype=float)
    v = np.array([a.v0 for a in agents], dtype=float)
    a = np.zeros(n)
    spawn = np.array([a_.spawn_step for a_ in agents])
    active, done, committed = np.zeros(n, bool), np.zeros(n, bool), np.zeros(n, bool)
    served, wait = ~np.isfinite(fl.sign_s), np.zeros(n, int)
    obj_len, obj_wid = fl.size[:, 0], fl.size[:, 1]
    res = SimResult(
        np.zeros((n, total - warm, 2)),
        np.zeros((n, total - warm)),
        np.zeros((n, total - warm, 2)),
        np.zeros((n, total - warm), bool),
        np.zeros((n, total - warm)),
    )
    for step in range(total):
        xy, head = fl.pose(s)
        _admit(fl, ~active & ~done & (spawn <= step), active, s, xy)
        t = step - warm
        if t >= 0:
            res.xy[:, t], res.heading[:, t], res.valid[:, t], res.accel[:, t] = xy, head, active, a
            res.vel[:, t] = v[:, None] * np.stack([np.cos(head), np.sin(head)], axis=1)
        pv = peds.valid[:, step] & peds.on_road[:, step]
        p_xy = np.concatenate([peds.xy[pv, step], peds.xy[pv, step] + 1.0 * peds.vel[pv, step]])
        k = len(p_xy)
        obs = (
            np.concatenate([xy[active], p_xy]),
            np.concatenate([v[active], np.zeros(k)]),
            np.concatenate([head[active], np.zeros(k)]),
            np.concatenate([obj_len[active], np.full(k, 0.5)]),
            np.concatenate([obj_wid[active], np.full(k, 0.5)]),
            np.concatenate([np.nonzero(active)[0], np.full(k, -1)]),
            np.concatenate([np.zeros(active.sum(), bool), np.ones(k, bool)]),
        )
        gap, lead_v = _obstacle_gaps(fl, s, xy, head, v, active, *obs)
        state = signal_states[step, np.maximum(fl.signal, 0)]
        g_sig = _signal_gap(fl, state, s, v, committed)
        g_sign = _sign_gap(fl, s, v, xy, head, active, served, wait, merge_xy)
        stop_line = np.minimum(g_sig, g_sign)
        lead_v = np.where(stop_line < gap, 0.0, lead_v)
        gap = np.minimum(gap, stop_line)
        a_new = _idm(fl, v, a, _free_speed(fl, s), gap, lead_v)
        v_next = v + a_new * DT
        a_new = np.maximum(a_new, -v / DT)  # come to rest exactly at the end of the step
        ds = v * DT + 0.5 * a_new * DT**2
        s = np.where(active, s + ds, s)
        v = np.where(active, np.maximum(v_next, 0.0), v)
        a = np.where(active, a_new, a)
        done |= active & (s >= fl.length - 0.5 * obj_len)
        active &= ~done
    return res
