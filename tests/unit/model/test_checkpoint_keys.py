"""DIPP state dicts load into DIPPPredictor through the key map, strictly, with identical outputs."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import torch

from dipp_til.config import ModelConfig
from dipp_til.model import (
    DIPPPredictor,
    DIPPStateDictError,
    convert_dipp_state_dict,
    load_dipp_state_dict,
    to_dipp_state_dict,
)
from dipp_til.model.checkpoint_keys import dipp_key_to_ours, our_key_to_dipp
from tests.unit.model.dipp_reference import ReferenceDIPP
from tests.unit.model.model_fixtures import make_inputs

SPEC_FILE = Path(__file__).resolve().parents[3] / ".." / "shared" / "spec" / "dipp_state_dict.txt"
SMALL = ModelConfig.small()


def _outputs(model, inputs) -> list[torch.Tensor]:
    out = model(*inputs)
    return [out.plans, out.predictions, out.scores, out.cost_weights] if hasattr(out, "plans") else list(out)


def _perturb(model: torch.nn.Module, seed: int) -> None:
    """Non-default values everywhere (biases, norms, embedding padding rows) so every weight matters."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.05 * torch.randn(p.shape, generator=g))


@pytest.mark.parametrize("config", [ModelConfig(), SMALL], ids=["dipp-default", "small"])
def test_dipp_weights_give_dipps_outputs(config):
    """Weights made by an independent literal DIPP implementation load and compute the same outputs."""
    torch.manual_seed(0)
    source = ReferenceDIPP(config).eval()
    _perturb(source, 1)
    model = load_dipp_state_dict(DIPPPredictor(config), source.state_dict()).eval()
    inputs = make_inputs(1 if config == ModelConfig() else 2, seed=3)
    with torch.no_grad():
        for ours, ref in zip(_outputs(model, inputs), _outputs(source, inputs)):
            torch.testing.assert_close(ours, ref.float(), rtol=1e-4, atol=1e-5)


def test_round_trip_through_dipp_names_is_exact():
    torch.manual_seed(0)
    model = DIPPPredictor(SMALL).eval()
    _perturb(model, 2)
    dipp = to_dipp_state_dict(model)
    assert all(not k.startswith(("av_decoder.", "agent_decoder.", "score_head.")) for k in dipp)
    fresh = load_dipp_state_dict(DIPPPredictor(SMALL), dipp).eval()
    inputs = make_inputs(2)
    with torch.no_grad():
        for a, b in zip(_outputs(fresh, inputs), _outputs(model, inputs)):
            assert torch.equal(a, b)
    # the reference (DIPP-named) module accepts our exported dict strictly
    ReferenceDIPP(SMALL).load_state_dict(dipp, strict=True)


def test_key_map_is_a_bijection_on_the_model_keys():
    keys = list(DIPPPredictor(SMALL).state_dict())
    assert [dipp_key_to_ours(our_key_to_dipp(k)) for k in keys] == keys
    assert our_key_to_dipp("av_decoder.scale") == "plan.scale"
    assert our_key_to_dipp("agent_decoder.decode.1.weight") == "predict.decode.1.weight"
    assert our_key_to_dipp("score_head.reduce.1.bias") == "score.reduce.1.bias"
    assert our_key_to_dipp("lane_net.pointnet.0.weight") == "lane_net.pointnet.0.weight"


def test_names_and_shapes_equal_dipp_state_dict_file():
    if not SPEC_FILE.is_file():
        pytest.skip("../shared/spec/dipp_state_dict.txt not available")
    lines = SPEC_FILE.read_text().splitlines()
    total = next(int(line) for line in lines if line.strip().isdigit())
    listed = []
    for line in lines:
        m = re.fullmatch(r"(\S+) \(([\d, ]*)\)", line.strip())
        if m:
            listed.append((m.group(1), tuple(int(x) for x in m.group(2).split(",") if x.strip())))
    model = DIPPPredictor()
    ours = [(k, tuple(v.shape)) for k, v in to_dipp_state_dict(model).items()]
    assert ours == listed  # names, shapes and order
    assert sum(p.numel() for p in model.parameters()) == total


def test_missing_unexpected_and_shape_errors_are_reported_together():
    model = DIPPPredictor(SMALL)
    dipp = to_dipp_state_dict(model)
    dipp.pop("plan.scale")
    dipp["score.extra.weight"] = torch.zeros(1)
    dipp["lane_net.self_line.weight"] = torch.zeros(5, 3)
    with pytest.raises(DIPPStateDictError) as err:
        load_dipp_state_dict(model, dipp)
    message = str(err.value)
    assert "missing keys (1): ['plan.scale']" in message
    assert "unexpected keys (1): ['score.extra.weight']" in message
    assert "lane_net.self_line.weight: checkpoint (5, 3) vs model (32, 3)" in message


def test_default_checkpoint_into_small_model_names_the_config():
    dipp = to_dipp_state_dict(DIPPPredictor())
    with pytest.raises(DIPPStateDictError, match="is the ModelConfig the checkpoint's"):
        convert_dipp_state_dict(DIPPPredictor(SMALL), dipp)


def test_ddp_prefix_is_stripped_and_int_buffers_load():
    model = DIPPPredictor(SMALL)
    dipp = {f"module.{k}": v for k, v in to_dipp_state_dict(model).items()}
    dipp["module.plan.scale"] = torch.tensor([1, 1, 1, 1, 1, 10, 100])  # DIPP stores int64
    loaded = load_dipp_state_dict(DIPPPredictor(SMALL), dipp)
    assert loaded.av_decoder.scale.dtype == torch.float32
    assert loaded.av_decoder.scale.tolist() == [1, 1, 1, 1, 1, 10, 100]
