"""`python -m dipp_til.data process`: WOMD scenario TFRecords → DIPP frame `.npz` files (README: processing).

One worker process per input file; records are streamed; each frame is written compressed and atomically
(hidden temp file + `os.replace`). Damaged records are logged, counted and skipped; every other record
and file is still processed. A file fully processed leaves a marker in `save_path/.process_done/`, so
`--resume` skips finished files and, inside unfinished ones, frames already on disk.
"""

from __future__ import annotations

import argparse
import hashlib
import logging
import os
import time
from collections import Counter
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

from google.protobuf.message import DecodeError
from tqdm import tqdm

from dipp_til.config import DataConfig
from dipp_til.data import guards
from dipp_til.data import process_io as pio
from dipp_til.data.tfrecord import CorruptRecordError, scan_records
from dipp_til.data.womd import parse_scenario
from dipp_til.workers import die_with_parent

logger = logging.getLogger(__name__)

DONE_DIR = ".process_done"


@dataclass(frozen=True)
class FileTask:
    """One input file and where its frames go. `split` is "" (no split), "train" or "test"."""

    path: str
    out_dir: str
    done_marker: str
    split: str = ""
    ego: str = "sdc"
    resume: bool = False
    config: DataConfig = field(default_factory=DataConfig)


@dataclass
class FileSummary:
    """Counts for one input file. `records` counts good and damaged records; `corrupt` holds one
    {"offset", "reason"} per damaged record; `rejected` one {"offset", "reason", "detail"} per scenario
    refused before extraction (unsafe id, absurd size); `frames_failed` frames that could not be written
    (disk full, permissions); `errors` unexpected failures (the file is then redone on resume).
    """

    path: str
    split: str = ""
    records: int = 0
    scenarios: int = 0
    frames_written: int = 0
    frames_existing: int = 0
    frames_skipped: dict[str, int] = field(default_factory=dict)
    corrupt: list[dict] = field(default_factory=list)
    rejected: list[dict] = field(default_factory=list)
    frames_failed: int = 0
    errors: list[str] = field(default_factory=list)
    resumed: bool = False
    seconds: float = 0.0

    @classmethod
    def resumed_from(cls, stored: dict) -> FileSummary:
        """A finished file's stored summary, with its frames counted as already present."""
        s = cls(**{k: v for k, v in stored.items() if k in {f.name for f in fields(cls)}})
        s.frames_existing += s.frames_written
        s.frames_written, s.resumed, s.seconds = 0, True, 0.0
        return s


def _frames_fn():
    """The frame extractor (`dipp_til.data.frames.scenario_frames`), imported in the worker."""
    from dipp_til.data.frames import scenario_frames

    return scenario_frames


def _write(target: Path, arrays, summary: FileSummary) -> None:
    """Write one frame; a failed write (disk full, permissions) is counted and named, never raised."""
    try:
        pio.write_frame(target, arrays)
        summary.frames_written += 1
    except OSError as exc:
        summary.frames_failed += 1
        if summary.frames_failed <= 10:
            logger.error("cannot write frame %s: %s", target, exc)
            summary.errors.append(f"cannot write frame {target.name}: {exc}")


def _process_scenario(scenario, record: bytes, task: FileTask, frames_fn, summary: FileSummary) -> None:
    """The frames of one scenario parsed from `record` (bytes the extractor decodes its parts from)."""
    out, skipped = Path(task.out_dir), Counter(summary.frames_skipped)
    try:
        for frame in frames_fn(scenario, config=task.config, ego=task.ego, record=record):
            if frame.arrays is None:
                skipped[str(frame.skip_reason)] += 1
                continue
            target = out / f"{frame.frame_id}.npz"
            if target.parent != out or not guards.safe_scenario_id(target.stem):  # never outside out_dir
                skipped[guards.BAD_ID] += 1
                continue
            if task.resume and target.exists():
                summary.frames_existing += 1
                continue
            _write(target, frame.arrays, summary)
    except Exception as exc:  # a bug in one scenario must not lose the others; counted and reported
        logger.exception("%s: scenario %s failed", task.path, scenario.scenario_id)
        summary.errors.append(f"scenario {scenario.scenario_id}: {type(exc).__name__}: {exc}")
    summary.frames_skipped = dict(skipped)


