"""The library's frame factory: contract-valid files, the scene each recipe promises, seeded."""

from __future__ import annotations

import numpy as np
import torch

from dipp_til.data import frame_factory as ff
from dipp_til.data.dataset import load_frame
from dipp_til.style.classify import classify_ground_truth
from dipp_til.types import FRAME_SHAPES, FrameClass


def _classes(frames: list[dict[str, np.ndarray]]) -> list[int]:
    gt = torch.as_tensor(np.stack([f["gt_future_states"] for f in frames]), dtype=torch.float32)
    return classify_ground_truth(gt).tolist()


def test_every_writer_gives_loadable_contract_frames(tmp_path):
    paths = ff.write_tiny_frames(tmp_path / "tiny", num_frames=3, seed=4)
    paths += ff.write_style_frames(
        tmp_path / "style", [dict(v0=5.0), dict(v0=6.0, curvature=0.05, turn_length=20)]
    )
    paths += ff.write_turning_frames(tmp_path / "turn", 3, seed=1)
    paths += ff.save_frames([(tmp_path / "rand" / "r_20.npz", ff.random_frame(0))])
    assert [p.name for p in paths[3:5]] == ["style0000_20.npz", "style0001_20.npz"]
    assert [p.name for p in paths[5:8]] == ["scn000_20.npz", "scn001_20.npz", "scn002_20.npz"]
    for path in paths:
        frame = load_frame(path)  # raises on a wrong key, shape, dtype or a non-finite value
        assert {k: v.shape for k, v in frame.items()} == FRAME_SHAPES


def test_recipes_are_seeded():
    a, b = ff.road_frame(np.random.default_rng(3)), ff.road_frame(np.random.default_rng(3))
    assert all(np.array_equal(a[k], b[k]) for k in a)
    c = ff.road_frame(np.random.default_rng(4))
    assert not np.array_equal(a["neighbors"], c["neighbors"])
    assert np.array_equal(ff.random_frame(2)["ego"], ff.random_frame(2)["ego"])


def test_style_and_turning_frames_have_the_promised_class_and_motion():
    straight, turn = ff.style_frame(8.0, accel=1.0), ff.style_frame(6.0, curvature=1 / 15, turn_length=23.6)
    assert _classes([straight, turn]) == [int(FrameClass.STRAIGHT), int(FrameClass.TURN)]
    speed = np.hypot(straight["gt_future_states"][0, :, 3], straight["gt_future_states"][0, :, 4])
    np.testing.assert_allclose(speed, 8.0 + 1.0 * ff.FUTURE_T)
    level, turning = ff.turning_frame(8.0, 0.0), ff.turning_frame(8.0, 0.3, red_at=15.0)
    assert _classes([level, turning]) == [int(FrameClass.STRAIGHT), int(FrameClass.TURN)]
    stops = np.flatnonzero(turning["ref_line"][:, 4] == 0.0)
    assert stops.tolist() == [350]  # 15 m ahead of the ego's row 200 at 0.1 m
    assert not (level["ref_line"][:, 4] == 0.0).any()


def test_road_frame_neighbours_are_valid_and_the_ref_line_marks_the_crosswalk():
    f = ff.road_frame(np.random.default_rng(0))
    valid = f["neighbors"][:, -1, 0] != 0
    assert 2 <= valid.sum() <= 5 and (f["neighbors"][valid, -1, 7] != 0).all()  # heights ≠ 0
    on_crosswalk = f["ref_line"][:, 4] == 1.0
    np.testing.assert_allclose(f["ref_line"][on_crosswalk, 0].mean(), 40.0, atol=0.1)
