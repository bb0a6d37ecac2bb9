"""Agent arrays: track states as numpy, ego choice, neighbour selection, ground truth, imputation.

States use columns [x, y, heading, vx, vy, length, width, height] (types.AgentCol); invalid steps are
all zeros (which is what WOMD stores for them, and what DIPP reads as "absent").
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from itertools import compress
from operator import attrgetter

import numpy as np

from dipp_til.config import DataConfig
from dipp_til.data.frames.wire import ScenarioWire, track_states
from dipp_til.types import DT, ObjectType

logger = logging.getLogger(__name__)
_STATE_FIELDS = attrgetter(
    "center_x", "center_y", "heading", "velocity_x", "velocity_y", "length", "width", "height"
)
_VALID = attrgetter("valid")


@dataclass
class Tracks:
    """states (N, T, 8) float64 (zeros where invalid); valid (N, T) bool; types (N,) int."""

    states: np.ndarray
    valid: np.ndarray
    types: np.ndarray

    @classmethod
    def from_scenario(cls, scenario, wire: ScenarioWire | None = None) -> Tracks:
        """`wire`: the scenario's parts cut from its record bytes (`ScenarioWire`), if at hand."""
        t_max = max((len(tr.states) for tr in scenario.tracks), default=0)
        states, valid = track_states(
            scenario.tracks, t_max, _fill_from_api, None if wire is None else wire.tracks
        )
        types = np.array([tr.object_type for tr in scenario.tracks], dtype=np.int64)
        return cls(states, valid, types)

    @property
    def num_steps(self) -> int:
        return self.states.shape[1]

    def path_length(self) -> np.ndarray:
        """Distance (N,) travelled over consecutive valid steps, m."""
        both = self.valid[:, 1:] & self.valid[:, :-1]
        step = np.linalg.norm(np.diff(self.states[:, :, :2], axis=1), axis=-1)
        return np.where(both, step, 0.0).sum(axis=1)


def _fill_from_api(i: int, tr, states: np.ndarray, valid: np.ndarray) -> None:
    """Row i of states / valid from one Track through the protobuf API (tracks `track_states` cannot
    decode from the wire)."""
    # read `valid` first: invalid states (most steps of many WOMD tracks) stay zero unread
    ok = np.fromiter(map(_VALID, tr.states), dtype=bool, count=len(tr.states))
    valid[i, : len(ok)] = ok
    if ok.any():
        rows = list(map(_STATE_FIELDS, compress(tr.states, ok)))
        states[i, np.flatnonzero(ok)] = np.array(rows, dtype=np.float64)


def choose_ego(tracks: Tracks, sdc_index: int, mode: str, cfg: DataConfig) -> int | None:
    """Track index of the ego: the SDC, or with mode "auto" and a (nearly) parked SDC the vehicle valid at
    every step with the longest path. None when there is no usable SDC and no substitute."""
    if mode not in ("sdc", "auto"):
        raise ValueError(f"ego must be 'sdc' or 'auto', got {mode!r}")
    n = len(tracks.types)
    sdc = sdc_index if 0 <= sdc_index < n else None
    if mode == "sdc":
        return sdc
    paths = tracks.path_length()
    if sdc is not None and paths[sdc] >= cfg.auto_ego_min_path:
        return sdc
    ok = (tracks.types == ObjectType.VEHICLE) & tracks.valid.all(axis=1) & (paths >= cfg.auto_ego_min_path)
    if not ok.any():
        return sdc
    choice = int(np.argmax(np.where(ok, paths, -1.0)))
    logger.info(
        "ego=auto: SDC %s moves %.1f m; using track %d (path %.1f m)",
        sdc,
        paths[sdc] if sdc is not None else float("nan"),
        choice,
        paths[choice],
    )
    return choice


def select_neighbors(tracks: Tracks, ego: int, t: int, k: int) -> np.ndarray:
    """Indices of the k tracks (≠ ego) valid at t nearest to the ego at t (stable by track order)."""
    cand = np.flatnonzero(tracks.valid[:, t])
    cand = cand[cand != ego]
    d = np.linalg.norm(tracks.states[cand, t, :2] - tracks.states[ego, t, :2], axis=1)
    return cand[np.argsort(d, kind="stable")][:k]


def history(tracks: Tracks, index: int, t: int, cfg: DataConfig) -> np.ndarray:
    """States (hist_len, 8) of one track for steps t−hist_len+1 … t (zeros where invalid)."""
    return tracks.states[index, t - cfg.hist_len + 1 : t + 1]


def neighbor_history(tracks: Tracks, neighbors: np.ndarray, t: int, cfg: DataConfig) -> np.ndarray:
    """(num_neighbors, hist_len, 9) raw neighbour rows with the object type column (zeros = absent)."""
    out = np.zeros((cfg.num_neighbors, cfg.hist_len, 9))
    if len(neighbors):
        hist = tracks.states[neighbors, t - cfg.hist_len + 1 : t + 1]
        valid = tracks.valid[neighbors, t - cfg.hist_len + 1 : t + 1]
        out[: len(neighbors), :, :8] = hist
        out[: len(neighbors), :, 8] = np.where(valid, tracks.types[neighbors, None], 0)
    return out


def future(tracks: Tracks, agents: np.ndarray, t: int, cfg: DataConfig) -> np.ndarray:
    """(len(agents), future_len, 5) raw [x, y, heading, vx, vy] for steps t+1 … t+future_len."""
    return tracks.states[agents, t + 1 : t + 1 + cfg.future_len, :5]


def impute(traj: np.ndarray) -> np.ndarray:
    """Fill steps with x == 0 (absent) backwards from the next present step (copy of (..., H, ≥5) rows).

    Velocity and heading are copied from the next present step k; position = x_k − (k − i)·v_k·dt, i.e.
    DIPP's recursive "next position − velocity·0.1". Steps after the last present step stay zero.
    Leading dimensions are independent tracks (vectorised; no loop over tracks or steps).
    """
    out = np.array(traj, dtype=np.float64)
    present = out[..., 0] != 0
    h = out.shape[-2]
    idx = np.where(present, np.arange(h), h)
    nxt = np.flip(np.minimum.accumulate(np.flip(idx, -1), axis=-1), -1)  # next present step ≥ i (h: none)
    fill = ~present & (nxt < h)
    if not fill.any():
        return out
    *lead, step = np.nonzero(fill)
    k = nxt[fill]
    lag = (k - step) * DT
    src = out[(*lead, k)]  # (F, ≥5) rows of the next present steps
    out[(*lead, step, slice(2, 5))] = src[:, 2:5]
    out[(*lead, step, 0)] = src[:, 0] - lag * src[:, 3]
    out[(*lead, step, 1)] = src[:, 1] - lag * src[:, 4]
    return out
