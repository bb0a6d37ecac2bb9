"""Upstream DIPP's frames and ours from the real WOMD samples through our dataset, collate, predictor and
planner (skipped when ../shared is absent). Upstream's frames load unchanged; the predictor (small config)
and the test-mode planner give finite outputs of the documented shapes on every frame.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from dipp_til.config import ModelConfig, PlannerConfig
from dipp_til.data import process
from dipp_til.data.dataset import FrameDataset, collate_frames
from dipp_til.learning.losses import score_mode, select_mode
from dipp_til.model import DIPPPredictor
from dipp_til.planning import MotionPlanner

pytestmark = pytest.mark.womd
REF = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "dipp_reference"


def test_reference_and_our_frames_run_through_predictor_and_planner(womd_dir, tmp_path):
    if not any(REF.glob("*.npz")):
        pytest.skip(f"{REF} not available")
    ours = tmp_path / "ours"
    assert (
        process.main(
            ["--load_path", str(womd_dir), "--save_path", str(ours), "--ego", "sdc", "--workers", "1"]
        )
        == 0
    )
    upstream_files = sorted(REF.glob("*.npz"))
    our_files = [ours / p.name for p in upstream_files]
    dataset = FrameDataset(upstream_files + our_files)
    batch = collate_frames([dataset[i] for i in range(len(dataset))])
    assert batch.frame_ids == [p.stem for p in upstream_files] * 2
    # the current state is the last history row without the type column (docs/FRAME_FORMAT.md "Loading")
    np.testing.assert_array_equal(batch.current_state[:, 0].numpy(), batch.ego[:, -1].numpy())
    torch.manual_seed(0)
    net = DIPPPredictor(ModelConfig.small()).eval()
    with torch.no_grad():
        out = net.predict(batch)
    n = len(dataset)
    assert out.plans.shape == (n, 3, 50, 2) and out.predictions.shape == (n, 3, 10, 50, 3)
    assert all(torch.isfinite(t).all() for t in (out.plans, out.predictions, out.scores))
    controls, predictions = select_mode(out, score_mode(out))
    planner = MotionPlanner(config=PlannerConfig(test_iterations=2), mode="test")
    res = planner(controls, predictions, batch.ref_line, batch.current_state, out.cost_weights)
    assert res.trajectory.shape == (n, 50, 4) and torch.isfinite(res.trajectory).all()
    assert torch.isfinite(res.cost).all()
