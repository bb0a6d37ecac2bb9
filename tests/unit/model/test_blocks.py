"""The fast formulations inside the predictor equal the literal DIPP computations."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from dipp_til.config import ModelConfig
from dipp_til.model import DIPPPredictor, actor_mask, map_mask
from dipp_til.model.encoders import AgentEncoder, LaneEncoder, encode_actors, encode_points, safe_index
from dipp_til.model.interaction import Agent2Map, SingleQueryAttention
from dipp_til.types import AgentCol
from tests.unit.model.model_fixtures import make_inputs


def _paired_attention(e: int = 32, heads: int = 4, dropout: float = 0.0):
    torch.manual_seed(0)
    ours = SingleQueryAttention(e, heads, dropout)
    with torch.no_grad():
        ours.in_proj_bias.normal_()
        ours.out_proj.bias.normal_()
    ref = nn.MultiheadAttention(e, heads, dropout, batch_first=True)
    ref.load_state_dict(ours.state_dict())  # same parameter names
    return ours, ref


@pytest.mark.parametrize("masked", [False, True])
def test_single_query_attention_equals_multihead_attention(masked):
    ours, ref = _paired_attention()
    query, keys = torch.randn(5, 32), torch.randn(5, 7, 32)
    mask = (torch.rand(5, 7) < 0.4) if masked else None
    if mask is not None:
        mask[:, 0] = False
    expected = ref(query[:, None], keys, keys, key_padding_mask=mask)[0][:, 0]
    torch.testing.assert_close(ours(query, keys, mask), expected, rtol=1e-5, atol=1e-6)


def test_single_query_attention_gradients_equal_multihead_attention():
    ours, ref = _paired_attention()
    query, keys = torch.randn(4, 32), torch.randn(4, 9, 32)
    ours(query, keys).square().sum().backward()
    ref(query[:, None], keys, keys)[0].square().sum().backward()
    for (name, p), q in zip(ours.named_parameters(), ref.parameters()):
        torch.testing.assert_close(p.grad, q.grad, rtol=1e-4, atol=1e-5, msg=name)


def test_single_query_attention_dropout_only_in_train_mode():
    ours, _ = _paired_attention(dropout=0.5)
    query, keys = torch.randn(3, 32), torch.randn(3, 50, 32)
    ours.eval()
    assert torch.equal(ours(query, keys), ours(query, keys))
    ours.train()
    torch.manual_seed(1)
    a = ours(query, keys)
    assert not torch.allclose(a, ours(query, keys))


def test_single_query_attention_init_matches_multihead_attention():
    ours = SingleQueryAttention(64, 8, 0.1)
    bound = (6 / (64 + 3 * 64)) ** 0.5  # Xavier-uniform over the (3E, E) matrix
    assert ours.in_proj_weight.abs().max() <= bound
    assert torch.equal(ours.in_proj_bias, torch.zeros(192)) and torch.equal(
        ours.out_proj.bias, torch.zeros(64)
    )


def test_lane_encoder_equals_concat_then_pointnet():
    torch.manual_seed(0)
    enc = LaneEncoder(width=32, hidden=48)
    lanes = make_inputs(1, lanes=2, points=7)[2]
    attr = enc.attributes(lanes)
    literal = torch.cat(
        [enc.self_line(lanes[..., 0:3]), enc.left_line(lanes[..., 3:6]), enc.right_line(lanes[..., 6:9]),
         enc.speed_limit(lanes[..., 9:10]), attr], dim=-1,
    )  # fmt: skip
    torch.testing.assert_close(enc(lanes), enc.pointnet(literal), rtol=1e-5, atol=1e-6)
    manual = sum(
        getattr(enc, n).weight[lanes[..., c].long()]
        for n, c in (("self_type", 10), ("left_type", 11), ("right_type", 12), ("traffic_light_type", 13),
                     ("stop_point", 14), ("interpolating", 15), ("stop_sign", 16))
    )  # fmt: skip
    torch.testing.assert_close(attr, manual)


def test_safe_index_truncates_and_clamps():
    codes = torch.tensor([0.0, 1.9, 2.0, -1.0, 50.0, float("nan"), float("inf"), -float("inf")])
    assert safe_index(codes, 4).tolist() == [0, 1, 2, 0, 3, 0, 0, 0]


def test_encode_actors_selects_the_encoder_by_type():
    torch.manual_seed(0)
    vehicle, pedestrian, cyclist = (AgentEncoder(16, 2) for _ in range(3))
    ego, neighbors, _, _ = make_inputs(2)
    neighbors[..., AgentCol.TYPE] = torch.tensor([1.0, 2, 3, 4, 0, 2, 3, 1, 1, 2])[None, :, None]
    neighbors[1, 0, -1, AgentCol.TYPE] = 2.0  # only the last step decides
    actors = encode_actors(vehicle, pedestrian, cyclist, ego, neighbors)
    assert actors.shape == (2, 11, 16)
    torch.testing.assert_close(actors[:, 0], vehicle(ego))
    for b in range(2):
        for i in range(10):
            kind = neighbors[b, i, -1, AgentCol.TYPE].item()
            net = pedestrian if kind == 2 else cyclist if kind == 3 else vehicle
            torch.testing.assert_close(
                actors[b, i + 1], net(neighbors[b, i : i + 1])[0], rtol=1e-5, atol=1e-6
            )


def test_agent2map_folds_agents_like_a_loop_over_agents():
    torch.manual_seed(0)
    block = Agent2Map(width=32, heads=4, mode_heads=2, ffn=64, modes=3, dropout=0.0).eval()
    agents = torch.randn(2, 3, 32)
    lanes, crosswalks = torch.randn(2, 3, 2, 5, 32), torch.randn(2, 3, 1, 5, 32)
    mask = torch.tensor([[False, True, False]]).expand(2, 3, 3).clone()
    tokens, agent_map = block(agents, lanes, crosswalks, mask)
    assert tokens.shape == (2, 3, 3, 32) and agent_map.shape == (2, 3, 3, 32)
    for i in range(3):
        q = agents[:, i]
        own = [block.lane_attention(q, lanes[:, i, j]) for j in range(2)] + [
            block.crosswalk_attention(q, crosswalks[:, i, 0])
        ]
        own = torch.stack(own, dim=1)
        torch.testing.assert_close(tokens[:, i], own)
        torch.testing.assert_close(agent_map[:, :, i], block.map_attention(q, own, mask[:, i]))


def _with_blank_elements(batch: int = 2):
    """Network inputs with blank (all-zero) lanes and crosswalks, incl. all of one agent's map."""
    ego, neighbors, lanes, crosswalks = make_inputs(batch)
    lanes[:, :, 3:] = 0.0
    lanes[0, 4] = 0.0  # every lane of one agent: its element 0 (never masked) is blank
    lanes[1, 2, 0, 10:] = 0.0  # a lane whose tail points are zero is not blank
    crosswalks[:, :, 1:] = 0.0
    crosswalks[1] = 0.0
    return ego, neighbors, lanes, crosswalks


