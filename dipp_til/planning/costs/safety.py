"""Safety term (upstream DIPP model/planner.py, term 9) and the shared `safety_residual`.

At key steps t: Frenet-project (detached) the ego rollout and the neighbours onto the ref line;
a neighbour is *interactive* if it is valid (current-state height ≠ 0), ahead in s (compared as the
nearest ref-line rows, which order the points as s does) and within the
lateral gap (w_ego + w_nbr)/2 + 0.5 m. d = Euclidean distance to the nearest interactive neighbour
(100 m if none); r_t = s_eps − d where d < s_eps, s_eps = (L_ego + L_nbr)/2 + 5 m, else 0.
"""

from __future__ import annotations

import torch

from dipp_til.planning.costs.base import EXT_CHANNELS, NEAREST_INDEX, Aux, RolloutTerm
from dipp_til.planning.names import CURRENT_STATE, PREDICTIONS, REF_LINE
from dipp_til.planning.nearest import BlockedSearch, DenseSearch, dense_is_faster
from dipp_til.planning.reference import lateral_offset, lateral_table, nearest_index
from dipp_til.types import AgentCol, StateCol

KEY_STEPS = (0, 2, 5, 9, 14, 19, 24, 29, 39, 49)
LATERAL_MARGIN = 0.5  # m
LONGITUDINAL_MARGIN = 5.0  # m
FAR = 100.0  # m, distance used for non-interactive neighbours
# prepared keys (`SafetyTerm.prepare`), in the order `_safety_parts` takes them
_PREPARED = tuple(
    f"safety.{k}"
    for k in ("neighbor_rows", "neighbor_l", "valid", "lateral_gap", "steps", "lateral_table", "reach")
)


