"""`MotionPlanner`: the Theseus Gauss-Newton planner over a list of cost terms (README: cost terms).

Train mode: 2 iterations, step 0.4, dense LU/Cholesky, unrolled backward (gradients reach the cost
weights, the predictions and the initial controls). Test mode: 50 iterations, step 0.2, Cholesky,
abs_err_tolerance 1e-2, best solution tracked and returned.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Mapping, Sequence

import torch
from torch import nn

from dipp_til.config import PlannerConfig
from dipp_til.planning.costs import CostTerm, import_cost_module, make_terms, objective_dim, style_mask
from dipp_til.planning.fused import FusedTermsCost, build_fused_objective
from dipp_til.planning.fused_solver import linear_solver_class, optimizer_class
from dipp_til.planning.kinematics import bicycle_rollout
from dipp_til.planning.objective import (
    AUX_SHAPES,
    CONTROLS,
    CURRENT_STATE,
    PREDICTIONS,
    REF_LINE,
    BuiltObjective,
    build_objective,
    check_terms,
    weight_name,
)
from dipp_til.types import FUTURE_LEN, PlannerOutput
from dipp_til.warning_filters import theseus_import_quiet

with theseus_import_quiet():
    import theseus as th

log = logging.getLogger(__name__)


def term_signature(terms: Sequence[CostTerm]) -> list[str]:
    """The term names in order: what checkpoints store to identify a planner objective."""
    return [t.name for t in terms]


def check_term_names(saved: Sequence[str], current: Sequence[str]) -> None:
    """Raise ValueError if a checkpoint's term list differs from the current one (names and order)."""
    if list(saved) != list(current):
        raise ValueError(
            f"checkpoint was saved with cost terms {list(saved)} but the planner has "
            f"{list(current)}; weights are per term and in term order, so they cannot be reused"
        )


def make_planner(
    config: PlannerConfig = PlannerConfig(), mode: str = "train", device: torch.device | str = "cpu"
) -> MotionPlanner:
    """The one way to build a planner: import `config.cost_module`, then the terms `config.cost_terms`."""
    import_cost_module(config.cost_module)
    return MotionPlanner(make_terms(config.cost_terms), config, mode).to(device)


