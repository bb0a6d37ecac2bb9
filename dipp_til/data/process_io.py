"""File-system side of `process`: inputs, splits, atomic frame/JSON writes, resume markers, reports."""

from __future__ import annotations

import glob
import json
import logging
import math
import os
import socket
from collections import Counter
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from dipp_til.atomic import atomic_write_bytes
from dipp_til.data.npz import npz_bytes
from dipp_til.types import FRAME_SHAPES

logger = logging.getLogger(__name__)

_HOST = socket.gethostname().replace(".", "-") or "host"


def resolve_inputs(load_path: str) -> list[Path]:
    """Sorted input files: a folder's non-hidden files with "tfrecord" in the name, or a glob's matches."""
    root = Path(load_path)
    if root.is_dir():
        candidates = [p for p in root.iterdir() if "tfrecord" in p.name.lower()]
    else:
        candidates = [Path(p) for p in glob.glob(load_path)]
    return sorted(p for p in candidates if p.is_file() and not p.name.startswith("."))


def assign_splits(files: list[Path], test_fraction: float) -> list[tuple[Path, str]]:
    """(file, split) per sorted file: "" when test_fraction is 0, else the last ceil(F·n) are "test"."""
    files = sorted(files)
    if test_fraction <= 0:
        return [(f, "") for f in files]
    n_test = math.ceil(test_fraction * len(files))
    return [(f, "test" if i >= len(files) - n_test else "train") for i, f in enumerate(files)]


def _atomic_write_bytes(target: Path, payload: bytes) -> None:
    """Exclusive temp file `.{name}.{host}.{pid}.{random}.tmp` (never through a planted link) + rename."""
    atomic_write_bytes(target, payload, prefix=f".{target.name}.{_HOST}.{os.getpid()}.")


def _temp_owner(name: str) -> tuple[str, str] | None:
    """(host, pid) of a temp file name `.{target}.{host}.{pid}[.{random}].tmp`, or None."""
    for parts in (name.rsplit(".", 4), name.rsplit(".", 3)):
        if parts[-1] == "tmp" and len(parts) >= 4 and parts[2].isdigit():
            return parts[1], parts[2]
    return None


def write_frame(target: Path, arrays: dict[str, np.ndarray]) -> None:
    """Write one frame `.npz` (compressed, DIPP key order: `npz.npz_bytes`) atomically; checks shapes."""
    for key, shape in FRAME_SHAPES.items():
        arr = arrays[key]
        if arr.shape != shape or arr.dtype != np.float32:
            raise ValueError(f"frame {target.name}: {key} is {arr.dtype}{arr.shape}, expected float32{shape}")
    _atomic_write_bytes(target, npz_bytes({k: arrays[k] for k in FRAME_SHAPES}))


def write_json(target: Path, data: Any) -> None:
    """Write JSON atomically (parent folders created)."""
    target.parent.mkdir(parents=True, exist_ok=True)
    _atomic_write_bytes(target, (json.dumps(data, indent=2, sort_keys=True) + "\n").encode())


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale_temps(folder: Path) -> int:
    """Delete temp files left by dead writers of this host (other hosts' and live ones are kept)."""
    removed = 0
    if not folder.is_dir():
        return 0
    for tmp in folder.glob(".*.tmp"):
        owner = _temp_owner(tmp.name)
        if owner and owner[0] == _HOST and not tmp.is_symlink() and not _pid_alive(int(owner[1])):
            tmp.unlink(missing_ok=True)
            removed += 1
    if removed:
        logger.info("removed %d partial temp files in %s", removed, folder)
    return removed


def _task_key(task) -> dict[str, Any]:
    """What a finished file's frames depend on: settings, split and the input file's identity."""
    try:
        st = os.stat(task.path)
        identity = [st.st_size, st.st_mtime_ns]
    except OSError:
        identity = None
    return {"ego": task.ego, "config": task.config.to_dict(), "split": task.split, "input": task.path,
            "input_stat": identity}  # fmt: skip


def write_done_marker(marker: str, task, summary: dict[str, Any]) -> None:
    """Record that `task`'s file was fully processed (with the settings that produced it)."""
    write_json(Path(marker), {"task": _task_key(task), "summary": summary})


def read_done_marker(marker: str, task) -> dict[str, Any] | None:
    """The stored summary dict of a fully processed file, or None (not finished / other settings)."""
    path = Path(marker)
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if data.get("task") != _task_key(task):
        return None  # produced with other settings: process again
    return data.get("summary")


def aggregate(summaries: list, args: dict[str, Any], seconds: float) -> dict[str, Any]:
    """The run report: totals, skipped frames by reason, every corrupt record, per-file details."""
    skipped: Counter = Counter()
    for s in summaries:
        skipped.update(s.frames_skipped)
    written = sum(s.frames_written for s in summaries)
    return {
        "args": {k: v for k, v in args.items()},
        "files": len(summaries),
        "files_resumed": sum(s.resumed for s in summaries),
        "records": sum(s.records for s in summaries),
        "scenarios": sum(s.scenarios for s in summaries),
        "frames_written": written,
        "frames_existing": sum(s.frames_existing for s in summaries),
        "frames_skipped": dict(sorted(skipped.items())),
        "frames_skipped_total": sum(skipped.values()),
        "corrupt_records": sum(len(s.corrupt) for s in summaries),
        "corrupt": [{"path": s.path, **c} for s in summaries for c in s.corrupt],
        "scenarios_rejected": sum(len(s.rejected) for s in summaries),
        "rejected": [{"path": s.path, **r} for s in summaries for r in s.rejected],
        "frames_failed": sum(s.frames_failed for s in summaries),
        "errors": [f"{s.path}: {e}" for s in summaries for e in s.errors],
        "seconds": round(seconds, 3),
        "frames_per_second": round(written / seconds, 3) if seconds > 0 else None,
        "per_file": [asdict(s) for s in summaries],
    }


def log_report(report: dict[str, Any], path: Path) -> None:
    logger.info(
        "processed %d files (%d resumed), %d scenarios: %d frames written, %d already present, "
        "%d skipped %s, %d failed to write, %d corrupt records, %d scenarios rejected, %d errors; %.1f s; "
        "summary in %s",
        report["files"], report["files_resumed"], report["scenarios"], report["frames_written"],
        report["frames_existing"], report["frames_skipped_total"], report["frames_skipped"],
        report["frames_failed"], report["corrupt_records"], report["scenarios_rejected"],
        len(report["errors"]), report["seconds"], path,
    )  # fmt: skip
    for c in report["corrupt"]:
        logger.warning("corrupt record: %s at byte %d: %s", c["path"], c["offset"], c["reason"])
    for r in report["rejected"]:
        logger.warning("rejected scenario: %s at byte %d: %s", r["path"], r["offset"], r["detail"])


SETTINGS = ".process_settings.json"  # in save_path: the settings of the last run


def settings_mismatch(folder: Path, settings: dict[str, Any]) -> str | None:
    """What differs between `settings` and those stored in `folder/SETTINGS` (None: same or none)."""
    path = folder / SETTINGS
    try:
        stored = json.loads(path.read_text())
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as exc:
        return f"unreadable {path} ({type(exc).__name__})"
    if not isinstance(stored, dict):
        return f"unreadable {path} (not an object)"
    old, new = _flatten(stored), _flatten(settings)
    diffs = [f"{k}: {old.get(k)!r} -> {new.get(k)!r}" for k in sorted(old | new) if old.get(k) != new.get(k)]
    return "; ".join(diffs) or None


def _flatten(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out
