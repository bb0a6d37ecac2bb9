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
full Jacobian. Pure tensor code, differentiable (unrolled backward).
"""

from __future__ import annotations

import functools

import torch

from dipp_til.planning.kinematics import DT, MAX_ACCELERATION, MAX_STEERING, WHEELBASE

_R = DT / WHEELBASE


def _in_range(u: torch.Tensor, bound: float) -> torch.Tensor:
    return ((u >= -bound) & (u <= bound)).to(u.dtype)


def _shifted(z: torch.Tensor) -> torch.Tensor:
    """Z_{k-1} along the last axis (Z_{-1} = 0)."""
    return torch.nn.functional.pad(z[..., :-1], (1, 0))


@functools.lru_cache(maxsize=8)
def _causal_mask(horizon: int, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """(T, 2T) constant: [k ≤ t] for the interleaved columns [a_k, δ_k]."""
    return torch.ones(horizon, horizon, dtype=dtype, device=device).tril().repeat_interleave(2, dim=1)


class RolloutRows:
    """The factors above for one control tensor; `rows(steps, grads)` gives Jacobian rows (B, E, 2T).

    controls (B, T, 2) [a, δ], ego state (B, ≥5) [x, y, θ, vx, vy]. Columns of the rows are the
    interleaved controls [a_0, δ_0, a_1, …] (the planner's `control_variables` layout).
    """

    def __init__(self, controls: torch.Tensor, ego_state: torch.Tensor):
        a_raw, d_raw = controls[..., 0], controls[..., 1]
        a = a_raw.clamp(-MAX_ACCELERATION, MAX_ACCELERATION)
        delta = d_raw.clamp(-MAX_STEERING, MAX_STEERING)
        v0 = torch.hypot(ego_state[..., 3:4], ego_state[..., 4:5])
        pre = v0 + torch.cumsum(a * DT, dim=-1)
        v = pre.clamp(min=0.0)
        mv = (pre >= 0).to(v.dtype)
        tan = torch.tan(delta)
        theta = ego_state[..., 2:3] + torch.cumsum(v * tan / WHEELBASE * DT, dim=-1)
        cos, sin = torch.cos(theta), torch.sin(theta)
        # Prefix sums over t, one stacked cumsum: D, P, P', S, C, M (Q, Q' need D first).
        d_sum = torch.cumsum(tan * mv, dim=-1)
        vs, vc = v * sin, v * cos
        sums = torch.cumsum(torch.stack([cos * mv, sin * mv, vs, vc, mv, vs * d_sum, vc * d_sum], 1), dim=-1)
        p, p2, s, c, m, q, q2 = sums.unbind(1)
        # Factors of t (gathered at the residuals' steps by `rows`): (B, T, 8).
        self._t = torch.stack([p - _R * q, p2 + _R * q2, d_sum, mv, m, s, c], dim=-1)
        # Factors of k, scaled by dt·m^a_k (a columns) and dt·dw_k (δ columns): (B, 8, 2T) interleaved.
        d1, s1, c1 = _shifted(d_sum), _shifted(s), _shifted(c)
        kx = -_shifted(p) + _R * (_shifted(q) - d1 * s1)
        ky = -_shifted(p2) - _R * (_shifted(q2) - d1 * c1)
        scale_a = DT * _in_range(a_raw, MAX_ACCELERATION)
        scale_d = DT * v * (1.0 + tan * tan) * _in_range(d_raw, MAX_STEERING) / WHEELBASE
        basis_a = torch.stack([scale_a, d1 * scale_a, kx * scale_a, ky * scale_a, _shifted(m) * scale_a], 1)
        basis_d = torch.stack([scale_d, s1 * scale_d, c1 * scale_d], 1)
        zeros_a, zeros_d = torch.zeros_like(basis_a), torch.zeros_like(basis_d)
        self._basis = torch.cat(
            [torch.stack([basis_a, zeros_a], -1), torch.stack([zeros_d, basis_d], -1)], 1
        ).flatten(-2)
        self._causal = _causal_mask(controls.shape[-2], v.dtype, v.device)

    def rows(self, steps: torch.Tensor, grads: torch.Tensor) -> torch.Tensor:
        """steps (E,) long, grads (B, E, 5) d residual / d [x, y, θ, v, s] at that step → rows (B, E, 2T)."""
        pt = self._t[:, steps]  # (B, E, 7)
        x_t, y_t, d_t, mv_t, m_t, s_t, c_t = pt.unbind(-1)
        gx, gy, gth, gv, gs = grads.unbind(-1)
        coef = torch.stack(
            [
                DT * (gx * x_t + gy * y_t + gs * m_t) + _R * gth * d_t + gv * mv_t,
                _R * (DT * (gx * s_t - gy * c_t) - gth),
                DT * gx,
                DT * gy,
                -DT * gs,
                DT * (gy * c_t - gx * s_t) + gth,
                DT * gx,
                -DT * gy,
            ],
            dim=-1,
        )  # (B, E, 8)
        return torch.bmm(coef, self._basis.expand(coef.shape[0], -1, -1)) * self._causal[steps]
