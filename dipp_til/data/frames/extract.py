"""Scenario → DIPP frames: orchestration of agents, lanes, crosswalks, route, normalisation.

Per scenario (once): map → `MapData`, tracks → `Tracks`, ego choice, the ego's whole-log `Route`.
Per frame at t = first_step, first_step + stride, … while t < num_steps − future_len:
1. ego valid and finite at t; 2. reference line around the ego; 3. the 10 nearest neighbours valid at t;
4. lanes and crosswalks of the ego (type vehicle) and of each neighbour; 5. ground truth; 6. everything
to the ego frame (neighbours imputed first); 7. float32, finite check.
Skips never raise: they yield `FrameResult(arrays=None, skip_reason=...)`.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from dataclasses import dataclass, replace

import numpy as np

from dipp_til.config import DataConfig
from dipp_til.data.frames import geometry as geo
from dipp_til.data.frames.agents import (
    Tracks,
    choose_ego,
    future,
    history,
    impute,
    neighbor_history,
    select_neighbors,
)
from dipp_til.data.frames.crosswalks import agents_crosswalks
from dipp_til.data.frames.lanes import frame_lanes
from dipp_til.data.frames.map_data import MapData
from dipp_til.data.frames.route import Route, RouteError
from dipp_til.data.frames.wire import ScenarioWire
from dipp_til.types import FRAME_SHAPES, ObjectType

logger = logging.getLogger(__name__)

# Stable skip reasons (counted by `process`).
NO_SDC = "no_sdc"
TOO_SHORT = "too_short"
EGO_INVALID = "ego_invalid"
NONFINITE = "nonfinite_state"
NO_LANE = "no_lane"
NO_ROUTE = "no_route"


@dataclass
class FrameResult:
    """One frame: arrays keyed as `types.FRAME_SHAPES` (float32), or None with a skip reason."""

    frame_id: str
    t: int
    arrays: dict[str, np.ndarray] | None
    skip_reason: str | None


def frame_steps(num_steps: int, cfg: DataConfig) -> list[int]:
    """Current steps t = first_step, first_step + stride, … while t < num_steps − future_len."""
    return list(range(cfg.first_step, num_steps - cfg.future_len, cfg.stride))


@dataclass
class _Context:
    """Per-scenario state shared by its frames."""

    map: MapData
    tracks: Tracks
    ego: int
    route: Route | None
    route_error: str | None


def _context(scenario, cfg: DataConfig, ego_mode: str, record: bytes | None = None) -> _Context | str:
    wire = ScenarioWire.of(scenario, record) if record is not None else None
    tracks = Tracks.from_scenario(scenario, wire)
    ego = choose_ego(tracks, int(scenario.sdc_track_index), ego_mode, cfg)
    if ego is None:
        return NO_SDC
    m = MapData.from_scenario(scenario, wire)
    xyh = tracks.states[ego, :, :3]
    valid = tracks.valid[ego] & np.isfinite(xyh).all(axis=1)
    try:
        return _Context(m, tracks, ego, Route.build(xyh, valid, m, cfg), None)
    except RouteError as exc:
        return _Context(m, tracks, ego, None, str(exc))


def _agent_maps(ctx: _Context, neighbors: np.ndarray, t: int, cfg: DataConfig) -> tuple[np.ndarray, ...]:
    """World-frame lanes (11, 6, 100, 17), crosswalks (11, 4, 100, 3) and the ego's sequence count."""
    lanes = np.zeros((1 + cfg.num_neighbors, cfg.num_lanes, cfg.num_map_points, 17))
    cws = np.zeros((1 + cfg.num_neighbors, cfg.num_crosswalks, cfg.num_map_points, 3))
    signals = ctx.map.signal_table(t)
    index = np.concatenate([[ctx.ego], neighbors]).astype(np.int64)
    types = [int(ObjectType.VEHICLE)] + [int(ctx.tracks.types[i]) for i in neighbors]
    # upstream searches around the poses as stored in its float32 agent arrays
    poses = ctx.tracks.states[index, t, :3].astype(np.float32).astype(np.float64)
    counts = frame_lanes(poses, types, ctx.map, signals, cfg, lanes)
    cws[: len(poses)] = agents_crosswalks(poses, ctx.map, cfg)
    return lanes, cws, counts[0]


def _frame(ctx: _Context, t: int, cfg: DataConfig) -> dict[str, np.ndarray] | str:
    tr = ctx.tracks
    if not tr.valid[ctx.ego, t]:
        return EGO_INVALID
    ego = history(tr, ctx.ego, t, cfg)
    if not np.isfinite(ego).all():
        return NONFINITE
    if ctx.route is None:
        logger.debug("frame t=%d: %s", t, ctx.route_error)
        return NO_ROUTE
    pose = tr.states[ctx.ego, t, :3]
    try:
        ref_line = ctx.route.ref_line(pose, t, ctx.map, cfg)
    except RouteError as exc:
        logger.debug("frame t=%d: %s", t, exc)
        return NO_ROUTE
    nbrs = select_neighbors(tr, ctx.ego, t, cfg.num_neighbors)
    lanes, cws, ego_lanes = _agent_maps(ctx, nbrs, t, cfg)
    if ego_lanes == 0:
        return NO_LANE
    neighbors = neighbor_history(tr, nbrs, t, cfg)
    gt = np.zeros((1 + cfg.num_neighbors, cfg.future_len, 5))
    fut = future(tr, np.concatenate([[ctx.ego], nbrs]).astype(np.int64), t, cfg)
    gt[: 1 + len(nbrs), : fut.shape[1]] = fut  # zero padding past the end of the log (closed loop only)
    return _normalise(ego, neighbors, lanes, cws, ref_line, gt, pose, len(nbrs))


