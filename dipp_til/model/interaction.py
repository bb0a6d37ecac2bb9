"""Attention blocks of the DIPP predictor: agent-agent transformer and agent-map cross attention.

Every DIPP cross attention has a single query token (one agent), so `SingleQueryAttention`
evaluates multi-head attention in the form softmax((q Wₖₕᵀ) xⱼ) with the value projection applied
after pooling, Σⱼ aⱼ (xⱼ Wᵥₕᵀ + bᵥₕ) = (Σⱼ aⱼ xⱼ) Wᵥₕᵀ + (Σⱼ aⱼ) bᵥₕ. That is the same function as
`nn.MultiheadAttention` (same parameters, names and init, attention-weight dropout) without
projecting the 100 points of every lane (≈25× fewer FLOPs per lane at the default sizes). A blank
(padding) map element's points all encode to the same vector, so its attention output is computed
without its points (`forward_points`).
"""

from __future__ import annotations

import math

import torch
from torch import nn

from dipp_til.model.encoders import MapPoints


class SingleQueryAttention(nn.Module):
    """Multi-head attention of one query over L keys (= values), parameters as `nn.MultiheadAttention`.

    forward: query (N, E), keys (N, L, E), key_padding_mask (N, L) bool (True = ignore) or None
    → (N, E). At least one key per row must be unmasked.
    """

    def __init__(self, embed_dim: int, num_heads: int, dropout: float) -> None:
        super().__init__()
        if embed_dim % num_heads:
            raise ValueError(f"embed_dim {embed_dim} not divisible by num_heads {num_heads}")
        self.embed_dim, self.num_heads, self.dropout = embed_dim, num_heads, dropout
        self.in_proj_weight = nn.Parameter(torch.empty(3 * embed_dim, embed_dim))
        self.in_proj_bias = nn.Parameter(torch.empty(3 * embed_dim))
        self.out_proj = nn.Linear(embed_dim, embed_dim)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """`nn.MultiheadAttention`'s init: Xavier-uniform input projection, zero biases."""
        nn.init.xavier_uniform_(self.in_proj_weight)
        nn.init.zeros_(self.in_proj_bias)
        nn.init.zeros_(self.out_proj.bias)

    def forward(
        self, query: torch.Tensor, keys: torch.Tensor, key_padding_mask: torch.Tensor | None = None
    ) -> torch.Tensor:
        weights = self._weights(query, keys, key_padding_mask)
        weights = nn.functional.dropout(weights, self.dropout, self.training)
        return self.out_proj(self._values(weights, keys).reshape(query.shape[0], self.embed_dim))

    def forward_points(self, query: torch.Tensor, points: MapPoints) -> torch.Tensor:
        """`forward(query, points.to_dense() as (N, P, E))` without attending over blank elements' points.

        query (N, E), one per element (N = B·A·K) → (N, E). A blank element's keys are all equal, so its
        output does not depend on the query: the dropped-out weights' total times the value of `blank`.
        Dropout draws one (N, heads, P) mask as `forward` does (the same random stream).
        """
        n, e, h = query.shape[0], self.embed_dim, self.num_heads
        rows, keys, length = points.rows, points.points, points.shape[-1]
        weights = self._weights(query.index_select(0, rows), keys, None)
        mass = query.new_ones(n, h)  # Σⱼ aⱼ of a blank element's (equal) weights
        if self.training and self.dropout > 0:
            noise = nn.functional.dropout(query.new_ones(n, h, length), self.dropout, True)
            weights = weights * noise.index_select(0, rows)
            mass = (noise * (1.0 / length)).sum(-1)
        _, _, w_v = self.in_proj_weight.chunk(3)
        _, _, b_v = self.in_proj_bias.chunk(3)
        blank_value = nn.functional.linear(points.blank, w_v, b_v).view(h, e // h)
        values = (mass[..., None] * blank_value).index_copy(0, rows, self._values(weights, keys))
        return self.out_proj(values.reshape(n, e))

    def _weights(
        self, query: torch.Tensor, keys: torch.Tensor, key_padding_mask: torch.Tensor | None
    ) -> torch.Tensor:
        """Attention weights (N, heads, L) before dropout."""
        n, e, h = query.shape[0], self.embed_dim, self.num_heads
        d = e // h
        w_q, w_k, _ = self.in_proj_weight.chunk(3)
        b_q, b_k, _ = self.in_proj_bias.chunk(3)
        q = nn.functional.linear(query, w_q, b_q).view(n, h, d) / math.sqrt(d)
        q_keys = torch.einsum("nhd,hde->nhe", q, w_k.view(h, d, e))  # query mapped into key-input space
        # q·b_k is the same for every key, so it cancels in the softmax; kept so b_k stays in the graph.
        logits = torch.bmm(q_keys, keys.transpose(1, 2)) + (q * b_k.view(h, d)).sum(-1, keepdim=True)
        if key_padding_mask is not None:
            logits = logits.masked_fill(key_padding_mask[:, None, :], float("-inf"))
        return torch.softmax(logits, dim=-1)

    def _values(self, weights: torch.Tensor, keys: torch.Tensor) -> torch.Tensor:
        """Per-head values (N, heads, E / heads) of weights (N, heads, L) over keys (N, L, E)."""
        e, h = self.embed_dim, self.num_heads
        _, _, w_v = self.in_proj_weight.chunk(3)
        _, _, b_v = self.in_proj_bias.chunk(3)
        pooled = torch.bmm(weights, keys)  # (N, h, E)
        values = torch.einsum("nhe,hde->nhd", pooled, w_v.view(h, e // h, e))
        return values + weights.sum(-1, keepdim=True) * b_v.view(h, e // h)


def _norm_ffn(width: int, ffn: int, dropout: float) -> nn.Sequential:
    """DIPP's post-attention head: LayerNorm → Linear → ReLU → Dropout → Linear → LayerNorm (no residual)."""
    return nn.Sequential(
        nn.LayerNorm(width), nn.Linear(width, ffn), nn.ReLU(), nn.Dropout(dropout),
        nn.Linear(ffn, width), nn.LayerNorm(width),
    )  # fmt: skip


class CrossTransformer(nn.Module):
    """One agent query over the points of one map element: (N, E), (N, L, E) → (N, E)."""

    def __init__(self, width: int, heads: int, ffn: int, dropout: float) -> None:
        super().__init__()
        self.cross_attention = SingleQueryAttention(width, heads, dropout)
        self.transformer = _norm_ffn(width, ffn, dropout)

    def forward(self, query: torch.Tensor, keys: torch.Tensor) -> torch.Tensor:
        return self.transformer(self.cross_attention(query, keys))

    def forward_points(self, query: torch.Tensor, points: MapPoints) -> torch.Tensor:
        """query (N, E), one per element of `points` (N = B·A·K) → (N, E); see `SingleQueryAttention`."""
        return self.transformer(self.cross_attention.forward_points(query, points))


class MultiModalTransformer(nn.Module):
    """One attention per mode of the agent over its map tokens: (N, E), (N, K, E), (N, K) → (N, M, E)."""

    def __init__(self, width: int, heads: int, ffn: int, modes: int, dropout: float) -> None:
        super().__init__()
        self.attention = nn.ModuleList(SingleQueryAttention(width, heads, dropout) for _ in range(modes))
        self.ffn = _norm_ffn(width, ffn, dropout)

    def forward(self, query: torch.Tensor, tokens: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        per_mode = torch.stack([attn(query, tokens, mask) for attn in self.attention], dim=1)
        return self.ffn(per_mode)


class Agent2Map(nn.Module):
    """Agent-map interaction, weights shared over agents (all agents folded into the batch).

    forward: agents (B, A, E), lanes (B, A, NL, P, E), crosswalks (B, A, NC, P, E) (encoded points,
    dense or as `MapPoints` with the blank elements left out), map_mask (B, A, NL + NC) bool
    (True = padding) → map tokens (B, A, NL + NC, E) and agent-map features (B, M, A, E).
    """

    def __init__(self, width: int, heads: int, mode_heads: int, ffn: int, modes: int, dropout: float) -> None:
        super().__init__()
        self.lane_attention = CrossTransformer(width, heads, ffn, dropout)
        self.crosswalk_attention = CrossTransformer(width, heads, ffn, dropout)
        self.map_attention = MultiModalTransformer(width, mode_heads, ffn, modes, dropout)

    @staticmethod
    def _attend(
        block: CrossTransformer, agents: torch.Tensor, elements: MapPoints | torch.Tensor
    ) -> torch.Tensor:
        if isinstance(elements, torch.Tensor):
            elements = MapPoints.dense(elements)
        b, a, k, _ = elements.shape
        e = agents.shape[-1]
        query = agents[:, :, None].expand(b, a, k, e).reshape(b * a * k, e)
        return block.forward_points(query, elements).view(b, a, k, e)

    def forward(
        self,
        agents: torch.Tensor,
        lanes: MapPoints | torch.Tensor,
        crosswalks: MapPoints | torch.Tensor,
        map_mask: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        b, a, e = agents.shape
        tokens = torch.cat(
            [
                self._attend(self.lane_attention, agents, lanes),
                self._attend(self.crosswalk_attention, agents, crosswalks),
            ],
            dim=2,
        )
        k = tokens.shape[2]
        modal = self.map_attention(
            agents.reshape(b * a, e), tokens.reshape(b * a, k, e), map_mask.reshape(b * a, k)
        )
        return tokens, modal.view(b, a, -1, e).transpose(1, 2)


class Agent2Agent(nn.Module):
    """Post-norm transformer encoder over the agents: (B, A, E), padding mask (B, A) → (B, A, E).

    `nn.TransformerEncoder` as in DIPP (ReLU, dropout, 2 layers at the default). Nested tensors are
    disabled: PyTorch's eval fast path may otherwise zero-fill padded positions (version-dependent),
    which would change the score head's max-pool between grad and no-grad evaluation.
    """

    def __init__(self, width: int, heads: int, ffn: int, layers: int, dropout: float) -> None:
        super().__init__()
        layer = nn.TransformerEncoderLayer(
            d_model=width,
            nhead=heads,
            dim_feedforward=ffn,
            dropout=dropout,
            activation="relu",
            batch_first=True,
        )
        self.interaction_net = nn.TransformerEncoder(layer, num_layers=layers, enable_nested_tensor=False)

    def forward(self, actors: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        return self.interaction_net(actors, src_key_padding_mask=mask)
