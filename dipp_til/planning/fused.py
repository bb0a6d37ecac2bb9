"""One Theseus cost function built from the whole term list (the fused planner path).

The user-facing API stays one `CostTerm` per term (add, remove or replace terms in the list); this
module assembles them into a single `FusedTermsCost` whose error is the concatenation of the terms'
residuals in term order, weighted row-wise by `TermWeights` (one scale variable per term, the same
`{term}_weight` names as the per-term objective). Per evaluation point it computes the rollout, the
terms' prepared constants and one nearest-row search (the union of the terms' `nearest_steps`, by the
exact pruned `nearest.BlockedSearch`) once for all terms. `normal_equations()` gives JᵀJ and Jᵀb
without building J: constant Gram matrices for the linear control terms (Σ_k w_k² A_kᵀA_k), and for
the rollout terms rows from the shared `RolloutRows` factors; terms without an analytic Jacobian get
rows from `torch.func.jacrev` of their residual. `fused_solver.py` feeds these to Theseus' dense
solvers.

`compile_kernels` (`PlannerConfig.compile`) runs the two per-point tensor kernels, the residuals with
their rollout gradients (`_point_parts`) and the rollout terms' normal equations, and the per-solve one,
the terms' `prepare` constants (`_prepare_terms`), through `torch.compile`: the same operations in fewer,
fused calls, which pays where per-operation overhead dominates (B = 1, and forward + backward). The pruned
nearest-row search stays eager between two graphs (`nearest.search_eagerly_when_traced`); for few points
(`nearest.dense_is_faster`) the search is dense (the same rows): eager by `nearest.DenseSearch` from the
line's contiguous columns, compiled inside the kernel's graph. Everything else (caches, Theseus) is
unchanged.
"""

from __future__ import annotations

import contextlib
import functools
import re
import warnings
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field

import torch

from dipp_til.planning.caching import tensor_state
from dipp_til.planning.costs.base import NEAREST_INDEX, CostTerm, LinearControlTerm, RolloutTerm
from dipp_til.planning.fast_costs import PreparedCache
from dipp_til.planning.kinematics import RolloutStart
from dipp_til.planning.names import AUX_NAMES, CONTROLS, CURRENT_STATE, REF_LINE
from dipp_til.planning.nearest import BlockedSearch, DenseSearch, dense_is_faster, search_eagerly_when_traced
from dipp_til.planning.objective import AUX_SHAPES, BuiltObjective, check_terms, weight_name
from dipp_til.planning.reference import nearest_index
from dipp_til.planning.rollout_rows import RolloutRows
from dipp_til.types import FUTURE_LEN
from dipp_til.warning_filters import theseus_import_quiet

with theseus_import_quiet():
    import theseus as th


class TermWeights(th.CostWeight):
    """Row-wise weights of a fused error: rows of term k are scaled by that term's weight variable.

    weights: K variables, each (1|B, 1); dims: the terms' error dims, in the same order."""

    def __init__(self, weights: Sequence[th.Variable], dims: Sequence[int], name: str | None = None):
        super().__init__(name=name)
        self._names = [f"w_{k}" for k in range(len(weights))]
        for n, w in zip(self._names, weights):
            setattr(self, n, w)
        self.register_aux_vars(self._names)
        self.dims = tuple(int(d) for d in dims)
        self._row_term = torch.repeat_interleave(torch.arange(len(self.dims)), torch.tensor(self.dims))
        self._stacked: tuple[list, torch.Tensor] | None = None

    def stacked(self) -> torch.Tensor:
        """(1|B, K) weights in term order (reused while the weight tensors are unchanged)."""
        ws = [getattr(self, n).tensor for n in self._names]
        key = [(w, tensor_state(w), torch.is_grad_enabled()) for w in ws]
        if self._stacked is None or any(
            a[0] is not b[0] or a[1:] != b[1:] for a, b in zip(key, self._stacked[0])
        ):
            batch = max(w.shape[0] for w in ws)
            value = torch.cat([w if w.shape[0] == batch else w.expand(batch, -1) for w in ws], dim=1)
            self._stacked = (key, value)
        return self._stacked[1]

    def clear_cache(self) -> None:
        self._stacked = None

    def rows(self, stacked: torch.Tensor | None = None, index: torch.Tensor | None = None) -> torch.Tensor:
        """(1|B, D) weight of each error row (or of the rows `index` selects)."""
        w = self.stacked() if stacked is None else stacked
        idx = self._row_term if index is None else index
        return w[:, _on(idx, w)]

    def is_zero(self) -> torch.Tensor:
        return (self.stacked() == 0).all(dim=1)

    def weight_error(self, error: torch.Tensor) -> torch.Tensor:
        return error * self.rows()

    def weight_jacobians_and_error(
        self, jacobians: list[torch.Tensor], error: torch.Tensor
    ) -> tuple[list[torch.Tensor], torch.Tensor]:
        w = self.rows()
        return [j * w[..., None] for j in jacobians], error * w

    def _copy_impl(self, new_name: str | None = None) -> TermWeights:
        return TermWeights([getattr(self, n).copy() for n in self._names], self.dims, name=new_name)


