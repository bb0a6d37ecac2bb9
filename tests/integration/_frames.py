"""Tiny hand-built frames (DIPP .npz contract) for the evaluation integration tests."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from dipp_til.types import FRAME_SHAPES


def make_frame(
    speed: float, turn_rate: float, red_at: float | None = None, seed: int = 0
) -> dict[str, np.ndarray]:
    """Ego driving at `speed` m/s with yaw rate `turn_rate` rad/s over the future, a straight ref line
    along +x (10 m/s limit, optional red-light stop `red_at` m ahead), three neighbours."""
    rng = np.random.default_rng(seed)
    arrays = {k: np.zeros(s, dtype=np.float32) for k, s in FRAME_SHAPES.items()}
    t_hist = np.arange(-19, 1) * 0.1
    ego = arrays["ego"]
    ego[:, 0] = speed * t_hist
    ego[:, 3] = speed
    ego[:, 5:8] = (4.5, 2.0, 1.5)
    t = np.arange(1, 51) * 0.1
    heading = turn_rate * t
    x = np.cumsum(speed * np.cos(heading) * 0.1)
    y = np.cumsum(speed * np.sin(heading) * 0.1)
    gt = arrays["gt_future_states"]
    gt[0] = np.stack([x, y, heading, speed * np.cos(heading), speed * np.sin(heading)], axis=-1)
    for i, (dx, dy, v) in enumerate([(15.0, 0.0, speed), (-12.0, 3.5, 6.0), (30.0, -3.5, 4.0)]):
        dx += rng.normal(0, 0.5)
        nb = arrays["neighbors"][i]
        nb[:, 0] = dx + v * t_hist
        nb[:, 1] = dy
        nb[:, 3] = v
        nb[:, 5:9] = (4.5, 2.0, 1.5, 1)
        gt[i + 1, :, 0] = dx + v * t
        gt[i + 1, :, 1] = dy
        gt[i + 1, :, 3] = v
    s = -20.0 + 0.1 * np.arange(1200)
    ref = arrays["ref_line"]
    ref[:, 0] = s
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


def write_frames(root: Path, n: int, seed: int = 0) -> list[Path]:
    """n frames alternating straight and turning egos with varied speeds; returns the paths."""
    root.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    paths = []
    for i in range(n):
        speed = float(rng.uniform(4.0, 12.0))
        turn = 0.0 if i % 2 == 0 else float(rng.choice([-1, 1]) * rng.uniform(0.25, 0.4))
        red = 15.0 if i % 3 == 0 else None
        path = root / f"scn{i:03d}_20.npz"
        np.savez_compressed(path, **make_frame(speed, turn, red, seed=i))
        paths.append(path)
    return paths
