"""DIPPPredictor: sizes, output contract, masks, determinism and bad input."""

from __future__ import annotations

import pytest
import torch

from dipp_til.config import ModelConfig
from dipp_til.model import DIPPPredictor, actor_mask, map_mask, num_parameters
from dipp_til.planning.costs import SpeedTerm, get_term
from dipp_til.types import AgentCol, LaneCol, PredictorOutput, ScenarioBatch
from tests.unit.model.model_fixtures import expected_parameters, make_inputs

SMALL = ModelConfig.small()


@pytest.fixture(scope="module")
def small_model() -> DIPPPredictor:
    torch.manual_seed(0)
    return DIPPPredictor(SMALL).eval()


def test_parameter_count_default_is_dipps():
    assert num_parameters(DIPPPredictor()) == 7_738_180
    assert expected_parameters(ModelConfig()) == 7_738_180


def test_parameter_count_small_matches_architecture_formula():
    model = DIPPPredictor(SMALL)
    assert num_parameters(model) == expected_parameters(SMALL) == 425_236
    wider = SMALL.replace(encoder_layers=3, lstm_layers=1, modes=2, future_len=30)
    assert num_parameters(DIPPPredictor(wider)) == expected_parameters(wider)


def test_output_shapes_and_types(small_model):
    out = small_model(*make_inputs(3))
    assert isinstance(out, PredictorOutput)
    assert out.plans.shape == (3, 3, 50, 2)
    assert out.predictions.shape == (3, 3, 10, 50, 3)
    assert out.scores.shape == (3, 3)
    assert out.cost_weights.shape == (1, 9)
    for t in (out.plans, out.predictions, out.scores, out.cost_weights):
        assert t.dtype == torch.float32 and torch.isfinite(t).all()


class FixedFirst(SpeedTerm):
    """A term with a fixed head weight placed first (the head follows the term list, not positions)."""

    name = "fixed_first"
    group = "constraint"
    head_scale = None
    head_constant = 5.0


def test_config_sizes_and_term_list_reach_the_outputs():
    cfg = SMALL.replace(modes=2, future_len=30)
    model = DIPPPredictor(cfg, [FixedFirst(), get_term("lane_xy"), get_term("jerk")]).eval()
    out = model(*make_inputs(2))
    assert out.plans.shape == (2, 2, 30, 2) and out.predictions.shape == (2, 2, 10, 30, 3)
    assert out.scores.shape == (2, 2) and out.cost_weights.shape == (1, 3)
    assert num_parameters(model) == expected_parameters(cfg, k=3)
    w = out.cost_weights[0]
    head = model.av_decoder.cost
    full = torch.softmax(head[2](torch.relu(head[0](torch.ones(1, 1)))), dim=-1)[0]
    assert w[0].item() == 5.0
    torch.testing.assert_close(w[1:], full[1:] * torch.tensor([10.0, 1.0]))
    with pytest.raises(ValueError, match="head_scale"):
        DIPPPredictor(cfg, [FixedFirst()])  # no learned weight at all


def test_cost_weights_are_scaled_softmax_then_constants(small_model):
    weights = small_model(*make_inputs(1)).cost_weights[0]
    scale = torch.tensor([1.0, 1.0, 1.0, 1.0, 1.0, 10.0, 100.0])  # DIPP's, from the terms' head_scale
    assert torch.equal(weights[7:], torch.tensor([10.0, 10.0]))
    probs = weights[:7] / scale
    assert (probs > 0).all() and probs.sum() < 1.0  # 7 of the 9 softmax outputs
    head = small_model.av_decoder.cost
    full = torch.softmax(head[2](torch.relu(head[0](torch.ones(1, 1)))), dim=-1)[0]
    torch.testing.assert_close(weights[:7], full[:7] * scale)