@dataclass
class _Point:
    """Everything evaluated at one control tensor (B, 2T): residuals and the rows' ingredients."""

    controls: torch.Tensor
    grad: bool  # evaluated with autograd recording (the rows are built in the same mode)
    rollout: RolloutRows | None  # the rollout and (on first use) its Jacobian factors
    residual: torch.Tensor  # (B, D) in term order
    nonlinear_residual: torch.Tensor | None  # (B, E_nl) residuals of the row terms, in row order
    steps: torch.Tensor | None = None  # (E_r,) rollout step of each analytic rollout row
    grads: torch.Tensor | None = None  # (B, E_r, 5) d residual / d [x, y, θ, v, s] at that step
    autodiff_aux: list[dict[str, torch.Tensor]] = field(default_factory=list)
    rows: torch.Tensor | None = None  # (B, E_nl, 2T), computed on demand


class FusedTermsCost(th.CostFunction):
    """All terms as one cost function: error (B, Σ error_dim) in term order, optim var = controls."""

    def __init__(
        self,
        terms: Sequence[CostTerm],
        controls: th.Vector,
        aux_vars: Mapping[str, th.Variable],
        weight: TermWeights,
        name: str = "terms",
        compile_kernels: bool = False,
    ):
        super().__init__(weight, name=name)
        self.terms = list(terms)
        self.controls = controls
        self.register_optim_vars(["controls"])
        self._aux_names = list(aux_vars)
        for i, var in enumerate(aux_vars.values()):
            setattr(self, f"aux_{i}", var)
        self.register_aux_vars([f"aux_{i}" for i in range(len(aux_vars))])
        kinds = [_kind(t) for t in self.terms]
        self.analytic = tuple(k != "autodiff" for k in kinds)
        self._linear = [k for k, kind in enumerate(kinds) if kind == "linear"]
        self._rollout = [k for k, kind in enumerate(kinds) if kind == "rollout"]
        self._autodiff = [k for k, kind in enumerate(kinds) if kind == "autodiff"]
        horizon = controls.dof() // 2
        dtype, device = controls.dtype, controls.device
        mats = [self.terms[k].matrix(horizon, dtype, device) for k in self._linear]  # type: ignore[attr-defined]
        self._lin_matrix = torch.cat(mats) if mats else None
        self._gram = torch.stack([m.T @ m for m in mats]) if mats else None
        nonlinear = self._rollout + self._autodiff
        self._nl_row_term = (
            torch.cat([torch.full((self.terms[k].error_dim,), k, dtype=torch.long) for k in nonlinear])
            if nonlinear
            else None
        )
        self._prepared = PreparedCache()  # the rollout terms' `prepare` constants of the solve
        self._setup_nearest()
        self._point: _Point | None = None
        self._key: tuple | None = None
        self.evaluations = 0  # points evaluated (rollout, residuals, search) since construction
        self._blocked: tuple[tuple, BlockedSearch | DenseSearch] | None = None
        self._steps: tuple[tuple[torch.Tensor, ...], torch.Tensor] | None = None
        self._start: tuple[tuple, RolloutStart] | None = None
        # The pure tensor kernels, eager or through `torch.compile` (`compile_kernels`): two per point, one
        # per solve (the terms' `prepare` constants).
        self.compile_kernels = compile_kernels
        if compile_kernels:
            search_eagerly_when_traced()  # the pruned searches, the kernels' own and the terms' `prepare`
        kernels = (self._point_parts, RolloutRows.normal_equations, self._prepare_terms)
        compiled = map(_compiled, kernels) if compile_kernels else kernels
        self._point_kernel, self._rollout_kernel, self._prepare_kernel = compiled

    def _setup_nearest(self) -> None:
        """One search for the union of the rollout terms' `nearest_steps`; each term reads its columns."""
        wanted = {
            k: tuple(self.terms[k].nearest_steps)  # type: ignore[attr-defined]
            for k in self._rollout
            if self.terms[k].nearest_steps is not None and REF_LINE in self.terms[k].aux_names  # type: ignore[attr-defined]
        }
        union = sorted({s for steps in wanted.values() for s in steps})
        pos = {s: i for i, s in enumerate(union)}
        self._union_steps = torch.tensor(union, dtype=torch.long)
        self._nearest_cols = {k: torch.tensor([pos[s] for s in steps]) for k, steps in wanted.items()}

    def _search(self, ref_line: torch.Tensor, dense: bool) -> BlockedSearch | DenseSearch:
        """The search structure of this ref-line tensor, pruned or `dense` (built once per solve)."""
        key = (ref_line, tensor_state(ref_line), dense)
        if self._blocked is None or self._blocked[0][0] is not ref_line or self._blocked[0][1:] != key[1:]:
            self._blocked = (key, DenseSearch(ref_line) if dense else BlockedSearch(ref_line))
        return self._blocked[1]

    def _rollout_start(self, current_state: torch.Tensor) -> RolloutStart:
        """The ego's `RolloutStart` from this current-state tensor: the same at every point of a solve, so
        made once (in the grad mode of the first point; its graph is shared by the points' rollouts)."""
        key = (current_state, tensor_state(current_state), torch.is_grad_enabled())
        cached = self._start
        if cached is None or cached[0][0] is not current_state or cached[0][1:] != key[1:]:
            cached = self._start = (key, RolloutStart.of(current_state[..., 0, :]))
        return cached[1]

    def dim(self) -> int:
        return sum(t.error_dim for t in self.terms)

    def _aux(self) -> dict[str, torch.Tensor]:
        return {n: getattr(self, f"aux_{i}").tensor for i, n in enumerate(self._aux_names)}

    def _evaluate(self) -> _Point:
        """The point for the current tensors; reused while controls, aux and the grad mode are unchanged.

        Controls that require grad are evaluated with grad even inside `no_grad` (Theseus' initial error):
        the unrolled iterations linearise at the same point next, and reuse this evaluation."""
        u = self.controls.tensor
        aux = self._aux()
        key = self._point_key(u, aux)
        if self._is_current(key):
            return self._point  # type: ignore[return-value]
        with torch.set_grad_enabled(key[2]):
            self._point, self._key = self._compute(u, aux), key
        self.evaluations += 1
        return self._point

    def _prepare_terms(self, aux: dict[str, torch.Tensor]) -> dict[int, dict[str, torch.Tensor]]:
        """Each rollout term's `prepare` constants (by term index): once per solve, one kernel for all."""
        terms = {k: self.terms[k] for k in self._rollout}
        return {k: t.prepare({n: aux[n] for n in t.aux_names}) for k, t in terms.items()}  # type: ignore[attr-defined]

    def _compute(self, u: torch.Tensor, aux: dict[str, torch.Tensor]) -> _Point:
        prepared = self._prepared.build(aux, self._prepare_kernel)  # constants of the solve (cached)
        # Compiled, few points: the kernel searches densely in its graph (the same rows, faster there);
        # eager, the search object holds the line's contiguous columns for the dense search too.
        search = None
        few = dense_is_faster(u.shape[0] * self._union_steps.numel())
        if self._rollout and self._union_steps.numel() and not (few and self.compile_kernels):
            search = self._search(aux[REF_LINE], dense=few)
        start = self._rollout_start(aux[CURRENT_STATE]) if self._rollout and CURRENT_STATE in aux else None
        parts, rollout, step_parts, grads = self._point_kernel(u, aux, prepared, search, start)
        steps = None if step_parts is None else self._concat_steps(step_parts)
        controls = u.view(u.shape[0], -1, 2)
        autodiff_aux = []
        for k in self._autodiff:
            term_aux = {n: aux[n] for n in self.terms[k].aux_names}
            parts[k] = self.terms[k].residual(controls, term_aux)
            autodiff_aux.append(term_aux)
        nonlinear = [parts[k] for k in self._rollout + self._autodiff]
        return _Point(
            controls=u,
            grad=torch.is_grad_enabled(),
            rollout=rollout,
            residual=torch.cat([parts[k] for k in range(len(self.terms))], dim=1),
            nonlinear_residual=torch.cat(nonlinear, dim=1) if nonlinear else None,
            steps=steps,
            grads=grads,
            autodiff_aux=autodiff_aux,
        )

    def _point_parts(
        self,
        u: torch.Tensor,
        aux: dict[str, torch.Tensor],
        prepared: dict[int, dict[str, torch.Tensor]],
        search: BlockedSearch | DenseSearch | None,
        start: RolloutStart | None,
    ) -> tuple[dict[int, torch.Tensor], RolloutRows | None, list[torch.Tensor] | None, torch.Tensor | None]:
        """Residuals of the linear and analytic rollout terms at u (by term index), the rollout (from the
        ego's `start`), and the rollout rows' steps (each term's, (E_k,)) and gradients (B, E_r, 5). Tensor
        code but for the nearest-row `search` (pruned, or dense from contiguous columns), which runs eagerly
        (compiled, the kernel is two graphs around it); without one, the rows come from `nearest_index` (the
        same rows)."""
        parts: dict[int, torch.Tensor] = {}
        if self._lin_matrix is not None:
            lin = u @ self._lin_matrix.T
            for k, r in zip(self._linear, lin.split([self.terms[k].error_dim for k in self._linear], 1)):
                parts[k] = r
        if not self._rollout:
            return parts, None, None, None
        rollout = RolloutRows(u.view(u.shape[0], -1, 2), start)  # type: ignore[arg-type]
        traj = rollout.trajectory
        index = None
        if self._union_steps.numel():
            points = traj[:, _on(self._union_steps, u), :2].detach()
            ref = aux[REF_LINE].detach()
            index = nearest_index(points, ref) if search is None else search.index(points)
        steps, grads = [], []
        for k in self._rollout:
            term = self.terms[k]
            term_aux = {**{n: aux[n] for n in term.aux_names}, **prepared[k]}
            if k in self._nearest_cols:
                term_aux[NEAREST_INDEX] = index[:, _on(self._nearest_cols[k], u)]  # type: ignore[index]
            r, s, g = term.traj_residual_grad(traj, term_aux)  # type: ignore[attr-defined]
            parts[k] = r
            steps.append(s)
            grads.append(g)
        return parts, rollout, steps, torch.cat(grads, dim=1)

    def _concat_steps(self, parts: list[torch.Tensor]) -> torch.Tensor:
        """The rollout terms' steps (E_r,) in row order: concatenated again only when a term hands back
        other tensors than last time (their steps are cached constants, `costs.base.step_index`)."""
        cached = self._steps
        same = cached is not None and len(cached[0]) == len(parts)
        if not same or any(a is not b for a, b in zip(cached[0], parts)):  # type: ignore[index]
            cached = self._steps = (tuple(parts), torch.cat(parts))
        return cached[1]

    def _rows(self, point: _Point) -> torch.Tensor:
        """Jacobian rows (B, E_nl, 2T) of the rollout and autodiff terms, in row order."""
        if point.rows is None:
            with torch.set_grad_enabled(point.grad):
                point.rows = self._compute_rows(point)
        return point.rows

    def _compute_rows(self, point: _Point) -> torch.Tensor:
        u = point.controls
        blocks = []
        if point.steps is not None:
            blocks.append(point.rollout.rows(point.steps, point.grads))  # type: ignore[union-attr]
        for k, term_aux in zip(self._autodiff, point.autodiff_aux):
            blocks.append(_autodiff_rows(self.terms[k], u, term_aux))
        return blocks[0] if len(blocks) == 1 else torch.cat(blocks, dim=1)

    def error(self) -> torch.Tensor:
        return self._evaluate().residual

    def trajectory_at(self, controls: torch.Tensor) -> torch.Tensor | None:
        """The rollout (B, T, 4) of the last evaluated point when that point is `controls` (the same tensor)
        at unchanged aux tensors and grad mode, else None: a planner hands it back instead of rolling
        out its solution again (the same operations as `bicycle_rollout`, so the same values)."""
        point = self._point
        if point is None or point.rollout is None:
            return None
        return point.rollout.trajectory if self._is_current(self._point_key(controls, self._aux())) else None

    @staticmethod
    def _point_key(u: torch.Tensor, aux: dict[str, torch.Tensor]) -> tuple:
        """What a point depends on: controls and aux tensors (identity, `tensor_state`), the grad mode."""
        grad = torch.is_grad_enabled() or u.requires_grad
        return (u, tensor_state(u), grad, *((t, tensor_state(t)) for t in aux.values()))

    def _is_current(self, key: tuple) -> bool:
        """Whether the cached point was evaluated at `key`."""
        return (
            self._key is not None
            and len(key) == len(self._key)
            and all(
                (a is b) if isinstance(a, torch.Tensor) else a == b
                for a, b in zip(_flat(key), _flat(self._key))
            )
        )

    def jacobians(self) -> tuple[list[torch.Tensor], torch.Tensor]:
        """The full Jacobian (B, D, 2T) in term order (generic use; the planner uses `normal_equations`)."""
        point = self._evaluate()
        batch, n = point.controls.shape
        blocks: list[torch.Tensor | None] = [None] * len(self.terms)
        if self._lin_matrix is not None:
            mats = self._lin_matrix.split([self.terms[k].error_dim for k in self._linear])
            for k, m in zip(self._linear, mats):
                blocks[k] = m.expand(batch, *m.shape)
        nonlinear = self._rollout + self._autodiff
        if nonlinear:
            rows = self._rows(point).split([self.terms[k].error_dim for k in nonlinear], 1)
            for k, r in zip(nonlinear, rows):
                blocks[k] = r
        return [torch.cat(blocks, dim=1)], point.residual  # type: ignore[arg-type]

    def normal_equations(self, lower_only: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
        """(AᵀA (B, 2T, 2T), Aᵀb (B, 2T, 1)) of the weighted linearisation, b = −weighted error.

        `lower_only`: a consumer that reads only AᵀA's lower triangle and is not differentiated (Theseus'
        Cholesky solver in a solve without autograd) may get AᵀA with an unspecified upper triangle where
        the point was evaluated without autograd; otherwise AᵀA is the full symmetric matrix."""
        point = self._evaluate()
        u = point.controls
        weights = self.weight.stacked()  # type: ignore[attr-defined]
        ata = atb = None
        if self._gram is not None:
            w2 = weights[:, self._linear].square()
            ata = (w2 @ self._gram.flatten(1)).view(-1, *self._gram.shape[1:])
            # AᵀA u for the linear terms (AᵀA symmetric): one matrix product when shared by the batch.
            atb = -(u @ ata[0])[..., None] if ata.shape[0] == 1 else -(ata @ u[..., None])
        if self._nl_row_term is not None:
            w = self.weight.rows(weights, self._nl_row_term)  # type: ignore[attr-defined]
            split = 0 if point.steps is None else point.steps.numel()
            residual = point.nonlinear_residual
            if point.steps is not None:  # rollout terms: from the factors, without the rows
                with torch.set_grad_enabled(point.grad):
                    gram, rhs = self._rollout_kernel(
                        point.rollout,
                        point.steps,
                        point.grads,
                        w[:, :split],
                        residual[:, :split],  # type: ignore[index]
                        lower_only and not point.grad,
                        ata,  # the linear terms' Gram matrix, added in the same product
                    )
                ata = gram
                atb = rhs if atb is None else atb + rhs
            if self._autodiff:
                gram, rhs = self._autodiff_normal_equations(point, w[:, split:], residual[:, split:])  # type: ignore[index]
                ata = gram if ata is None else ata + gram
                atb = rhs if atb is None else atb + rhs
        return ata.expand(u.shape[0], -1, -1), atb.expand(u.shape[0], -1, -1)  # type: ignore[union-attr]

    def _autodiff_normal_equations(
        self, point: _Point, w: torch.Tensor, residual: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Gram and right-hand side of the autodiff terms' weighted rows (`torch.func.jacrev`)."""
        with torch.set_grad_enabled(point.grad):
            u = point.controls
            rows = [_autodiff_rows(self.terms[k], u, a) for k, a in zip(self._autodiff, point.autodiff_aux)]
        rows_w = (rows[0] if len(rows) == 1 else torch.cat(rows, dim=1)) * w[..., None]
        rows_t = rows_w.transpose(1, 2)
        return rows_t @ rows_w, -(rows_t @ (w * residual)[..., None])

    def clear_cache(self) -> None:
        self._point, self._key, self._blocked, self._steps, self._start = None, None, None, None, None
        self.weight.clear_cache()  # type: ignore[attr-defined]
        self._prepared.clear()

    def to(self, *args, **kwargs) -> None:
        super().to(*args, **kwargs)
        if self._lin_matrix is not None:
            self._lin_matrix = self._lin_matrix.to(*args, **kwargs)
            self._gram = self._gram.to(*args, **kwargs)  # type: ignore[union-attr]

    def _copy_impl(self, new_name: str | None = None) -> FusedTermsCost:
        aux = {n: getattr(self, f"aux_{i}").copy() for i, n in enumerate(self._aux_names)}
        return FusedTermsCost(
            self.terms,
            self.controls.copy(),
            aux,
            self.weight.copy(),
            name=new_name or self.name,
            compile_kernels=self.compile_kernels,
        )


# A warning of the first (compiling) call: inductor imports a deprecated torch.jit helper. (The constant
# builders are `caching.constant`s, which call the builder directly when traced: no lru_cache warning.)
_COMPILE_WARNINGS = (("`torch.jit.script_method` is deprecated", DeprecationWarning),)


def _compiled(fn):
    """`fn` through `torch.compile` (inductor; on the CPU it needs a C++ compiler). It compiles on the
    first call per planner instance, grad mode and input shapes (tens of seconds on a CPU). The graphs'
    wrappers are C++ too (`cpp_wrapper`): 8–12 % less per call at B = 1 than inductor's Python wrapper,
    for a longer first compilation."""
    with _compile_warnings_ignored():
        compiled = torch.compile(fn, options={"cpp_wrapper": True})

    @functools.wraps(fn)
    def call(*args):
        with _compile_warnings_ignored():
            return compiled(*args)

    return call


@contextlib.contextmanager
def _compile_warnings_ignored() -> Iterator[None]:
    with warnings.catch_warnings():
        for message, category in _COMPILE_WARNINGS:
            warnings.filterwarnings("ignore", message=re.escape(message), category=category)
        yield


def _kind(term: CostTerm) -> str:
    if isinstance(term, LinearControlTerm) and term.has_analytic_jacobian:
        return "linear"
    if isinstance(term, RolloutTerm) and term.has_analytic_jacobian:
        return "rollout"
    return "autodiff"


def _on(index: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    return index if index.device == like.device else index.to(like.device)


def _flat(key: tuple) -> list:
    out: list = []
    for item in key:
        out.extend(item if isinstance(item, tuple) else (item,))
    return out


def _autodiff_rows(term: CostTerm, u: torch.Tensor, aux: dict[str, torch.Tensor]) -> torch.Tensor:
    """d residual / d controls (B, E, 2T) by `torch.func.jacrev` of the batch-summed residual.

    Valid because residuals are per-sample (the term contract: vmap-safe, no mixing of batch rows)."""

    def summed(flat: torch.Tensor) -> torch.Tensor:
        return term.residual(flat.view(flat.shape[0], -1, 2), aux).sum(dim=0)

    return torch.func.jacrev(summed)(u).permute(1, 0, 2)


def build_fused_objective(
    terms: Sequence[CostTerm],
    dtype: torch.dtype = torch.float32,
    device: torch.device | str = "cpu",
    compile_kernels: bool = False,
) -> BuiltObjective:
    """An objective with one `FusedTermsCost` over `terms` (same variable and weight names as per-term)."""
    check_terms(terms)
    controls = th.Vector(dof=2 * FUTURE_LEN, name=CONTROLS, dtype=dtype)
    used = [n for n in AUX_NAMES if any(n in t.aux_names for t in terms)]
    aux = {n: th.Variable(torch.zeros(1, *AUX_SHAPES[n], dtype=dtype), name=n) for n in used}
    weights = [th.Variable(torch.ones(1, 1, dtype=dtype), name=weight_name(t)) for t in terms]
    weight = TermWeights(weights, [t.error_dim for t in terms])
    cost = FusedTermsCost(terms, controls, aux, weight, compile_kernels=compile_kernels)
    objective = th.Objective(dtype=dtype)
    objective.add(cost)
    objective.to(device=device, dtype=dtype)
    names = (CONTROLS, *used, *(weight_name(t) for t in terms))
    return BuiltObjective(objective, None, names, cost.analytic)
