"""Cost-term base classes: declared metadata plus one pure, vmap-safe residual.

A term never touches Theseus: `objective.py` wraps it in an `AutoDiffCostFunction` (reference path)
or, when it provides an analytic Jacobian, in a hand-written `th.CostFunction` (fast path).

Residual contract: `residual(controls (B, T, 2) [m/s², rad], aux: {name: tensor}) -> (B, error_dim)`,
with aux tensors keyed by the variable names of `objective.py` (`predictions`, `ref_line_info`,
`current_state`). Residuals must be pure tensor code: no globals, no in-place writes to inputs,
no `.item()`, no data-dependent Python branching (they run under `torch.func.vmap`).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import ClassVar, Literal

import torch

from dipp_til.planning.caching import constant
from dipp_til.planning.kinematics import DT, bicycle_rollout
from dipp_til.planning.names import CURRENT_STATE

Group = Literal["style", "constraint"]
Aux = Mapping[str, torch.Tensor]

# Channels of the extended rollout used by analytic Jacobians: x, y, θ, v and travelled distance s.
EXT_X, EXT_Y, EXT_THETA, EXT_V, EXT_S = range(5)
EXT_CHANNELS = 5
# Fast-path-only aux key: (B, S) nearest ref-line rows of the rollout at the term's `nearest_steps`,
# shared between terms through the objective's `RolloutLinearization` (the reference path never sets it).
NEAREST_INDEX = "rollout.nearest_index"


class CostTerm:
    """One cost term. Subclasses set the class attributes and implement `residual`."""

    name: ClassVar[str]
    group: ClassVar[Group]
    aux_names: ClassVar[tuple[str, ...]] = ()
    error_dim: ClassVar[int]
    # The pretrained network's cost head gives this term either a learned weight (the head's softmax
    # output for the term × `head_scale`) or the fixed `head_constant`; exactly one of the two is set.
    head_scale: ClassVar[float | None] = None
    head_constant: ClassVar[float | None] = None
    # Fine-tuning weight presets (`--cost_weights equal|human`); None = this term has no such preset.
    equal_weight: ClassVar[float | None] = None
    human_weight: ClassVar[float | None] = None

    def residual(self, controls: torch.Tensor, aux: Aux) -> torch.Tensor:
        """controls (B, T, 2), aux by name → residual (B, error_dim)."""
        raise NotImplementedError

    @property
    def has_analytic_jacobian(self) -> bool:
        """True where the fast path has an exact hand-written Jacobian for this term."""
        return False

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, group={self.group!r}, dim={self.error_dim})"


class LinearControlTerm(CostTerm):
    """r = (finite difference of order `order` of) one control channel: a linear function of controls.

    channel 0 = acceleration a (m/s²), 1 = steering δ (rad); order 0 = the value, 1 = (u_{t+1} − u_t)/dt.
    Upstream penalises the raw (unclipped) network controls here.
    """

    channel: ClassVar[int]
    order: ClassVar[int]
    aux_names = ()

    def residual(self, controls: torch.Tensor, aux: Aux) -> torch.Tensor:
        u = controls[..., self.channel]
        if self.order == 1:
            return (u[..., 1:] - u[..., :-1]) / DT
        return u

    def matrix(self, horizon: int, dtype: torch.dtype, device: torch.device | str) -> torch.Tensor:
        """Exact constant Jacobian (error_dim, 2·horizon) w.r.t. the interleaved controls [a0, δ0, a1, …]."""
        select = torch.zeros(horizon, 2 * horizon, dtype=dtype, device=device)
        select[torch.arange(horizon), 2 * torch.arange(horizon) + self.channel] = 1.0
        if self.order == 0:
            return select
        diff = (
            torch.eye(horizon, dtype=dtype, device=device)[1:]
            - torch.eye(horizon, dtype=dtype, device=device)[:-1]
        ) / DT
        return diff @ select

    @property
    def has_analytic_jacobian(self) -> bool:
        return _defined_with(type(self), "matrix", "residual")


class RolloutTerm(CostTerm):
    """A term of the ego rollout: r = traj_residual(bicycle_rollout(controls, ego state), aux).

    Fast path: `traj_residual_grad` returns the residual, the rollout step each residual entry reads
    (E,) and its derivative w.r.t. the extended rollout channels (B, E, 5) [x, y, θ, v, s] at that step
    (s_t = dt·Σ_{k≤t} v_k). The planner chains it with one shared rollout Jacobian.
    """

    # Steps at which `traj_residual` searches the nearest ref-line row of the rollout; when set, the fast
    # path may pass that search's result as aux[NEAREST_INDEX] (same values, computed once per rollout).
    nearest_steps: ClassVar[tuple[int, ...] | None] = None

    def residual(self, controls: torch.Tensor, aux: Aux) -> torch.Tensor:
        traj = bicycle_rollout(controls, aux[CURRENT_STATE][..., 0, :])
        return self.traj_residual(traj, aux)

    def traj_residual(self, traj: torch.Tensor, aux: Aux) -> torch.Tensor:
        """traj (B, T, 4) [x, y, θ, v] → residual (B, error_dim)."""
        raise NotImplementedError

    def prepare(self, aux: Aux) -> dict[str, torch.Tensor]:
        """Optional aux-only constants, computed once per solve by the fast paths.

        Returned tensors are merged into `aux` (keys must not clash with variable names); `traj_residual`
        must give the same result with or without them, gradients included (the reference path never
        calls `prepare`). It runs with autograd where an aux tensor requires grad
        (`fast_costs.PreparedCache`): detach what only enters comparisons or indices.
        """
        return {}

    def traj_residual_grad(
        self, traj: torch.Tensor, aux: Aux
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """→ (residual (B, E), steps (E,) long, d residual / d ext channels at that step (B, E, 5))."""
        raise NotImplementedError

    @property
    def has_analytic_jacobian(self) -> bool:
        cls = type(self)
        return (
            _owner(cls, "traj_residual_grad") is not RolloutTerm
            and _defined_with(cls, "traj_residual_grad", "traj_residual")
            and _owner(cls, "residual") is RolloutTerm
        )


def _owner(cls: type, attr: str) -> type:
    """The class in `cls`'s MRO that defines `attr`."""
    return next(c for c in cls.__mro__ if attr in vars(c))


