"""Seeded network inputs (`random_inputs`, re-exported) and an analytic parameter count for tests."""

from __future__ import annotations

from dipp_til.config import ModelConfig
from dipp_til.model.encoders import LANE_EMBEDDINGS
from dipp_til.model.synthetic import random_inputs as make_inputs

__all__ = ["expected_parameters", "make_inputs"]

# (column, table size) of the categorical lane features
LANE_CODES = tuple((col, size) for _, col, size, _ in LANE_EMBEDDINGS)


def expected_parameters(c: ModelConfig, k: int = 9) -> int:
    """Parameter count of DIPP's architecture (DIPP model/predictor.py) as a function of the sizes."""
    w, f = c.width, c.ffn
    lstm = 4 * w * (8 + w) + 8 * w + (c.lstm_layers - 1) * (4 * w * 2 * w + 8 * w)
    embeddings = sum(size for _, size in LANE_CODES) * (w // 4)
    lane = (
        3 * (3 * w // 2 + w // 2)
        + 2 * (w // 4)
        + embeddings
        + (2 * w + 1) * c.lane_hidden
        + (c.lane_hidden + 1) * w
    )
    crosswalk = 4 * (w // 4) + (w // 4 + 1) * (w // 2) + (w // 2 + 1) * w
    mha = 3 * w * w + 3 * w + w * w + w
    norm_ffn = 4 * w + (w + 1) * f + (f + 1) * w
    agent_map = 2 * (mha + norm_ffn) + c.modes * mha + norm_ffn
    agent_agent = c.encoder_layers * (mha + (w + 1) * f + (f + 1) * w + 4 * w)
    # k: planner cost terms (the cost head's outputs), 9 for DIPP's terms
    plan = (2 * w + 1) * w + (w + 1) * 2 * c.future_len + 2 * (w // 2) + (w // 2 + 1) * k
    predict = (2 * w + 1) * w + (w + 1) * 3 * c.future_len
    score = (2 * w + 1) * w + (2 * w + 1) * (w // 2) + w // 2 + 1
    return 3 * lstm + lane + crosswalk + agent_map + agent_agent + plan + predict + score
