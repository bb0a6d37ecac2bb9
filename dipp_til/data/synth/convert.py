"""Convert a `SynthScenario` to a WOMD `Scenario` protobuf (schema of `dipp_til.data.schema`).

A random rigid transform moves the local scene (junction at the origin) to WOMD-like global
coordinates; map z is a constant elevation and agent center_z sits half a height above it. Invalid
states are all-zero with `valid = False`, as in WOMD.
"""

from __future__ import annotations

import numpy as np

from dipp_til.data import schema
from dipp_til.data.synth.roadmap import Boundary, Lane, Neighbor
from dipp_til.data.synth.scenario import SynthScenario
from dipp_til.data.synth.sim import DT
from dipp_til.types import ObjectType

CURRENT_TIME_INDEX = 10


class _Frame:
    """Local → global rigid transform."""

    def __init__(self, rng: np.random.Generator, elevation: float) -> None:
        self.angle = float(rng.uniform(-np.pi, np.pi))
        self.shift = rng.uniform(-8000.0, 8000.0, 2)
        self.z = elevation
        c, s = np.cos(self.angle), np.sin(self.angle)
        self.rot = np.array([[c, -s], [s, c]])

    def xy(self, pts: np.ndarray) -> np.ndarray:
        return pts @ self.rot.T + self.shift

    def vec(self, v: np.ndarray) -> np.ndarray:
        return v @ self.rot.T


def _points(field, pts: np.ndarray, z: float) -> None:
    for x, y in pts.tolist():
        field.add(x=x, y=y, z=z)


def _boundary(msg, b: Boundary) -> None:
    msg.add(
        lane_start_index=b.start,
        lane_end_index=b.end,
        boundary_feature_id=b.feature_id,
        boundary_type=b.line_type,
    )


def _neighbor(field, n: Neighbor) -> None:
    msg = field.add(
        feature_id=n.feature_id,
        self_start_index=n.self_start,
        self_end_index=n.self_end,
        neighbor_start_index=n.neighbor_start,
        neighbor_end_index=n.neighbor_end,
    )
    for b in n.boundaries:
        _boundary(msg.boundaries, b)


def _lane(feature, lane: Lane, tf: _Frame) -> None:
    msg = feature.lane
    msg.speed_limit_mph = lane.speed_limit_mph
    msg.type = lane.lane_type
    msg.interpolating = lane.interpolating
    _points(msg.polyline, tf.xy(lane.points), tf.z)
    msg.entry_lanes.extend(lane.entry)
    msg.exit_lanes.extend(lane.exit)
    for n in lane.left_neighbors:
        _neighbor(msg.left_neighbors, n)
    for n in lane.right_neighbors:
        _neighbor(msg.right_neighbors, n)
    for b in lane.left_boundaries:
        _boundary(msg.left_boundaries, b)
    for b in lane.right_boundaries:
        _boundary(msg.right_boundaries, b)


def _map(scenario, sc: SynthScenario, tf: _Frame) -> None:
    rm = sc.scene.roadmap
    for fid in rm.order:
        feature = scenario.map_features.add(id=fid)
        if fid in rm.lanes:
            _lane(feature, rm.lanes[fid], tf)
        elif fid in rm.lines:
            line = rm.lines[fid]
            msg = feature.road_edge if line.edge else feature.road_line
            msg.type = line.line_type
            _points(msg.polyline, tf.xy(line.points), tf.z)
        elif fid in rm.areas:
            area = rm.areas[fid]
            msg = feature.crosswalk if area.kind == "crosswalk" else feature.speed_bump
            _points(msg.polygon, tf.xy(area.polygon), tf.z)
        else:
            sign = rm.stop_signs[fid]
            feature.stop_sign.lane.extend(sign.lanes)
            x, y = tf.xy(sign.position[None])[0].tolist()
            feature.stop_sign.position.x, feature.stop_sign.position.y = x, y
            feature.stop_sign.position.z = tf.z


def _signals(scenario, sc: SynthScenario, tf: _Frame) -> None:
    sig = sc.scene.roadmap.signals
    stops = tf.xy(np.stack([s.stop_point for s in sig])).tolist()
    for row in sc.signal_states.tolist():
        dyn = scenario.dynamic_map_states.add()
        for s, state, (x, y) in zip(sig, row, stops):
            ls = dyn.lane_states.add(lane=s.lane_id, state=state)
            ls.stop_point.x, ls.stop_point.y, ls.stop_point.z = x, y, tf.z