def test_encode_points_leaves_out_blank_elements_only():
    torch.manual_seed(0)
    enc = LaneEncoder(width=32, hidden=48)
    lanes = _with_blank_elements()[2]
    points = encode_points(enc, lanes)
    blank = (lanes == 0).flatten(-2).all(-1).reshape(-1)
    assert points.rows.tolist() == (~blank).nonzero().flatten().tolist() and blank.sum() > 0
    torch.testing.assert_close(points.to_dense(), enc(lanes), rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("train", [False, True])
def test_predictor_skipping_blank_elements_equals_the_dense_evaluation(train):
    """Values and parameter gradients (float64, train mode: same seed, so the same dropout masks)."""
    torch.manual_seed(0)
    model = DIPPPredictor(ModelConfig.small()).double().train(train)
    inputs = [t.double() for t in _with_blank_elements()]
    ego, neighbors, lanes, crosswalks = inputs

    def dense():  # the literal evaluation: every point of every element encoded and attended over
        actors = encode_actors(model.vehicle_net, model.pedestrian_net, model.cyclist_net, ego, neighbors)
        agent_agent = model.agent_agent(actors, actor_mask(ego, neighbors))
        tokens, agent_map = model.agent_map(
            agent_agent, model.lane_net(lanes), model.crosswalk_net(crosswalks), map_mask(lanes, crosswalks)
        )
        plans, weights = model.av_decoder(agent_map[:, :, 0], agent_agent[:, 0])
        predictions = model.agent_decoder(agent_map[:, :, 1:], agent_agent[:, 1:], neighbors[:, :, -1])
        return plans, predictions, model.score_head(tokens, agent_agent, agent_map), weights

    def ours():
        out = model(*inputs)
        return out.plans, out.predictions, out.scores, out.cost_weights

    results = []
    for run in (ours, dense):
        torch.manual_seed(1)
        outputs = run()
        model.zero_grad(set_to_none=True)
        g = torch.Generator().manual_seed(2)
        sum((t * torch.randn(t.shape, generator=g, dtype=t.dtype)).sum() for t in outputs).backward()
        results.append((outputs, {n: p.grad.clone() for n, p in model.named_parameters()}))
    (ours, our_grads), (ref, ref_grads) = results
    for a, b in zip(ours, ref):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-10)
    assert our_grads.keys() == ref_grads.keys()
    for name, grad in our_grads.items():
        torch.testing.assert_close(grad, ref_grads[name], rtol=1e-9, atol=1e-10, msg=name)


def test_predictor_with_no_crosswalk_in_the_batch_still_reaches_every_parameter():
    torch.manual_seed(0)
    model = DIPPPredictor(ModelConfig.small()).train()
    ego, neighbors, lanes, crosswalks = make_inputs(1)
    out = model(ego, neighbors, lanes, torch.zeros_like(crosswalks))
    (out.plans.sum() + out.predictions.sum() + out.scores.sum() + out.cost_weights.sum()).backward()
    missing = [n for n, p in model.named_parameters() if p.grad is None or not p.grad.isfinite().all()]
    assert missing == []


def test_random_inputs_blank_fraction_zeroes_whole_elements():
    _, _, lanes, crosswalks = make_inputs(4, blank_fraction=0.5)
    for elements in (lanes, crosswalks):
        blank = (elements == 0).flatten(-2).all(-1)
        assert 0.35 < blank.float().mean() < 0.65
        assert (elements[~blank][:, 0, 0] != 0).all()  # the others keep their first point
