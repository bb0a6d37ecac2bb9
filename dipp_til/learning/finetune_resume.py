"""Resuming fine-tuning: per (user, repeat) from its final checkpoint, per step from its own
progress checkpoint.

A finished `user{u}_rep{r}.pth` written with the same configuration and the same inputs (pretrained
checkpoint, user sets, expert files: names, sizes, modification times, in `{name}.inputs.json`) is
reused. While a run goes, every `RESUME_EVERY` steps its full state (network, cost weights, optimiser,
scheduler, sampler and global RNG states, skip counters, log rows) goes to `user{u}_rep{r}.resume.pth`;
a rerun with the same configuration continues after the saved step and gives the same result as an
uninterrupted run. Another configuration starts over (logged, saying so).
"""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path
from typing import Any

from dipp_til.atomic import atomic_write_text
from dipp_til.config import FinetuneConfig
from dipp_til.learning.checkpoint import (
    CheckpointError,
    build_state,
    load_checkpoint,
    load_weights,
    restore_rng_state,
    save_checkpoint,
)

log = logging.getLogger(__name__)
RESUME_EVERY = 10  # steps between progress checkpoints
PROGRESS_KIND = "finetune_progress"


def progress_path(out: Path, name: str) -> Path:
    return out / f"{name}.resume.pth"


def _read(path: Path, cfg: FinetuneConfig, kind: str) -> dict[str, Any] | None:
    if not path.is_file():
        return None
    try:
        state = load_checkpoint(path)
    except CheckpointError as exc:
        log.warning("not resuming from %s: %s", path, exc)
        return None
    if state.get("kind") != kind or state.get("config") != cfg.to_dict():
        log.warning("not resuming from %s: written with other settings; starting over", path)
        return None
    return state


def _stat(path: Path) -> list[int] | None:
    try:
        st = os.stat(path)
    except OSError:
        return None
    return [st.st_size, st.st_mtime_ns]


def input_identity(cfg: FinetuneConfig, user: int) -> dict[str, Any]:
    """What a (user, repeat) result depends on besides its configuration."""
    from dipp_til.data.dataset import list_frames
    from dipp_til.data.users import user_set_path
    from dipp_til.style.classify import STYLE_CLASSES

    users = {str(user_set_path(cfg.users, c, user)): _stat(user_set_path(cfg.users, c, user))
             for c in STYLE_CLASSES}  # fmt: skip
    experts = {p.name: _stat(p) for p in list_frames(cfg.train_set)}
    return {"pretrained": _stat(Path(cfg.pretrained)), "users": users, "experts": experts}


def _identity_path(checkpoint: Path) -> Path:
    return checkpoint.with_suffix(".inputs.json")


def mark_finished(checkpoint: Path, cfg: FinetuneConfig, user: int) -> None:
    """Record the inputs a final checkpoint was made from (checked by `finished`)."""
    atomic_write_text(_identity_path(checkpoint), json.dumps(input_identity(cfg, user)))


def finished(path: Path, cfg: FinetuneConfig, user: int, repeat: int) -> bool:
    """Whether `path` is this (user, repeat)'s final checkpoint, from the same configuration and inputs."""
    try:
        stored = json.loads(_identity_path(path).read_text())
    except (OSError, ValueError):
        return False
    if stored != input_identity(cfg, user):
        log.info("%s: inputs changed since it was written; fine-tuning again", path)
        return False
    state = _read(path, cfg, "finetune")
    return state is not None and state.get("user") == user and state.get("repeat") == repeat


def save_progress(path: Path, tuner, step: int, rows: list[dict]) -> None:
    """The tuner's full state after `step` (see the module docstring)."""
    t = tuner.train
    state = build_state(tuner.model, t.optimizer, t.scheduler, config=tuner.cfg.to_dict(), step=step,
                        kind=PROGRESS_KIND, cost_weights_state=tuner.cf.state_dict(),
                        sampler=tuner.sampler.generator.get_state(), rows=list(rows),
                        optim_step=t.runner.state_dict())  # fmt: skip
    save_checkpoint(path, state)


def load_progress(path: Path, tuner) -> tuple[int, list[dict]] | None:
    """(last completed step, log rows) after restoring the tuner from `path`; None to start over."""
    state = _read(path, tuner.cfg, PROGRESS_KIND)
    if state is None:
        return None
    load_weights(tuner.model, state["model"], path)
    load_weights(tuner.cf, state["cost_weights_state"], path)
    if tuner.train.optimizer is not None:
        tuner.train.optimizer.load_state_dict(state["optimizer"])
        tuner.train.scheduler.load_state_dict(state["scheduler"])
    tuner.sampler.generator.set_state(state["sampler"])
    tuner.train.runner.load_state_dict(state.get("optim_step", {}))
    restore_rng_state(state["rng"])
    log.info("resuming %s after step %d", path, state["step"])
    return int(state["step"]), list(state["rows"])
