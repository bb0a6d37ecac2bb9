"""Run experiment cells resumably: fine-tune (learning.finetune) → open-loop test → recorded row.

Finished cells are appended to `{out}/cells.jsonl` (one JSON object per line: id, group, row,
finetune options, checkpoints) and skipped on the next run; averaging over users (and repeats,
pooled inside a cell's evaluation) produces one row per configuration.
"""

from __future__ import annotations

import json
import logging
import shlex
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from dipp_til.config import ConfigBase, FinetuneConfig
from dipp_til.evaluation.open_loop import OpenLoopConfig, run_open_loop
from dipp_til.evaluation.summary import average_rows, json_safe
from dipp_til.experiments.grid import Cell

log = logging.getLogger(__name__)
CELLS_FILE = "cells.jsonl"


@dataclass(frozen=True)
class ExperimentSettings(ConfigBase):
    """Inputs and sizes shared by all cells (paper defaults; `quick()` shrinks them)."""

    pretrained: str = ""
    train_set: str = ""
    test_set: str = ""
    users: str = ""
    out: str = "runs/experiments"
    num_users: int = 3
    repeats: int = 3
    steps: int = 100  # fine-tuning steps of table / ablation cells
    batch_size: int = 64  # fine-tuning N per class step
    lr: float = 1e-5  # fine-tuning network learning rate (paper)
    cf_lr: float = 1e-3  # fine-tuning cost-weight learning rate (paper)
    max_frames: int = 0  # test frames per evaluation (0 = all)
    eval_batch_size: int = 32
    planner_iterations: int = 0  # test-mode GN iterations (0 = 50)
    device: str = "cpu"
    seed: int = 25
    progress: bool = True

    def quick(self) -> ExperimentSettings:
        """Small sizes for tests and the demo: 2 steps, 1 repeat, 16 test frames, N = 8, 5 GN iterations."""
        return self.replace(repeats=1, steps=2, batch_size=8, max_frames=16, planner_iterations=5)


def finetune_config(cell: Cell, s: ExperimentSettings, out: Path) -> FinetuneConfig:
    """The FinetuneConfig of a training cell (= one finetune_til.py invocation)."""
    return FinetuneConfig(
        pretrained=s.pretrained,
        train_set=s.train_set,
        users=s.users,
        user=str(cell.user),
        repeats=s.repeats,
        batch_size=s.batch_size,
        lr=s.lr,
        cf_lr=s.cf_lr,
        device=s.device,
        seed=s.seed,
        num_users=s.num_users,
        out=str(out),
        **{"steps": s.steps, **cell.options},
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


def run_cell(cell: Cell, s: ExperimentSettings) -> dict:
    """Fine-tune (when the cell trains) and evaluate; returns the cell record."""
    cell_dir = Path(s.out) / "cells" / cell.id.replace("/", "__")
    eval_kwargs = {"structure": cell.options["structure"]}
    command = ""
    if cell.trains:
        from dipp_til.learning.finetune import run_finetuning

        cfg = finetune_config(cell, s, cell_dir / "finetune")
        command = command_line(cfg)
        checkpoints = [str(p) for p in run_finetuning(cfg, progress=s.progress)]
    else:
        checkpoints = [s.pretrained]
        eval_kwargs["cost_weights"] = cell.options.get("cost_weights", "equal")
    report = run_open_loop(
        OpenLoopConfig(
            checkpoints=tuple(checkpoints),
            test_set=s.test_set,
            users=s.users,
            out=str(cell_dir / "eval"),
            batch_size=s.eval_batch_size,
            device=s.device,
            max_frames=s.max_frames,
            planner_iterations=s.planner_iterations,
            eval_users=tuple(range(1, s.num_users + 1)),
            label=cell.label,
            structure_label=cell.structure,
            **eval_kwargs,
        )
    )
    row = dict(report["row"], user=cell.user, x=cell.x)
    return {
        "id": cell.id,
        "group": cell.group,
        "row": row,
        "options": cell.options,
        "command": command,
        "checkpoints": checkpoints,
    }


def load_done(out: str | Path) -> dict[str, dict]:
    """Finished cell records by id (later lines win)."""
    path = Path(out) / CELLS_FILE
    if not path.is_file():
        return {}
    records = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    return {r["id"]: r for r in records}


def run_cells(cells: Sequence[Cell], s: ExperimentSettings) -> dict[str, dict]:
    """Run every unfinished cell (recording each as it finishes); returns all records by id."""
    out = Path(s.out)
    out.mkdir(parents=True, exist_ok=True)
    done = load_done(out)
    todo = [c for c in cells if c.id not in done]
    log.info("%d cells, %d already done, %d to run", len(cells), len(cells) - len(todo), len(todo))
    for cell in tqdm(todo, desc="cells", disable=not s.progress):
        record = run_cell(cell, s)
        with (out / CELLS_FILE).open("a") as fh:
            fh.write(json.dumps(json_safe(record)) + "\n")
        done[cell.id] = record
    return {c.id: done[c.id] for c in cells}


def averaged_rows(cells: Sequence[Cell], records: dict[str, dict]) -> list[dict]:
    """One row per configuration (cell group), averaged over its users, in grid order."""
    groups: dict[str, list[dict]] = {}
    for c in cells:
        row = {k: (float("nan") if v is None else v) for k, v in records[c.id]["row"].items() if k != "user"}
        groups.setdefault(c.group, []).append(row)
    return [average_rows(rows) for rows in groups.values()]
