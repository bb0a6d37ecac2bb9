"""Run experiment cells resumably: fine-tune (learning.finetune) → open-loop test → recorded row.

Finished cells are appended to `{out}/cells.jsonl` (one JSON object per line: key, id, group, row,
settings, finetune options, checkpoints) and skipped on the next run. A cell's `key` hashes every
setting that changes its result (`settings.cell_settings`: the effective fine-tuning config, the evaluation
sizes, the input paths and the pretrained checkpoint's bytes), so a rerun with other settings recomputes
instead of reporting old numbers, and cells of different grids with the same settings are run once.
A torn last line (a run killed while writing) is skipped and that cell recomputed. Settings are
checked for every cell before the first one runs (`check_cells`). Averaging over users (and repeats,
pooled inside a cell's evaluation) produces one row per configuration.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from dipp_til.data.users import user_set_path
from dipp_til.evaluation.open_loop import run_open_loop
from dipp_til.evaluation.summary import average_rows, json_safe
from dipp_til.experiments.grid import Cell
from dipp_til.experiments.settings import (  # noqa: F401  (re-exported: the runner's interface)
    ExperimentSettings,
    _file_digest,
    cell_key,
    cell_settings,
    command_line,
    eval_config,
    finetune_config,
)
from dipp_til.style import STYLE_CLASSES

log = logging.getLogger(__name__)
CELLS_FILE = "cells.jsonl"


def check_cells(cells: Sequence[Cell], s: ExperimentSettings) -> None:
    """Reject bad settings before any cell runs: every cell's configs must build and the inputs exist."""
    problems = []
    ft = s.finetune
    if not Path(ft.pretrained).is_file():
        problems.append(f"pretrained checkpoint {ft.pretrained!r} not found")
    folders = {"test_set": s.evaluation.test_set, "users": ft.users}
    if any(c.trains for c in cells):
        folders["train_set"] = ft.train_set
    for name, folder in folders.items():
        if not Path(folder).is_dir():
            problems.append(f"{name} {folder!r} is not a folder")
    if Path(ft.users).is_dir():
        missing = [
            user_set_path(ft.users, c, u).name
            for c in STYLE_CLASSES
            for u in range(1, ft.num_users + 1)
            if not user_set_path(ft.users, c, u).is_file()
        ]
        if missing:
            problems.append(f"user sets missing in {ft.users}: {missing}")
    for cell in cells:
        try:
            if cell.trains:
                finetune_config(cell, s, Path(""))
            eval_config(cell, s, (), "")
        except (ValueError, TypeError) as exc:
            problems.append(f"cell {cell.id}: {exc}")
    if problems:
        raise ValueError("bad experiment settings: " + "; ".join(dict.fromkeys(problems)))


class _Clock:
    """Wall and process-CPU seconds of consecutive laps."""

    def __init__(self) -> None:
        self.wall: dict[str, float] = {}
        self.cpu: dict[str, float] = {}
        self._t, self._c = time.perf_counter(), time.process_time()

    def lap(self, name: str) -> None:
        t, c = time.perf_counter(), time.process_time()
        self.wall[name], self.cpu[name] = round(t - self._t, 2), round(c - self._c, 2)
        self._t, self._c = t, c


@dataclass(frozen=True)
class Share:
    """The fine-tuning run a cell takes its models from: `owner`'s (the group's most steps, recorded under
    `owner_key`) with snapshots at `snapshot_steps` (the other members' steps)."""

    owner: Cell
    owner_key: str
    snapshot_steps: tuple[int, ...] = ()


def cell_folder(cells_out: str | Path, key: str) -> Path:
    """A cell's folder in a study's cell folder (`ExperimentSettings.out`)."""
    return Path(cells_out) / "cells" / key.replace("/", "__")


def cell_dir(s: ExperimentSettings, key: str) -> Path:
    return cell_folder(s.out, key)


def _finetune(cell: Cell, s: ExperimentSettings, key: str, share: Share) -> tuple[list[str], str]:
    """Run (or reuse) the share's fine-tuning; (this cell's checkpoints, the finetune_til.py command of a
    separate run that gives them, into the cell's own folder)."""
    from dipp_til.learning.finetune import run_finetuning, snapshot_path

    cfg = finetune_config(share.owner, s, cell_dir(s, share.owner_key) / "finetune")
    cfg = cfg.replace(snapshot_steps=share.snapshot_steps)
    if s.expert_cache and Path(s.expert_cache).is_file():
        Path(cfg.out).mkdir(parents=True, exist_ok=True)
        shutil.copy(s.expert_cache, Path(cfg.out) / Path(s.expert_cache).name)
    finals = run_finetuning(cfg, progress=s.progress)
    own = finetune_config(cell, s, cell_dir(s, key) / "finetune")
    if own.steps == cfg.steps:
        return [str(p) for p in finals], command_line(own)
    return [str(snapshot_path(p.parent, p.stem, own.steps)) for p in finals], command_line(own)