def neighbor_rows_and_offsets(
    neighbors_xy: torch.Tensor,
    ref_line: torch.Tensor,
    steps: torch.Tensor,
    pruned: bool = False,
    table: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Detached nearest ref-line rows k and lateral offsets l of the neighbours at `steps`: each (B, N, S).
    Independent of the ego (their arc length is s = 0.1·(k − ego row), `reference.frenet`).

    pruned: search the flattened points of each ref line by `nearest.BlockedSearch`, or by
    `nearest.DenseSearch` where the points are few enough for the dense search to be faster (the same
    rows as the broadcast dense search; the fast paths' `prepare`), where neighbours and ref lines have
    the same batch size. table: `reference.lateral_table` of the ref line if already made."""
    nbr = neighbors_xy[..., steps, :2].detach()
    ref = ref_line.detach()
    expanded = ref[..., None, :, :].expand(*nbr.shape[:-2], *ref.shape[-2:])
    if pruned and nbr.ndim == 4 and ref.ndim == 3 and nbr.shape[0] == ref.shape[0]:
        flat = nbr.flatten(1, 2)
        search = DenseSearch(ref) if dense_is_faster(flat.shape[:-1].numel()) else BlockedSearch(ref)
        rows = search.index(flat).view(nbr.shape[:-1])
    else:
        rows = nearest_index(nbr, expanded)
    if table is not None:
        table = table[..., None, :, :].expand(*nbr.shape[:-2], *table.shape[-2:])
    return rows, lateral_offset(nbr, expanded, rows, table)


def _comparison_constants(current_state: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Detached (B, N, 1) neighbour validity (height ≠ 0) and lateral gap (w_ego + w_nbr)/2 + margin:
    they only enter comparisons, so they carry no gradient and are constants of a solve."""
    rows = current_state.detach()
    ego_row, nbr_rows = rows[..., 0, :], rows[..., 1:, :]
    valid = nbr_rows[..., AgentCol.HEIGHT] != 0  # (B, N)
    l_eps = (ego_row[..., None, AgentCol.WIDTH] + nbr_rows[..., AgentCol.WIDTH]) / 2 + LATERAL_MARGIN
    return valid[..., None], l_eps[..., None]


def _reach(current_state: torch.Tensor) -> torch.Tensor:
    """(B, N) s_eps of each neighbour, (L_ego + L_nbr)/2 + longitudinal margin (differentiable in the
    lengths, as upstream's; a constant of a solve)."""
    lengths = current_state[..., AgentCol.LENGTH]  # (B, 1 + N), the ego first
    return (lengths[..., :1] + lengths[..., 1:]) / 2 + LONGITUDINAL_MARGIN


def _safety_parts(traj, neighbors_xy, current_state, ref_line, steps, prepared=None, ego_nearest=None):
    """→ (residual (B, S), ego − selected neighbour xy (B, S, 2), d (B, S), gradient mask (B, S)).

    "Ahead in s" compares ref-line rows: s = 0.1·(k − ego row) with one ego row for the ego and its
    neighbours is strictly increasing in k (`reference.frenet`), so s_nbr > s_ego exactly when
    k_nbr > k_ego. prepared: the constants of a solve as `SafetyTerm.prepare` returns them (the same
    values as computed here without them): (neighbours' rows and l, validity, lateral gap, steps, the
    ref line's `lateral_table`, each neighbour's s_eps); ego_nearest: the rollout's nearest rows at
    `steps` if already known."""
    if prepared is None:
        idx = torch.as_tensor(steps, device=traj.device)
        k_nbr, l_nbr = neighbor_rows_and_offsets(neighbors_xy, ref_line, idx)
        valid, l_eps = _comparison_constants(current_state)
        table, reach = None, _reach(current_state)
    else:
        k_nbr, l_nbr, valid, l_eps, idx, table, reach = prepared
    ego = traj[..., idx, StateCol.X : StateCol.Y + 1]  # (B, S, 2) x, y
    nbr = neighbors_xy[..., idx, :2]  # (B, N, S, 2)
    ego_xy, ref = ego.detach(), ref_line.detach()
    k_ego = nearest_index(ego_xy, ref) if ego_nearest is None else ego_nearest
    l_ego = lateral_offset(ego_xy, ref, k_ego, table)
    ahead = k_nbr > k_ego[..., None, :]
    close = (l_ego[..., None, :] - l_nbr).abs() < l_eps
    interactive = ahead & close & valid  # (B, N, S)
    diff = ego[..., None, :, :] - nbr  # (B, N, S, 2)
    dist = torch.sqrt((diff * diff).sum(dim=-1) + 1e-12)
    d, which = torch.where(interactive, dist, FAR).min(dim=-2)  # (B, S)
    s_eps = torch.gather(reach, -1, which)  # (B, S)
    active = (d < s_eps).to(traj.dtype)
    residual = (s_eps - d) * active
    # Gradient bookkeeping for the analytic Jacobian: the selected neighbour's offset, and whether d
    # is a real distance (interactive) rather than the constant FAR.
    pick = which[..., None, :]  # (B, 1, S)
    sel = torch.gather(diff, -3, pick[..., None].expand(*pick.shape, 2))[..., 0, :, :]
    sel_inter = torch.gather(interactive, -2, pick)[..., 0, :].to(traj.dtype)
    return residual, sel, d, active * sel_inter


def safety_residual(
    traj: torch.Tensor,
    neighbors_xy: torch.Tensor,
    current_state: torch.Tensor,
    ref_line: torch.Tensor,
    steps: tuple[int, ...] = KEY_STEPS,
) -> torch.Tensor:
    """Safety residual (B, len(steps)) in m.

    traj: (B, T, ≥2) ego x, y; neighbors_xy: (B, N, T, ≥2) neighbours' x, y; current_state:
    (B, 11, 8) (ego row first); ref_line: (B, 1200, 5); steps: future step indices.
    """
    return _safety_parts(traj, neighbors_xy, current_state, ref_line, steps)[0]


class SafetyTerm(RolloutTerm):
    name = "safety"
    group = "constraint"
    head_constant = 10.0
    equal_weight = 10.0
    human_weight = 10.0
    aux_names = (PREDICTIONS, CURRENT_STATE, REF_LINE)
    error_dim = len(KEY_STEPS)
    steps: tuple[int, ...] = KEY_STEPS

    @property
    def nearest_steps(self) -> tuple[int, ...]:  # type: ignore[override]
        return tuple(self.steps)

    def prepare(self, aux: Aux) -> dict[str, torch.Tensor]:
        steps = torch.as_tensor(self.steps, device=aux[REF_LINE].device)
        table = lateral_table(aux[REF_LINE].detach())
        rows, l_nbr = neighbor_rows_and_offsets(
            aux[PREDICTIONS], aux[REF_LINE], steps, pruned=True, table=table
        )
        valid, l_eps = _comparison_constants(aux[CURRENT_STATE])
        return dict(zip(_PREPARED, (rows, l_nbr, valid, l_eps, steps, table, _reach(aux[CURRENT_STATE]))))

    def _parts(self, traj: torch.Tensor, aux: Aux):
        pre = tuple(aux[k] for k in _PREPARED) if _PREPARED[0] in aux else None
        return _safety_parts(
            traj, aux[PREDICTIONS], aux[CURRENT_STATE], aux[REF_LINE], self.steps, pre, aux.get(NEAREST_INDEX)
        )

    def traj_residual(self, traj: torch.Tensor, aux: Aux) -> torch.Tensor:
        return self._parts(traj, aux)[0]

    def traj_residual_grad(self, traj: torch.Tensor, aux: Aux):
        r, diff, d, active = self._parts(traj, aux)
        dr_dxy = -diff / d[..., None] * active[..., None]  # (B, S, 2)
        g = torch.nn.functional.pad(dr_dxy, (0, EXT_CHANNELS - 2))  # channels EXT_X, EXT_Y come first
        steps = aux[_PREPARED[4]] if _PREPARED[4] in aux else torch.as_tensor(self.steps, device=traj.device)
        return r, steps, g
