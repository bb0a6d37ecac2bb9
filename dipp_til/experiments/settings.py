"""Experiment settings: a fine-tuning and an open-loop template that every cell overrides, and the cells'
settings-hashed keys.

`ExperimentSettings.finetune` holds what every training cell shares (inputs: pretrained checkpoint,
training split, user folder and count; sizes: steps, N, learning rates, repeats, seed, device, …);
`ExperimentSettings.evaluation` what every evaluation shares (test split, frame cap, batch size, planner
iterations, device). A cell's FinetuneConfig is the template with the cell's options (structure, update,
method, α, P, steps, cost weights), its user and run folder replaced (`finetune_config`); its
OpenLoopConfig the evaluation template with its checkpoints, row labels and the study's user folder
(`eval_config`). A cell's `key` hashes every setting that changes its result (`cell_settings`).
"""

from __future__ import annotations

import hashlib
import json
import shlex
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

from dipp_til.config import ConfigBase, FinetuneConfig
from dipp_til.evaluation.open_loop import OpenLoopConfig
from dipp_til.evaluation.summary import json_safe
from dipp_til.experiments.grid import Cell


def _finetune_default() -> FinetuneConfig:
    return FinetuneConfig(repeats=3)  # the paper's S = 100, N = 64, lr 1e-5 / 1e-3 are FinetuneConfig's


def _evaluation_default() -> OpenLoopConfig:
    return OpenLoopConfig(planner_iterations=50)  # the paper's 50 test-mode GN iterations, explicit


@dataclass(frozen=True)
class ExperimentSettings(ConfigBase):
    """finetune / evaluation: the templates (paper defaults, 3 repeats; `quick()` shrinks them); out: the
    study folder; progress: bars; expert_cache: an expert_classes.json of finetune.train_set, copied into
    each run (saves a pass); jobs: worker processes for the cells (1 = in this process; no effect on
    results). The evaluation takes its user folder from `finetune.users` (its own `users` must be "" or
    the same) and compares models without a user with users 1 … `finetune.num_users`."""

    finetune: FinetuneConfig = field(default_factory=_finetune_default)
    evaluation: OpenLoopConfig = field(default_factory=_evaluation_default)
    out: str = "runs/experiments"
    progress: bool = True
    expert_cache: str = ""
    jobs: int = 1

    def __post_init__(self) -> None:
        if min(self.finetune.num_users, self.jobs) < 1:
            raise ValueError("finetune.num_users and jobs must be >= 1")
        if self.evaluation.planner_iterations < 1:
            raise ValueError("evaluation.planner_iterations must be >= 1 (the paper's: 50)")
        if self.evaluation.users not in ("", self.finetune.users):
            raise ValueError("evaluation.users must be empty or finetune.users (one user folder per study)")

    def tuned(
        self, finetune: dict | None = None, evaluation: dict | None = None, **study
    ) -> ExperimentSettings:
        """A copy with template fields replaced, e.g. `s.tuned({"steps": 2}, {"max_frames": 16}, jobs=2)`."""
        return self.replace(
            finetune=self.finetune.replace(**(finetune or {})),
            evaluation=self.evaluation.replace(**(evaluation or {})),
            **study,
        )

    def quick(self) -> ExperimentSettings:
        """Small sizes for tests and the demo: 2 steps, 1 repeat, 16 test frames, N = 8, 5 GN iterations."""
        return self.tuned(dict(repeats=1, steps=2, batch_size=8), dict(max_frames=16, planner_iterations=5))


def finetune_config(cell: Cell, s: ExperimentSettings, out: Path) -> FinetuneConfig:
    """The FinetuneConfig of a training cell (= one finetune_til.py invocation): the template with the
    cell's options, user and run folder."""
    return s.finetune.replace(user=str(cell.user), out=str(out), **cell.options)


def eval_config(cell: Cell, s: ExperimentSettings, checkpoints: tuple[str, ...], out: str) -> OpenLoopConfig:
    """The OpenLoopConfig of a cell's evaluation: the template with its models, row labels and users."""
    extra = {} if cell.trains else {"cost_weights": cell.options.get("cost_weights", "equal")}
    return s.evaluation.replace(
        checkpoints=tuple(checkpoints),
        users=s.finetune.users,
        out=out,
        eval_users=tuple(range(1, s.finetune.num_users + 1)),
        label=cell.label,
        structure_label=cell.structure,
        structure=cell.options["structure"],
        **extra,
    )


def command_line(cfg: FinetuneConfig) -> str:
    """The finetune_til.py command equivalent to cfg (recorded with every cell)."""
    keys = (
        "pretrained",
        "train_set",
        "users",
        "user",
        "structure",
        "update",
        "method",
        "alpha",
        "proportion",
        "steps",
        "batch_size",
        "lr",
        "cf_lr",
        "cost_weights",
        "repeats",
        "seed",
        "out",
    )
    return "python finetune_til.py " + " ".join(f"--{k} {shlex.quote(str(getattr(cfg, k)))}" for k in keys)


@lru_cache(maxsize=8)
def _file_digest(path: str) -> str:
    """sha1 of a file's bytes ("" when it does not exist)."""
    if not Path(path).is_file():
        return ""
    h = hashlib.sha1()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


# Fine-tuning settings added after finished studies' keys were fixed, with their defaults: left out of a
# key while at the default, so the cells computed before they existed are still found.
_LATER_DEFAULTS: dict[str, dict[str, Any]] = {"planner": {"compile": False}}


def _without_later_defaults(cfg: dict) -> dict:
    out = dict(cfg)
    for section, defaults in _LATER_DEFAULTS.items():
        sub = dict(out[section])
        for name, default in defaults.items():
            if sub.get(name, default) == default:
                sub.pop(name, None)
        out[section] = sub
    return out


def cell_settings(cell: Cell, s: ExperimentSettings) -> dict:
    """Every setting that changes the cell's result: inputs, evaluation sizes and, for a training cell,
    its effective fine-tuning config (run folder and progress bar left out)."""
    ft, ev = s.finetune, s.evaluation
    out = {
        "pretrained": ft.pretrained,
        "pretrained_sha1": _file_digest(ft.pretrained),
        "test_set": ev.test_set,
        "users": ft.users,
        "num_users": ft.num_users,
        "max_frames": ev.max_frames,
        "planner_iterations": ev.planner_iterations,
        "eval_batch_size": ev.batch_size,  # the planner's stopping test may be batch-wide
        "device": ev.device,
        "user": cell.user,
        "structure": cell.options["structure"],
    }
    if cell.trains:
        cfg = _without_later_defaults(finetune_config(cell, s, Path("")).to_dict())
        skip = ("out", "pretrained", "users", "snapshot_steps")  # snapshots do not change the result
        out["finetune"] = {k: v for k, v in sorted(cfg.items()) if k not in skip}
    else:
        out["cost_weights"] = cell.options.get("cost_weights", "equal")
    return out


def cell_key(cell: Cell, s: ExperimentSettings) -> str:
    """Readable, settings-hashed id of a cell's result, e.g. "nn_cf-nn_cf-til-equal/u2/1a2b3c4d5e"."""
    o = cell.options
    name = "-".join(str(o.get(k, "none")) for k in ("structure", "update", "method", "cost_weights"))
    if not cell.trains:
        name = f"{o['structure']}-none-{o.get('cost_weights', 'equal')}"
    blob = json.dumps(json_safe(cell_settings(cell, s)), sort_keys=True)
    return f"{name}/u{cell.user}/{hashlib.sha1(blob.encode()).hexdigest()[:10]}"