def process_file(task: FileTask) -> FileSummary:
    """Turn every scenario record of one TFRecord file into frames; never raises for bad data."""
    start = time.perf_counter()
    if task.resume:
        done = pio.read_done_marker(task.done_marker, task)
        if done is not None:
            return FileSummary.resumed_from(done)
    summary, frames_fn = FileSummary(task.path, task.split), _frames_fn()
    Path(task.out_dir).mkdir(parents=True, exist_ok=True)
    try:
        for offset, item in scan_records(task.path):
            summary.records += 1
            if isinstance(item, CorruptRecordError):
                logger.warning("%s", item)
                summary.corrupt.append({"offset": item.offset, "reason": item.reason})
                continue
            try:
                scenario = parse_scenario(item)
            except DecodeError as exc:  # valid CRCs, bytes are not a Scenario
                err = CorruptRecordError(task.path, offset, f"not a Scenario protobuf: {exc}")
                logger.warning("%s", err)
                summary.corrupt.append({"offset": offset, "reason": err.reason})
                continue
            summary.scenarios += 1
            rejection = guards.scenario_rejection(scenario)
            if rejection is not None:
                logger.warning("%s: record at byte %d skipped: %s", task.path, offset, rejection[1])
                summary.rejected.append({"offset": offset, "reason": rejection[0], "detail": rejection[1]})
                continue
            _process_scenario(scenario, item, task, frames_fn, summary)
    except OSError as exc:
        logger.error("cannot read %s: %s", task.path, exc)
        summary.errors.append(f"unreadable file: {exc}")
    summary.seconds = time.perf_counter() - start
    if not summary.errors:
        pio.write_done_marker(task.done_marker, task, asdict(summary))
    return summary


# --- command line --------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m dipp_til.data process", description=__doc__.splitlines()[0])
    p.add_argument("--load_path", required=True, help="folder of scenario TFRecords, or a glob pattern")
    p.add_argument("--save_path", required=True, help="output folder for {scenario_id}_{t}.npz frames")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="worker processes (one per file)")
    p.add_argument("--resume", action=argparse.BooleanOptionalAction, default=False)
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=True, help="the files bar")
    p.add_argument("--strict", action=argparse.BooleanOptionalAction, default=False,
                   help="exit non-zero if any record was corrupt or any scenario failed")  # fmt: skip
    p.add_argument("--ego", choices=("sdc", "auto"), default="sdc",
                   help="auto: use a moving vehicle when the SDC does not move")  # fmt: skip
    p.add_argument("--shard", type=int, default=0, help="this job's index in [0, num_shards)")
    p.add_argument("--num_shards", type=int, default=1, help="files shard, shard+n, ... of the sorted list")
    split_help = "last ceil(F*n) sorted files go to save_path/test, others to save_path/train"
    p.add_argument("--test_fraction", type=float, default=0.0, help=split_help)
    return p


def _validate(parser: argparse.ArgumentParser, args: argparse.Namespace) -> list[Path]:
    if args.workers < 1:
        parser.error(f"--workers must be >= 1, got {args.workers}")
    if args.num_shards < 1 or not 0 <= args.shard < args.num_shards:
        parser.error(
            f"need 0 <= --shard < --num_shards, got shard {args.shard}, num_shards {args.num_shards}"
        )
    if not 0.0 <= args.test_fraction <= 1.0:
        parser.error(f"--test_fraction must be in [0, 1], got {args.test_fraction}")
    if Path(args.save_path).exists() and not Path(args.save_path).is_dir():
        parser.error(f"--save_path exists and is not a folder: {args.save_path}")
    files = pio.resolve_inputs(args.load_path)
    if not files:
        parser.error(f"--load_path matches no files: {args.load_path}")
    if args.resume:
        differs = pio.settings_mismatch(Path(args.save_path), run_settings(args))
        if differs:
            parser.error(f"--resume: {args.save_path} was made with other settings ({differs}); "
                         "rerun without --resume or use another --save_path")  # fmt: skip
    return files


