"""A literal, deliberately slow restatement of DIPP's predictor (upstream DIPP model/predictor.py) for tests.

Written from the architecture table, not from upstream code: `nn.MultiheadAttention`, Python loops
over agents / lanes / modes, every neighbour through all three LSTMs then selected by type, the lane
point-net on the concatenated 2w features. Module names are DIPP's, so its `state_dict` is a DIPP
state dict. Used as the independent "source of the weights" in the checkpoint tests.
"""

from __future__ import annotations

import torch
from torch import nn

from dipp_til.config import ModelConfig


def _head(w: int, ffn: int, p: float) -> nn.Sequential:
    return nn.Sequential(
        nn.LayerNorm(w), nn.Linear(w, ffn), nn.ReLU(), nn.Dropout(p), nn.Linear(ffn, w), nn.LayerNorm(w)
    )


class _Agent(nn.Module):
    def __init__(self, w: int, layers: int) -> None:
        super().__init__()
        self.motion = nn.LSTM(8, w, layers, batch_first=True)

    def forward(self, x):
        return self.motion(x[..., :8])[0][:, -1]


class _Lane(nn.Module):
    def __init__(self, w: int, hidden: int) -> None:
        super().__init__()
        self.self_line, self.left_line, self.right_line = (nn.Linear(3, w // 2) for _ in range(3))
        self.speed_limit = nn.Linear(1, w // 4)
        self.self_type = nn.Embedding(4, w // 4, padding_idx=0)
        self.left_type = nn.Embedding(11, w // 4, padding_idx=0)
        self.right_type = nn.Embedding(11, w // 4, padding_idx=0)
        self.traffic_light_type = nn.Embedding(9, w // 4, padding_idx=0)
        self.interpolating = nn.Embedding(2, w // 4)
        self.stop_sign = nn.Embedding(2, w // 4)
        self.stop_point = nn.Embedding(2, w // 4)
        self.pointnet = nn.Sequential(nn.Linear(2 * w, hidden), nn.ReLU(), nn.Linear(hidden, w), nn.ReLU())

    def forward(self, x):
        attr = (
            self.self_type(x[..., 10].int()) + self.left_type(x[..., 11].int())
            + self.right_type(x[..., 12].int())
            + self.traffic_light_type(x[..., 13].int()) + self.stop_point(x[..., 14].int())
            + self.interpolating(x[..., 15].int()) + self.stop_sign(x[..., 16].int())
        )  # fmt: skip
        parts = [self.self_line(x[..., :3]), self.left_line(x[..., 3:6]), self.right_line(x[..., 6:9])]
        return self.pointnet(torch.cat(parts + [self.speed_limit(x[..., 9:10]), attr], dim=-1))


class _Crosswalk(nn.Module):
    def __init__(self, w: int) -> None:
        super().__init__()
        self.point_net = nn.Sequential(
            nn.Linear(3, w // 4),
            nn.ReLU(),
            nn.Linear(w // 4, w // 2),
            nn.ReLU(),
            nn.Linear(w // 2, w),
            nn.ReLU(),
        )

    def forward(self, x):
        return self.point_net(x)


class _Cross(nn.Module):
    def __init__(self, c: ModelConfig) -> None:
        super().__init__()
        self.cross_attention = nn.MultiheadAttention(c.width, c.heads, c.dropout, batch_first=True)
        self.transformer = _head(c.width, c.ffn, c.dropout)

    def forward(self, q, kv):
        return self.transformer(self.cross_attention(q, kv, kv)[0])


class _MultiModal(nn.Module):
    def __init__(self, c: ModelConfig) -> None:
        super().__init__()
        mha = [
            nn.MultiheadAttention(c.width, c.mode_heads, c.dropout, batch_first=True) for _ in range(c.modes)
        ]
        self.attention = nn.ModuleList(mha)
        self.ffn = _head(c.width, c.ffn, c.dropout)

    def forward(self, q, kv, mask):
        return self.ffn(torch.stack([a(q, kv, kv, key_padding_mask=mask)[0] for a in self.attention], dim=1))


class _Agent2Map(nn.Module):
    def __init__(self, c: ModelConfig) -> None:
        super().__init__()
        self.lane_attention, self.crosswalk_attention = _Cross(c), _Cross(c)
        self.map_attention = _MultiModal(c)

    def forward(self, agent, lanes, crosswalks, mask):
        q = agent[:, None]
        tokens = [self.lane_attention(q, lanes[:, i]) for i in range(lanes.shape[1])]
        tokens += [self.crosswalk_attention(q, crosswalks[:, i]) for i in range(crosswalks.shape[1])]
        tokens = torch.cat(tokens, dim=1)
        return tokens, self.map_attention(q, tokens, mask).squeeze(2)


class _Agent2Agent(nn.Module):
    def __init__(self, c: ModelConfig) -> None:
        super().__init__()
        layer = nn.TransformerEncoderLayer(c.width, c.heads, c.ffn, c.dropout, batch_first=True)
        self.interaction_net = nn.TransformerEncoder(layer, c.encoder_layers, enable_nested_tensor=False)

    def forward(self, x, mask):
        return self.interaction_net(x, src_key_padding_mask=mask)


class _Plan(nn.Module):
    def __init__(self, c: ModelConfig) -> None:
        super().__init__()
        w, self.t = c.width, c.future_len
        self.control = nn.Sequential(
            nn.Dropout(c.dropout), nn.Linear(2 * w, w), nn.ELU(), nn.Linear(w, self.t * 2)
        )
        self.cost = nn.Sequential(nn.Linear(1, w // 2), nn.ReLU(), nn.Linear(w // 2, 9), nn.Softmax(dim=-1))
        self.register_buffer("scale", torch.tensor([1, 1, 1, 1, 1, 10, 100]))  # int64, as DIPP
        self.register_buffer("constraint", torch.tensor([[10, 10]]))

    def forward(self, agent_map, agent):
        plans = self.control(torch.cat([agent_map, agent[:, None].repeat(1, agent_map.shape[1], 1)], -1))
        weights = torch.cat([self.cost(torch.ones(1, 1))[:, :7] * self.scale, self.constraint], dim=-1)
        return plans.view(agent.shape[0], -1, self.t, 2), weights


class _Predict(nn.Module):
    def __init__(self, c: ModelConfig) -> None:
        super().__init__()
        w, self.t = c.width, c.future_len
        self.decode = nn.Sequential(
            nn.Dropout(c.dropout), nn.Linear(2 * w, w), nn.ELU(), nn.Linear(w, self.t * 3)
        )

    def forward(self, agent_map, agents, current):
        b, m, n, _ = agent_map.shape
        out = self.decode(torch.cat([agent_map, agents[:, None].repeat(1, m, 1, 1)], -1)).view(
            b, m, n, self.t, 3
        )
        trajs = torch.empty_like(out)
        for i in range(m):
            for j in range(n):
                trajs[:, i, j] = current[:, j, None, :3] + out[:, i, j]
        return trajs


class _Score(nn.Module):
    def __init__(self, c: ModelConfig) -> None:
        super().__init__()
        w = c.width
        self.reduce = nn.Sequential(nn.Dropout(c.dropout), nn.Linear(2 * w, w), nn.ELU())
        self.decode = nn.Sequential(
            nn.Dropout(c.dropout), nn.Linear(2 * w, w // 2), nn.ELU(), nn.Linear(w // 2, 1)
        )

    def forward(self, tokens, agent_agent, agent_map):
        pooled = torch.cat([tokens.flatten(1, 2).max(1)[0], agent_agent.max(1)[0]], -1)
        scene = self.reduce(pooled.detach())[:, None].repeat(1, agent_map.shape[1], 1)
        return self.decode(torch.cat([scene, agent_map.max(2)[0].detach()], -1)).squeeze(-1)


class ReferenceDIPP(nn.Module):
    """forward(ego, neighbors, map_lanes, map_crosswalks) → (plans, predictions, scores, cost_weights)."""

    def __init__(self, c: ModelConfig) -> None:
        super().__init__()
        self.vehicle_net, self.pedestrian_net, self.cyclist_net = (
            _Agent(c.width, c.lstm_layers) for _ in range(3)
        )
        self.lane_net, self.crosswalk_net = _Lane(c.width, c.lane_hidden), _Crosswalk(c.width)
        self.agent_map, self.agent_agent = _Agent2Map(c), _Agent2Agent(c)
        self.plan, self.predict, self.score = _Plan(c), _Predict(c), _Score(c)

    def forward(self, ego, neighbors, map_lanes, map_crosswalks):
        n = neighbors.shape[1]
        veh = torch.stack([self.vehicle_net(neighbors[:, i]) for i in range(n)], 1)
        ped = torch.stack([self.pedestrian_net(neighbors[:, i]) for i in range(n)], 1)
        cyc = torch.stack([self.cyclist_net(neighbors[:, i]) for i in range(n)], 1)
        kind = neighbors[:, :, -1, -1, None]
        nb = torch.where(kind == 3, cyc, torch.where(kind == 2, ped, veh))
        actors = torch.cat([self.vehicle_net(ego)[:, None], nb], 1)
        actor_mask = torch.cat([ego[:, None, -1, 7], neighbors[:, :, -1, 7]], 1) == 0
        lanes, crosswalks = self.lane_net(map_lanes), self.crosswalk_net(map_crosswalks)
        mask = torch.cat([map_lanes[:, :, :, 0, 0] == 0, map_crosswalks[:, :, :, 0, 0] == 0], 2)
        mask[:, :, 0] = False
        agent_agent = self.agent_agent(actors, actor_mask)
        outs = [
            self.agent_map(agent_agent[:, i], lanes[:, i], crosswalks[:, i], mask[:, i]) for i in range(n + 1)
        ]
        tokens = torch.stack([o[0] for o in outs], 1)
        agent_map = torch.stack([o[1] for o in outs], 2)
        plans, weights = self.plan(agent_map[:, :, 0], agent_agent[:, 0])
        predictions = self.predict(agent_map[:, :, 1:], agent_agent[:, 1:], neighbors[:, :, -1])
        return plans, predictions, self.score(tokens, agent_agent, agent_map), weights
