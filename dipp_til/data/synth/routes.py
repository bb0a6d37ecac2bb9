"""Routes: lane-id sequences turned into dense paths with arc length, heading and a speed cap profile."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dipp_til.data.synth import geometry as geo
from dipp_til.data.synth.builder import Scene
from dipp_til.data.synth.styles import DriverStyle

MPH = 0.44704  # m/s per mph
DS = geo.SPACING  # m between route points
BUMP_HALF_LENGTH = 4.0  # m either side of a speed bump where its speed applies


@dataclass
class Route:
    lane_ids: list[int]
    points: np.ndarray  # (n, 2) at ~DS spacing
    heading: np.ndarray  # (n,) rad
    limit: np.ndarray  # (n,) m/s, posted speed limit
    curvature: np.ndarray  # (n,) 1/m, smoothed
    bump: np.ndarray  # (n,) bool, over a speed bump
    stop_s: float  # m along the route of the signal stop line (nan if none)
    signal: int  # index into RoadMap.signals (-1 if none)
    sign_s: float  # m along the route of a stop-sign stop line (nan if none)

    @property
    def length(self) -> float:
        return DS * (len(self.points) - 1)

    def cap(self, style: DriverStyle) -> np.ndarray:
        """Speed cap (n,) [m/s]: style × limit, cornering sqrt(a_lat/κ), speed bumps."""
        cap = style.speed_factor * self.limit
        cap = np.minimum(cap, np.sqrt(style.lat_acc / np.maximum(self.curvature, 1e-4)))
        return np.where(self.bump, np.minimum(cap, style.bump_speed), cap)


def build_route(scene: Scene, lane_ids: list[int], lateral: float = 0.0) -> Route:
    """Concatenate the lanes' polylines (optionally offset `lateral` m to the left) into a route."""
    rm = scene.roadmap
    pts = [rm.lanes[lane_ids[0]].points] + [rm.lanes[i].points[1:] for i in lane_ids[1:]]
    lim = [np.full(len(p), rm.lanes[i].speed_limit_mph * MPH) for p, i in zip(pts, lane_ids)]
    starts = np.cumsum([0] + [len(p) for p in pts])
    dense = np.concatenate(pts)
    if lateral:
        dense = geo.offset(dense, lateral)
    s_raw = geo.arc_length(dense)
    s = np.arange(0.0, s_raw[-1], DS)
    points = np.stack([np.interp(s, s_raw, dense[:, 0]), np.interp(s, s_raw, dense[:, 1])], axis=1)
    limit = np.interp(s, s_raw, np.concatenate(lim))
    kappa = np.convolve(geo.curvature(points), np.ones(9) / 9, mode="same")
    d_bump = np.linalg.norm(points - scene.bump.polygon.mean(axis=0), axis=1)
    signal, stop_s = -1, np.nan
    for k, sig in enumerate(rm.signals):
        if sig.lane_id in lane_ids:
            signal, stop_s = k, float(s_raw[max(starts[lane_ids.index(sig.lane_id)] - 1, 0)])
    sign_s = np.nan
    for sign in rm.stop_signs.values():
        for lane in sign.lanes:
            if lane in lane_ids:
                sign_s = float(s_raw[starts[lane_ids.index(lane) + 1] - 1])
    return Route(
        lane_ids,
        points,
        geo.headings(points),
        limit,
        kappa,
        d_bump < BUMP_HALF_LENGTH,
        stop_s,
        signal,
        sign_s,
    )
