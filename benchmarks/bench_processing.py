"""Processing benchmark (README "Benchmarks"): frames/s of one worker and bytes per frame on disk.

Measured in-process (one worker = one core): read + parse of each scenario record, then frame extraction
(`dipp_til.data.frames.scenario_frames`), then compressed serialisation. Real WOMD entries are skipped
when `../shared/data/womd` is absent; synthetic entries when the synth generator is not available.
"""

from __future__ import annotations

import io
import logging
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from dipp_til.config import DataConfig
from dipp_til.data.tfrecord import read_records
from dipp_til.data.womd import parse_scenario
from dipp_til.types import FRAME_SHAPES

LOG = logging.getLogger(__name__)
WOMD_DIR = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "womd"
KEPT: list[dict[str, np.ndarray]] = []  # a few frames kept for the loader benchmark
DIPP_UNCOMPRESSED_BYTES = 4 * sum(int(np.prod(s)) for s in FRAME_SHAPES.values())  # raw float32 payload


def _npz_bytes(arrays: dict[str, np.ndarray], compressed: bool) -> int:
    buf = io.BytesIO()
    (np.savez_compressed if compressed else np.savez)(buf, **arrays)
    return buf.getbuffer().nbytes


def bench_file(path: Path, ego: str, repeats: int = 1) -> dict[str, Any]:
    """Time parse + frame extraction + compression over every record of `path` (best of `repeats`)."""
    from dipp_til.data.frames import scenario_frames

    best: dict[str, Any] | None = None
    for _ in range(repeats):
        parse_s = extract_s = save_s = 0.0
        frames, skipped, sizes, raw_sizes, first, later = 0, {}, [], [], [], []
        cpu_s = 0.0  # process CPU time of parse + extraction + compression (steadier on a loaded machine)
        for _, data in read_records(path):
            c0 = time.process_time()
            t0 = time.perf_counter()
            scenario = parse_scenario(data)
            t1 = time.perf_counter()
            parse_s += t1 - t0
            results, stamps = [], [t1]
            for fr in scenario_frames(scenario, config=DataConfig(), ego=ego):
                results.append(fr)
                stamps.append(time.perf_counter())
            extract_s += stamps[-1] - t1
            gaps = np.diff(stamps)
            first.append(float(gaps[0]) if len(gaps) else 0.0)
            later.extend(gaps[1:].tolist())
            for fr in results:
                if fr.arrays is None:
                    skipped[fr.skip_reason] = skipped.get(fr.skip_reason, 0) + 1
                    continue
                t2 = time.perf_counter()
                sizes.append(_npz_bytes(fr.arrays, compressed=True))
                if len(KEPT) < 8:
                    KEPT.append(fr.arrays)
                save_s += time.perf_counter() - t2
                frames += 1
            cpu_s += time.process_time() - c0
            kept = [fr.arrays for fr in results if fr.arrays is not None]
            raw_sizes.extend(_npz_bytes(arrays, compressed=False) for arrays in kept)
        total = parse_s + extract_s + save_s
        run = {
            "file": path.name, "ego": ego, "frames": frames, "skipped": skipped,
            "parse_s": parse_s, "extract_s": extract_s, "compress_s": save_s, "total_s": total,
            "frames_per_s_per_worker": frames / total if total > 0 and frames else None,
            "cpu_s": cpu_s, "frames_per_s_per_worker_cpu": frames / cpu_s if cpu_s > 0 and frames else None,
            # per-scenario set-up (map, route) shows in the first frame; later frames are incremental
            "first_frame_s": float(np.mean(first)) if first else None,
            "later_frame_s": float(np.mean(later)) if later else None,
            "bytes_per_frame_compressed": float(np.mean(sizes)) if sizes else None,
            "bytes_per_frame_uncompressed_npz": float(np.mean(raw_sizes)) if raw_sizes else None,
        }  # fmt: skip
        if best is None or run["total_s"] < best["total_s"]:
            best = run
    assert best is not None
    return best


def bench_loader(
    frames: list[dict[str, np.ndarray]], batch_size: int = 32, batches: int = 4
) -> dict[str, Any]:
    """Frames/s of FrameDataset + collate_frames (one process) over compressed frame files."""
    from dipp_til.data.dataset import FrameDataset, collate_frames
    from dipp_til.data.process_io import write_frame

    with tempfile.TemporaryDirectory() as tmp:
        paths = []
        for i, arrays in enumerate(frames):
            paths.append(Path(tmp) / f"frame_{i}.npz")
            write_frame(paths[-1], arrays)
        ds = FrameDataset([paths[i % len(paths)] for i in range(batch_size * batches)])
        start = time.perf_counter()
        for b in range(batches):
            collate_frames([ds[i] for i in range(b * batch_size, (b + 1) * batch_size)])
        seconds = time.perf_counter() - start
    return {"batch_size": batch_size, "frames": batch_size * batches, "seconds": seconds,
            "frames_per_s_one_process": batch_size * batches / seconds,
            "batches_per_s_one_process": batches / seconds}  # fmt: skip


