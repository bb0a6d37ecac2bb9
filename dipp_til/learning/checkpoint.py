"""Training checkpoints: atomic save, validated load, RNG-state capture and restore.

A checkpoint is a dict saved with `torch.save` (loadable with `weights_only=True`):
  format, version (package), model, optimizer, scheduler, config (nested dicts), epoch, step,
  metrics, cost_terms (planner term names in weight order), rng (python / numpy / torch states),
  plus any extra keys a caller adds. Writes go to a temp file in the same folder, then `os.replace`,
  so a crash never leaves a half-written checkpoint under the final name.
"""

from __future__ import annotations

import logging
import os
import random
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

import dipp_til
from dipp_til.atomic import atomic_file
from dipp_til.config import ModelConfig

log = logging.getLogger(__name__)

FORMAT = "dipp_til.checkpoint/1"


class CheckpointError(ValueError):
    """A checkpoint is unreadable, of an unknown format, or incompatible with the current setup."""


def saved_model_config(
    state: Mapping[str, Any], source: str | Path = "the checkpoint", hint: str = ""
) -> ModelConfig:
    """The predictor's ModelConfig a loaded checkpoint was made with (`model_config`, else the
    `config.model` of its run); CheckpointError (message + `hint`) when it carries neither."""
    data = state.get("model_config") or (state.get("config") or {}).get("model")
    if not isinstance(data, Mapping):
        raise CheckpointError(f"{source} carries no model config{hint}")
    return ModelConfig.from_dict(dict(data))


def rng_state() -> dict[str, Any]:
    """Current Python, NumPy (legacy global) and torch CPU RNG states, in weights-only-loadable types."""
    np_state = np.random.get_state(legacy=False)
    return {
        "python": random.getstate(),
        "numpy": {
            "key": np_state["state"]["key"].tolist(),
            "pos": int(np_state["state"]["pos"]),
            "has_gauss": int(np_state["has_gauss"]),
            "gauss": float(np_state["gauss"]),
        },
        "torch": torch.get_rng_state(),
    }


def restore_rng_state(state: dict[str, Any]) -> None:
    """Inverse of `rng_state`."""
    py = state["python"]
    random.setstate((py[0], tuple(py[1]), py[2]))
    n = state["numpy"]
    np.random.set_state(
        {
            "bit_generator": "MT19937",
            "state": {"key": np.asarray(n["key"], dtype=np.uint32), "pos": n["pos"]},
            "has_gauss": n["has_gauss"],
            "gauss": n["gauss"],
        }
    )
    torch.set_rng_state(state["torch"])


def unwrap_model(model: torch.nn.Module) -> torch.nn.Module:
    """The underlying module of a DDP/DataParallel wrapper (or the model itself)."""
    return getattr(model, "module", model)


def build_state(
    model: torch.nn.Module,
    optimizer: torch.optim.Optimizer | None = None,
    scheduler: Any = None,
    config: dict[str, Any] | None = None,
    epoch: int = 0,
    step: int = 0,
    metrics: dict[str, float] | None = None,
    cost_terms: Sequence[str] = (),
    **extra: Any,
) -> dict[str, Any]:
    """Assemble a checkpoint dict. `epoch` = number of completed epochs; `step` = optimiser steps."""
    state = {
        "format": FORMAT,
        "version": dipp_til.__version__,
        "model": unwrap_model(model).state_dict(),
        "optimizer": optimizer.state_dict() if optimizer is not None else None,
        "scheduler": scheduler.state_dict() if scheduler is not None else None,
        "config": dict(config or {}),
        "epoch": int(epoch),
        "step": int(step),
        "metrics": {k: float(v) for k, v in (metrics or {}).items()},
        "cost_terms": list(cost_terms),
        "rng": rng_state(),
    }
    state.update(extra)
    return state


class NonFiniteWeightsError(CheckpointError):
    """Refusing to save (or load) weights that hold NaN / inf."""


def non_finite_parameters(weights: dict[str, Any]) -> dict[str, int]:
    """{name: count of NaN / inf entries} of the floating-point tensors of a state dict."""
    bad = {}
    for name, t in weights.items():
        if isinstance(t, torch.Tensor) and t.is_floating_point():
            n = int((~torch.isfinite(t)).sum())
            if n:
                bad[name] = n
    return bad


def _weights(state: dict[str, Any]) -> dict[str, Any]:
    """The model's state dict plus the top-level tensors (e.g. fine-tuned cost weights) of a checkpoint."""
    out = dict(state.get("model") or {})
    out.update({k: v for k, v in state.items() if isinstance(v, torch.Tensor)})
    return out


def load_weights(module: torch.nn.Module, weights: dict[str, Any], path: str | os.PathLike) -> None:
    """`module.load_state_dict(weights)`, a mismatch (missing keys, sizes) as a `CheckpointError` naming
    the file and the first differences instead of torch's traceback."""
    try:
        module.load_state_dict(weights)
    except (RuntimeError, KeyError, TypeError) as exc:
        lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()][1:4]
        detail = "; ".join(lines) or str(exc)
        raise CheckpointError(
            f"{path}: weights do not fit the {type(module).__name__} built from its config ({detail})"
        ) from exc


def _describe(bad: dict[str, int]) -> str:
    first = ", ".join(list(bad)[:3])
    return f"{sum(bad.values())} non-finite values in {len(bad)} tensors (e.g. {first})"


def save_checkpoint(path: str | os.PathLike, state: dict[str, Any]) -> Path:
    """Write `state` to `path` atomically (exclusive temp file in the same folder + fsync + os.replace).

    Raises `NonFiniteWeightsError` (nothing written) when `state["model"]` holds NaN / inf.
    """
    path = Path(path)
    bad = non_finite_parameters(_weights(state))
    if bad:
        raise NonFiniteWeightsError(f"refusing to save {path}: the model has {_describe(bad)}")
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_file(path, "wb", fsync=True) as fh:
        torch.save(state, fh)
    log.info("saved checkpoint %s", path)
    return path


def load_checkpoint(
    path: str | os.PathLike, cost_terms: Sequence[str] | None = None, map_location: str | torch.device = "cpu"
) -> dict[str, Any]:
    """Load and validate a checkpoint written by `save_checkpoint`.

    cost_terms: when given, the checkpoint's term names must match them exactly (same names, same
    order), otherwise `CheckpointError` (or the planner's own error) explains the difference.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint not found: {path}")
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any unpickling/zip error means an unusable file
        raise CheckpointError(f"cannot read checkpoint {path}: {type(exc).__name__}: {exc}") from exc
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise CheckpointError(
            f"{path} is not a dipp_til checkpoint (format {state.get('format')!r}, expected {FORMAT!r})"
            if isinstance(state, dict)
            else f"{path}: not a dict"
        )
    if not isinstance(state.get("model"), dict):
        raise CheckpointError(f"{path}: no model weights (key 'model')")
    bad = non_finite_parameters(_weights(state))
    if bad:
        raise NonFiniteWeightsError(f"{path}: the model has {_describe(bad)}")
    if cost_terms is not None:
        _check_terms(list(state.get("cost_terms", [])), list(cost_terms), path)
    return state


def _check_terms(saved: list[str], current: list[str], path: Path) -> None:
    from dipp_til.planning import check_term_names  # the planner's own rule (imports theseus lazily)

    try:
        check_term_names(saved, current)
    except ValueError as exc:
        raise CheckpointError(
            f"{path}: {exc}. Build the planner with the checkpoint's term list or retrain."
        ) from exc