def test_predictions_are_offsets_from_the_current_pose():
    model = DIPPPredictor(SMALL).eval()
    last = model.agent_decoder.decode[-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.copy_(torch.tensor([1.0, -2.0, 0.5]).repeat(SMALL.future_len))
    ego, neighbors, lanes, crosswalks = make_inputs(2)
    pred = model(ego, neighbors, lanes, crosswalks).predictions
    current = neighbors[:, :, -1, :3]
    expected = current[:, None, :, None, :] + torch.tensor([1.0, -2.0, 0.5])
    torch.testing.assert_close(pred, expected.expand_as(pred))


def test_actor_mask_uses_height_at_the_last_step():
    ego, neighbors, _, _ = make_inputs(2)
    neighbors[0, 3, -1, AgentCol.HEIGHT] = 0.0
    neighbors[1, :, :-1, AgentCol.HEIGHT] = 0.0  # only earlier steps zero: still valid
    mask = actor_mask(ego, neighbors)
    expected = torch.zeros(2, 11, dtype=torch.bool)
    expected[0, 4] = True
    assert torch.equal(mask, expected)


def test_actor_mask_keeps_ego_only_when_everything_is_padding():
    ego, neighbors, _, _ = make_inputs(2)
    ego[:, -1, AgentCol.HEIGHT] = 0.0
    neighbors[1, :, -1, AgentCol.HEIGHT] = 0.0
    mask = actor_mask(ego, neighbors)
    assert mask[0, 0] and not mask[0, 1:].any()  # DIPP's rule when some agent is valid
    assert not mask[1, 0] and mask[1, 1:].all()


def test_map_mask_first_point_x_and_element_zero_forced():
    _, _, lanes, crosswalks = make_inputs(1)
    lanes[0, 2, 1, 0, LaneCol.X] = 0.0
    lanes[0, 5, 0, 0, LaneCol.X] = 0.0  # element 0: forced valid
    crosswalks[0, 0, 3, 0, 0] = 0.0
    mask = map_mask(lanes, crosswalks)
    assert mask.shape == (1, 11, 10)
    assert mask.sum() == 2 and mask[0, 2, 1] and mask[0, 0, 6 + 3] and not mask[0, 5, 0]


def test_padded_neighbour_does_not_change_the_ego_plan(small_model):
    ego, neighbors, lanes, crosswalks = make_inputs(2)
    neighbors[:, 4, -1, AgentCol.HEIGHT] = 0.0
    base = small_model(ego, neighbors, lanes, crosswalks)
    changed = neighbors.clone()
    changed[:, 4, :, :7] += 5.0
    lanes2 = lanes.clone()
    lanes2[:, 5] += 1.0  # the padded neighbour's own map
    out = small_model(ego, changed, lanes2, crosswalks)
    torch.testing.assert_close(out.plans, base.plans, rtol=0, atol=1e-6)
    others = [i for i in range(10) if i != 4]
    torch.testing.assert_close(
        out.predictions[:, :, others], base.predictions[:, :, others], rtol=0, atol=1e-5
    )
    # the same change to a valid neighbour does move the plan (the check above can fail)
    valid = neighbors.clone()
    valid[:, 2, :, :7] += 5.0
    assert (small_model(ego, valid, lanes, crosswalks).plans - base.plans).abs().max() > 1e-4


def test_padded_lanes_do_not_change_the_ego_plan(small_model):
    ego, neighbors, lanes, crosswalks = make_inputs(2)
    lanes[:, 0, 3, 0, LaneCol.X] = 0.0
    crosswalks[:, 0, 1, 0, 0] = 0.0
    base = small_model(ego, neighbors, lanes, crosswalks).plans
    lanes2, crosswalks2 = lanes.clone(), crosswalks.clone()
    lanes2[:, 0, 3, 1:, :10] += 3.0
    crosswalks2[:, 0, 1, 1:] -= 2.0
    torch.testing.assert_close(
        small_model(ego, neighbors, lanes2, crosswalks2).plans, base, rtol=0, atol=1e-6
    )
    lanes3 = lanes.clone()
    lanes3[:, 0, 2, 1:, :10] += 3.0  # a valid lane does matter
    assert (small_model(ego, neighbors, lanes3, crosswalks).plans - base).abs().max() > 1e-4


def test_eval_is_deterministic_and_train_uses_dropout():
    torch.manual_seed(1)
    model = DIPPPredictor(SMALL)
    inputs = make_inputs(2)
    model.eval()
    a, b = model(*inputs), model(*inputs)
    assert torch.equal(a.plans, b.plans) and torch.equal(a.scores, b.scores)
    model.train()
    c, d = model(*inputs), model(*inputs)
    assert not torch.allclose(c.plans, d.plans) and not torch.allclose(c.predictions, d.predictions)
    no_dropout = DIPPPredictor(SMALL.replace(dropout=0.0))
    no_dropout.load_state_dict(model.state_dict())
    torch.testing.assert_close(no_dropout.train()(*inputs).plans, a.plans, rtol=1e-5, atol=1e-6)


def test_predict_batch_equals_forward(small_model):
    ego, neighbors, lanes, crosswalks = make_inputs(2)
    batch = ScenarioBatch(
        ego=ego, neighbors=neighbors, map_lanes=lanes, map_crosswalks=crosswalks,
        ref_line=torch.zeros(2, 1200, 5), current_state=torch.zeros(2, 11, 8),
        ground_truth=torch.zeros(2, 11, 50, 5),
    )  # fmt: skip
    torch.testing.assert_close(
        small_model.predict(batch).plans, small_model(ego, neighbors, lanes, crosswalks).plans
    )


def test_wrong_shapes_raise_clear_errors(small_model):
    ego, neighbors, lanes, crosswalks = make_inputs(1)
    with pytest.raises(ValueError, match=r"neighbors: expected shape \(1, 10, 20, 9\)"):
        small_model(ego, neighbors[:, :5], lanes, crosswalks)
    with pytest.raises(ValueError, match="map_lanes"):
        small_model(ego, neighbors, lanes[..., :16], crosswalks)


def test_odd_inputs_give_finite_outputs(small_model):
    ego, neighbors, lanes, crosswalks = make_inputs(4)
    neighbors[0] = 0.0  # no neighbours at all
    neighbors[1, :, :, AgentCol.TYPE] = 4.0  # "other" → vehicle encoder
    neighbors[2, :, :, AgentCol.TYPE] = 7.0  # not a WOMD type
    lanes[3, ..., LaneCol.LANE_TYPE :] = torch.tensor(
        [-3.0, 99.0, 1e9, float("nan"), 2.7, float("inf"), -1e9]
    )
    lanes[0] = 0.0  # ego of frame 0 without any lane
    crosswalks[0] = 0.0
    out = small_model(ego, neighbors, lanes, crosswalks)
    for t in (out.plans, out.predictions, out.scores, out.cost_weights):
        assert torch.isfinite(t).all()
    everything_zero = [torch.zeros_like(t) for t in make_inputs(2)]
    out = small_model(*everything_zero)
    assert torch.isfinite(out.plans).all() and torch.isfinite(out.scores).all()
