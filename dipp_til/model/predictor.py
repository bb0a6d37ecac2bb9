"""The DIPP predictor network (README "Pretraining", upstream DIPP model/predictor.py).

Encode agents (per-type LSTMs) and map elements (lane / crosswalk point encoders), let agents
interact (transformer), let every agent attend to its own map elements (shared cross attention,
3 modes), then decode the ego plan (controls), neighbour predictions and mode scores. Module names
equal DIPP's `Predictor` except the three heads (DIPP `plan`, `predict`, `score` are `av_decoder`,
`agent_decoder`, `score_head` here, freeing `predict` for the batch method); `checkpoint_keys`
holds that map.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence

import torch
from torch import nn

from dipp_til.config import DEFAULT_COST_TERMS, ModelConfig
from dipp_til.model.decoders import AgentDecoder, AVDecoder, Score
from dipp_til.model.encoders import AgentEncoder, CrosswalkEncoder, LaneEncoder, encode_actors, encode_points
from dipp_til.model.interaction import Agent2Agent, Agent2Map
from dipp_til.planning.costs import CostTerm, get_term, head_layout
from dipp_til.types import AgentCol, CrosswalkCol, LaneCol, PredictorOutput, ScenarioBatch

LOG = logging.getLogger(__name__)


def actor_mask(ego: torch.Tensor, neighbors: torch.Tensor) -> torch.Tensor:
    """(B, 1 + N) bool, True = padding: height at the last history step is 0 (DIPP's rule).

    Where every agent of a frame is padding (degenerate input), the ego is kept valid so the
    agent-agent attention has a key; DIPP would return NaN there.
    """
    heights = torch.cat([ego[:, None, -1, AgentCol.HEIGHT], neighbors[:, :, -1, AgentCol.HEIGHT]], dim=1)
    mask = heights == 0
    mask[:, 0] &= ~mask.all(dim=1)
    return mask


def map_mask(map_lanes: torch.Tensor, map_crosswalks: torch.Tensor) -> torch.Tensor:
    """(B, A, NL + NC) bool, True = padding: the element's first point has x == 0; element 0 always valid."""
    lane_pad = map_lanes[:, :, :, 0, LaneCol.X] == 0
    crosswalk_pad = map_crosswalks[:, :, :, 0, CrosswalkCol.X] == 0
    mask = torch.cat([lane_pad, crosswalk_pad], dim=2)
    mask[:, :, 0] = False  # DIPP: "prevent nan" (an agent with no map element at all)
    return mask


class DIPPPredictor(nn.Module):
    """DIPP's prediction network; sizes from `ModelConfig` (defaults: DIPP's, 7,738,180 parameters).

    forward(ego (B, H, 8), neighbors (B, N, H, 9), map_lanes (B, 1+N, NL, P, 17),
    map_crosswalks (B, 1+N, NC, P, 3)) → PredictorOutput with plans (B, M, T, 2) [a m/s², δ rad],
    predictions (B, M, N, T, 3) [x, y, θ], scores (B, M) logits, cost_weights (1, K) for the planner
    terms `cost_terms` (names or term objects; default the nine), which size the cost head.
    """

    def __init__(
        self, config: ModelConfig | None = None, cost_terms: Sequence[str | CostTerm] | None = None
    ) -> None:
        super().__init__()
        cfg = config if config is not None else ModelConfig()
        self.config = cfg
        terms = [t if isinstance(t, CostTerm) else get_term(t) for t in (cost_terms or DEFAULT_COST_TERMS)]
        self.cost_terms = tuple(t.name for t in terms)
        w, drop = cfg.width, cfg.dropout
        self.vehicle_net = AgentEncoder(w, cfg.lstm_layers)
        self.pedestrian_net = AgentEncoder(w, cfg.lstm_layers)
        self.cyclist_net = AgentEncoder(w, cfg.lstm_layers)
        self.lane_net = LaneEncoder(w, cfg.lane_hidden)
        self.crosswalk_net = CrosswalkEncoder(w)
        self.agent_map = Agent2Map(w, cfg.heads, cfg.mode_heads, cfg.ffn, cfg.modes, drop)
        self.agent_agent = Agent2Agent(w, cfg.heads, cfg.ffn, cfg.encoder_layers, drop)
        self.av_decoder = AVDecoder(w, cfg.future_len, drop, head_layout(terms))
        self.agent_decoder = AgentDecoder(w, cfg.future_len, drop)
        self.score_head = Score(w, drop)
        LOG.debug("DIPPPredictor %s: %d parameters", cfg, num_parameters(self))

    def _check_inputs(self, ego, neighbors, map_lanes, map_crosswalks) -> None:
        b, n = ego.shape[0], self.config.num_neighbors
        expected = {
            "ego": (ego, (b, None, 8)),
            "neighbors": (neighbors, (b, n, ego.shape[1], 9)),
            "map_lanes": (map_lanes, (b, n + 1, None, None, 17)),
            "map_crosswalks": (map_crosswalks, (b, n + 1, None, None, 3)),
        }
        for name, (tensor, shape) in expected.items():
            if tensor.dim() != len(shape) or any(
                s is not None and s != t for s, t in zip(shape, tensor.shape)
            ):
                want = tuple("*" if s is None else s for s in shape)
                raise ValueError(f"{name}: expected shape {want}, got {tuple(tensor.shape)}")

    def forward(
        self,
        ego: torch.Tensor,
        neighbors: torch.Tensor,
        map_lanes: torch.Tensor,
        map_crosswalks: torch.Tensor,
    ) -> PredictorOutput:
        self._check_inputs(ego, neighbors, map_lanes, map_crosswalks)
        # 1. agents and map elements
        actors = encode_actors(self.vehicle_net, self.pedestrian_net, self.cyclist_net, ego, neighbors)
        lanes = encode_points(self.lane_net, map_lanes)  # blank (padding) elements encoded once
        crosswalks = encode_points(self.crosswalk_net, map_crosswalks)
        # 2. agent-agent, then each agent with its own map (3 modes)
        agent_agent = self.agent_agent(actors, actor_mask(ego, neighbors))
        tokens, agent_map = self.agent_map(
            agent_agent, lanes, crosswalks, map_mask(map_lanes, map_crosswalks)
        )
        # 3. ego plan + cost weights, neighbour predictions, mode scores
        plans, cost_weights = self.av_decoder(agent_map[:, :, 0], agent_agent[:, 0])
        predictions = self.agent_decoder(agent_map[:, :, 1:], agent_agent[:, 1:], neighbors[:, :, -1])
        scores = self.score_head(tokens, agent_agent, agent_map)
        return PredictorOutput(plans=plans, predictions=predictions, scores=scores, cost_weights=cost_weights)

    def predict(self, batch: ScenarioBatch) -> PredictorOutput:
        """Forward on a collated `ScenarioBatch` (its tensors must already be on the model's device)."""
        return self(batch.ego, batch.neighbors, batch.map_lanes, batch.map_crosswalks)


def num_parameters(model: nn.Module, trainable_only: bool = False) -> int:
    """Number of parameter elements (buffers excluded)."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad or not trainable_only)
