"""Term lists by name: user modules, name → term objects, checkpoint agreement, per-term metadata.

Everything that depends on the term list derives from the terms' declared class attributes:
the cost head's layout (`head_layout`), the fine-tuning presets (`preset_weights`), the learnable-weight
mask (`style_mask`) and the objective dimension (`objective_dim`). No list elsewhere has to follow the
term order by hand.
"""

from __future__ import annotations

import importlib
from collections.abc import Sequence
from dataclasses import dataclass

from dipp_til.choices import CostInit
from dipp_til.planning.costs.base import CostTerm
from dipp_til.planning.costs.registry import get_term

PRESETS = (CostInit.EQUAL, CostInit.HUMAN)  # the inits each term declares a weight for


def parse_term_names(text: str) -> tuple[str, ...]:
    """'speed,jerk, safety' → ('speed', 'jerk', 'safety'); empty items are an error."""
    names = tuple(n.strip() for n in text.split(","))
    if not all(names):
        raise ValueError(f"--cost_terms must be comma-separated term names, got {text!r}")
    return names


def import_cost_module(spec: str) -> None:
    """Import each comma-separated module of `spec` (they register their terms); '' does nothing."""
    for module in (m.strip() for m in spec.split(",") if m.strip()):
        try:
            importlib.import_module(module)
        except ImportError as exc:
            raise ValueError(f"cannot import cost module {module!r}: {exc}") from exc


def make_terms(names: Sequence[str]) -> list[CostTerm]:
    """New term objects for `names` (registered names; a miss raises KeyError listing the valid ones)."""
    return [get_term(n) for n in names]


def resolve_term_names(
    explicit: Sequence[str] | None, saved: Sequence[str] | None, source: str = "the checkpoint"
) -> tuple[str, ...] | None:
    """The term list to use: the saved one unless none was saved; an explicit list must agree with it.

    Raises ValueError naming both lists when they differ (weights are per term and in term order).
    """
    if explicit is not None and saved is not None and list(explicit) != list(saved):
        raise ValueError(
            f"--cost_terms {','.join(explicit)} disagrees with the term list of {source}: "
            f"{','.join(saved)} (leave --cost_terms out to use the saved list)"
        )
    if saved is not None:
        return tuple(saved)
    return tuple(explicit) if explicit is not None else None


def check_metadata(term: CostTerm) -> None:
    """Raise ValueError unless the term declares exactly one of head_scale / head_constant."""
    if (term.head_scale is None) == (term.head_constant is None):
        raise ValueError(
            f"cost term {term.name!r} must declare exactly one of head_scale (learned weight in the cost "
            f"head) or head_constant (fixed weight), got {term.head_scale!r} / {term.head_constant!r}"
        )


@dataclass(frozen=True)
class HeadLayout:
    """Cost-head layout of a term list: the scaled terms' positions and scales, the fixed ones' values."""

    scaled: tuple[int, ...]
    scales: tuple[float, ...]
    fixed: tuple[int, ...]
    constants: tuple[float, ...]

    @property
    def size(self) -> int:
        return len(self.scaled) + len(self.fixed)


def head_layout(terms: Sequence[CostTerm]) -> HeadLayout:
    """The cost head's layout for `terms` (at least one term must have a learned head weight)."""
    for t in terms:
        check_metadata(t)
    scaled = tuple(k for k, t in enumerate(terms) if t.head_scale is not None)
    if not scaled:
        raise ValueError(f"cost terms {[t.name for t in terms]}: at least one needs a head_scale")
    fixed = tuple(k for k, t in enumerate(terms) if t.head_scale is None)
    return HeadLayout(
        scaled,
        tuple(float(terms[k].head_scale) for k in scaled),  # type: ignore[arg-type]
        fixed,
        tuple(float(terms[k].head_constant) for k in fixed),  # type: ignore[arg-type]
    )


def preset_weights(terms: Sequence[CostTerm], preset: str) -> list[float]:
    """The `equal` / `human` weight of every term, in term order; a term without one is named."""
    if preset not in PRESETS:
        raise ValueError(f"unknown cost-weight preset {preset!r}; choose from {', '.join(PRESETS)}")
    values = [getattr(t, f"{preset}_weight") for t in terms]
    missing = [t.name for t, v in zip(terms, values) if v is None]
    if missing:
        raise ValueError(
            f"cost terms {missing} declare no {preset!r} weight ({preset}_weight); "
            f"set it on the term class or use another --cost_weights"
        )
    return [float(v) for v in values]


def style_mask(terms: Sequence[CostTerm]) -> list[bool]:
    """True for learnable style terms, False for fixed-weight constraints, in term order."""
    return [t.group == "style" for t in terms]


def objective_dim(terms: Sequence[CostTerm]) -> int:
    """Total residual dimension Σ error_dim (383 for the nine default terms)."""
    return sum(int(t.error_dim) for t in terms)


def add_cost_term_args(parser) -> None:
    """`--cost_terms name,name,…` (default None: the checkpoint's list, else the nine) and `--cost_module`."""
    parser.add_argument(
        "--cost_terms",
        type=parse_term_names,
        default=None,
        help="planner cost terms in weight order, comma-separated (default: the checkpoint's list, "
        "else the nine DIPP terms); must match a checkpoint's list",
    )
    parser.add_argument(
        "--cost_module",
        default="",
        help="python module(s), comma-separated, imported first so they can register their own terms",
    )
