"""PP-TIL losses (README "Fine-tuning"): L_IRL (l1 | smooth_l1), L_IL, L_TIL."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from dipp_til.learning.losses import imitation_loss, mfma_loss
from dipp_til.learning.til import combine, il_loss, irl_loss
from dipp_til.planning.plan_head import PlanResult
from dipp_til.types import PredictorOutput, ScenarioBatch


def test_irl_l1_known_answer_and_smooth_l1():
    feats = torch.tensor([[0.2, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], [0.4, 0.0, 0.0, 0.0, 0.0, 0.0, 0.7]])
    expect = torch.zeros(7)
    assert irl_loss(feats, expect).item() == pytest.approx((0.3 + 0.35) / 7)
    assert irl_loss(feats, expect, "smooth_l1").item() == pytest.approx(
        F.smooth_l1_loss(feats.mean(0), expect).item()
    )
    assert irl_loss(feats, feats.mean(0)).item() == 0.0
    with pytest.raises(ValueError):
        irl_loss(feats, expect, "l2")


def test_irl_gradient_flows_to_features():
    feats = torch.rand(4, 7, requires_grad=True)
    irl_loss(feats, torch.full((7,), 2.0)).backward()
    assert torch.allclose(feats.grad, torch.full((4, 7), -1.0 / 28))


def random_batch(b: int = 3) -> tuple[PredictorOutput, ScenarioBatch, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    gt = torch.randn(b, 11, 50, 5, generator=g)
    batch = ScenarioBatch(
        ego=torch.zeros(b, 20, 8),
        neighbors=torch.zeros(b, 10, 20, 9),
        map_lanes=torch.zeros(b, 11, 6, 100, 17),
        map_crosswalks=torch.zeros(b, 11, 4, 100, 3),
        ref_line=torch.zeros(b, 1200, 5),
        current_state=torch.randn(b, 11, 8, generator=g),
        ground_truth=gt,
    )
    out = PredictorOutput(
        plans=torch.randn(b, 3, 50, 2, generator=g),
        predictions=torch.randn(b, 3, 10, 50, 3, generator=g),
        scores=torch.randn(b, 3, generator=g),
        cost_weights=torch.ones(1, 9),
    )
    return out, batch, torch.randn(b, 50, 4, generator=g)


def test_il_is_mfma_plus_imitation_plus_plan_cost():
    out, batch, traj = random_batch()
    base = mfma_loss(out, batch)[0] + imitation_loss(traj, batch.ground_truth[:, 0])
    network = PlanResult(traj, traj[..., :2], torch.zeros(3), 383)
    assert il_loss(out, batch, network).item() == base.item()
    planned = PlanResult(traj, traj[..., :2], torch.tensor([383.0, 766.0, 0.0]), 383)
    assert il_loss(out, batch, planned).item() == pytest.approx(base.item() + 1e-3 * 1.0, rel=1e-6)


def test_combine_methods():
    il, irl = torch.tensor(2.0), torch.tensor(0.5)
    assert combine("il", il, irl, 100.0).item() == 2.0
    assert combine("irl", None, irl, 100.0).item() == 0.5
    assert combine("til", il, irl, 100.0).item() == 52.0
    with pytest.raises(ValueError):
        combine("til", None, irl, 1.0)
    with pytest.raises(ValueError):
        combine("lfd", il, irl, 1.0)
