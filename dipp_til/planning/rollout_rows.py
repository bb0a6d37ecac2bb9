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

import functools

import torch

from dipp_til.planning.kinematics import DT, MAX_ACCELERATION, MAX_STEERING, WHEELBASE, wrap_angle

_R = DT / WHEELBASE
_Q = 5  # coefficients per row


def _in_range(u: torch.Tensor, bound: float) -> torch.Tensor:
    return ((u >= -bound) & (u <= bound)).to(u.dtype)


@functools.lru_cache(maxsize=8)
def _causal_mask(horizon: int, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """(T, 2T) constant: [k ≤ t] for the interleaved columns [a_k, δ_k]."""
    return torch.ones(horizon, horizon, dtype=dtype, device=device).tril().repeat_interleave(2, dim=1)


@functools.lru_cache(maxsize=8)
def _upper_mask(size: int, device: torch.device) -> torch.Tensor:
    """(size, size) bool constant: the strict upper triangle [k < l]."""
    return torch.ones(size, size, dtype=torch.bool, device=device).triu(1)


class RolloutRows:
    """The rollout and the factors above for one control tensor.

    controls (B, T, 2) [a, δ], ego state (B, ≥5) [x, y, θ, vx, vy]. `trajectory` (B, T, 4) [x, y, θ, v]
    is `bicycle_rollout(controls, ego_state)`; `rows(steps, grads)` gives Jacobian rows (B, E, 2T) whose
    columns are the interleaved controls [a_0, δ_0, a_1, …] (the planner's `control_variables` layout).
    """

    def __init__(self, controls: torch.Tensor, ego_state: torch.Tensor):
        # The rollout, operation for operation as `bicycle_rollout` (identical values).
        self._a_raw, self._d_raw = controls[..., 0], controls[..., 1]
        a = self._a_raw.clamp(-MAX_ACCELERATION, MAX_ACCELERATION)
        delta = self._d_raw.clamp(-MAX_STEERING, MAX_STEERING)
        v0 = torch.hypot(ego_state[..., 3:4], ego_state[..., 4:5])
        pre = v0 + torch.cumsum(a * DT, dim=-1)
        self._pre = pre
        self._v = v = pre.clamp(min=0.0)
        self._tan = tan = torch.tan(delta)
        theta = ego_state[..., 2:3] + torch.cumsum(v * tan / WHEELBASE * DT, dim=-1)
        self._cos_sin = cos, sin = torch.cos(theta), torch.sin(theta)
        self._vc, self._vs = v * cos, v * sin
        x = ego_state[..., 0:1] + torch.cumsum(self._vc * DT, dim=-1)
        y = ego_state[..., 1:2] + torch.cumsum(self._vs * DT, dim=-1)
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
        # Prefix sums over t, one stacked cumsum: D, P, P', S, C, M (Q, Q' need D first).
        d_sum = torch.cumsum(tan * mv, dim=-1)
        sums = torch.cumsum(torch.stack([cos * mv, sin * mv, vs, vc, mv, vs * d_sum, vc * d_sum], 1), dim=-1)
        p, p2, s, c, m, q, q2 = sums.unbind(1)
        zeros, ones = torch.zeros_like(p), torch.ones_like(p)
        # Rows h_0(t), h_1(t), then the unit rows that pick gx, gy, gs: (B, T, 5, 5).
        maps = torch.stack(
            [DT * (p - _R * q), DT * (p2 + _R * q2), _R * d_sum, mv, DT * m]
            + [-DT * s, DT * c, ones, zeros, zeros]
            + [ones, zeros, zeros, zeros, zeros]
            + [zeros, ones, zeros, zeros, zeros]
            + [zeros, zeros, zeros, zeros, ones],
            -1,
        ).unflatten(-1, (_Q, 5))
        # Factors of k: Z_{k-1} (Z_{-1} = 0) of [D, P, P', S, C, M, Q, Q'] by one pad.
        shifted = torch.nn.functional.pad(torch.cat([d_sum[:, None], sums], 1)[..., :-1], (1, 0))
        d1, p1, p21, s1, c1, m1, q1, q21 = shifted.unbind(1)
        kx = -p1 + _R * (q1 - d1 * s1)
        ky = -p21 - _R * (q21 - d1 * c1)
        scale_a = DT * _in_range(self._a_raw, MAX_ACCELERATION)
        scale_d = DT * v * (1.0 + tan * tan) * _in_range(self._d_raw, MAX_STEERING) / WHEELBASE
        on_a = torch.stack([ones, -_R * d1, DT * kx, DT * ky, -DT * m1], 1) * scale_a[:, None]  # (B, 5, T)
        on_d = torch.stack([zeros, ones, DT * s1, -DT * c1, zeros], 1) * scale_d[:, None]  # (B, 5, T)
        # Interleaved columns: a_k in column 2k, δ_k in column 2k+1.
        return maps, torch.stack([on_a, on_d], -1).flatten(-2)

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