def run_settings(args: argparse.Namespace) -> dict:
    """Every setting that changes which frames are written, or their content (the resume key)."""
    return {"ego": args.ego, "test_fraction": args.test_fraction, "config": DataConfig().to_dict()}


def make_tasks(files: list[Path], args: argparse.Namespace) -> list[FileTask]:
    """Split by file on the full sorted list (so every shard agrees), then keep this shard's files."""
    save = Path(args.save_path)
    splits = pio.assign_splits(files, args.test_fraction)
    tasks = []
    for path, split in splits[args.shard :: args.num_shards]:
        key = hashlib.sha1(str(path.resolve()).encode()).hexdigest()[:10]
        tasks.append(FileTask(path=str(path), out_dir=str(save / split if split else save),
                              done_marker=str(save / DONE_DIR / f"{path.name}.{key}.json"), split=split,
                              ego=args.ego, resume=args.resume))  # fmt: skip
    return tasks


def _run_pool(tasks: list[FileTask], workers: int, done) -> None:
    """One process per file at a time. A worker that dies (e.g. killed for memory) fails only its file."""
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    broken: list[FileTask] = []
    with ProcessPoolExecutor(max_workers=min(workers, len(tasks)), initializer=die_with_parent) as pool:
        futures = {pool.submit(process_file, task): task for task in tasks}
        for fut in as_completed(futures):
            try:
                done(fut.result())
            except BrokenProcessPool:
                broken.append(futures[fut])
    for task in broken:  # a dead worker breaks the whole pool: retry each file alone to find the culprit
        with ProcessPoolExecutor(max_workers=1, initializer=die_with_parent) as solo:
            try:
                done(solo.submit(process_file, task).result())
            except BrokenProcessPool as exc:
                logger.error("worker died while processing %s: %s", task.path, exc)
                done(FileSummary(task.path, task.split, errors=[f"worker process died: {exc}"]))


def run_tasks(tasks: list[FileTask], workers: int, progress: bool = True) -> list[FileSummary]:
    """Process files with `workers` processes (in-process when one worker or one file), sorted by path."""
    results: list[FileSummary] = []
    bar = tqdm(total=len(tasks), unit="file", desc="process", disable=not progress)
    written = 0

    def done(s: FileSummary) -> None:
        nonlocal written
        results.append(s)
        written += s.frames_written
        bar.update(1)
        bar.set_postfix(frames=written, corrupt=sum(len(r.corrupt) for r in results))

    if workers == 1 or len(tasks) <= 1:
        for task in tasks:
            done(process_file(task))
    else:
        _run_pool(tasks, workers, done)
    bar.close()
    return sorted(results, key=lambda s: (s.path, s.split))


def main(argv: list[str] | None = None) -> int:
    """CLI entry; returns the exit code: 2 bad options, 1 when frames failed to write or nothing was
    written, or with --strict when any record was corrupt, any scenario was rejected or failed."""
    parser = build_parser()
    args = parser.parse_args(argv)
    files = _validate(parser, args)
    tasks = make_tasks(files, args)
    save = Path(args.save_path)
    save.mkdir(parents=True, exist_ok=True)
    for out_dir in sorted({t.out_dir for t in tasks} | {str(save), str(save / DONE_DIR)}):
        pio.remove_stale_temps(Path(out_dir))
    pio.write_json(save / pio.SETTINGS, run_settings(args))
    start = time.perf_counter()
    summaries = run_tasks(tasks, args.workers, args.progress)
    report = pio.aggregate(summaries, vars(args), time.perf_counter() - start)
    name = "process_summary.json" if args.num_shards == 1 else (
        f"process_summary.shard{args.shard:05d}-of-{args.num_shards:05d}.json")  # fmt: skip
    pio.write_json(save / name, report)
    pio.log_report(report, save / name)
    if not tasks:
        logger.warning("shard %d of %d has no files; nothing to do", args.shard, args.num_shards)
        return 0
    if report["frames_failed"]:
        logger.error("%d frames could not be written (errors in %s)", report["frames_failed"], save / name)
        return 1
    if report["frames_written"] + report["frames_existing"] == 0:
        logger.error("no frame was written")
        return 1
    if args.strict and (report["corrupt_records"] or report["errors"] or report["scenarios_rejected"]):
        return 1
    return 0
