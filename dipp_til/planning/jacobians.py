"""Analytic Jacobian of the bicycle rollout (kinematics.py) w.r.t. the controls; a per-linearisation cache.

With clipped controls a_k, δ_k (clip masks m^a_k, m^δ_k), pre-speed p_t = v0 + dt·Σ_{k≤t} a_k,
v_t = max(0, p_t) (mask m^v_t = [p_t ≥ 0]), ω_t = v_t·tan δ_t / L:
    ∂v_t/∂a_k = dt·m^v_t·m^a_k·[k ≤ t]                 ∂v_t/∂δ_k = 0
    ∂θ_t/∂u_k = dt·Σ_{j≤t} (tan δ_j/L)·∂v_j/∂u_k + dt·[k ≤ t]·[u = δ]·v_k·(1 + tan² δ_k)·m^δ_k / L
    ∂x_t/∂u_k = dt·Σ_{j≤t} (cos θ_j·∂v_j/∂u_k − v_j sin θ_j·∂θ_j/∂u_k)   (y: sin, +cos)
    ∂s_t/∂u_k = dt·Σ_{j≤t} ∂v_j/∂u_k  (s = travelled distance)
The masks reproduce autograd's clamp rule (gradient passes where min ≤ x ≤ max), so the result equals
torch.func.jacrev of `bicycle_rollout` to rounding. Everything stays differentiable (unrolled backward).
"""

from __future__ import annotations

import torch

from dipp_til.planning.caching import tensor_state
from dipp_til.planning.kinematics import (
    DT,
    MAX_ACCELERATION,
    MAX_STEERING,
    WHEELBASE,
    bicycle_rollout,
    clip_masks,
)
from dipp_til.planning.reference import nearest_index


def rollout_jacobian(controls: torch.Tensor, current_state: torch.Tensor) -> torch.Tensor:
    """controls (B, T, 2), ego state (B, ≥5) → J (B, T, 5, T, 2): d[x, y, θ, v, s]_t / d[a, δ]_k."""
    a_raw, d_raw = controls[..., 0], controls[..., 1]
    masks = clip_masks(controls)
    a = a_raw.clamp(-MAX_ACCELERATION, MAX_ACCELERATION)
    delta = d_raw.clamp(-MAX_STEERING, MAX_STEERING)
    v0 = torch.hypot(current_state[..., 3:4], current_state[..., 4:5])
    pre = v0 + torch.cumsum(a * DT, dim=-1)
    v = pre.clamp(min=0.0)
    tan = torch.tan(delta)
    theta = current_state[..., 2:3] + torch.cumsum(v * tan / WHEELBASE * DT, dim=-1)
    horizon = controls.shape[-2]
    tril = torch.ones(horizon, horizon, dtype=controls.dtype, device=controls.device).tril()
    # Blocks indexed (B, t, k, u) with u = [a, δ].
    jv_a = DT * (pre >= 0).to(v.dtype)[..., :, None] * tril * masks[..., None, :, 0]
    jth_a = DT / WHEELBASE * torch.cumsum(tan[..., :, None] * jv_a, dim=-2)
    dw_dd = v * (1.0 + tan * tan) * masks[..., 1] / WHEELBASE
    jth_d = DT * tril * dw_dd[..., None, :]
    jv = torch.stack([jv_a, torch.zeros_like(jv_a)], dim=-1)
    jth = torch.stack([jth_a, jth_d], dim=-1)
    cos, sin = torch.cos(theta)[..., :, None, None], torch.sin(theta)[..., :, None, None]
    vcol = v[..., :, None, None]
    jx = DT * torch.cumsum(cos * jv - vcol * sin * jth, dim=-3)
    jy = DT * torch.cumsum(sin * jv + vcol * cos * jth, dim=-3)
    js = DT * torch.cumsum(jv, dim=-3)
    return torch.stack([jx, jy, jth, jv, js], dim=-3)