def bench_cli(load_path: str, ego: str) -> dict[str, Any]:
    """End to end `process --workers 1` (includes disk writes): frames/s from its own summary."""
    import json

    from dipp_til.data import process

    with tempfile.TemporaryDirectory() as out:
        rc = process.main(["--load_path", load_path, "--save_path", out, "--workers", "1", "--ego", ego])
        rep = json.loads((Path(out) / "process_summary.json").read_text())
        disk = [p.stat().st_size for p in Path(out).glob("*.npz")]
    return {"exit_code": rc, "frames_written": rep["frames_written"], "seconds": rep["seconds"],
            "frames_per_s_one_worker": rep["frames_per_second"],
            "bytes_per_frame_on_disk": float(np.mean(disk)) if disk else None}  # fmt: skip


def _synthetic_files(folder: Path, quick: bool) -> list[Path]:
    """A few synthetic scenarios written by `python -m dipp_til.data synth` (empty if unavailable)."""
    try:
        from dipp_til.data import synth

        synth.main(
            ["--out", str(folder), "--scenarios", "1" if quick else "3", "--seed", "0", "--no-progress"]
        )
    except Exception as exc:  # generator missing or failing: report, do not fail the benchmark
        LOG.warning("synthetic scenarios unavailable: %r", exc)
        return []
    return sorted(p for p in folder.rglob("*") if p.is_file() and "tfrecord" in p.name)


def run(quick: bool = False) -> dict[str, Any]:
    """Benchmark entries per input file plus a summary; JSON-serialisable."""
    repeats = 1 if quick else 2
    entries: list[dict[str, Any]] = []
    KEPT.clear()
    real = sorted(WOMD_DIR.glob("*.tfrecord")) if WOMD_DIR.is_dir() else []
    cli: dict[str, Any] = {}
    for path in real:
        entries.append({"source": "womd", **bench_file(path, ego="auto", repeats=repeats)})
    if real:
        cli["womd"] = bench_cli(str(WOMD_DIR), ego="auto")
    with tempfile.TemporaryDirectory() as tmp:
        synthetic = _synthetic_files(Path(tmp), quick)
        for path in synthetic:
            entries.append({"source": "synthetic", **bench_file(path, ego="sdc", repeats=repeats)})
        if synthetic:
            cli["synthetic"] = bench_cli(str(Path(tmp) / "*tfrecord*"), ego="sdc")
    out: dict[str, Any] = {"entries": entries, "dipp_raw_float32_bytes_per_frame": DIPP_UNCOMPRESSED_BYTES}
    out["process_cli"] = cli
    out["loader"] = bench_loader(KEPT, batches=2 if quick else 8) if KEPT else {"skipped": "no frames"}
    for source in ("womd", "synthetic"):
        sel = [e for e in entries if e["source"] == source and e["frames"]]
        if not sel:
            out[source] = {"skipped": "no input"}
            continue
        frames, total = sum(e["frames"] for e in sel), sum(e["total_s"] for e in sel)
        cpu = sum(e["cpu_s"] for e in sel)
        comp = sum(e["bytes_per_frame_compressed"] * e["frames"] for e in sel) / frames
        raw = sum(e["bytes_per_frame_uncompressed_npz"] * e["frames"] for e in sel) / frames
        first = float(np.mean([e["first_frame_s"] for e in sel]))
        later = float(np.mean([e["later_frame_s"] for e in sel if e["later_frame_s"] is not None] or [first]))
        overhead = sum(e["parse_s"] + e["compress_s"] for e in sel) / frames  # per frame
        out[source] = {
            "frames": frames, "seconds": total, "frames_per_s_per_worker": frames / total,
            "cpu_seconds": cpu, "frames_per_s_per_worker_cpu": frames / cpu if cpu > 0 else None,
            # a 20-s WOMD training scenario has 13 frames: one set-up frame and 12 incremental ones
            "projected_frames_per_s_per_worker_13_frame_scenario": 13 / (first + 12 * later + 13 * overhead),
            "bytes_per_frame_compressed": comp, "bytes_per_frame_uncompressed_npz": raw,
            "compression_ratio": raw / comp,
        }  # fmt: skip
    return out


if __name__ == "__main__":
    import json

    logging.basicConfig(level=logging.INFO)
    print(json.dumps(run(quick=True), indent=2, default=float))