def _normalise(ego, neighbors, lanes, cws, ref_line, gt, pose, num_nbrs: int) -> dict[str, np.ndarray] | str:
    """Everything into the ego frame at `pose` (upstream DIPP data_process.py, normalisation); float32."""
    center, angle = pose[:2], float(pose[2])
    ego = geo.normalise_agents(ego, center, angle)
    neighbors[:num_nbrs, :, :5] = impute(neighbors[:num_nbrs, :, :5])
    neighbors[:num_nbrs] = geo.normalise_agents(neighbors[:num_nbrs], center, angle)
    gt[: 1 + num_nbrs] = geo.normalise_agents(gt[: 1 + num_nbrs], center, angle)
    arrays = {
        "ego": ego,
        "neighbors": neighbors,
        "map_lanes": geo.normalise_polylines(lanes, center, angle, np.float32),
        "map_crosswalks": geo.normalise_polylines(cws, center, angle, np.float32),
        "ref_line": geo.normalise_ref_line(ref_line, center, angle),
        "gt_future_states": gt,
    }
    arrays = {k: np.ascontiguousarray(v, dtype=np.float32) for k, v in arrays.items()}
    for key, shape in FRAME_SHAPES.items():
        if arrays[key].shape != shape:
            raise ValueError(f"{key}: shape {arrays[key].shape} != {shape}")
    if not all(np.isfinite(v).all() for v in arrays.values()):
        return NONFINITE
    return arrays


def scenario_context(
    scenario, config: DataConfig = DataConfig(), ego: str = "sdc", record: bytes | None = None
) -> _Context | str:
    """The per-scenario state of `scenario_frames` (map, tracks, ego, logged route), or a skip reason."""
    _check_record(record)
    return _context(scenario, config, ego, record)


def frame_at(ctx: _Context, t: int, config: DataConfig = DataConfig()) -> dict[str, np.ndarray] | str:
    """The frame arrays at step t (as `FrameResult.arrays`) or a skip reason (the `process` code path)."""
    return _frame(ctx, t, config)


def with_ego_history(ctx: _Context, t: int, ego_history: np.ndarray) -> _Context:
    """Closed-loop hook: a copy of ctx whose ego track holds `ego_history` (H, 8) world-frame states at
    steps t−H+1 … t (all valid) instead of the log. A frame at t then takes its neighbours around, and
    normalises everything to, the last row; the route stays the one built from the logged track."""
    states, valid = ctx.tracks.states.copy(), ctx.tracks.valid.copy()
    states[ctx.ego, t - len(ego_history) + 1 : t + 1] = ego_history
    valid[ctx.ego, t - len(ego_history) + 1 : t + 1] = True
    return replace(ctx, tracks=Tracks(states, valid, ctx.tracks.types))


def _check_record(record) -> None:
    if record is not None and not isinstance(record, (bytes, bytearray, memoryview)):
        raise TypeError(f"record must be the scenario's record bytes or None, got {type(record).__name__}")


def _error_reason(exc: Exception) -> str:
    return f"error:{type(exc).__name__}"


def scenario_frames(
    scenario, config: DataConfig = DataConfig(), ego: str = "sdc", record: bytes | None = None
) -> Iterator[FrameResult]:
    """Yield one `FrameResult` per current step of a `Scenario`; never raises on bad data.

    ego: "sdc" (the scenario's SDC) or "auto" (a moving vehicle when the SDC barely moves).
    record: the record bytes the scenario was parsed from (unmodified since), if at hand: its tracks and
    polylines are then decoded from them (`wire.ScenarioWire`) instead of from a serialisation (the same
    frames, faster). Other bytes with as many tracks and features would be decoded as they are.
    A scenario too short for any frame yields one skipped result at t = first_step ("too_short").
    An unexpected exception becomes the skip reason "error:<ExceptionName>" (logged with traceback).
    """
    if ego not in ("sdc", "auto"):
        raise ValueError(f"ego must be 'sdc' or 'auto', got {ego!r}")
    _check_record(record)
    sid = scenario.scenario_id
    num_steps = max((len(tr.states) for tr in scenario.tracks), default=0)
    steps = frame_steps(num_steps, config)
    if not steps:
        yield FrameResult(f"{sid}_{config.first_step}", config.first_step, None, TOO_SHORT)
        return
    try:
        ctx = _context(scenario, config, ego, record)
    except Exception as exc:  # noqa: BLE001 — a broken scenario must not stop processing
        logger.warning(
            "scenario %s: %s while building the map/tracks", sid, _error_reason(exc), exc_info=True
        )
        ctx = _error_reason(exc)
    for t in steps:
        frame_id = f"{sid}_{t}"
        if isinstance(ctx, str):
            yield FrameResult(frame_id, t, None, ctx)
            continue
        try:
            out = _frame(ctx, t, config)
        except Exception as exc:  # noqa: BLE001 — counted as a skip, never raised
            logger.warning("frame %s: %s", frame_id, _error_reason(exc), exc_info=True)
            out = _error_reason(exc)
        if isinstance(out, str):
            yield FrameResult(frame_id, t, None, out)
        else:
            yield FrameResult(frame_id, t, out, None)
