"""Gradient flow through DIPPPredictor (train mode)."""

from __future__ import annotations

import torch

from dipp_til.config import ModelConfig
from dipp_til.model import DIPPPredictor
from dipp_til.model.encoders import LANE_EMBEDDINGS
from dipp_til.types import AgentCol
from tests.unit.model.model_fixtures import make_inputs

SMALL = ModelConfig.small()


def _loss(out, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    parts = (out.plans, out.predictions, out.scores, out.cost_weights)
    return sum((t * torch.randn(t.shape, generator=g)).sum() for t in parts)


def _grads(model: DIPPPredictor, loss: torch.Tensor) -> dict[str, torch.Tensor]:
    model.zero_grad(set_to_none=True)
    loss.backward()
    return {n: p.grad for n, p in model.named_parameters()}


def test_every_parameter_gets_a_finite_nonzero_gradient():
    torch.manual_seed(0)
    model = DIPPPredictor(SMALL).train()
    grads = _grads(model, _loss(model(*make_inputs(2))))
    assert all(g is not None for g in grads.values())
    assert all(torch.isfinite(g).all() for g in grads.values())
    dead = [n for n, g in grads.items() if g.abs().max() == 0]
    assert dead == []


def test_embedding_padding_rows_stay_frozen():
    model = DIPPPredictor(SMALL).train()
    grads = _grads(model, _loss(model(*make_inputs(2))))
    for name, _, _, pad in LANE_EMBEDDINGS:
        grad = grads[f"lane_net.{name}.weight"]
        if pad is not None:
            assert torch.equal(grad[pad], torch.zeros_like(grad[pad])), name
            assert grad[pad + 1 :].abs().sum() > 0, name


def test_key_bias_gets_no_useful_gradient_as_in_multihead_attention():
    """q·b_k is constant over keys, so softmax cancels it (true for nn.MultiheadAttention too)."""
    model = DIPPPredictor(SMALL).train()
    grads = _grads(model, _loss(model(*make_inputs(2))))
    w = SMALL.width
    grad = grads["agent_map.lane_attention.cross_attention.in_proj_bias"]
    assert grad[w : 2 * w].abs().max() < 1e-5 * grad[2 * w :].abs().max()
    assert grad[:w].abs().max() > 0 and grad[2 * w :].abs().max() > 0


def test_score_loss_trains_only_the_score_head():
    model = DIPPPredictor(SMALL).train()
    grads = _grads(model, model(*make_inputs(2)).scores.sum())
    for name, grad in grads.items():
        if name.startswith("score_head."):
            assert grad is not None and grad.abs().sum() > 0, name
        else:
            assert grad is None or grad.abs().sum() == 0, name


def test_plan_loss_does_not_reach_the_agent_decoder():
    model = DIPPPredictor(SMALL).train()
    grads = _grads(model, model(*make_inputs(2)).plans.square().sum())
    assert grads["agent_decoder.decode.1.weight"] is None
    assert grads["vehicle_net.motion.weight_ih_l0"].abs().sum() > 0
    assert grads["lane_net.pointnet.0.weight"].abs().sum() > 0
    assert grads["agent_map.map_attention.attention.2.in_proj_weight"].abs().sum() > 0


def test_encoder_of_an_absent_type_gets_zero_not_missing_gradients():
    model = DIPPPredictor(SMALL).train()
    ego, neighbors, lanes, crosswalks = make_inputs(2)
    neighbors[..., AgentCol.TYPE] = 1.0  # vehicles only
    grads = _grads(model, _loss(model(ego, neighbors, lanes, crosswalks)))
    for name, grad in grads.items():
        if name.startswith(("pedestrian_net.", "cyclist_net.")):
            assert grad is not None and torch.equal(grad, torch.zeros_like(grad)), name
    assert grads["vehicle_net.motion.weight_hh_l1"].abs().sum() > 0


def test_gradient_reaches_the_inputs_of_valid_agents_only():
    model = DIPPPredictor(SMALL.replace(dropout=0.0)).train()
    ego, neighbors, lanes, crosswalks = make_inputs(1)
    neighbors[0, 6, -1, AgentCol.HEIGHT] = 0.0
    neighbors.requires_grad_(True)
    model(ego, neighbors, lanes, crosswalks).plans.sum().backward()
    per_agent = neighbors.grad[0].abs().sum(dim=(1, 2))
    assert per_agent[6] == 0 and (per_agent[[0, 1, 2, 3, 4, 5, 7, 8, 9]] > 0).all()
