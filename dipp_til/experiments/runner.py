"""Run experiment cells resumably: fine-tune (learning.finetune) → open-loop test → recorded row.

Finished cells are appended to `{out}/cells.jsonl` (one JSON object per line: key, id, group, row,
settings, finetune options, checkpoints) and skipped on the next run. A cell's `key` hashes every
setting that changes its result (`cell_settings`: the effective fine-tuning config, the evaluation
sizes, the input paths and the pretrained checkpoint's bytes), so a rerun with other settings recomputes
instead of reporting old numbers, and cells of different grids with the same settings are run once.
A torn last line (a run killed while writing) is skipped and that cell recomputed. Settings are
checked for every cell before the first one runs (`check_cells`). Averaging over users (and repeats,
pooled inside a cell's evaluation) produces one row per configuration.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shlex
import shutil
import time
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

from tqdm import tqdm

from dipp_til.config import ConfigBase, FinetuneConfig
from dipp_til.data.users import user_set_path
from dipp_til.evaluation.open_loop import OpenLoopConfig, run_open_loop
from dipp_til.evaluation.summary import average_rows, json_safe
from dipp_til.experiments.grid import Cell
from dipp_til.style import STYLE_CLASSES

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
    planner_iterations: int = 50  # test-mode GN iterations (the paper's 50)
    device: str = "cpu"
    seed: int = 25
    progress: bool = True
    expert_cache: str = ""  # an expert_classes.json of train_set, copied into each run (saves a pass)
    jobs: int = 1  # worker processes for the cells (1 = in this process); no effect on results

    def __post_init__(self) -> None:
        if min(self.num_users, self.repeats, self.batch_size, self.eval_batch_size, self.jobs) < 1:
            raise ValueError("num_users, repeats, batch_size, eval_batch_size and jobs must be >= 1")
        if min(self.steps, self.max_frames) < 0 or self.planner_iterations < 1:
            raise ValueError("steps and max_frames must be >= 0, planner_iterations >= 1")
        if not (self.lr > 0 and self.cf_lr > 0):
            raise ValueError(f"lr and cf_lr must be > 0, got {self.lr}, {self.cf_lr}")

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


def cell_settings(cell: Cell, s: ExperimentSettings) -> dict:
    """Every setting that changes the cell's result: inputs, evaluation sizes and, for a training cell,
    its effective fine-tuning config (run folder and progress bar left out)."""
    out = {
        "pretrained": s.pretrained,
        "pretrained_sha1": _file_digest(s.pretrained),
        "test_set": s.test_set,
        "users": s.users,
        "num_users": s.num_users,
        "max_frames": s.max_frames,
        "planner_iterations": s.planner_iterations,
        "eval_batch_size": s.eval_batch_size,  # the planner's stopping test may be batch-wide
        "device": s.device,
        "user": cell.user,
        "structure": cell.options["structure"],
    }
    if cell.trains:
        cfg = finetune_config(cell, s, Path("")).to_dict()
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


def check_cells(cells: Sequence[Cell], s: ExperimentSettings) -> None:
    """Reject bad settings before any cell runs: every cell's configs must build and the inputs exist."""
    problems = []
    if not Path(s.pretrained).is_file():
        problems.append(f"pretrained checkpoint {s.pretrained!r} not found")
    for name in ("test_set", "users") + (("train_set",) if any(c.trains for c in cells) else ()):
        if not Path(getattr(s, name)).is_dir():
            problems.append(f"{name} {getattr(s, name)!r} is not a folder")
    if Path(s.users).is_dir():
        missing = [
            user_set_path(s.users, c, u).name
            for c in STYLE_CLASSES
            for u in range(1, s.num_users + 1)
            if not user_set_path(s.users, c, u).is_file()
        ]
        if missing:
            problems.append(f"user sets missing in {s.users}: {missing}")
    for cell in cells:
        try:
            if cell.trains:
                finetune_config(cell, s, Path(""))
            OpenLoopConfig(structure=cell.options["structure"], batch_size=s.eval_batch_size)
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


def cell_dir(s: ExperimentSettings, key: str) -> Path:
    return Path(s.out) / "cells" / key.replace("/", "__")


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
    eval_kwargs = {"structure": cell.options["structure"]}
    command = ""
    clock = _Clock()
    if cell.trains:
        checkpoints, command = _finetune(cell, s, key, share)
    else:
        checkpoints = [s.pretrained]
        eval_kwargs["cost_weights"] = cell.options.get("cost_weights", "equal")
    clock.lap("finetune")
    report = run_open_loop(
        OpenLoopConfig(
            checkpoints=tuple(checkpoints),
            test_set=s.test_set,
            users=s.users,
            out=str(cell_dir(s, key) / "eval"),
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


def _append_record(path: Path, record: dict) -> None:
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
            _append_record(out / CELLS_FILE, record)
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
