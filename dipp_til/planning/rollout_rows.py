"""Rows of the bicycle-rollout Jacobian from O(T) prefix sums (the fused planner path).

Notation as in `jacobians.py` (clip masks m^a_k, m^δ_k, speed mask m^v_t, dw_k = v_k·sec²δ_k·m^δ_k / L,
un-wrapped heading θ). Every entry ∂c_t/∂u_k of an extended-rollout channel c ∈ {x, y, θ, v, s} w.r.t.
a control u_k ∈ {a_k, δ_k} is 0 for k > t and, for k ≤ t, a short sum of (factor of t)·(factor of k):

    ∂c_t/∂a_k = dt·m^a_k·Σ_i Ca[t, c, i]·βa_i[k]        ∂c_t/∂δ_k = dt·dw_k·Σ_j Cd[t, c, j]·βd_j[k]

With the prefix sums (Z_{-1} = 0) D = Σ tan δ·m^v, P = Σ cos θ·m^v, P' = Σ sin θ·m^v, S = Σ v sin θ,
C = Σ v cos θ, Q = Σ v sin θ·D, Q' = Σ v cos θ·D, M = Σ m^v and r = dt/L:

    βa[k] = [1, D_{k-1}, −P_{k-1} + r(Q_{k-1} − D_{k-1}S_{k-1}),
             −P'_{k-1} − r(Q'_{k-1} − D_{k-1}C_{k-1}), M_{k-1}]
    Ca[t] rows  x: dt·[P_t − rQ_t, rS_t, 1, 0, 0]     y: dt·[P'_t + rQ'_t, −rC_t, 0, 1, 0]
                θ: r·[D_t, −1, 0, 0, 0]              v: [m^v_t, 0, 0, 0, 0]     s: dt·[M_t, 0, 0, 0, −1]
    βd[k] = [1, S_{k-1}, C_{k-1}]
    Cd[t] rows  x: [−dt·S_t, dt, 0]   y: [dt·C_t, 0, −dt]   θ: [1, 0, 0]   v, s: 0

(each follows from the formulas in `jacobians.py` by splitting Σ_{j=k}^{t} into prefix-sum differences).

For a residual with gradient g = [gx, gy, gθ, gv, gs] w.r.t. the channels at its step t, collecting the
factors of k gives the row g·∂[x, y, θ, v, s]_t/∂u as five coefficients times five fixed rows:

    row = Σ_j q_j·basis_j,   q = [h_0(t)·g, h_1(t)·g, gx, gy, gs]
    h_0(t) = [dt(P_t − rQ_t), dt(P'_t + rQ'_t), r·D_t, m^v_t, dt·M_t],   h_1(t) = [−dt·S_t, dt·C_t, 1, 0, 0]
    basis on a_k: dt·m^a_k·[1, −r·D_{k-1}, dt·βa_2[k], dt·βa_3[k], −dt·M_{k-1}]
    basis on δ_k: dt·dw_k·[0, 1, dt·S_{k-1}, −dt·C_{k-1}, 0]

(masked to k ≤ t). So the rows a set of E residuals needs cost O(E·T) instead of the O(T²) full
Jacobian, and `normal_equations` gives JᵀJ and Jᵀr of weighted rows from 5 × 5 suffix sums without
forming them. The object also holds the rollout itself (`trajectory`, the same operations as
`kinematics.bicycle_rollout`, so the same values), so the fused planner evaluates the rollout once per
point; the factors are computed on first use. Pure tensor code, differentiable (unrolled backward).
"""

from __future__ import annotations

import torch

from dipp_til.planning.caching import constant
from dipp_til.planning.kinematics import (
    DT,
    MAX_ACCELERATION,
    MAX_STEERING,
    WHEELBASE,
    RolloutStart,
    clip_masks,
    wrap_angle,
)

_R = DT / WHEELBASE
_Q = 5  # coefficients per row


