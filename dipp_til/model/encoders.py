"""Agent, lane and crosswalk encoders of the DIPP predictor (upstream DIPP model/predictor.py).

Sub-widths follow DIPP's ratios to the feature width `w` (256 at the default): lane polylines
Linear(3 → w/2) ×3, speed limit Linear(1 → w/4), categorical embeddings of size w/4, point-net
2w → lane_hidden → w; crosswalk MLP 3 → w/4 → w/2 → w. Module and parameter names equal DIPP's,
so a DIPP `state_dict` maps onto them one to one (see `checkpoint_keys`).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from dipp_til.types import AgentCol, LaneCol, ObjectType

# Lane categorical features: (attribute, column, table size, padding index) in DIPP's order.
LANE_EMBEDDINGS: tuple[tuple[str, int, int, int | None], ...] = (
    ("self_type", LaneCol.LANE_TYPE, 4, 0),
    ("left_type", LaneCol.LEFT_TYPE, 11, 0),
    ("right_type", LaneCol.RIGHT_TYPE, 11, 0),
    ("traffic_light_type", LaneCol.TRAFFIC_LIGHT, 9, 0),
    ("interpolating", LaneCol.INTERPOLATING, 2, None),
    ("stop_sign", LaneCol.STOP_SIGN, 2, None),
    ("stop_point", LaneCol.STOP_POINT, 2, None),
)
AGENT_INPUT_FEATURES = 8  # x, y, heading, vx, vy, length, width, height


def safe_index(values: torch.Tensor, size: int) -> torch.Tensor:
    """Indices from float codes: NaN/inf → 0, truncated like DIPP's `.int()`, clamped to [0, size)."""
    return torch.nan_to_num(values, nan=0.0, posinf=0.0, neginf=0.0).long().clamp_(0, size - 1)


class AgentEncoder(nn.Module):
    """LSTM over an agent's history; returns the output at the last (current) step.

    forward: history (N, H, ≥8) → (N, width). Only the first 8 features are read.
    """

    def __init__(self, width: int, layers: int) -> None:
        super().__init__()
        self.motion = nn.LSTM(AGENT_INPUT_FEATURES, width, layers, batch_first=True)

    def forward(self, history: torch.Tensor) -> torch.Tensor:
        output, _ = self.motion(history[..., :AGENT_INPUT_FEATURES])
        return output[:, -1]


def encode_actors(
    vehicle: AgentEncoder,
    pedestrian: AgentEncoder,
    cyclist: AgentEncoder,
    ego: torch.Tensor,
    neighbors: torch.Tensor,
) -> torch.Tensor:
    """Encode ego (vehicle encoder) and neighbours (encoder chosen by type at the last history step).

    ego: (B, H, 8); neighbors: (B, N, H, 9) → actors (B, 1 + N, width). Type 2 → pedestrian,
    3 → cyclist, anything else (vehicle, unset, other, padding) → vehicle, as DIPP. DIPP runs all
    three encoders on every neighbour and selects; running each encoder only on the agents it is
    selected for gives the same values and gradients. An encoder with no agent in the batch is tied
    into the graph with a zero term so that its parameters still get (zero) gradients, as in DIPP
    (keeps DDP's every-parameter-used contract).
    """
    batch, num_nb, hist, _ = neighbors.shape
    agents = torch.cat([ego[:, None, :, :AGENT_INPUT_FEATURES], neighbors[..., :AGENT_INPUT_FEATURES]], dim=1)
    agents = agents.reshape(batch * (num_nb + 1), hist, AGENT_INPUT_FEATURES)
    ego_type = ego.new_full((batch, 1), float(ObjectType.VEHICLE))
    agent_type = torch.cat([ego_type, neighbors[:, :, -1, AgentCol.TYPE]], dim=1).reshape(-1)
    is_ped = agent_type == float(ObjectType.PEDESTRIAN)
    is_cyc = agent_type == float(ObjectType.CYCLIST)
    groups = ((vehicle, ~(is_ped | is_cyc)), (pedestrian, is_ped), (cyclist, is_cyc))
    out = agents.new_zeros(agents.shape[0], vehicle.motion.hidden_size)
    for encoder, selected in groups:
        idx = selected.nonzero(as_tuple=True)[0]
        if idx.numel() > 0:
            out = out.index_copy(0, idx, encoder(agents.index_select(0, idx)))
        elif torch.is_grad_enabled():
            out = out + _zero_anchor(encoder)
    return out.reshape(batch, num_nb + 1, -1)


def _zero_anchor(module: nn.Module) -> torch.Tensor:
    """0 · Σ one element of every parameter: a scalar zero that depends on all of `module`'s parameters."""
    return sum(p.reshape(-1)[0] for p in module.parameters()) * 0.0