def run_cell(cell: Cell, s: ExperimentSettings, key: str | None = None, share: Share | None = None) -> dict:
    """Fine-tune (when the cell trains; from `share`'s run when given) and evaluate; returns the record."""
    key = key or cell_key(cell, s)
    share = share or Share(cell, key)
    command = ""
    clock = _Clock()
    if cell.trains:
        checkpoints, command = _finetune(cell, s, key, share)
    else:
        checkpoints = [s.finetune.pretrained]
    clock.lap("finetune")
    report = run_open_loop(
        eval_config(cell, s, tuple(checkpoints), str(cell_dir(s, key) / "eval")), progress=s.progress
    )
    clock.lap("evaluate")
    row = dict(report["row"], user=cell.user, x=cell.x)
    return {
        "seconds": clock.wall,
        "cpu_seconds": clock.cpu,
        "models": len(checkpoints),
        "frames_evaluated": {d: report["summary"][d]["frames"] for d in ("in", "out")},
        "load_average": round(os.getloadavg()[0], 1),
        "key": key,
        "id": cell.id,
        "group": cell.group,
        "row": row,
        "settings": cell_settings(cell, s),
        "options": cell.options,
        "command": command,
        "checkpoints": checkpoints,
        "finetune_run": share.owner_key if cell.trains else "",  # the cell whose run trained the models
        "frames": str(cell_dir(s, key) / "eval" / "frames.csv"),
    }


def load_done(out: str | Path) -> dict[str, dict]:
    """Finished cell records by key (later lines win); unreadable lines (a torn last line) are skipped,
    so their cells are recomputed."""
    path = Path(out) / CELLS_FILE
    if not path.is_file():
        return {}
    done = {}
    for n, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
            done[record["key"]] = record
        except (json.JSONDecodeError, KeyError, TypeError):
            log.warning("%s line %d is not a complete cell record: skipped (that cell is rerun)", path, n)
    return done


def append_record(path: Path, record: dict) -> None:
    """Append one JSON line, first ending a torn last line so the new record stays on a line of its own."""
    torn = path.is_file() and path.stat().st_size > 0 and not path.read_bytes().endswith(b"\n")
    with path.open("a") as fh:
        fh.write(("\n" if torn else "") + json.dumps(json_safe(record)) + "\n")
        fh.flush()


def _log_changed(cells: Sequence[Cell], keys: dict[str, str], done: dict[str, dict], s) -> None:
    """Say which settings differ when a cell was recorded before with other settings."""
    by_id: dict[str, dict] = {}
    for r in done.values():
        by_id.setdefault(r.get("id", ""), r)
    for cell in cells:
        old = by_id.get(cell.id)
        if old is None or keys[cell.id] in done or "settings" not in old:
            continue
        new = json_safe(cell_settings(cell, s))
        diff = _diff(old["settings"], new)
        log.info("cell %s was recorded with other settings (%s): recomputing", cell.id, "; ".join(diff))


def _diff(old: dict, new: dict, prefix: str = "") -> list[str]:
    out = []
    for k in sorted(set(old) | set(new)):
        a, b = old.get(k), new.get(k)
        if isinstance(a, dict) and isinstance(b, dict):
            out += _diff(a, b, f"{prefix}{k}.")
        elif a != b:
            out.append(f"{prefix}{k}: {a!r} → {b!r}")
    return out


def run_cells(cells: Sequence[Cell], s: ExperimentSettings) -> dict[str, dict]:
    """Run every unfinished cell (the parent records each as it finishes); returns all records by cell
    id. Cells with the same settings (same key) are run once; cells that differ only in steps share one
    fine-tuning run (`schedule`); `s.jobs` > 1 runs the jobs in that many worker processes."""
    from dipp_til.experiments.schedule import plan_jobs, run_jobs

    check_cells(cells, s)
    out = Path(s.out)
    out.mkdir(parents=True, exist_ok=True)
    done = load_done(out)
    keys = {c.id: cell_key(c, s) for c in cells}
    _log_changed(cells, keys, done, s)
    jobs = plan_jobs(cells, s, keys, done)
    todo = sum(len(j.cells) for j in jobs)
    runs = sum(j.share is not None for j in jobs)
    log.info("%d cells, %d to run in %d jobs (%d fine-tuning runs; others done or shared)",
             len(cells), todo, len(jobs), runs)  # fmt: skip
    with tqdm(total=todo, desc="cells", disable=not s.progress) as bar:
        for record in run_jobs(jobs, s):
            append_record(out / CELLS_FILE, record)
            done[record["key"]] = record
            bar.update()
    return {c.id: done[keys[c.id]] for c in cells}


def averaged_rows(cells: Sequence[Cell], records: dict[str, dict]) -> list[dict]:
    """One row per configuration (cell group), averaged over its users, in grid order (labels and x
    from the cells: a record may be shared by cells of several grids)."""
    groups: dict[str, list[dict]] = {}
    for c in cells:
        row = {k: (float("nan") if v is None else v) for k, v in records[c.id]["row"].items() if k != "user"}
        row.update(structure=c.structure, label=c.label, x=c.x)
        groups.setdefault(c.group, []).append(row)
    return [average_rows(rows) for rows in groups.values()]
