"""Synthetic DIPP frames built in code (docs/FRAME_FORMAT.md), for tests, benchmarks and probes.

The one frame factory of the project; every recipe returns a frame dict with the `FRAME_SHAPES` keys:
- `random_frame(seed)`: standard-normal arrays (loader and file-format tests; not a plausible scene);
- `road_frame(rng)`: ego at the origin heading +x on a straight 3-lane road, 2–5 random neighbours
  (`write_tiny_frames`, the `tiny_frames` test fixture);
- `style_frame(v0, accel, curvature, ...)`: an ego future with a chosen speed profile and turn, for the
  style features, user sets and fine-tuning (`write_style_frames`);
- `turning_frame(speed, turn_rate, red_at)`: an ego at constant speed and yaw rate, three neighbours, an
  optional red-light stop (`write_turning_frames`, the evaluation tests).
All share the time axes, the ego box and the reference-line layout (from 20 m behind the ego, 0.1 m rows);
`save_frames` writes any of them as float32 `.npz` files.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from dipp_til.types import DT, FRAME_SHAPES, FUTURE_LEN, HIST_LEN, REF_LINE_LEN

HIST_T = np.arange(-(HIST_LEN - 1), 1) * DT  # (20,) s, the current step last
FUTURE_T = np.arange(1, FUTURE_LEN + 1) * DT  # (50,) s
REF_S = -20.0 + 0.1 * np.arange(REF_LINE_LEN)  # (1200,) m along the line, the ego at row 200
EGO_SIZE = (4.5, 2.0, 1.5)  # length, width, height (m)
VEHICLE = (4.5, 2.0, 1.5, 1)  # neighbour size + type (1 = vehicle)


def blank_frame(dtype: type = np.float64) -> dict[str, np.ndarray]:
    """All-zero arrays of `FRAME_SHAPES` (zeros are DIPP's "missing")."""
    return {k: np.zeros(shape, dtype=dtype) for k, shape in FRAME_SHAPES.items()}


def random_frame(seed: int) -> dict[str, np.ndarray]:
    """Standard-normal float32 arrays of `FRAME_SHAPES` (seeded)."""
    rng = np.random.default_rng(seed)
    return {k: rng.standard_normal(shape).astype(np.float32) for k, shape in FRAME_SHAPES.items()}


def save_frames(frames: Iterable[tuple[Path, dict[str, np.ndarray]]]) -> list[Path]:
    """Write each (path, frame) as a compressed float32 `.npz` (folders created); returns the paths."""
    paths = []
    for path, frame in frames:
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(path, **{k: v.astype(np.float32) for k, v in frame.items()})
        paths.append(path)
    return paths


def _motion(x0, y0, v, a, heading, t) -> np.ndarray:
    """(T, 5) [x, y, θ, vx, vy] at constant acceleration `a` along a fixed heading."""
    s = v * t + 0.5 * a * t**2
    speed = v + a * t
    return np.stack(
        [
            x0 + s * np.cos(heading),
            y0 + s * np.sin(heading),
            np.full_like(t, heading),
            speed * np.cos(heading),
            speed * np.sin(heading),
        ],
        axis=-1,
    )


def _road_lanes(x0: float, heading: float) -> np.ndarray:
    """(6, 100, 17) three lanes (y = 0, 3.5, -3.5 m) starting 0.25 m ahead of x0, 1 m apart."""
    out = np.zeros((6, 100, 17))
    d = 0.25 + np.arange(100) * 1.0
    for j, ly in enumerate((0.0, 3.5, -3.5)):
        x = x0 + d * np.cos(heading)
        out[j, :, 0], out[j, :, 1], out[j, :, 2] = x, ly, heading
        out[j, :, 3:6] = np.stack([x, np.full(100, ly + 1.75), np.full(100, heading)], -1)
        out[j, :, 6:9] = np.stack([x, np.full(100, ly - 1.75), np.full(100, heading)], -1)
        out[j, :, 9], out[j, :, 10], out[j, :, 11], out[j, :, 12] = 13.4, 2, 6, 6
    return out


def road_frame(rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Ego at the origin heading +x on a straight 3-lane road (lanes y = -3.5, 0, 3.5 m), speed 2–12 m/s
    with a constant acceleration; 2–5 valid vehicle / cyclist neighbours at constant velocity (small random
    heading); lanes start ahead of each agent; one crosswalk 40 m ahead; a straight ref line (info 13.4 m/s,
    1 on the crosswalk); GT futures follow the histories' motion. float64."""
    f = blank_frame()
    v0, a0 = rng.uniform(2.0, 12.0), rng.uniform(-0.3, 0.8)
    f["ego"][:, :5] = _motion(0.0, 0.0, v0, a0, 0.0, HIST_T)
    f["ego"][:, 5:8] = EGO_SIZE
    f["gt_future_states"][0] = _motion(0.0, 0.0, v0, a0, 0.0, FUTURE_T)
    f["map_lanes"][0] = _road_lanes(0.0, 0.0)
    for n in range(int(rng.integers(2, 6))):
        x0, y0 = rng.uniform(-30.0, 40.0), rng.choice([-3.5, 3.5]) + rng.normal(0.0, 0.2)
        kind = 1 if rng.random() < 0.8 else 3
        v, a, h = rng.uniform(0.5, 12.0), rng.uniform(-0.2, 0.2), rng.normal(0.0, 0.02)
        f["neighbors"][n, :, :5] = _motion(x0, y0, v, a, h, HIST_T)
        f["neighbors"][n, :, 5:9] = VEHICLE if kind == 1 else (1.8, 0.6, 1.7, kind)
        f["gt_future_states"][n + 1] = _motion(x0, y0, v, a, h, FUTURE_T)
        f["map_lanes"][n + 1] = _road_lanes(x0, 0.0)
    ring = np.linspace(0.0, 2 * np.pi, 100)
    f["map_crosswalks"][0, 0] = np.stack([40 + 2 * np.cos(ring), 6 * np.sin(ring), ring], -1)
    f["ref_line"][:, 0] = REF_S
    f["ref_line"][:, 4] = np.where(np.abs(f["ref_line"][:, 0] - 40.0) < 2.0, 1.0, 13.4)
    return f


def write_tiny_frames(out_dir: Path, num_frames: int = 16, seed: int = 0) -> list[Path]:
    """`num_frames` road frames (one rng of `seed`) as `tiny{seed:02d}{i:04d}_{t}.npz`, float32."""
    rng = np.random.default_rng(seed)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    names = [out_dir / f"tiny{seed:02d}{i:04d}_{20 + 10 * (i % 13)}.npz" for i in range(num_frames)]
    return save_frames((path, road_frame(rng)) for path in names)


def style_frame(
    v0: float,
    accel: float = 0.0,
    curvature: float = 0.0,
    turn_length: float = 0.0,
    offset: float = 0.0,
    v_lim: float = 13.4,
) -> dict[str, np.ndarray]:
    """One frame (float64) with a path-following ego.

    The path (and the ref line, 20 m behind to 100 m ahead) is straight along +x before s = 0, then has
    constant `curvature` (1/m) for `turn_length` m, then is straight again. The ego future moves along
    it with s(t) = v0·t + a·t²/2 (speed clamped ≥ 0), displaced laterally by `offset` m; GT velocities
    are speed·(cos θ, sin θ). Two vehicles drive 20 m and 30 m behind the ego (never interactive).
    """
    f = blank_frame()
    fine = np.arange(-20.0, 130.0, 0.01)
    heading = curvature * np.clip(fine, 0.0, turn_length)
    px = -20.0 + np.concatenate([[0.0], np.cumsum(np.cos(heading[:-1]) * 0.01)])
    py = np.concatenate([[0.0], np.cumsum(np.sin(heading[:-1]) * 0.01)])

    def at(s):
        x, y, h = np.interp(s, fine, px), np.interp(s, fine, py), np.interp(s, fine, heading)
        return x - offset * np.sin(h), y + offset * np.cos(h), h

    t = FUTURE_T
    speed = np.maximum(v0 + accel * t, 0.0)
    s = np.concatenate([[0.0], np.cumsum(speed * 0.1)])[1:]
    x, y, h = at(s)
    f["gt_future_states"][0] = np.stack([x, y, h, speed * np.cos(h), speed * np.sin(h)], -1)
    hist = HIST_T
    hx, hy, hh = at(v0 * hist)
    f["ego"][:, :5] = np.stack([hx, hy, hh, np.full(20, v0), np.zeros(20)], -1)
    f["ego"][:, 5:8] = EGO_SIZE
    for n, gap in enumerate((20.0, 30.0)):
        f["neighbors"][n, :, :5] = np.stack(
            [hist * v0 - gap, np.zeros(20), np.zeros(20), np.full(20, v0), np.zeros(20)], -1
        )
        f["neighbors"][n, :, 5:9] = VEHICLE
        f["gt_future_states"][n + 1, :, :4] = np.stack(
            [t * v0 - gap, np.zeros(50), np.zeros(50), np.full(50, v0)], -1
        )
    rs = REF_S
    rx, ry, rh = (
        at(rs)
        if offset == 0.0
        else (np.interp(rs, fine, px), np.interp(rs, fine, py), np.interp(rs, fine, heading))
    )
    f["ref_line"] = np.stack([rx, ry, rh, np.zeros(REF_LINE_LEN), np.full(REF_LINE_LEN, v_lim)], -1)
    lane_s = 0.25 + np.arange(100)
    lx, ly, lh = np.interp(lane_s, fine, px), np.interp(lane_s, fine, py), np.interp(lane_s, fine, heading)
    f["map_lanes"][0, 0, :, :3] = np.stack([lx, ly, lh], -1)
    f["map_lanes"][0, 0, :, 9] = v_lim
    for n in range(2):
        f["map_lanes"][n + 1, 0, :, :3] = np.stack([lane_s - 25.0, np.zeros(100), np.zeros(100)], -1)
    return f


def write_style_frames(out_dir: Path, specs: list[dict], prefix: str = "style") -> list[Path]:
    """One frame per spec (keyword arguments of `style_frame`) as `{prefix}{i:04d}_20.npz`, float32."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    return save_frames(
        (out_dir / f"{prefix}{i:04d}_20.npz", style_frame(**spec)) for i, spec in enumerate(specs)
    )


def turning_frame(
    speed: float, turn_rate: float, red_at: float | None = None, seed: int = 0
) -> dict[str, np.ndarray]:
    """Ego driving at `speed` m/s with yaw rate `turn_rate` rad/s over the future, a straight ref line
    along +x (10 m/s limit, optional red-light stop `red_at` m ahead), three neighbours. float32."""
    rng = np.random.default_rng(seed)
    arrays = blank_frame(np.float32)
    ego = arrays["ego"]
    ego[:, 0] = speed * HIST_T
    ego[:, 3] = speed
    ego[:, 5:8] = EGO_SIZE
    t = FUTURE_T
    heading = turn_rate * t
    x = np.cumsum(speed * np.cos(heading) * 0.1)
    y = np.cumsum(speed * np.sin(heading) * 0.1)
    gt = arrays["gt_future_states"]
    gt[0] = np.stack([x, y, heading, speed * np.cos(heading), speed * np.sin(heading)], axis=-1)
    for i, (dx, dy, v) in enumerate([(15.0, 0.0, speed), (-12.0, 3.5, 6.0), (30.0, -3.5, 4.0)]):
        dx += rng.normal(0, 0.5)
        nb = arrays["neighbors"][i]
        nb[:, 0] = dx + v * HIST_T
        nb[:, 1] = dy
        nb[:, 3] = v
        nb[:, 5:9] = VEHICLE
        gt[i + 1, :, 0] = dx + v * t
        gt[i + 1, :, 1] = dy
        gt[i + 1, :, 3] = v
    ref = arrays["ref_line"]
    ref[:, 0] = REF_S
    ref[:, 4] = 10.0
    if red_at is not None:
        ref[200 + int(round(red_at / 0.1)), 4] = 0.0
    lanes = arrays["map_lanes"]
    for lane, offset in enumerate((0.0, 3.5, -3.5)):
        lanes[0, lane, :, 0] = np.linspace(0.5, 80.0, 100)
        lanes[0, lane, :, 1] = offset
        lanes[0, lane, :, 9] = 10.0
        lanes[0, lane, :, 11] = 9 if lane == 1 else 2
    arrays["map_crosswalks"][0, 0, :, 0] = 40.0 + 2.0 * np.cos(np.linspace(0, 2 * math.pi, 100))
    arrays["map_crosswalks"][0, 0, :, 1] = 6.0 * np.sin(np.linspace(0, 2 * math.pi, 100))
    return arrays


def write_turning_frames(root: Path, n: int, seed: int = 0) -> list[Path]:
    """n turning frames `scn{i:03d}_20.npz` alternating straight and turning egos with varied speeds
    (a red light 15 m ahead in every third)."""
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    frames = []
    for i in range(n):
        speed = float(rng.uniform(4.0, 12.0))
        turn = 0.0 if i % 2 == 0 else float(rng.choice([-1, 1]) * rng.uniform(0.25, 0.4))
        red = 15.0 if i % 3 == 0 else None
        frames.append((root / f"scn{i:03d}_20.npz", turning_frame(speed, turn, red, seed=i)))
    return save_frames(frames)