class MotionPlanner(nn.Module):
    """Differentiable planner. terms: list of cost-term objects (default: `config.cost_terms`)."""

    def __init__(
        self,
        terms: Sequence[CostTerm] | None = None,
        config: PlannerConfig = PlannerConfig(),
        mode: str = "train",
    ):
        super().__init__()
        if mode not in ("train", "test"):
            raise ValueError(f"mode must be 'train' or 'test', got {mode!r}")
        if terms is None:
            import_cost_module(config.cost_module)
            terms = make_terms(config.cost_terms)
        self.terms = list(terms)
        check_terms(self.terms)
        self.config = config
        self.mode = mode
        self._built: dict[tuple[torch.dtype, torch.device], tuple[BuiltObjective, th.TheseusLayer]] = {}

    @property
    def term_names(self) -> list[str]:
        return term_signature(self.terms)

    @property
    def num_terms(self) -> int:
        return len(self.terms)

    @property
    def style_mask(self) -> torch.Tensor:
        """(K,) bool: True for learnable style terms, False for fixed-weight constraints."""
        return torch.tensor(style_mask(self.terms))

    @property
    def objective_dim(self) -> int:
        return objective_dim(self.terms)

    def _layer(self, dtype: torch.dtype, device: torch.device) -> tuple[BuiltObjective, th.TheseusLayer]:
        key = (dtype, device)
        if key not in self._built:
            cfg = self.config
            if cfg.jacobians == "fused":
                built = build_fused_objective(self.terms, dtype, device, cfg.compile)
            else:
                built = build_objective(self.terms, cfg.jacobians, cfg.autograd_mode, dtype, device)
            train = self.mode == "train"
            kwargs = {} if train else {"abs_err_tolerance": cfg.abs_err_tolerance}
            optimizer = optimizer_class(cfg.jacobians)(
                built.objective,
                linear_solver_class(cfg.jacobians, cfg.train_solver if train else cfg.test_solver),
                vectorize=False,
                max_iterations=cfg.train_iterations if train else cfg.test_iterations,
                step_size=cfg.train_step_size if train else cfg.test_step_size,
                **kwargs,
            )
            layer = th.TheseusLayer(optimizer, vectorize=False).to(device)
            log.debug(
                "built %s planner (%s) with terms %s, analytic %s",
                self.mode,
                cfg.jacobians,
                self.term_names,
                built.analytic,
            )
            self._built[key] = (built, layer)
        return self._built[key]

    def forward(
        self,
        init_controls: torch.Tensor,
        predictions: torch.Tensor,
        ref_line: torch.Tensor,
        current_state: torch.Tensor,
        weights: torch.Tensor,
    ) -> PlannerOutput:
        """init_controls (B, 50, 2) [m/s², rad]; predictions (B, 10, 50, 3) neighbour x, y, θ;
        ref_line (B, 1200, 5); current_state (B, 11, 8); weights (1|B, K) in term order. A scene tensor
        (predictions, ref_line, current_state) of batch 1 is shared by the B control sequences."""
        if weights.ndim != 2 or weights.shape[-1] != self.num_terms:
            raise ValueError(
                f"weights must be (1|B, {self.num_terms}) for terms {self.term_names}, "
                f"got {tuple(weights.shape)}"
            )
        if init_controls.ndim != 3 or init_controls.shape[1:] != (FUTURE_LEN, 2):
            raise ValueError(f"init_controls must be (B, {FUTURE_LEN}, 2), got {tuple(init_controls.shape)}")
        inputs = {
            CONTROLS: init_controls.reshape(init_controls.shape[0], -1),
            PREDICTIONS: predictions,
            REF_LINE: ref_line,
            CURRENT_STATE: current_state,
        }
        inputs.update({weight_name(t): weights[:, k : k + 1] for k, t in enumerate(self.terms)})
        return self.solve(inputs)

    def solve(self, inputs: Mapping[str, torch.Tensor]) -> PlannerOutput:
        """Solve from name-keyed tensors. Unknown or missing names raise ValueError.

        With autograd off (e.g. under `torch.no_grad()`) the fused and analytic paths solve under
        `torch.inference_mode()`, which drops autograd's per-operation bookkeeping (about 14 % of a B = 1
        test-mode solve; the same values), and hand back ordinary tensors (copies), as without it. The
        all-AutoDiff reference (`jacobians="autodiff"`) runs as upstream's planner does, under the
        caller's mode only: it stays the benchmarks' unchanged "before". So do objectives with Theseus
        autodiff costs in a mode other than "vmap": `torch.autograd.functional.jacobian` returns zeros
        under inference mode."""
        ref = inputs.get(CONTROLS)
        if ref is None:
            raise ValueError(f"missing planner input {CONTROLS!r}")
        with torch.inference_mode(False):  # ordinary tensors, even inside a caller's inference mode
            built, layer = self._layer(ref.dtype, ref.device)
        known = {CONTROLS, PREDICTIONS, REF_LINE, CURRENT_STATE} | set(built.input_names)
        unknown = sorted(set(inputs) - known)
        missing = sorted(set(built.input_names) - set(inputs))
        if unknown or missing:
            raise ValueError(
                f"planner inputs: unknown {unknown}, missing {missing}; expected {built.input_names}"
            )
        feed = self._batched({n: inputs[n] for n in built.input_names})
        if (
            torch.is_grad_enabled()
            or torch.is_inference_mode_enabled()
            or not _inference_safe(built, self.config)
        ):
            return self._run(built, layer, feed)
        with torch.inference_mode():
            out = self._run(built, layer, feed)
        return _ordinary(out)  # type: ignore[return-value]

    def _run(
        self, built: BuiltObjective, layer: th.TheseusLayer, feed: dict[str, torch.Tensor]
    ) -> PlannerOutput:
        kwargs = {"backward_mode": "unroll", "track_best_solution": self.mode == "test"}
        try:
            values, info = layer.forward(feed, optimizer_kwargs=kwargs)
            controls = values[CONTROLS]
            if self.mode == "test":
                best = info.best_solution[CONTROLS].to(device=controls.device, dtype=controls.dtype)
                # The best iterate is mostly the last one: then keep the last iterate's tensor (the same
                # values; without autograd nothing tells the two apart), whose evaluation is cached.
                # Not the input itself (no step taken): the result must not alias the caller's tensor.
                if torch.is_grad_enabled() or controls is feed[CONTROLS] or not torch.equal(best, controls):
                    controls = best
            # Σ ||w_k r_k||² at the solution, through the objective's own cost functions (fast path caches).
            cost = built.objective.error({CONTROLS: controls}).square().sum(dim=-1)
            traj = _cached_trajectory(built, controls)  # the fused path's rollout of this point, if cached
        except RuntimeError as exc:
            if _wrapped_solver_failure(exc):
                raise torch.linalg.LinAlgError(str(exc)) from exc
            raise
        finally:
            built.clear_caches()
        controls = controls.view(controls.shape[0], FUTURE_LEN, 2)
        if traj is None and CURRENT_STATE in feed:
            traj = bicycle_rollout(controls, feed[CURRENT_STATE][:, 0])
        return PlannerOutput(controls=controls, trajectory=traj, cost=cost, info=info)

    def objective_cost(
        self, controls: torch.Tensor, aux: Mapping[str, torch.Tensor], weights: torch.Tensor
    ) -> torch.Tensor:
        """Σ_k ||w_k · r_k(controls)||² → (B,), differentiable w.r.t. controls, weights and aux."""
        total = 0.0
        for k, term in enumerate(self.terms):
            r = term.residual(controls, aux)
            total = total + ((weights[:, k : k + 1] * r) ** 2).sum(dim=-1)
        return total  # type: ignore[return-value]

    def plan_cost(self, output: PlannerOutput) -> torch.Tensor:
        """Training regulariser (upstream): mean over the batch of Σ(w r)² divided by the objective dim."""
        return output.cost.mean() / self.objective_dim

    @staticmethod
    def _batched(feed: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """`feed` with its scene tensors checked against `AUX_SHAPES` and those of batch 1 (one scene shared
        by the B control sequences) expanded to the controls' batch B (a view: gradients sum over B)."""
        batch = feed[CONTROLS].shape[0]
        out = dict(feed)
        for name, shape in AUX_SHAPES.items():
            if name not in feed:
                continue
            if feed[name].shape[1:] != shape or feed[name].shape[0] not in (1, batch):
                raise ValueError(
                    f"{name} must be (B, {', '.join(map(str, shape))}), got {tuple(feed[name].shape)}"
                )
            if feed[name].shape[0] != batch:
                out[name] = feed[name].expand(batch, *shape)
        return out


def _wrapped_solver_failure(exc: RuntimeError) -> bool:
    """Whether `exc` is a failed linear solve that Theseus re-raised as a plain RuntimeError (it does with
    autograd on). The planner raises it as `torch.linalg.LinAlgError`, the one error training skips."""
    return not isinstance(exc, torch.linalg.LinAlgError) and isinstance(
        exc.__context__, torch.linalg.LinAlgError
    )


def _inference_safe(built: BuiltObjective, config: PlannerConfig) -> bool:
    """Whether a no-grad solve may run under inference mode: not the all-AutoDiff reference, and no Theseus
    autodiff cost in a mode other than "vmap" (whose `torch.autograd.functional.jacobian` gives zeros
    there; `torch.func`, which the fused path and "vmap" use, works)."""
    if config.jacobians == "autodiff":
        return False
    return all(
        not isinstance(c, th.AutoDiffCostFunction) or c._autograd_mode == th.AutogradMode.VMAP
        for c in built.objective.cost_functions.values()
    )


def _cached_trajectory(built: BuiltObjective, controls: torch.Tensor) -> torch.Tensor | None:
    """The fused cost's rollout (B, T, 4) at `controls` (B, 2T) where it holds that point, else None."""
    costs = list(built.objective.cost_functions.values())
    if len(costs) == 1 and isinstance(costs[0], FusedTermsCost):
        return costs[0].trajectory_at(controls)
    return None


def _ordinary(value):
    """Copies of the inference tensors in a result (tensors, dicts and dataclasses such as `PlannerOutput`
    and Theseus' optimizer info, recursively) as ordinary tensors; the rest as it is."""
    if isinstance(value, torch.Tensor):
        return value.clone() if value.is_inference() else value
    if isinstance(value, dict):
        return {k: _ordinary(v) for k, v in value.items()}
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return dataclasses.replace(
            value, **{f.name: _ordinary(getattr(value, f.name)) for f in dataclasses.fields(value) if f.init}
        )
    return value
