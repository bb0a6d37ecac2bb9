"""Carry a study's finished work to another copy of the study: export, import.

A study's cells take hours (README "Reproducing the paper's findings"); when a run has to stop before its
cells are done on one machine, the finished work can be exported and imported into the study folder on
another machine (or a later session), which then runs only the rest. What is carried is what the later
stages read: each finished cell's record (`cells.jsonl`) and, of its evaluation's `frames.csv`, the
columns the intervals are computed from (`stats.FRAME_COLUMNS`), plus the pretrained network (best
epoch's checkpoint, training log and epoch times) so that the importing run does not pretrain again;
fine-tuned checkpoints and the other evaluation files are not carried.

A bundle is a folder: `cells.jsonl` (the records, `frames` naming the bundle's file), `frames/` (one
compressed `.npz` per cell, each column as an array; a float column is stored as float32 only when that
is exact for every value, else float64, so an imported `frames.csv` holds the same numbers), `pretrain/`
and `study.json` (SHA-1 of the pretrained checkpoint, the users' expectations and the expert frames'
classes the cells were computed with).

Import happens in two places of `reproduce.run`: the pretrained network before the pretraining stage (when
the study has none yet), the cells before the cells stage, once the study's users and expert classes are
checked to be the bundle's (a mismatch is an error: the data or users differ). A cell counts as done only
where the importing study computes the same cell key; keys hash the cell's settings, which include the
pretrained network's SHA-1 and the study's paths, so the importing run must use the same `--out` path.
"""

from __future__ import annotations

import csv
import hashlib
import json
import logging
import shutil
from pathlib import Path

import numpy as np

from dipp_til.experiments.runner import CELLS_FILE, append_record, cell_folder, load_done
from dipp_til.experiments.stats import FRAME_COLUMNS, TEXT_COLUMNS, record_value

log = logging.getLogger(__name__)
BUNDLE_FRAMES = "frames"
STUDY_FILE = "study.json"
PRETRAIN_FILES = ("train_log.csv", "epoch_times.jsonl", "config.json")  # beside the best checkpoint
CHECKED = ("users/user_expectations.json", "cells/expert_classes.json")  # same users, same expert classes


class BundleMismatch(ValueError):
    """The bundle was made by another study (other data, users or pretrained network)."""


def _sha1(path: Path) -> str:
    return hashlib.sha1(path.read_bytes()).hexdigest()


def _file_name(key: str) -> str:
    return key.replace("/", "__") + ".npz"


def _column(values: list[str]) -> np.ndarray:
    """Floats as float32 when every value survives the round trip exactly, else float64 (`record_value`)."""
    as64 = np.array([record_value(v) for v in values], dtype=np.float64)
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
    folder `dest` (files of the same names there are overwritten); returns the number of cells exported."""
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


def export_study(out: str | Path, dest: str | Path) -> int:
    """Bundle the study folder `out` (`--out`): its finished cells, its pretrained network and the digests
    of what the cells depend on; returns the number of cells exported."""
    out, dest = Path(out), Path(dest)
    best = Path((out / "pretrain" / "BEST").read_text().strip())
    n = export_cells(out / "cells", dest)
    (dest / "pretrain").mkdir(exist_ok=True)
    for path in (best, *(out / "pretrain" / f for f in PRETRAIN_FILES)):
        if path.is_file():
            shutil.copy2(path, dest / "pretrain" / path.name)
    study = {"pretrained": best.name, "pretrained_sha1": _sha1(best)}
    study.update({name: _sha1(out / name) for name in CHECKED})
    (dest / STUDY_FILE).write_text(json.dumps(study, indent=2) + "\n")
    return n


def import_pretrained(src: str | Path, out: str | Path) -> Path | None:
    """Put the bundle's pretrained network into the study `out` unless it has started pretraining; returns
    the checkpoint placed (None when nothing was placed)."""
    src, out = Path(src), Path(out)
    run_dir = out / "pretrain"
    if (run_dir / "BEST").is_file() or any(run_dir.glob("model_*.pth")):
        return None
    study = json.loads((src / STUDY_FILE).read_text())
    run_dir.mkdir(parents=True, exist_ok=True)
    for path in (src / "pretrain").iterdir():
        shutil.copy2(path, run_dir / path.name)
    best = run_dir / study["pretrained"]
    if _sha1(best) != study["pretrained_sha1"]:
        raise BundleMismatch(f"{src}: the bundle's checkpoint {best.name} does not match its recorded SHA-1")
    (run_dir / "BEST").write_text(f"{best}\n")
    log.info("pretrained network taken from %s: %s", src, best)
    return best


def check_study(src: str | Path, out: str | Path) -> None:
    """BundleMismatch unless the study `out` has the users and expert classes the bundle's cells used."""
    study = json.loads((Path(src) / STUDY_FILE).read_text())
    differ = [name for name in CHECKED if _sha1(Path(out) / name) != study[name]]
    if differ:
        raise BundleMismatch(f"{src} was computed with other {' and '.join(differ)} than {out} has")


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
