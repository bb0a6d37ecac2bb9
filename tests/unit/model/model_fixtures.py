"""Seeded synthetic network inputs and an analytic parameter count for the model tests."""

from __future__ import annotations

import torch

from dipp_til.config import ModelConfig
from dipp_til.model.encoders import LANE_EMBEDDINGS
from dipp_til.types import AgentCol, LaneCol

# (column, table size) of the categorical lane features
LANE_CODES = tuple((col, size) for _, col, size, _ in LANE_EMBEDDINGS)


def make_inputs(batch: int, seed: int = 0, lanes: int = 6, crosswalks: int = 4, points: int = 100):
    """(ego (B,20,8), neighbors (B,10,20,9), map_lanes (B,11,NL,P,17), map_crosswalks (B,11,NC,P,3)).

    Every agent valid (height 1.5 m), neighbour types cycling 1, 2, 3, lane codes inside their
    tables, no map element padded (first point x ≠ 0).
    """
    g = torch.Generator().manual_seed(seed)
    ego = torch.randn(batch, 20, 8, generator=g)
    ego[..., AgentCol.HEIGHT] = 1.5
    neighbors = torch.randn(batch, 10, 20, 9, generator=g)
    neighbors[..., AgentCol.HEIGHT] = 1.5
    neighbors[..., AgentCol.TYPE] = (torch.arange(10) % 3 + 1).float()[None, :, None]
    map_lanes = torch.randn(batch, 11, lanes, points, 17, generator=g)
    for col, size in LANE_CODES:
        map_lanes[..., col] = torch.randint(0, size, map_lanes.shape[:-1], generator=g).float()
    map_lanes[..., 0, LaneCol.X] = map_lanes[..., 0, LaneCol.X].abs() + 1.0
    map_crosswalks = torch.randn(batch, 11, crosswalks, points, 3, generator=g)
    map_crosswalks[..., 0, 0] = map_crosswalks[..., 0, 0].abs() + 1.0
    return ego, neighbors, map_lanes, map_crosswalks


def expected_parameters(c: ModelConfig) -> int:
    """Parameter count of DIPP's architecture (upstream_reference §2.3) as a function of the sizes."""
    w, f = c.width, c.ffn
    lstm = 4 * w * (8 + w) + 8 * w + (c.lstm_layers - 1) * (4 * w * 2 * w + 8 * w)
    embeddings = sum(size for _, size in LANE_CODES) * (w // 4)
    lane = 3 * (3 * w // 2 + w // 2) + 2 * (w // 4) + embeddings + (2 * w + 1) * c.lane_hidden + (c.lane_hidden + 1) * w
    crosswalk = 4 * (w // 4) + (w // 4 + 1) * (w // 2) + (w // 2 + 1) * w
    mha = 3 * w * w + 3 * w + w * w + w
    norm_ffn = 4 * w + (w + 1) * f + (f + 1) * w
    agent_map = 2 * (mha + norm_ffn) + c.modes * mha + norm_ffn
    agent_agent = c.encoder_layers * (mha + (w + 1) * f + (f + 1) * w + 4 * w)
    k = len(c.cost_scale) + len(c.cost_constants)
    plan = (2 * w + 1) * w + (w + 1) * 2 * c.future_len + 2 * (w // 2) + (w // 2 + 1) * k
    predict = (2 * w + 1) * w + (w + 1) * 3 * c.future_len
    score = (2 * w + 1) * w + (2 * w + 1) * (w // 2) + w // 2 + 1
    return 3 * lstm + lane + crosswalk + agent_map + agent_agent + plan + predict + score
