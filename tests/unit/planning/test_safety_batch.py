"""Safety residual is batch independent (README "Deviations"), unlike upstream DIPP's.

Upstream sizes the safety distance s_eps with `torch.index_select(neighbors_len, 1, index)[:, 0]`:
index (B,) holds each row's nearest interactive neighbour slot, index_select gives (B, B) and [:, 0]
keeps, for every batch row b, the length of b's neighbour in the slot chosen by row 0. So a frame's
residual (and PP-TIL's safety feature) depends on which frame is first in the batch. Ours gathers each
row's own slot. `upstream_safety` restates upstream's rule on our Frenet projection.
"""

import torch

from dipp_til.planning import scenes
from dipp_til.planning.costs.safety import KEY_STEPS, safety_residual
from dipp_til.planning.reference import frenet
from dipp_til.types import AgentCol

EGO_LEN, CAR, TRUCK = 4.5, 4.5, 12.0


def upstream_safety(traj, neighbors_xy, current_state, ref_line, steps=KEY_STEPS):
    """Upstream's safety residual (B, S), including its batch-row-0 length selection."""
    nbr_rows = current_state[:, 1:]
    valid = current_state[:, 1:, -1] != 0
    l_eps = (current_state[:, :1, AgentCol.WIDTH] + nbr_rows[..., AgentCol.WIDTH]) / 2 + 0.5
    s_ego, l_ego = frenet(traj[..., :2], ref_line)
    expanded = ref_line[:, None].expand(-1, neighbors_xy.shape[1], -1, -1)
    s_nbr, l_nbr = frenet(neighbors_xy[..., :2], expanded)
    out = []
    for t in steps:
        interactive = (s_nbr[..., t] > s_ego[:, t, None]) & (
            (l_ego[:, t, None] - l_nbr[..., t]).abs() < l_eps
        )
        dist = torch.linalg.norm(traj[:, None, t, :2] - neighbors_xy[:, :, t, :2], dim=-1)
        dist = dist.masked_fill(~(interactive & valid), 100.0)
        d, index = dist.min(dim=1)
        lengths = torch.index_select(nbr_rows[..., AgentCol.LENGTH], 1, index)[:, 0]
        s_eps = (current_state[:, 0, AgentCol.LENGTH] + lengths) / 2 + 5.0
        out.append((s_eps - d) * (d < s_eps))
    return torch.stack(out, dim=1)


def _batch():
    """Row 0: a car in slot 0, 6 m ahead. Row 1: slot 0 empty, a truck in slot 1, 6 m ahead."""
    xy = torch.full((2, 10, 2), 0.0, dtype=torch.float64)
    xy[0, 0] = torch.tensor([6.0, 0.0])
    xy[1, 1] = torch.tensor([6.0, 0.0])
    cs = scenes.current_state(2, speed=0.0)
    cs[0, 1, :2], cs[0, 1, 5:8] = xy[0, 0], torch.tensor([CAR, 2.0, 1.5])
    cs[1, 2, :2], cs[1, 2, 5:8] = xy[1, 1], torch.tensor([TRUCK, 2.5, 3.5])
    traj = torch.zeros(2, 50, 2, dtype=torch.float64)  # ego stays at the origin
    return traj, scenes.static_predictions(xy)[..., :2], cs, scenes.ref_line(2)


def test_upstream_residual_depends_on_batch_row_zero_ours_does_not():
    traj, nbr, cs, ref = _batch()
    ours = safety_residual(traj, nbr, cs, ref)
    upstream = upstream_safety(traj, nbr, cs, ref)
    alone = [safety_residual(traj[i : i + 1], nbr[i : i + 1], cs[i : i + 1], ref[i : i + 1]) for i in (0, 1)]
    up_alone = [
        upstream_safety(traj[i : i + 1], nbr[i : i + 1], cs[i : i + 1], ref[i : i + 1]) for i in (0, 1)
    ]
    # each frame alone: upstream and ours agree (d = 6 m; s_eps = (4.5 + L)/2 + 5)
    for i, length in ((0, CAR), (1, TRUCK)):
        expected = torch.full((1, len(KEY_STEPS)), (EGO_LEN + length) / 2 + 5.0 - 6.0, dtype=torch.float64)
        torch.testing.assert_close(alone[i], expected)
        torch.testing.assert_close(up_alone[i], expected)
    # batched: ours equals each frame alone; upstream's row 1 takes the length of its slot 0 (empty, 0 m)
    torch.testing.assert_close(ours, torch.cat(alone))
    torch.testing.assert_close(upstream[0], up_alone[0][0])
    s_eps_empty = EGO_LEN / 2 + 5.0  # slot 0 of row 1 has length 0
    torch.testing.assert_close(upstream[1], torch.full_like(upstream[1], s_eps_empty - 6.0))  # 1.25 m
    torch.testing.assert_close(alone[1][0] - upstream[1], torch.full_like(upstream[1], TRUCK / 2))  # not 7.25
    # and swapping the batch order changes upstream's result for the truck frame, not ours
    swapped = [t.flip(0) for t in (traj, nbr, cs, ref)]
    torch.testing.assert_close(safety_residual(*swapped).flip(0), ours)
    torch.testing.assert_close(upstream_safety(*swapped)[0], up_alone[1][0])