@constant
def _causal_mask(horizon: int, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """(T, 2T) constant: [k ≤ t] for the interleaved columns [a_k, δ_k]."""
    return torch.ones(horizon, horizon, dtype=dtype, device=device).tril().repeat_interleave(2, dim=1)


@constant
def _upper_mask(size: int, device: torch.device) -> torch.Tensor:
    """(size, size) bool constant: the strict upper triangle [k < l]."""
    return torch.ones(size, size, dtype=torch.bool, device=device).triu(1)


@constant
def _maps(dtype: torch.dtype, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
    """(9, 25) weights and (25,) constants: the flattened 5 × 5 map [h_0; h_1; unit rows for gx, gy, gs]
    of step t from its features [P, P', S, C, M, Q, Q', D, m^v] (module docstring)."""
    p, p2, s, c, m, q, q2, d, mv = range(9)
    weights = torch.zeros(9, 25, dtype=torch.float64)
    for row, col, value in (
        (p, 0, DT), (q, 0, -DT * _R), (p2, 1, DT), (q2, 1, DT * _R), (d, 2, _R), (mv, 3, 1.0), (m, 4, DT),
        (s, 5, -DT), (c, 6, DT),
    ):  # fmt: skip
        weights[row, col] = value
    const = torch.zeros(25, dtype=torch.float64)
    const[[7, 10, 16, 24]] = 1.0  # h_1's 1 for gθ; the unit rows picking gx, gy, gs
    return weights.to(dtype=dtype, device=device), const.to(dtype=dtype, device=device)


@constant
def _basis(dtype: torch.dtype, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
    """(1, 10, 10) weights and (10, 1) constants: the five basis rows on a_k, then the five on δ_k, before
    their scales, from the shifted sums [D, P, P', S, C, M, Q, Q', D·S, D·C] at k − 1 (module docstring)."""
    d, p, p2, s, c, m, q, q2, ds, dc = range(10)
    weights = torch.zeros(10, 10, dtype=torch.float64)
    for row, col, value in (
        (1, d, -_R),  # a: −r·D
        (2, p, -DT), (2, q, DT * _R), (2, ds, -DT * _R),  # a: dt·(−P + r(Q − D·S))
        (3, p2, -DT), (3, q2, -DT * _R), (3, dc, DT * _R),  # a: dt·(−P' − r(Q' − D·C))
        (4, m, -DT),  # a: −dt·M
        (7, s, DT), (8, c, -DT),  # δ: dt·S, −dt·C
    ):  # fmt: skip
        weights[row, col] = value
    const = torch.zeros(10, 1, dtype=torch.float64)
    const[[0, 6]] = 1.0  # a: 1; δ: 1
    return weights.to(dtype=dtype, device=device)[None], const.to(dtype=dtype, device=device)


class RolloutRows:
    """The rollout and the factors above for one control tensor.

    controls (B, T, 2) [a, δ], ego state (B, ≥5) [x, y, θ, vx, vy] or its `RolloutStart` (the same for
    every point of a solve: the fused path makes it once). `trajectory` (B, T, 4) [x, y, θ, v] is
    `bicycle_rollout(controls, ego_state)`; `rows(steps, grads)` gives Jacobian rows (B, E, 2T) whose
    columns are the interleaved controls [a_0, δ_0, a_1, …] (the planner's `control_variables` layout).
    """

    def __init__(self, controls: torch.Tensor, ego_state: torch.Tensor | RolloutStart):
        # The rollout, operation for operation as `bicycle_rollout` (identical values).
        self._controls = controls
        x0, y0, theta0, v0 = ego_state if isinstance(ego_state, RolloutStart) else RolloutStart.of(ego_state)
        a = controls[..., 0].clamp(-MAX_ACCELERATION, MAX_ACCELERATION)
        delta = controls[..., 1].clamp(-MAX_STEERING, MAX_STEERING)
        pre = v0 + torch.cumsum(a * DT, dim=-1)
        self._pre = pre
        self._v = v = pre.clamp(min=0.0)
        self._tan = tan = torch.tan(delta)
        theta = theta0 + torch.cumsum(v * tan / WHEELBASE * DT, dim=-1)
        self._cos_sin = cos, sin = torch.cos(theta), torch.sin(theta)
        self._vc, self._vs = v * cos, v * sin
        x = x0 + torch.cumsum(self._vc * DT, dim=-1)
        y = y0 + torch.cumsum(self._vs * DT, dim=-1)
        self.trajectory = torch.stack([x, y, wrap_angle(theta), v], dim=-1)
        self._factors: tuple[torch.Tensor, torch.Tensor] | None = None

    def factors(self) -> tuple[torch.Tensor, torch.Tensor]:
        """(coefficient maps (B, T, 5, 5): q = map_t·g, basis (B, 5, 2T)), computed once."""
        if self._factors is None:
            self._factors = self._compute_factors()
        return self._factors

    def _compute_factors(self) -> tuple[torch.Tensor, torch.Tensor]:
        v, tan, (cos, sin), vs, vc = self._v, self._tan, self._cos_sin, self._vs, self._vc
        mv = (self._pre >= 0).to(v.dtype)
        # Prefix sums over t, one stacked cumsum: P, P', S, C, M, Q, Q' (Q, Q' need D first).
        d_sum = torch.cumsum(tan * mv, dim=-1)
        sums = torch.cumsum(torch.stack([cos * mv, sin * mv, vs, vc, mv, vs * d_sum, vc * d_sum], 1), dim=-1)
        # The 5 × 5 map of each t is linear in [P, P', S, C, M, Q, Q', D, m^v] plus constants (`_maps`).
        features = torch.cat([sums, d_sum[:, None], mv[:, None]], 1).transpose(1, 2)  # (B, T, 9)
        map_weights, map_const = _maps(v.dtype, v.device)
        maps = torch.addmm(map_const, features.flatten(0, 1), map_weights).view(*features.shape[:2], _Q, 5)
        # Factors of k: Z_{k-1} (Z_{-1} = 0) of [D, P, P', S, C, M, Q, Q'] by one pad, with D·S and D·C.
        shifted = torch.nn.functional.pad(torch.cat([d_sum[:, None], sums], 1)[..., :-1], (1, 0))
        shifted = torch.cat([shifted, shifted[:, :1] * shifted[:, 3:5]], 1)  # (B, 10, T)
        masks = clip_masks(self._controls)  # (B, T, 2) [m^a, m^δ]
        scale_a = DT * masks[..., 0]
        scale_d = DT * v * (1.0 + tan * tan) * masks[..., 1] / WHEELBASE
        basis_weights, basis_const = _basis(v.dtype, v.device)
        # (B, 10, T): the rows on a_k, then on δ_k
        rows = torch.baddbmm(basis_const, basis_weights.expand(v.shape[0], -1, -1), shifted)
        rows = rows.view(v.shape[0], 2, _Q, -1) * torch.stack([scale_a, scale_d], 1)[:, :, None]
        # Interleaved columns: a_k in column 2k, δ_k in column 2k+1.
        return maps, rows.permute(0, 2, 3, 1).flatten(-2)

    def _coef(self, steps: torch.Tensor, grads: torch.Tensor) -> torch.Tensor:
        """(B, E, 5): q_e = [h_0(t_e)·g_e, h_1(t_e)·g_e, gx, gy, gs], the coefficients of row e."""
        maps = self.factors()[0].index_select(1, steps)  # (B, E, 5, 5)
        return torch.matmul(maps, grads[..., None])[..., 0]

    def rows(self, steps: torch.Tensor, grads: torch.Tensor) -> torch.Tensor:
        """steps (E,) long, grads (B, E, 5) d residual / d [x, y, θ, v, s] at that step → rows (B, E, 2T)."""
        coef = self._coef(steps, grads)
        basis = self.factors()[1]
        return (
            torch.bmm(coef, basis.expand(coef.shape[0], -1, -1))
            * _causal_mask(basis.shape[-1] // 2, basis.dtype, basis.device)[steps]
        )

    def normal_equations(
        self,
        steps: torch.Tensor,
        grads: torch.Tensor,
        weights: torch.Tensor,
        residual: torch.Tensor,
        lower_only: bool = False,
        base: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """JᵀJ (B, 2T, 2T) and −Jᵀr (B, 2T, 1) of the weighted rows w_e·row_e and residuals w_e·r_e.

        Without the rows: row e is q_e·basis on the columns of steps ≤ t_e, so with the suffix sums
        M_t = Σ_{e: t_e ≥ t} c_e c_eᵀ and p_t = Σ_{e: t_e ≥ t} c_e ρ_e (c_e = w_e q_e, ρ_e = w_e r_e; the
        rows' products added by step, then summed from the last step back) JᵀJ[k, l] = basis_kᵀ M_{t(k)}
        basis_l for t(k) ≥ t(l) (the rest by symmetry) and Jᵀr[k] = basis_k · p_{t(k)}:
        O(E·30 + T·30 + (2T)²·5) instead of O(E·(2T)²).
        weights (1|B, E), residual (B, E). `base` (1|B, 2T, 2T), symmetric: added to JᵀJ (in the same
        product). `lower_only`: JᵀJ's upper triangle is left unspecified (for a consumer that reads only
        the lower one, such as a Cholesky factorisation that is not differentiated)."""
        coef = self._coef(steps, grads) * weights[..., None]  # (B, E, 5)
        basis = self.factors()[1]
        batch, horizon = coef.shape[0], basis.shape[-1] // 2
        ext = torch.cat([coef, (weights * residual)[..., None]], -1)  # (B, E, 6): [c_e, ρ_e]
        per_row = (coef[..., :, None] * ext[..., None, :]).flatten(2)  # (B, E, 30): c_e [c_e, ρ_e]ᵀ
        # Suffix sums over t: rows added into their step's slot, then a reversed cumulative sum.
        per_step = per_row.new_zeros(batch, horizon, per_row.shape[-1]).index_add_(1, steps, per_row)
        sums = per_step.flip(1).cumsum(1).flip(1).view(batch, horizon, _Q, _Q + 1)  # (B, T, 5, 6): [M_t, p_t]
        basis = basis.expand(batch, -1, -1)
        pairs = basis.transpose(1, 2).unflatten(1, (horizon, 2))  # (B, T, 2, 5): basis_k at t(k)
        # Row k: [(M_{t(k)} basis_k)ᵀ (M symmetric), basis_k · p_{t(k)}].
        zp = (pairs @ sums).flatten(1, 2)  # (B, 2T, 6)
        z, atb = zp[..., :_Q], -zp[..., _Q:]
        # basis_kᵀ M_{t(k)} basis_l: right where t(k) ≥ t(l), so in the lower triangle.
        low = torch.bmm(z, basis) if base is None else torch.baddbmm(base, z, basis)
        if lower_only:
            return low, atb
        return torch.where(_upper_mask(2 * horizon, low.device), low.transpose(1, 2), low), atb
