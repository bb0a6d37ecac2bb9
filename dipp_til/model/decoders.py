"""Output heads of the DIPP predictor: AV plan + cost weights, neighbour prediction, mode scores."""

from __future__ import annotations

import torch
from torch import nn

from dipp_til.planning.costs.term_list import HeadLayout
from dipp_til.types import AgentCol


def _mlp_decoder(width: int, out: int, dropout: float) -> nn.Sequential:
    """Dropout → Linear(2w → w) → ELU → Linear(w → out), DIPP's decoder shape."""
    return nn.Sequential(nn.Dropout(dropout), nn.Linear(2 * width, width), nn.ELU(), nn.Linear(width, out))


class AVDecoder(nn.Module):
    """Ego control plans per mode and the batch-independent planner cost weights.

    forward: agent_map (B, M, E) ego's multi-modal map features, agent (B, E) ego's agent-agent
    feature → plans (B, M, T, 2) [acceleration m/s², steering rad] and cost_weights (1, K) in term
    order: the head gives K softmax outputs; a term with a `head_scale` gets its output × that scale,
    a term with a `head_constant` gets the constant (`layout`, from the term list; for DIPP's nine
    terms scale [1, 1, 1, 1, 1, 10, 100] and constants [10, 10]).
    """

    def __init__(self, width: int, future_len: int, dropout: float, layout: HeadLayout) -> None:
        super().__init__()
        self.future_len = future_len
        self.control = _mlp_decoder(width, future_len * 2, dropout)
        self.cost = nn.Sequential(
            nn.Linear(1, width // 2),
            nn.ReLU(),
            nn.Linear(width // 2, layout.size),
            nn.Softmax(dim=-1),
        )
        # Buffer names and shapes are DIPP's (`plan.scale`, `plan.constraint`) for its checkpoints.
        self.register_buffer("scale", torch.tensor(layout.scales, dtype=torch.float32))
        constants = torch.tensor([layout.constants], dtype=torch.float32).reshape(1, -1)
        self.register_buffer("constraint", constants)
        self.register_buffer("scaled_index", torch.tensor(layout.scaled, dtype=torch.long), persistent=False)
        # term order of [scaled terms…, fixed terms…]
        order = torch.argsort(torch.tensor([*layout.scaled, *layout.fixed], dtype=torch.long))
        self.register_buffer("term_order", order, persistent=False)

    def cost_weights(self) -> torch.Tensor:
        """(1, K) planner cost weights in term order (the head's input is the constant 1)."""
        first: nn.Linear = self.cost[0]
        dummy = torch.ones(1, 1, dtype=first.weight.dtype, device=first.weight.device)
        learned = self.cost(dummy)[:, self.scaled_index] * self.scale
        return torch.cat([learned, self.constraint.to(learned.dtype)], dim=-1)[:, self.term_order]

    def forward(self, agent_map: torch.Tensor, agent: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        b, m, _ = agent_map.shape
        feature = torch.cat([agent_map, agent[:, None].expand(-1, m, -1)], dim=-1)
        plans = self.control(feature).view(b, m, self.future_len, 2)
        return plans, self.cost_weights()


class AgentDecoder(nn.Module):
    """Neighbour trajectories per mode as offsets from each neighbour's current pose.

    forward: agent_map (B, M, N, E), agents (B, N, E), current (B, N, ≥3) last history row
    → (B, M, N, T, 3) [x m, y m, heading rad] = current (x, y, θ) + decoded (Δx, Δy, Δθ)
    (offsets from the current pose at every step, not cumulative; heading not wrapped, as DIPP).
    """

    def __init__(self, width: int, future_len: int, dropout: float) -> None:
        super().__init__()
        self.future_len = future_len
        self.decode = _mlp_decoder(width, future_len * 3, dropout)

    def forward(self, agent_map: torch.Tensor, agents: torch.Tensor, current: torch.Tensor) -> torch.Tensor:
        b, m, n, _ = agent_map.shape
        feature = torch.cat([agent_map, agents[:, None].expand(-1, m, -1, -1)], dim=-1)
        offsets = self.decode(feature).view(b, m, n, self.future_len, 3)
        origin = current[..., AgentCol.X : AgentCol.HEADING + 1]
        return origin[:, None, :, None, :] + offsets


class Score(nn.Module):
    """Mode logits from detached, max-pooled scene features.

    forward: map_tokens (B, A, K, E), agent_agent (B, A, E), agent_map (B, M, A, E) → scores (B, M).
    Pools over every token and agent, padding included (as DIPP); inputs are detached so the score
    loss trains only this head.
    """

    def __init__(self, width: int, dropout: float) -> None:
        super().__init__()
        self.reduce = nn.Sequential(nn.Dropout(dropout), nn.Linear(2 * width, width), nn.ELU())
        self.decode = nn.Sequential(
            nn.Dropout(dropout), nn.Linear(2 * width, width // 2), nn.ELU(), nn.Linear(width // 2, 1)
        )

    def forward(
        self, map_tokens: torch.Tensor, agent_agent: torch.Tensor, agent_map: torch.Tensor
    ) -> torch.Tensor:
        b, e, m = map_tokens.shape[0], map_tokens.shape[-1], agent_map.shape[1]
        scene = torch.cat([map_tokens.reshape(b, -1, e).amax(dim=1), agent_agent.amax(dim=1)], dim=-1)
        scene = self.reduce(scene.detach())
        modes = agent_map.detach().amax(dim=2)
        return self.decode(torch.cat([scene[:, None].expand(-1, m, -1), modes], dim=-1)).squeeze(-1)