def _track(scenario, track_id, obj_type, size, xy, heading, vel, valid, z) -> None:
    track = scenario.tracks.add(id=track_id, object_type=obj_type)
    length, width, height = (float(x) for x in size)
    for (x, y), h, (vx, vy), ok in zip(xy.tolist(), heading.tolist(), vel.tolist(), valid.tolist()):
        if ok:
            track.states.add(
                center_x=x,
                center_y=y,
                center_z=z + height / 2,
                length=length,
                width=width,
                height=height,
                heading=h,
                velocity_x=vx,
                velocity_y=vy,
                valid=True,
            )
        else:
            track.states.add(valid=False)


def _ped_heading(vel: np.ndarray, default: float) -> np.ndarray:
    """Heading (T,) along the velocity while walking, held while standing."""
    speed = np.linalg.norm(vel, axis=1)
    h = np.full(len(vel), default)
    last = default
    for k in range(len(vel)):
        if speed[k] > 0.2:
            last = float(np.arctan2(vel[k, 1], vel[k, 0]))
        h[k] = last
    return h


def _tracks_to_predict(scenario, sc: SynthScenario, order: np.ndarray, ego_row: int) -> None:
    """Up to 4 moving vehicles valid over the whole scene, nearest the ego at the current step."""
    r, t = sc.result, CURRENT_TIME_INDEX
    cand = []
    for i in range(1, len(sc.agents)):
        moved = np.linalg.norm(r.xy[i, -1] - r.xy[i, 0])
        if r.valid[i].all() and moved > 5.0 and sc.agents[i].object_type == int(ObjectType.VEHICLE):
            cand.append((float(np.linalg.norm(r.xy[i, t] - r.xy[0, t])), i))
    for _, i in sorted(cand)[:4]:
        scenario.tracks_to_predict.add(track_index=int(order[i]), difficulty=1)


def to_proto(sc: SynthScenario) -> schema.Scenario:
    """The WOMD `Scenario` message of a synthetic scenario (tracks shuffled; `sdc_track_index` points at
    the ego)."""
    rng = np.random.default_rng(int(sc.scenario_id, 16))
    tf = _Frame(rng, float(rng.uniform(-200.0, 200.0)))
    scenario = schema.Scenario(scenario_id=sc.scenario_id, current_time_index=CURRENT_TIME_INDEX)
    scenario.timestamps_seconds.extend((np.arange(sc.num_steps) * DT).round(6).tolist())
    r, peds = sc.result, sc.peds
    n_veh, n_ped = len(sc.agents), peds.sizes.shape[0]
    order = rng.permutation(n_veh + n_ped)  # row of each agent in `tracks`
    ids = rng.choice(np.arange(100, 5000), n_veh + n_ped, replace=False)
    warm = peds.obstacles.xy.shape[1] - sc.num_steps
    rows = []
    for i, a in enumerate(sc.agents):
        heading = (r.heading[i] + tf.angle + np.pi) % (2 * np.pi) - np.pi
        rows.append((a.object_type, a.size, tf.xy(r.xy[i]), heading, tf.vec(r.vel[i]), r.valid[i]))
    for j in range(n_ped):
        vel = peds.obstacles.vel[j, warm:]
        heading = _ped_heading(vel, float(rng.uniform(-np.pi, np.pi))) + tf.angle
        heading = (heading + np.pi) % (2 * np.pi) - np.pi
        rows.append(
            (
                int(ObjectType.PEDESTRIAN),
                peds.sizes[j],
                tf.xy(peds.obstacles.xy[j, warm:]),
                heading,
                tf.vec(vel),
                sc.ped_valid[j],
            )
        )
    for k in np.argsort(order):
        _track(scenario, int(ids[k]), *rows[k], tf.z)
    scenario.sdc_track_index = int(order[0])
    _tracks_to_predict(scenario, sc, order, int(order[0]))
    _signals(scenario, sc, tf)
    _map(scenario, sc, tf)
    return scenario
