"""Cache keys and constant tensors that hold under `torch.inference_mode` as outside it.

The planner solves under inference mode whenever nothing is differentiated (`MotionPlanner.solve`), and
a caller may run it inside inference mode too. Two things need care there:

- `tensor_state(t)`: the planner's per-solve caches key tensors by identity, version counter
  (`t._version`) and `requires_grad` (switching it with `requires_grad_` leaves the version as it was,
  and a value cached before has no graph to the tensor). Inference tensors have no version counter:
  their version is None, as an inference tensor can only change in place inside inference mode, and
  no planner cache outlives a solve.
- `constant(fn)`: a module-level constant built on first use (masks, coefficient maps) must be an
  ordinary tensor even when the first use is under inference mode, or a later differentiated solve
  could not save it for backward. The builder runs with inference mode off; its values are cached per
  argument tuple (dtype, device, sizes). Traced by `torch.compile`, it calls the builder directly, so
  the constants are folded into the graph as before.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import TypeVar

import torch

T = TypeVar("T")
_STORES: list[dict] = []  # every `constant`'s cache (`clear_constants`)


def tensor_state(t: torch.Tensor) -> tuple[int | None, bool]:
    """(version, requires_grad) of `t` for a cache key next to its identity; the version is None for an
    inference tensor (no version counter)."""
    return (None if t.is_inference() else t._version), t.requires_grad


def constant(fn: Callable[..., T]) -> Callable[..., T]:
    """`fn(*args)` (hashable args) built once per argument tuple, outside inference mode."""
    store: dict[tuple, T] = {}
    _STORES.append(store)

    @functools.wraps(fn)
    def get(*args):
        if torch.compiler.is_compiling():
            return fn(*args)
        value = store.get(args)
        if value is None:
            with torch.inference_mode(False):
                value = store[args] = fn(*args)
        return value

    return get


def clear_constants() -> None:
    """Drop every cached constant (they are rebuilt on next use)."""
    for store in _STORES:
        store.clear()
