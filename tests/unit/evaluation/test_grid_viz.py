"""Experiment grids (cells, ids) and scene rendering."""

from __future__ import annotations

import pytest

from dipp_til.experiments import grid


def test_table_cells_cover_every_paper_row():
    cells = grid.build_cells("table", num_users=3)
    untrained = [c for c in cells if not c.trains]
    assert len(untrained) == 3 and all(c.user == 0 for c in untrained)  # NN None, NN&CF None, CF / Human
    assert len(cells) == 3 + 12 * 3
    assert len({c.id for c in cells}) == len(cells)
    assert len({c.group for c in cells}) == 15


def test_ablation_and_step_cells():
    loss = grid.build_cells("ablation-loss", num_users=3, steps=100)
    assert sorted({c.x for c in loss}) == list(grid.ALPHAS)
    assert {c.options["alpha"] for c in loss} == set(grid.ALPHAS)
    prop = grid.build_cells("ablation-proportion", num_users=2)
    assert len(prop) == 2 * 5 * 2 and {c.options["proportion"] for c in prop} == set(grid.PROPORTIONS)
    steps = grid.build_cells("steps", num_users=3, step_grid=(0, 200))
    zero = [c for c in steps if c.x == 0]
    assert len(zero) == 5 and not any(c.trains for c in zero)
    assert all(c.options["steps"] == 200 for c in steps if c.x == 200)
    lfd = next(c for c in steps if c.label == "LfD" and c.x == 200)
    assert (lfd.options["update"], lfd.options["method"]) == ("cf", "irl")


def test_unknown_rows_and_experiments_raise():
    with pytest.raises(ValueError, match="unknown rows"):
        grid.build_cells("table", rows=("NN: bogus",))
    with pytest.raises(ValueError, match="unknown experiment"):
        grid.build_cells("closed-loop")


def test_render_scene_writes_png(tmp_path):
    import numpy as np

    from dipp_til.data.frame_factory import turning_frame
    from dipp_til.viz import render_scene

    frame = turning_frame(8.0, 0.3, red_at=15.0)
    plan = frame["gt_future_states"][0, :, :2] + 0.5
    preds = frame["gt_future_states"][1:, :, :3]
    bump = np.array([[20.0, -2.0], [21.0, -2.0], [21.0, 2.0], [20.0, 2.0]])
    path = render_scene(tmp_path / "s.png", frame, plan, preds, speed_bumps=[bump], title="t")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