class RolloutLinearization:
    """Per-linearisation cache shared by the rollout cost functions of one objective (fast path only).

    Holds, for the current control tensor: the rollout, its Jacobian (computed lazily, only when a
    cost's `jacobians()` asks) and the nearest ref-line rows of the rollout at given step sets (so
    lane_xy and lane_theta share one search). Keyed on the identity and `tensor_state` (in-place version,
    requires_grad) of the control and current-state tensors and on the grad mode: a Gauss-Newton step
    produces a new control tensor, so each iteration recomputes exactly once, and `error()` after a step
    shares the rollout with the next `jacobians()`. Holds strong references to the keyed tensors so their
    ids cannot be reused while cached; `clear()` after a solve.
    """

    def __init__(self) -> None:
        self._key: tuple | None = None
        self._traj: torch.Tensor | None = None
        self._jac: torch.Tensor | None = None
        self._nearest: dict[tuple[int, ...], torch.Tensor] = {}
        self._nearest_ref: tuple[torch.Tensor, tuple[int | None, bool]] | None = None
        self.computations = 0  # rollout Jacobians computed since construction
        self.rollouts = 0  # rollouts computed since construction
        self.searches = 0  # nearest-row searches computed since construction

    def _refresh(self, controls_flat: torch.Tensor, current_state: torch.Tensor) -> None:
        key = (
            controls_flat,
            tensor_state(controls_flat),
            current_state,
            tensor_state(current_state),
            torch.is_grad_enabled(),
        )
        if self._key is None or not _same_key(self._key, key):
            controls = controls_flat.view(controls_flat.shape[0], -1, 2)
            self._traj = bicycle_rollout(controls, current_state[..., 0, :])
            self._jac = None
            if self._key is None or not _same_key(self._key[:4] + key[4:], key):
                self._nearest = {}  # the detached search only depends on the values, not the grad mode
            self._key = key
            self.rollouts += 1

    def rollout(self, controls_flat: torch.Tensor, current_state: torch.Tensor) -> torch.Tensor:
        """controls (B, 2T), current_state (B, 11, 8) → traj (B, T, 4)."""
        self._refresh(controls_flat, current_state)
        return self._traj  # type: ignore[return-value]

    def get(
        self, controls_flat: torch.Tensor, current_state: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """controls (B, 2T), current_state (B, 11, 8) → (traj (B, T, 4), J (B, T, 5, 2T))."""
        self._refresh(controls_flat, current_state)
        if self._jac is None:
            controls = controls_flat.view(controls_flat.shape[0], -1, 2)
            self._jac = rollout_jacobian(controls, current_state[..., 0, :]).flatten(-2)
            self.computations += 1
        return self._traj, self._jac  # type: ignore[return-value]

    def nearest(self, traj: torch.Tensor, ref_line: torch.Tensor, steps: tuple[int, ...]) -> torch.Tensor:
        """Index (B, S) of the ref-line row nearest to traj[:, steps, :2], once per rollout and step set.

        traj must be this cache's current rollout (the one `rollout`/`get` returned)."""
        if traj is not self._traj:
            raise ValueError("nearest() must be called with the cached rollout")
        # Cached indices are reused across a grad-mode change at the same controls (same values).
        if (
            self._nearest_ref is None
            or self._nearest_ref[0] is not ref_line
            or self._nearest_ref[1] != tensor_state(ref_line)
        ):
            self._nearest, self._nearest_ref = {}, (ref_line, tensor_state(ref_line))
        hit = self._nearest.get(steps)
        if hit is None:
            idx = torch.as_tensor(steps, device=traj.device)
            hit = nearest_index(traj[..., idx, :2].detach(), ref_line.detach())
            self._nearest[steps] = hit
            self.searches += 1
        return hit

    def clear(self) -> None:
        self._key = None
        self._traj = None
        self._jac = None
        self._nearest, self._nearest_ref = {}, None


def _same_key(old: tuple, new: tuple) -> bool:
    return (
        old[0] is new[0] and old[1] == new[1] and old[2] is new[2] and old[3] == new[3] and old[4] == new[4]
    )