class LaneEncoder(nn.Module):
    """Per-point lane encoder: (..., 17) lane features → (..., width).

    DIPP: concat[self_line(x, y, h), left_line(...), right_line(...), speed_limit(v), Σ 7 embeddings]
    (2w) → Linear → ReLU → Linear → ReLU. The first point-net layer is linear in the concatenated
    linear embeddings, so it is evaluated with composed weights (one (10 + w/4) → lane_hidden
    product per point instead of 10 → 2w → lane_hidden); mathematically identical, ≈2.3× fewer
    point-net FLOPs at the default sizes.
    """

    def __init__(self, width: int, hidden: int) -> None:
        super().__init__()
        line, attr = width // 2, width // 4
        self.self_line = nn.Linear(3, line)
        self.left_line = nn.Linear(3, line)
        self.right_line = nn.Linear(3, line)
        self.speed_limit = nn.Linear(1, attr)
        for name, _, size, pad in LANE_EMBEDDINGS:
            setattr(self, name, nn.Embedding(size, attr, padding_idx=pad))
        self.pointnet = nn.Sequential(
            nn.Linear(2 * width, hidden), nn.ReLU(), nn.Linear(hidden, width), nn.ReLU()
        )

    def attributes(self, lanes: torch.Tensor) -> torch.Tensor:
        """Sum of the 7 categorical embeddings: (..., 17) → (..., w/4)."""
        total = None
        for name, col, size, _ in LANE_EMBEDDINGS:
            emb = getattr(self, name)(safe_index(lanes[..., col], size))
            total = emb if total is None else total + emb
        return total

    def _composed_first_layer(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Weight (hidden, 10 + w/4) and bias (hidden,) of pointnet.0 ∘ [line, line, line, speed, id]."""
        first: nn.Linear = self.pointnet[0]
        blocks = (self.self_line, self.left_line, self.right_line, self.speed_limit)
        sizes = [b.out_features for b in blocks] + [self.self_type.embedding_dim]
        cols = torch.split(first.weight, sizes, dim=1)
        weight = torch.cat([c @ b.weight for c, b in zip(cols, blocks)] + [cols[-1]], dim=1)
        bias = first.bias + sum(c @ b.bias for c, b in zip(cols, blocks))
        return weight, bias

    def forward(self, lanes: torch.Tensor) -> torch.Tensor:
        weight, bias = self._composed_first_layer()
        inputs = torch.cat([lanes[..., : LaneCol.SPEED_LIMIT + 1], self.attributes(lanes)], dim=-1)
        hidden = torch.relu(nn.functional.linear(inputs, weight, bias))
        return self.pointnet[3](self.pointnet[2](hidden))


@dataclass(frozen=True)
class MapPoints:
    """Encoded points of a batch of map elements, the blank ones left out.

    A blank element (every feature of every point exactly 0: DIPP's padding of a missing lane or
    crosswalk, ≈ half of the lane slots of a frame) has the same encoding at every point, `blank`.
    points: (n, P, E) encoded points of the n non-blank elements, in the flattened (B·A·K) element
    order; rows: (n,) long, their positions in that order; blank: (E,) the encoding of an all-zero
    point; shape: (B, A, K, P), the element layout.
    """

    points: torch.Tensor
    rows: torch.Tensor
    blank: torch.Tensor
    shape: tuple[int, int, int, int]

    @classmethod
    def dense(cls, points: torch.Tensor) -> MapPoints:
        """Every element kept: encoded points (B, A, K, P, E) as they are (tests, other callers)."""
        b, a, k, p, e = points.shape
        rows = torch.arange(b * a * k, device=points.device)
        return cls(points.reshape(b * a * k, p, e), rows, points.new_zeros(e), (b, a, k, p))

    def to_dense(self) -> torch.Tensor:
        """(B, A, K, P, E): blank elements filled with `blank` at every point."""
        b, a, k, p = self.shape
        full = self.blank.expand(b * a * k, p, -1).index_copy(0, self.rows, self.points)
        return full.view(b, a, k, p, -1)


def encode_points(encoder: nn.Module, elements: torch.Tensor) -> MapPoints:
    """Run a point encoder on the non-blank elements (B, A, K, P, F) and once on an all-zero point.

    The same values as `encoder(elements)` (to float rounding) for a per-point encoder, with the blank
    elements' P points encoded once in all. Gradients w.r.t. the parameters are those of the full
    evaluation; the inputs of blank elements get none.
    """
    b, a, k, p, f = elements.shape
    flat = elements.reshape(b * a * k, p, f)
    rows = flat.ne(0).flatten(1).any(dim=1).nonzero(as_tuple=True)[0]
    inputs = torch.cat([flat.index_select(0, rows).reshape(-1, f), flat.new_zeros(1, f)])
    encoded = encoder(inputs)
    points, blank = encoded[:-1].view(rows.numel(), p, encoded.shape[-1]), encoded[-1]
    return MapPoints(points, rows, blank, (b, a, k, p))


class CrosswalkEncoder(nn.Module):
    """Per-point crosswalk MLP 3 → w/4 → w/2 → w with ReLU after each: (..., 3) → (..., width)."""

    def __init__(self, width: int) -> None:
        super().__init__()
        self.point_net = nn.Sequential(
            nn.Linear(3, width // 4), nn.ReLU(),
            nn.Linear(width // 4, width // 2), nn.ReLU(),
            nn.Linear(width // 2, width), nn.ReLU(),
        )  # fmt: skip

    def forward(self, crosswalks: torch.Tensor) -> torch.Tensor:
        return self.point_net(crosswalks[..., :3])
