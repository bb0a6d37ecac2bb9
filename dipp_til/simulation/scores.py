"""Per-scenario closed-loop metrics (DIPP `closed_loop_test.py` / PP-TIL `3_closed_loop_Test_Style.py`).

Of the driven path (the ego poses after each step) and of the logged human path over the same steps:
- Acc, Jerk, Lat. acc: mean |·| of DIPP's `calculate_dynamics` (`dipp_metrics.dynamics`, speeds by
  finite differences rotated into the heading of the earlier pose; acc = Δlon/dt, jerk = Δ²lon/dt²,
  lat. acc = Δlat/dt);
- progress: path length from the reset pose (upstream starts at the first stepped pose);
- Human L2 at 3 / 5 / 10 s: the driven path padded with its last pose to 100 steps against the log at
  steps 20…119 (index 29 / 49 / 99); NaN where the log has no valid state there;
- style error (a user given): the driven path's 5-s windows from the reset (steps k+1…k+50, k = 0, 50,
  100) in the frame of the observation at k, their 7 style features against the user's expectation of
  the window's class (rule-based classifier), mean |f̂ − f| per window, mean over the windows with a
  style class. PP-TIL instead scores the last step's plan; both are the same feature/expectation test.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from dipp_til.data.frames.geometry import normalise_agents
from dipp_til.data.users import class_name
from dipp_til.evaluation.dipp_metrics import dynamics
from dipp_til.simulation.episode import Episode
from dipp_til.style import STYLE_CLASSES, classify, trajectory_features
from dipp_til.style.error import frame_style_error
from dipp_til.types import ScenarioBatch

HUMAN_L2_STEPS = {"human_l2_3s": 29, "human_l2_5s": 49, "human_l2_10s": 99}
L2_PAD = 100  # steps the driven path is padded to (DIPP)
SCENARIO_KEYS = (
    "collision",
    "off_route",
    "progress",
    "acc",
    "jerk",
    "lat_acc",
    "human_acc",
    "human_jerk",
    "human_lat_acc",
    *HUMAN_L2_STEPS,
    "ms_per_step",
    "steps",
    "style_error",
)


def path_dynamics(poses: np.ndarray) -> tuple[float, float, float]:
    """(Acc m/s², Jerk m/s³, Lat. acc m/s²) of a path (n, ≥3) [x, y, θ] at 10 Hz, DIPP's closed-loop
    `calculate_dynamics`: `dipp_metrics.dynamics` with each step's velocity rotated into the heading of
    its earlier pose (the open-loop `check_dynamics` uses the later one). NaN for fewer than 4 poses."""
    poses = np.asarray(poses, dtype=np.float64)
    if len(poses) < 4 or not np.isfinite(poses[:, :3]).all():
        return math.nan, math.nan, math.nan
    shifted = poses[:, :3].copy()
    shifted[1:, 2] = poses[:-1, 2]  # `dynamics` rotates step k → k+1 by the heading stored at k+1
    d = dynamics(torch.from_numpy(shifted[None]))
    return float(d.acc.value[0]), float(d.jerk.value[0]), float(d.lat_acc.value[0])


def path_length(xy: np.ndarray) -> float:
    """Length (m) of a polyline (n, ≥2)."""
    return float(np.linalg.norm(np.diff(np.asarray(xy)[:, :2], axis=0), axis=1).sum()) if len(xy) > 1 else 0.0


def human_l2(driven: np.ndarray, logged: np.ndarray, valid: np.ndarray, start: int) -> dict[str, float]:
    """DIPP's human likeness: driven poses (n, ≥2) after the reset vs the log (T, ≥2) / valid (T,)."""
    if len(driven) == 0:
        return {k: math.nan for k in HUMAN_L2_STEPS}
    padded = np.concatenate([driven[:, :2], np.repeat(driven[-1:, :2], max(0, L2_PAD - len(driven)), 0)])
    out = {}
    for key, i in HUMAN_L2_STEPS.items():
        step = start + 1 + i
        ok = step < len(logged) and bool(valid[step])
        out[key] = float(np.linalg.norm(padded[i] - logged[step, :2])) if ok else math.nan
    return out


def style_error(ep: Episode, expectations: dict[str, list[float]]) -> float:
    """Mean over the driven path's full 5-s windows with a style class of the window's style error
    against expectations {class name: 7 features}; NaN without such windows or expectations."""
    driven = np.array(ep.driven)
    horizon = ep.data.future_len
    errors = []
    for k, obs in sorted(ep.windows.items()):
        if len(driven) < k + horizon + 1 or not expectations:
            continue
        frame = ScenarioBatch.from_arrays({key: v[None] for key, v in obs.items()})
        states = normalise_agents(driven[k + 1 : k + 1 + horizon, :5], driven[k, :2], float(driven[k, 2]))
        states = torch.as_tensor(states, dtype=torch.float32)[None]
        cls = int(classify(states)[0])
        target = expectations.get(class_name(cls)) if cls in [int(c) for c in STYLE_CLASSES] else None
        if target is None:
            continue
        feats = trajectory_features(states, frame.ref_line, frame.ground_truth[:, 1:], frame.current_state)
        errors.append(float(frame_style_error(feats, torch.tensor(target))[0]))
    return float(np.mean(errors)) if errors else math.nan


def scenario_metrics(ep: Episode, expectations: dict[str, list[float]] | None = None) -> dict[str, float]:
    """All SCENARIO_KEYS of a finished episode (NaN where undefined)."""
    driven = np.array(ep.driven) if ep.driven else np.zeros((0, 8))
    after = driven[1:]
    out: dict[str, float] = {
        "collision": float(ep.collision),
        "off_route": float(ep.off_route),
        "progress": path_length(driven),
        "steps": float(len(ep.steps)),
        "ms_per_step": float(np.mean([s.ms for s in ep.steps])) if ep.steps else math.nan,
    }
    out["acc"], out["jerk"], out["lat_acc"] = path_dynamics(after)
    if ep.ctx is not None and len(after):
        logged = ep.ctx.tracks.states[ep.ctx.ego]
        valid = ep.ctx.tracks.valid[ep.ctx.ego]
        steps = np.arange(ep.sim.start_step + 1, ep.sim.start_step + 1 + len(after))
        human = logged[steps] if valid[steps].all() else np.full((len(steps), 8), np.nan)
        out["human_acc"], out["human_jerk"], out["human_lat_acc"] = path_dynamics(human)
        out.update(human_l2(after, logged, valid, ep.sim.start_step))
    else:
        out.update({k: math.nan for k in ("human_acc", "human_jerk", "human_lat_acc", *HUMAN_L2_STEPS)})
    out["style_error"] = style_error(ep, expectations or {})
    return out
