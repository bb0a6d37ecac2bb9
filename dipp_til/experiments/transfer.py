"""Carry a study's finished cells to another copy of the study: export, import.

A study's cells take hours (README "Reproducing the paper's findings"); when a run has to stop before its
cells are done on one machine, the finished ones can be exported and imported into the study folder on
another machine (or a later session), which then runs only the rest. What is carried is exactly what the
report reads: each cell's record (`cells.jsonl`) and, of its evaluation's `frames.csv`, the columns the
intervals are computed from (`stats.FRAME_COLUMNS`); checkpoints and the other evaluation files are not.

A bundle is a folder: `cells.jsonl` (the records, `frames` naming the bundle's file) and `frames/` (one
compressed `.npz` per cell, each column as an array; a float column is stored as float32 only when that
is exact for every value, else float64, so an imported `frames.csv` holds the same numbers).

An imported cell counts as done only where the importing study computes the same cell key: keys hash the
cell's settings, which include the pretrained network's SHA-1 and the study's paths, so the importing run
must use the same `--out` path and must have pretrained the same network (the pipeline is deterministic
for a given machine type and thread count); a cell whose key does not match is simply run again.
"""

from __future__ import annotations

import csv
import json
import logging
from pathlib import Path

import numpy as np

from dipp_til.experiments.runner import CELLS_FILE, append_record, cell_folder, load_done
from dipp_til.experiments.stats import FRAME_COLUMNS, TEXT_COLUMNS

log = logging.getLogger(__name__)
BUNDLE_FRAMES = "frames"


def _file_name(key: str) -> str:
    return key.replace("/", "__") + ".npz"


def _column(values: list[str]) -> np.ndarray:
    """Floats as float32 when every value survives the round trip exactly, else float64 ('' → NaN)."""
    as64 = np.array([float(v) if v not in ("", "None") else np.nan for v in values], dtype=np.float64)
    as32 = as64.astype(np.float32)
    exact = np.array_equal(as32.astype(np.float64), as64, equal_nan=True)
    return as32 if exact else as64


def _write_frames_npz(frames_csv: Path, dest: Path) -> int:
    with frames_csv.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    arrays = {}
    for name in FRAME_COLUMNS:
        values = [r.get(name, "") for r in rows]
        arrays[name] = np.array(values, dtype=str) if name in TEXT_COLUMNS else _column(values)
    np.savez_compressed(dest, **arrays)
    return len(rows)


def _text(column: str, value) -> str:
    return str(value) if column in TEXT_COLUMNS else repr(float(value))


def _write_frames_csv(npz: Path, dest: Path) -> int:
    with np.load(npz) as data:
        columns = {name: data[name] for name in FRAME_COLUMNS}
    n = len(columns[FRAME_COLUMNS[0]])
    dest.parent.mkdir(parents=True, exist_ok=True)
    with dest.open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(FRAME_COLUMNS)
        for i in range(n):
            writer.writerow([_text(c, columns[c][i]) for c in FRAME_COLUMNS])
    return n


def export_cells(cells_out: str | Path, dest: str | Path) -> int:
    """Write the finished cells of the study's cell folder `cells_out` (`{--out}/cells`) to the bundle
    folder `dest` (replacing a bundle there); returns the number of cells exported."""
    dest = Path(dest)
    (dest / BUNDLE_FRAMES).mkdir(parents=True, exist_ok=True)
    records = []
    for key, record in sorted(load_done(cells_out).items()):
        frames = Path(record["frames"])
        if not frames.is_file():
            log.warning("cell %s: %s is missing; not exported", key, frames)
            continue
        name = Path(BUNDLE_FRAMES) / _file_name(key)
        rows = _write_frames_npz(frames, dest / name)
        records.append(dict(record, frames=str(name)))
        log.info("exported %s (%d frames)", key, rows)
    (dest / CELLS_FILE).write_text("".join(json.dumps(r) + "\n" for r in records))
    return len(records)


def import_cells(src: str | Path, cells_out: str | Path) -> int:
    """Add the bundle `src`'s cells that `cells_out` has not recorded; returns the number added."""
    src, cells_out = Path(src), Path(cells_out)
    done = load_done(cells_out)
    cells_out.mkdir(parents=True, exist_ok=True)
    added = 0
    for key, record in load_done(src).items():
        if key in done:
            continue
        frames = cell_folder(cells_out, key) / "eval" / "frames.csv"
        _write_frames_csv(src / record["frames"], frames)
        append_record(cells_out / CELLS_FILE, dict(record, frames=str(frames), imported_from=str(src)))
        added += 1
    log.info("imported %d cells from %s into %s (%d were there already)", added, src, cells_out, len(done))
    return added
