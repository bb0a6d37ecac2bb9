"""Shared pytest fixtures. Engineers add fixtures here with small edits (one section each)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
WOMD_DIR = SHARED / "data" / "womd"

# Keep the suite stable on the 2-core CI machine.
torch.set_num_threads(max(1, min(2, os.cpu_count() or 1)))


@pytest.fixture(scope="session")
def womd_dir() -> Path:
    """Folder of the two real WOMD scenarios (../shared/data/womd); skips when absent."""
    if not WOMD_DIR.is_dir() or not any(WOMD_DIR.glob("*.tfrecord")):
        pytest.skip("real WOMD samples not available (../shared/data/womd)")
    return WOMD_DIR


# ---------------------------------------------------------------------------------------------
# Tiny synthetic frames (learning engineer). Reusable by fine-tuning / evaluation tests.
# ---------------------------------------------------------------------------------------------
def write_tiny_frames(out_dir: Path, num_frames: int = 16, seed: int = 0) -> list[Path]:
    """Write `num_frames` random-but-plausible DIPP frames (`{scenario}_{t}.npz`, float32) to out_dir.

    Ego at the origin heading +x on a straight 3-lane road (lanes y = -3.5, 0, 3.5 m), speed 2-12 m/s
    with a constant acceleration; 2-5 valid vehicle/cyclist neighbours (heights ≠ 0) at constant
    velocity (small random heading); lanes start ahead of each agent (first x ≠ 0); one crosswalk
    40 m ahead; straight ref line from x = -20 m (1200 rows at 0.1 m, info = 13.4 m/s, 1 on the
    crosswalk); GT futures follow the same motion as the histories.
    """
    import numpy as np

    from dipp_til.types import FRAME_SHAPES

    rng = np.random.default_rng(seed)
    out_dir.mkdir(parents=True, exist_ok=True)
    hist_t = np.arange(-19, 1) * 0.1
    fut_t = np.arange(1, 51) * 0.1
    paths = []

    def motion(x0, y0, v, a, heading, t):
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

    def lanes_for(x0, heading):
        out = np.zeros((6, 100, 17))
        d = 0.25 + np.arange(100) * 1.0
        for j, ly in enumerate((0.0, 3.5, -3.5)):
            x = x0 + d * np.cos(heading)
            out[j, :, 0], out[j, :, 1], out[j, :, 2] = x, ly, heading
            out[j, :, 3:6] = np.stack([x, np.full(100, ly + 1.75), np.full(100, heading)], -1)
            out[j, :, 6:9] = np.stack([x, np.full(100, ly - 1.75), np.full(100, heading)], -1)
            out[j, :, 9], out[j, :, 10], out[j, :, 11], out[j, :, 12] = 13.4, 2, 6, 6
        return out

    for i in range(num_frames):
        f = {k: np.zeros(shape) for k, shape in FRAME_SHAPES.items()}
        v0, a0 = rng.uniform(2.0, 12.0), rng.uniform(-0.3, 0.8)
        f["ego"][:, :5] = motion(0.0, 0.0, v0, a0, 0.0, hist_t)
        f["ego"][:, 5:8] = (4.5, 2.0, 1.5)
        f["gt_future_states"][0] = motion(0.0, 0.0, v0, a0, 0.0, fut_t)
        f["map_lanes"][0] = lanes_for(0.0, 0.0)
        for n in range(int(rng.integers(2, 6))):
            x0, y0 = rng.uniform(-30.0, 40.0), rng.choice([-3.5, 3.5]) + rng.normal(0.0, 0.2)
            kind = 1 if rng.random() < 0.8 else 3
            v, a, h = rng.uniform(0.5, 12.0), rng.uniform(-0.2, 0.2), rng.normal(0.0, 0.02)
            f["neighbors"][n, :, :5] = motion(x0, y0, v, a, h, hist_t)
            f["neighbors"][n, :, 5:9] = (4.5, 2.0, 1.5, kind) if kind == 1 else (1.8, 0.6, 1.7, kind)
            f["gt_future_states"][n + 1] = motion(x0, y0, v, a, h, fut_t)
            f["map_lanes"][n + 1] = lanes_for(x0, 0.0)
        ring = np.linspace(0.0, 2 * np.pi, 100)
        f["map_crosswalks"][0, 0] = np.stack([40 + 2 * np.cos(ring), 6 * np.sin(ring), ring], -1)
        f["ref_line"][:, 0] = -20.0 + 0.1 * np.arange(1200)
        f["ref_line"][:, 4] = np.where(np.abs(f["ref_line"][:, 0] - 40.0) < 2.0, 1.0, 13.4)
        path = out_dir / f"tiny{seed:02d}{i:04d}_{20 + 10 * (i % 13)}.npz"
        np.savez_compressed(path, **{k: v.astype(np.float32) for k, v in f.items()})
        paths.append(path)
    return paths


@pytest.fixture(scope="session")
def tiny_frames(tmp_path_factory) -> Path:
    """A folder of 16 tiny synthetic frames (see `write_tiny_frames`); shared, do not modify."""
    out = tmp_path_factory.mktemp("tiny_frames")
    write_tiny_frames(out, num_frames=16, seed=0)
    return out


# ---------------------------------------------------------------------------------------------
# Style frames (PP-TIL engineer): frames whose ego future has a chosen speed profile and turn.
# ---------------------------------------------------------------------------------------------
def style_frame(
    v0: float,
    accel: float = 0.0,
    curvature: float = 0.0,
    turn_length: float = 0.0,
    offset: float = 0.0,
    v_lim: float = 13.4,
):
    """One frame dict (FRAME_SHAPES, float64) with a path-following ego.

    The path (and the ref line, 20 m behind to 100 m ahead) is straight along +x before s = 0, then has
    constant `curvature` (1/m) for `turn_length` m, then is straight again. The ego future moves along
    it with s(t) = v0·t + a·t²/2 (speed clamped ≥ 0), displaced laterally by `offset` m; GT velocities
    are speed·(cos θ, sin θ). Two vehicles drive 20 m and 30 m behind the ego (never interactive).
    """
    import numpy as np

    from dipp_til.types import FRAME_SHAPES

    f = {k: np.zeros(shape) for k, shape in FRAME_SHAPES.items()}
    fine = np.arange(-20.0, 130.0, 0.01)
    heading = curvature * np.clip(fine, 0.0, turn_length)
    px = -20.0 + np.concatenate([[0.0], np.cumsum(np.cos(heading[:-1]) * 0.01)])
    py = np.concatenate([[0.0], np.cumsum(np.sin(heading[:-1]) * 0.01)])

    def at(s):
        x, y, h = np.interp(s, fine, px), np.interp(s, fine, py), np.interp(s, fine, heading)
        return x - offset * np.sin(h), y + offset * np.cos(h), h

    t = np.arange(1, 51) * 0.1
    speed = np.maximum(v0 + accel * t, 0.0)
    s = np.concatenate([[0.0], np.cumsum(speed * 0.1)])[1:]
    x, y, h = at(s)
    f["gt_future_states"][0] = np.stack([x, y, h, speed * np.cos(h), speed * np.sin(h)], -1)
    hist = np.arange(-19, 1) * 0.1
    hx, hy, hh = at(v0 * hist)
    f["ego"][:, :5] = np.stack([hx, hy, hh, np.full(20, v0), np.zeros(20)], -1)
    f["ego"][:, 5:8] = (4.5, 2.0, 1.5)
    for n, gap in enumerate((20.0, 30.0)):
        f["neighbors"][n, :, :5] = np.stack(
            [hist * v0 - gap, np.zeros(20), np.zeros(20), np.full(20, v0), np.zeros(20)], -1
        )
        f["neighbors"][n, :, 5:9] = (4.5, 2.0, 1.5, 1)
        f["gt_future_states"][n + 1, :, :4] = np.stack(
            [t * v0 - gap, np.zeros(50), np.zeros(50), np.full(50, v0)], -1
        )
    rs = -20.0 + 0.1 * np.arange(1200)
    rx, ry, rh = (
        at(rs)
        if offset == 0.0
        else (np.interp(rs, fine, px), np.interp(rs, fine, py), np.interp(rs, fine, heading))
    )
    f["ref_line"] = np.stack([rx, ry, rh, np.zeros(1200), np.full(1200, v_lim)], -1)
    lane_s = 0.25 + np.arange(100)
    lx, ly, lh = np.interp(lane_s, fine, px), np.interp(lane_s, fine, py), np.interp(lane_s, fine, heading)
    f["map_lanes"][0, 0, :, :3] = np.stack([lx, ly, lh], -1)
    f["map_lanes"][0, 0, :, 9] = v_lim
    for n in range(2):
        f["map_lanes"][n + 1, 0, :, :3] = np.stack([lane_s - 25.0, np.zeros(100), np.zeros(100)], -1)
    return f


def write_style_frames(out_dir: Path, specs: list[dict], prefix: str = "style") -> list[Path]:
    """Write one frame per spec (keyword arguments of `style_frame`) as `{prefix}{i:04d}_20.npz`."""
    import numpy as np

    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for i, spec in enumerate(specs):
        path = out_dir / f"{prefix}{i:04d}_20.npz"
        np.savez_compressed(path, **{k: v.astype(np.float32) for k, v in style_frame(**spec).items()})
        paths.append(path)
    return paths
