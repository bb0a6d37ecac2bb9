"""Seeded random network inputs with a valid structure (for tests, benchmarks and smoke runs).

Not scenario data (see `dipp_til.data` for that): features are standard normal, but heights are
positive (agents valid), neighbour types cycle vehicle / pedestrian / cyclist, lane codes lie in
their embedding tables and no map element is padded (first point x ≠ 0) unless `blank_fraction` asks
for blank (all-zero, DIPP's padding) lanes and crosswalks.
"""

from __future__ import annotations

import torch

from dipp_til import types
from dipp_til.model.encoders import LANE_EMBEDDINGS
from dipp_til.types import AgentCol, CrosswalkCol, LaneCol


def random_inputs(
    batch: int,
    seed: int = 0,
    num_neighbors: int = types.NUM_NEIGHBORS,
    lanes: int = types.NUM_LANES,
    crosswalks: int = types.NUM_CROSSWALKS,
    points: int = types.NUM_MAP_POINTS,
    hist: int = types.HIST_LEN,
    blank_fraction: float = 0.0,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """ego (B, H, 8), neighbors (B, N, H, 9), map_lanes (B, 1+N, NL, P, 17), crosswalks (B, 1+N, NC, P, 3).

    blank_fraction: share of the lanes and of the crosswalks set to all zeros (a seeded random choice;
    ≈ 0.55 in the study's synthetic frames).
    """
    g = torch.Generator().manual_seed(seed)
    agents = num_neighbors + 1
    ego = torch.randn(batch, hist, 8, generator=g)
    ego[..., AgentCol.HEIGHT] = 1.5
    neighbors = torch.randn(batch, num_neighbors, hist, 9, generator=g)
    neighbors[..., AgentCol.HEIGHT] = 1.5
    neighbors[..., AgentCol.TYPE] = (torch.arange(num_neighbors) % 3 + 1).float()[None, :, None]
    map_lanes = torch.randn(batch, agents, lanes, points, 17, generator=g)
    for _, col, size, _ in LANE_EMBEDDINGS:
        map_lanes[..., col] = torch.randint(0, size, map_lanes.shape[:-1], generator=g).float()
    map_lanes[..., 0, LaneCol.X] = map_lanes[..., 0, LaneCol.X].abs() + 1.0
    map_crosswalks = torch.randn(batch, agents, crosswalks, points, 3, generator=g)
    map_crosswalks[..., 0, CrosswalkCol.X] = map_crosswalks[..., 0, CrosswalkCol.X].abs() + 1.0
    if blank_fraction > 0:
        for elements in (map_lanes, map_crosswalks):
            elements[torch.rand(elements.shape[:3], generator=g) < blank_fraction] = 0.0
    return ego, neighbors, map_lanes, map_crosswalks