def _defined_with(cls: type, jac_attr: str, fn_attr: str) -> bool:
    """True if the Jacobian method is defined at or below the class defining the function it derives.

    A user subclass that overrides a residual but inherits its parent's Jacobian gets False, so the
    planner falls back to autodiff for it instead of using a stale Jacobian.
    """
    return issubclass(_owner(cls, jac_attr), _owner(cls, fn_attr))


def channel_grad(batch: int, dim: int, channel: int, like: torch.Tensor) -> torch.Tensor:
    """(B, E, 5) derivative that is 1 on one extended-rollout channel and 0 elsewhere.

    A read-only expanded view of one cached constant (no allocation per call; do not write into it)."""
    return _one_hot(channel, like.dtype, like.device).expand(batch, dim, EXT_CHANNELS)


def step_index(traj: torch.Tensor, start: int = 0, step: int = 1, repeats: int = 1) -> torch.Tensor:
    """Rollout steps (E,) long of a `traj_residual_grad`: range(start, T, step) `repeats` times over, for
    the T steps of traj (..., T, C). One cached constant per shape and device (do not write into it), so
    the fused path concatenates the terms' steps once per solve rather than at every point."""
    return _step_index(traj.shape[-2], start, step, repeats, traj.device)


@constant
def _step_index(horizon: int, start: int, step: int, repeats: int, device: torch.device) -> torch.Tensor:
    return torch.arange(start, horizon, step, device=device).repeat(repeats)


@constant
def _one_hot(channel: int, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    g = torch.zeros(1, 1, EXT_CHANNELS, dtype=dtype, device=device)
    g[..., channel] = 1.0
    return g
