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
So the rows a set of residuals needs, g_e·∂[x, y, θ, v, s]_{t_e}/∂u, cost O(E·T) instead of the O(T²)
full Jacobian, and `normal_equations` gives JᵀJ and Jᵀr of weighted rows without forming them. The
object also holds the rollout itself (`trajectory`, the same operations as `kinematics.bicycle_rollout`,
so the same values), so the fused planner evaluates the rollout once per point; the factors are
computed on first use. Pure tensor code, differentiable (unrolled backward).
"""

from __future__ import annotations

import functools

import torch

from dipp_til.planning.kinematics import DT, MAX_ACCELERATION, MAX_STEERING, WHEELBASE, wrap_angle

_R = DT / WHEELBASE


def _in_range(u: torch.Tensor, bound: float) -> torch.Tensor:
    return ((u >= -bound) & (u <= bound)).to(u.dtype)


@functools.lru_cache(maxsize=8)
def _causal_mask(horizon: int, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """(T, 2T) constant: [k ≤ t] for the interleaved columns [a_k, δ_k]."""
    return torch.ones(horizon, horizon, dtype=dtype, device=device).tril().repeat_interleave(2, dim=1)


@functools.lru_cache(maxsize=8)
def _upper_mask(horizon: int, device: torch.device) -> torch.Tensor:
    """(2T, 2T) bool constant: [t(k) ≤ t(l)] for the interleaved columns k (rows) and l."""
    return _causal_mask(horizon, torch.float32, device).repeat_interleave(2, dim=0).T.contiguous().bool()


@functools.lru_cache(maxsize=8)
def _coef_map(dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """(40, 8) constant W with coef_e[j] = Σ_{c,i} g_e[c]·f_t[i]·W[8c + i, j].

    g = [gx, gy, gθ, gv, gs]; f_t = [1, x_t, y_t, d_t, m^v_t, M_t, S_t, C_t] (the factors of t); coef =
    [dt(gx x + gy y + gs M) + r gθ d + gv m^v, r(dt(gx S − gy C) − gθ), dt gx, dt gy, −dt gs,
     dt(gy C − gx S) + gθ, dt gx, −dt gy]."""
    w = torch.zeros(5, 8, 8, dtype=torch.float64)
    gx, gy, gth, gv, gs = range(5)
    one, x_t, y_t, d_t, mv_t, m_t, s_t, c_t = range(8)
    entries = [
        (gx, x_t, 0, DT), (gy, y_t, 0, DT), (gs, m_t, 0, DT), (gth, d_t, 0, _R), (gv, mv_t, 0, 1.0),
        (gx, s_t, 1, _R * DT), (gy, c_t, 1, -_R * DT), (gth, one, 1, -_R),
        (gx, one, 2, DT), (gy, one, 3, DT), (gs, one, 4, -DT),
        (gy, c_t, 5, DT), (gx, s_t, 5, -DT), (gth, one, 5, 1.0),
        (gx, one, 6, DT), (gy, one, 7, -DT),
    ]  # fmt: skip
    for c, i, j, value in entries:
        w[c, i, j] = value
    return w.view(40, 8).to(dtype=dtype, device=device)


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
        """(factors of t (B, T, 7), basis (B, 8, 2T)), computed once."""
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
        # Factors of t (gathered at the residuals' steps), with a leading 1: (B, T, 8).
        factors_t = torch.stack([torch.ones_like(p), p - _R * q, p2 + _R * q2, d_sum, mv, m, s, c], dim=-1)
        # Factors of k: Z_{k-1} (Z_{-1} = 0) of [D, P, P', S, C, M, Q, Q'] by one pad.
        shifted = torch.nn.functional.pad(torch.cat([d_sum[:, None], sums], 1)[..., :-1], (1, 0))
        d1, p1, p21, s1, c1, m1, q1, q21 = shifted.unbind(1)
        kx = -p1 + _R * (q1 - d1 * s1)
        ky = -p21 - _R * (q21 - d1 * c1)
        scale_a = DT * _in_range(self._a_raw, MAX_ACCELERATION)
        scale_d = DT * v * (1.0 + tan * tan) * _in_range(self._d_raw, MAX_STEERING) / WHEELBASE
        ones = torch.ones_like(d1)
        basis_a = torch.stack([ones, d1, kx, ky, m1], 1) * scale_a[:, None]  # (B, 5, T)
        basis_d = torch.stack([ones, s1, c1], 1) * scale_d[:, None]  # (B, 3, T)
        # Interleaved columns: a_k in column 2k (rows 0-4), δ_k in column 2k+1 (rows 5-7), zeros elsewhere.
        basis = torch.stack(
            [torch.nn.functional.pad(basis_a, (0, 0, 0, 3)), torch.nn.functional.pad(basis_d, (0, 0, 5, 0))],
            -1,
        )
        return factors_t, basis.flatten(-2)

    def _coef(self, steps: torch.Tensor, grads: torch.Tensor) -> torch.Tensor:
        """(B, E, 8): row e = coef_e · basis (before the causal mask), bilinear in the residual's gradient
        g_e (5) and the factors of t at its step (8): one product with the constant `_coef_map`."""
        pt = self.factors()[0][:, steps]  # (B, E, 8)
        outer = (grads[..., :, None] * pt[..., None, :]).flatten(-2)  # (B, E, 40)
        return outer @ _coef_map(pt.dtype, pt.device)

    def rows(self, steps: torch.Tensor, grads: torch.Tensor) -> torch.Tensor:
        """steps (E,) long, grads (B, E, 5) d residual / d [x, y, θ, v, s] at that step → rows (B, E, 2T)."""
        coef = self._coef(steps, grads)
        basis = self.factors()[1]
        return (
            torch.bmm(coef, basis.expand(coef.shape[0], -1, -1))
            * _causal_mask(basis.shape[-1] // 2, basis.dtype, basis.device)[steps]
        )

    def normal_equations(
        self, steps: torch.Tensor, grads: torch.Tensor, weights: torch.Tensor, residual: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """JᵀJ (B, 2T, 2T) and −Jᵀr (B, 2T, 1) of the weighted rows w_e·row_e and residuals w_e·r_e.

        Without the rows: row e is coef_e·basis on the columns of steps ≤ t_e, so with the suffix sums
        M_t = Σ_{e: t_e ≥ t} c_e c_eᵀ and q_t = Σ_{e: t_e ≥ t} c_e ρ_e (c_e = w_e coef_e, ρ_e = w_e r_e, one
        constant (T, E) matrix product) JᵀJ[k, l] = basis_kᵀ M_{t(l)} basis_l for t(k) ≤ t(l) (the rest
        by symmetry) and Jᵀr[k] = basis_k · q_{t(k)}: O(E·64 + T·E·64 + (2T)²·8) instead of O(E·(2T)²).
        weights (1|B, E), residual (B, E)."""
        coef = self._coef(steps, grads) * weights[..., None]  # (B, E, 8)
        basis = self.factors()[1]
        batch, horizon = coef.shape[0], basis.shape[-1] // 2
        suffix = (steps >= torch.arange(horizon, device=steps.device)[:, None]).to(coef.dtype)  # (T, E)
        # One product for both suffix sums: [c_e c_eᵀ (64), c_e ρ_e (8)] per row e.
        per_row = torch.cat(
            [(coef[..., :, None] * coef[..., None, :]).flatten(2), coef * (weights * residual)[..., None]], -1
        )
        sums = (suffix @ per_row).repeat_interleave(2, dim=1)  # (B, 2T, 72): at t(l) for each column l
        basis_t = basis.expand(batch, -1, -1).transpose(1, 2)  # (B, 2T, 8)
        m = sums[..., :64].view(batch, 2 * horizon, 8, 8)
        z = (m * basis_t[..., None, :]).sum(dim=-1)  # (B, 2T, 8): M_{t(l)} basis_l (no tiny matmuls)
        y = basis_t @ z.transpose(1, 2)  # (B, 2T, 2T): basis_kᵀ M_{t(l)} basis_l
        ata = torch.where(_upper_mask(horizon, y.device), y, y.transpose(1, 2))
        atb = -(basis_t * sums[..., 64:]).sum(dim=-1, keepdim=True)
        return ata, atb
