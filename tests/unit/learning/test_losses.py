"""Known-answer tests for the DIPP training losses and training metrics."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from dipp_til.learning import losses
from dipp_til.types import PredictorOutput, ScenarioBatch

B, M, N, T = 2, 3, 10, 50


def _batch(gt: torch.Tensor, speed: float = 5.0) -> ScenarioBatch:
    current = torch.zeros(gt.shape[0], 11, 8)
    current[:, 0, 3] = speed
    z = torch.zeros(gt.shape[0], 1)
    return ScenarioBatch(
        ego=z, neighbors=z, map_lanes=z, map_crosswalks=z, ref_line=z, current_state=current, ground_truth=gt
    )


def _nonzero_gt(seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.rand(B, 11, T, 5, generator=g) + 0.5  # strictly non-zero: every neighbour valid


def _output(predictions: torch.Tensor, scores: torch.Tensor | None = None) -> PredictorOutput:
    return PredictorOutput(
        plans=torch.zeros(predictions.shape[0], M, T, 2),
        predictions=predictions,
        scores=torch.zeros(predictions.shape[0], M) if scores is None else scores,
        cost_weights=torch.ones(1, 9),
    )


def test_rollout_plans_zero_controls_constant_speed():
    batch = _batch(torch.zeros(B, 11, T, 5), speed=5.0)
    traj = losses.rollout_plans(torch.zeros(B, M, T, 2), batch.current_state)
    assert traj.shape == (B, M, T, 4)
    expected_x = 5.0 * 0.1 * torch.arange(1, T + 1)
    torch.testing.assert_close(traj[0, 1, :, 0], expected_x)
    torch.testing.assert_close(traj[..., 1], torch.zeros(B, M, T))
    torch.testing.assert_close(traj[..., 3], torch.full((B, M, T), 5.0))


def test_select_best_mode_uses_plan_plus_prediction_error():
    gt = _nonzero_gt()
    traj = gt[:, None, 0, :, :4].repeat(1, M, 1, 1)
    preds = gt[:, None, 1:, :, :3].repeat(1, M, 1, 1, 1)
    traj[:, 0] += 1.0  # mode 0: plan off by (1, 1) → 1.414 m
    traj[:, 1, :, 0] += 0.1  # mode 1: plan off by 0.1 m but predictions off by 0.2 m x 10 neighbours
    preds[:, 1, :, :, 0] += 0.2
    traj[:, 2, :, 0] += 0.5  # mode 2: 0.5 m plan error only → best (0.5 < 0.1 + 10·0.2 and < 1.414)
    assert losses.select_best_mode(traj, preds, gt).tolist() == [2, 2]
    traj[:, 2, :, 0] += 1.0  # now 1.5 m: mode 0 (1.414) wins
    assert losses.select_best_mode(traj, preds, gt).tolist() == [0, 0]


def test_select_best_mode_only_looks_at_key_steps():
    gt = _nonzero_gt()
    traj = gt[:, None, 0, :, :4].repeat(1, M, 1, 1)
    preds = gt[:, None, 1:, :, :3].repeat(1, M, 1, 1, 1)
    traj[:, 0, :, 0] += 0.3
    off_key = [t for t in range(T) if t not in losses.KEY_STEPS]
    traj[:, 1, off_key, 0] += 100.0  # huge error, but never at a key step
    traj[:, 2, :, 0] += 0.5
    assert losses.select_best_mode(traj, preds, gt).tolist() == [1, 1]


def test_mfma_loss_perfect_mode_and_uniform_scores_is_log3():
    gt = _nonzero_gt()
    traj = gt[:, None, 0, :, :4].repeat(1, M, 1, 1).clone()
    traj[:, [0, 2]] += 2.0
    preds = gt[:, None, 1:, :, :3].repeat(1, M, 1, 1, 1)
    loss, best = losses.mfma_loss(_output(preds), _batch(gt), traj)
    assert best.tolist() == [1, 1]
    assert float(loss) == pytest.approx(math.log(3.0), abs=1e-6)


def test_mfma_loss_constant_offset_known_value():
    gt = _nonzero_gt()
    traj = gt[:, None, 0, :, :4].repeat(1, M, 1, 1).clone()
    preds = gt[:, None, 1:, :, :3].repeat(1, M, 1, 1, 1).clone()
    traj[..., 0] += 0.5
    preds[..., 0] += 0.5
    scores = torch.tensor([[10.0, 0.0, 0.0], [10.0, 0.0, 0.0]])
    loss, best = losses.mfma_loss(_output(preds, scores), _batch(gt), traj)
    # Every mode ties → argmin picks mode 0. Per agent: SmoothL1 of a 0.5 error in one of 3 columns
    # = 0.5·0.25/3 over all steps, the same for the final step; 11 agents; weight 0.5; plus the CE.
    per_agent = 2 * (0.5 * 0.25 / 3)
    ce = float(F.cross_entropy(scores, best))
    assert best.tolist() == [0, 0]
    assert float(loss) == pytest.approx(0.5 * 11 * per_agent + ce, rel=1e-5)


def test_mfma_loss_ignores_absent_neighbours():
    gt = _nonzero_gt()
    gt[:, 3:] = 0.0  # neighbours 2..9 absent
    traj = gt[:, None, 0, :, :4].repeat(1, M, 1, 1)
    preds = gt[:, None, 1:, :, :3].repeat(1, M, 1, 1, 1).clone()
    preds[:, :, 2:] = 50.0  # garbage predictions for absent agents
    loss, _ = losses.mfma_loss(_output(preds), _batch(gt), traj)
    assert float(loss) == pytest.approx(math.log(3.0), abs=1e-6)


def test_mfma_loss_gradients_reach_plans_predictions_and_scores():
    gt = _nonzero_gt()
    out = PredictorOutput(
        plans=torch.zeros(B, M, T, 2, requires_grad=True),
        predictions=torch.zeros(B, M, N, T, 3, requires_grad=True),
        scores=torch.zeros(B, M, requires_grad=True),
        cost_weights=torch.ones(1, 9),
    )
    loss, _ = losses.mfma_loss(out, _batch(gt))
    loss.backward()
    for t in (out.plans, out.predictions, out.scores):
        assert t.grad is not None and torch.isfinite(t.grad).all() and t.grad.abs().sum() > 0


def test_imitation_loss_known_value_and_heading_wrap():
    gt = torch.zeros(B, T, 5)
    traj = torch.zeros(B, T, 4)
    traj[..., 1] = 2.0  # |err| = 2 > β → 2 − 0.5 = 1.5 in one of 3 columns
    assert float(losses.imitation_loss(traj, gt)) == pytest.approx(2 * 1.5 / 3)
    traj = torch.zeros(B, T, 4)
    traj[..., 2] = math.pi - 0.01
    gt[..., 2] = -math.pi + 0.01  # 0.02 rad apart across the ±π cut
    assert float(losses.imitation_loss(traj, gt)) == pytest.approx(2 * 0.5 * 0.02**2 / 3, rel=1e-3)


def test_plan_cost_term_is_batch_mean_per_dimension():
    assert float(losses.plan_cost_term(torch.tensor([383.0, 766.0]), 383)) == pytest.approx(1.5)


def test_select_mode_and_score_mode():
    preds = torch.arange(B * M, dtype=torch.float32).view(B, M, 1, 1, 1).expand(B, M, N, T, 3)
    out = _output(preds.contiguous(), scores=torch.tensor([[0.0, 3.0, 1.0], [5.0, 0.0, 1.0]]))
    mode = losses.score_mode(out)
    assert mode.tolist() == [1, 0]
    controls, chosen = losses.select_mode(out, mode)
    assert controls.shape == (B, T, 2) and chosen.shape == (B, N, T, 3)
    assert chosen[:, 0, 0, 0].tolist() == [1.0, 3.0]


def test_planner_and_predictor_ade_fde():
    gt = torch.zeros(B, T, 5)
    gt[..., 0] = 1.0
    traj = torch.zeros(B, T, 4)
    traj[..., 0] = 1.0 + torch.linspace(0.0, 1.0, T)  # error grows linearly to 1 m
    ade, fde = losses.planner_ade_fde(traj, gt)
    assert float(ade) == pytest.approx(0.5) and float(fde) == pytest.approx(1.0)
    gt_n = torch.zeros(B, N, T, 5)
    gt_n[:, 0, :, :2] = 1.0  # only neighbour 0 is valid
    pred = torch.zeros(B, N, T, 3)
    pred[:, 0, :, 0] = 4.0  # 3 m error in x, none in y
    pred[:, 0, :, 1] = 1.0
    pred[:, 1:] = 99.0  # invalid neighbours must not count
    ade, fde = losses.predictor_ade_fde(pred, gt_n)
    assert float(ade) == pytest.approx(3.0) and float(fde) == pytest.approx(3.0)
