"""Processing benchmark (README "Benchmarks"): frames/s of one worker, before and after, from one run.

A worker is one process on one core doing what `python -m dipp_til.data process` does per file: read the
TFRecord (framing + CRCs), parse each `Scenario`, extract its frames (`frames.scenario_frames`: tracks,
map, route once per scenario, then each frame; given the record bytes where the version takes them),
write each frame (`process_io.write_frame`: compressed `.npz`, atomic). Inputs: the real WOMD samples
(`../shared/data/womd`, `--ego auto`; skipped when absent) and synthetic scenarios
(`python -m dipp_til.data synth`, seed 0, `--ego sdc`).

"before" is the code at `BEFORE_REV` (the commit before the processing speed-ups), checked out by
`git worktree add --detach` into a temporary folder for this run and removed afterwards; "after" is this
tree. Each measurement runs in a fresh subprocess whose PYTHONPATH puts that code first (the worker
reports which `dipp_til` it imported) and processes every input once untimed (warm-up: imports and
first-call costs, which a worker on a 500-scenario shard pays once) and then `passes` times timed
(`PASSES`; the real samples are only 6 frames, a few tens of ms, per pass); before and after alternate
`repeats` times (`REPEATS`) on the same machine and, per version and input, the repeat with the least CPU
time is kept; the table also gives the range of the before / after ratios of the repeats, each pair run
back to back (how far the machine's speed moved). Workers run with the glibc malloc settings of the
entry points (`dipp_til.allocator`, exported as environment variables before the workers start, so both
versions get them; `keep_freed_memory` in the result), as `process` workers do. Times are process
CPU seconds (steadier than wall-clock time on a shared machine; wall seconds and the load average are
reported too); peak memory is the worker's peak RSS
(`ru_maxrss`, including the interpreter and imports) and its growth over the RSS before the first file.
The frames written by both versions are compared array by array (bytes of every array of every frame).

`python -m benchmarks.bench_processing [--quick] [--before-rev REV | --before-root DIR]` prints the table.
"""

from __future__ import annotations

import argparse
import inspect
import json
import logging
import os
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from dipp_til.allocator import keep_freed_memory

LOG = logging.getLogger(__name__)
ROOT = Path(__file__).resolve().parents[1]
WOMD_DIR = ROOT / ".." / "shared" / "data" / "womd"
BEFORE_REV = "5aa94e2"  # main before the processing speed-ups
STAGES = ("read", "parse", "extract", "write")
PASSES = 8  # timed passes over the inputs per measurement (the real samples are 6 frames per pass)
REPEATS = 5  # interleaved before / after measurements (the machine's speed moves ±10 % within minutes)


# --- worker (runs in a subprocess with the version's code first on PYTHONPATH) ---------------------


def _process_file(path: str, ego: str, out: Path) -> dict[str, Any]:
    """One file as one `process` worker handles it; per-stage CPU / wall seconds."""
    from dipp_til.config import DataConfig
    from dipp_til.data import process_io
    from dipp_til.data.frames import scenario_frames
    from dipp_til.data.tfrecord import read_records
    from dipp_til.data.womd import parse_scenario

    cfg = DataConfig()
    # as `process` does: the extractor gets the record bytes too, where its version takes them
    takes_record = "record" in inspect.signature(scenario_frames).parameters
    cpu, wall = dict.fromkeys(STAGES, 0.0), dict.fromkeys(STAGES, 0.0)
    frames = scenarios = 0
    c, w = time.process_time(), time.perf_counter()

    def tick(stage: str) -> None:
        nonlocal c, w
        c1, w1 = time.process_time(), time.perf_counter()
        cpu[stage] += c1 - c
        wall[stage] += w1 - w
        c, w = c1, w1

    records = iter(read_records(path))
    while True:
        item = next(records, None)
        tick("read")
        if item is None:
            break
        scenario = parse_scenario(item[1])
        scenarios += 1
        tick("parse")
        extra = {"record": item[1]} if takes_record else {}
        for fr in scenario_frames(scenario, config=cfg, ego=ego, **extra):
            tick("extract")
            if fr.arrays is not None:
                process_io.write_frame(out / f"{fr.frame_id}.npz", fr.arrays)
                frames += 1
            tick("write")
    return {"file": Path(path).name, "ego": ego, "scenarios": scenarios, "frames": frames,
            "cpu_s": cpu, "wall_s": wall}  # fmt: skip


def _add_passes(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """The `_process_file` results of one file's passes as one: counts and stage seconds summed."""
    out = {**runs[0], "passes": len(runs)}
    for key in ("scenarios", "frames"):
        out[key] = sum(r[key] for r in runs)
    for key in ("cpu_s", "wall_s"):
        out[key] = {s: sum(r[key][s] for r in runs) for s in STAGES}
    return out


def _worker(inputs: list[tuple[str, str]], out_dir: str | None, passes: int) -> dict[str, Any]:
    """Every (file, ego) once untimed (warm-up: imports, first-call costs, as in a worker past its first
    scenario of a 500-scenario shard), then `passes` times timed (each pass rewrites the same frame
    files); peak RSS over all."""
    import resource

    import dipp_til

    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    with tempfile.TemporaryDirectory() as tmp:
        warm = Path(tmp) / "warm-up"
        warm.mkdir()
        for path, ego in inputs:
            _process_file(path, ego, warm)
        runs: list[list[dict[str, Any]]] = [[] for _ in inputs]
        for _ in range(passes):
            for k, (path, ego) in enumerate(inputs):
                runs[k].append(_process_file(path, ego, Path(out_dir or tmp)))
        files = [_add_passes(r) for r in runs]
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {"dipp_til": str(Path(dipp_til.__file__).parent), "files": files,
            "peak_rss_mb": peak / 1024.0, "rss_growth_mb": (peak - rss0) / 1024.0}  # fmt: skip


def _run_worker(
    code_root: Path, inputs: list[tuple[str, str]], out_dir: Path | None, passes: int
) -> dict[str, Any]:
    """One measurement in a fresh process importing `dipp_til` from code_root."""
    env = {**os.environ, "PYTHONPATH": str(code_root), "OMP_NUM_THREADS": "1"}
    spec = {"inputs": inputs, "out_dir": None if out_dir is None else str(out_dir), "passes": passes}
    with tempfile.TemporaryDirectory() as tmp:
        result = Path(tmp) / "result.json"
        cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", json.dumps(spec), str(result)]
        subprocess.run(cmd, env=env, cwd=str(code_root), check=True)
        report = json.loads(result.read_text())
    if Path(report["dipp_til"]).resolve() != (code_root / "dipp_til").resolve():
        raise RuntimeError(f"worker imported {report['dipp_til']}, not {code_root / 'dipp_til'}")
    return report


# --- before checkout, inputs, comparison ---------------------------------------------------------


@contextmanager
def before_checkout(rev: str):
    """A temporary `git worktree` of `rev` (None when git or the revision is unavailable)."""
    tmp = Path(tempfile.mkdtemp(prefix="bench-processing-before-"))
    target = tmp / "code"
    try:
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", "-q", str(target), rev],
                       check=True, capture_output=True)  # fmt: skip
    except (OSError, subprocess.CalledProcessError) as exc:
        LOG.warning("no 'before' code (git worktree of %s): %s", rev, getattr(exc, "stderr", exc))
        yield None
        return
    try:
        yield target
    finally:
        subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(target)], check=False)
        subprocess.run(["git", "-C", str(ROOT), "worktree", "prune"], check=False)


def _synthetic_file(folder: Path, scenarios: int) -> Path | None:
    try:
        from dipp_til.data import synth

        synth.main(["--out", str(folder), "--scenarios", str(scenarios), "--seed", "0", "--no-progress"])
    except Exception as exc:  # generator missing or failing: report, do not fail the benchmark
        LOG.warning("synthetic scenarios unavailable: %r", exc)
        return None
    found = sorted(p for p in folder.rglob("*") if p.is_file() and "tfrecord" in p.name)
    return found[0] if found else None


def compare_frames(before: Path, after: Path) -> dict[str, Any]:
    """Same frame files and, in each, the same keys and bytes of every array."""
    names_b = sorted(p.name for p in before.glob("*.npz"))
    names_a = sorted(p.name for p in after.glob("*.npz"))
    problems = [] if names_b == names_a else [f"frame files differ: {sorted(set(names_b) ^ set(names_a))}"]
    arrays = 0
    for name in sorted(set(names_b) & set(names_a)):
        with np.load(before / name) as b, np.load(after / name) as a:
            if b.files != a.files:
                problems.append(f"{name}: keys {b.files} → {a.files}")
                continue
            for key in b.files:
                x, y = b[key], a[key]
                arrays += 1
                if x.dtype != y.dtype or x.shape != y.shape or x.tobytes() != y.tobytes():
                    problems.append(f"{name}/{key} differs")
    return {"identical": not problems and bool(names_b), "frames": len(names_b), "arrays_compared": arrays,
            "problems": problems[:20]}  # fmt: skip


# --- summary and table ----------------------------------------------------------------------------


def _summary(report: dict[str, Any], source: str) -> dict[str, Any]:
    sel = [f for f in report["files"] if f["source"] == source]
    frames = sum(f["frames"] for f in sel)
    cpu = {s: sum(f["cpu_s"][s] for f in sel) for s in STAGES}
    wall = {s: sum(f["wall_s"][s] for f in sel) for s in STAGES}
    total, total_wall = sum(cpu.values()), sum(wall.values())
    return {
        "frames": frames, "scenarios": sum(f["scenarios"] for f in sel), "cpu_s": total, "wall_s": total_wall,
        "frames_per_s_per_worker_cpu": frames / total if total > 0 else None,
        "frames_per_s_per_worker_wall": frames / total_wall if total_wall > 0 else None,
        "ms_per_frame_cpu": {s: 1000 * v / frames for s, v in cpu.items()} if frames else {},
    }  # fmt: skip


def paired_speedups(before: list[dict[str, Any]], after: list[dict[str, Any]], source: str) -> list[float]:
    """before / after CPU time of one source per repeat: each pair ran back to back, so the spread of these
    shows how far the machine's speed moved during the run (the table's ratio is of the least times)."""
    return [_summary(b, source)["cpu_s"] / _summary(a, source)["cpu_s"] for b, a in zip(before, after)]


def format_table(result: dict[str, Any]) -> str:
    """The before/after table (frames/s per worker from CPU time, per-stage ms per frame, memory)."""
    rows = ["| input | version | frames | frames/s per worker (CPU) | wall | "
            + " | ".join(f"{s} ms" for s in STAGES) + " | peak RSS MB |",
            "|---" * (6 + len(STAGES)) + "|"]  # fmt: skip
    for source, entry in result["sources"].items():
        for version in ("before", "after"):
            s = entry.get(version)
            if not s:
                continue
            ms = " | ".join(f"{s['ms_per_frame_cpu'].get(k, float('nan')):.2f}" for k in STAGES)
            rss = result["memory"][version]["peak_rss_mb"]
            rows.append(f"| {source} | {version} | {s['frames']} | {s['frames_per_s_per_worker_cpu']:.1f} | "
                        f"{s['frames_per_s_per_worker_wall']:.1f} | {ms} | {rss:.0f} |")  # fmt: skip
        if "speedup_cpu" in entry:
            paired = sorted(entry.get("paired_speedups_cpu", []))
            spread = f" (per repeat {paired[0]:.2f}–{paired[-1]:.2f}×)" if paired else ""
            rows.append(f"| {source} | after / before | | {entry['speedup_cpu']:.2f}×{spread} | | | | | | |")
    same = result.get("outputs", {})
    rows.append(f"\noutputs identical: {same.get('identical')} ({same.get('arrays_compared', 0)} arrays of "
                f"{same.get('frames', 0)} frames); load average {result['load_average_before']} → "
                f"{result['load_average_after']}")  # fmt: skip
    return "\n".join(rows)


def _load() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def run(quick: bool = False, before_rev: str = BEFORE_REV, before_root: str | None = None) -> dict[str, Any]:
    """Before/after per source (womd, synthetic) from one run; JSON-serialisable, with "table"."""
    repeats = 2 if quick else REPEATS
    passes = 2 if quick else PASSES
    # `python -m dipp_til.data process` runs with the entry points' glibc malloc settings; they are
    # exported as environment variables, which both versions' workers read at start-up.
    allocator = keep_freed_memory()
    result: dict[str, Any] = {"repeats": repeats, "passes": passes, "keep_freed_memory": allocator,
                              "load_average_before": _load()}  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp, before_checkout(before_rev) as checkout:
        tmp = Path(tmp)
        inputs = [(str(p), "auto", "womd") for p in sorted(WOMD_DIR.glob("*.tfrecord"))]
        synthetic = _synthetic_file(tmp / "synth", 1 if quick else 3)
        inputs += [(str(synthetic), "sdc", "synthetic")] if synthetic else []
        versions = {"after": ROOT}
        before = Path(before_root) if before_root else checkout
        if before is not None:
            versions = {"before": before, "after": ROOT}
        reps: dict[str, list[dict[str, Any]]] = {v: [] for v in versions}
        for r in range(repeats):  # interleaved: before, after, before, after, …
            for version, code in versions.items():
                out = tmp / version if r == 0 else None
                if out is not None:
                    out.mkdir()
                rep = _run_worker(code, [(p, ego) for p, ego, _ in inputs], out, passes)
                for f, (_, _, source) in zip(rep["files"], inputs):
                    f["source"] = source
                reps[version].append(rep)
        best = {v: min(rs, key=lambda rep: sum(sum(f["cpu_s"].values()) for f in rep["files"]))
                for v, rs in reps.items()}  # fmt: skip
        result["sources"] = {}
        for source in dict.fromkeys(s for _, _, s in inputs):
            # per source, the repeat in which that source took the least CPU time
            entry = {v: min((_summary(rep, source) for rep in rs), key=lambda e: e["cpu_s"])
                     for v, rs in reps.items()}  # fmt: skip
            if "before" in entry and entry["before"]["cpu_s"] > 0:
                entry["speedup_cpu"] = entry["before"]["cpu_s"] / entry["after"]["cpu_s"]
                entry["paired_speedups_cpu"] = paired_speedups(reps["before"], reps["after"], source)
            result["sources"][source] = entry
        result["memory"] = {v: {k: r[k] for k in ("peak_rss_mb", "rss_growth_mb")} for v, r in best.items()}
        sizes = {v: [p.stat().st_size for p in (tmp / v).glob("*.npz")] for v in versions}
        result["bytes_per_frame"] = {v: float(np.mean(x)) if x else None for v, x in sizes.items()}
        if "before" in versions:
            result["outputs"] = compare_frames(tmp / "before", tmp / "after")
        result["before"] = {"rev": before_rev if not before_root else None, "root": str(before)}
    result["load_average_after"] = _load()
    result["table"] = format_table(result)
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--before-rev", default=BEFORE_REV, help="git revision of the 'before' code")
    parser.add_argument("--before-root", default=None, help="a ready checkout of the 'before' code")
    parser.add_argument("--json", default=None, help="also write the result JSON here")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    result = run(args.quick, args.before_rev, args.before_root)
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2, default=float))
    print(result["table"])
    same = result.get("outputs", {"identical": True})
    return 0 if same["identical"] else 1


if __name__ == "__main__":
    if len(sys.argv) == 4 and sys.argv[1] == "--worker":
        spec = json.loads(sys.argv[2])
        report = _worker([tuple(x) for x in spec["inputs"]], spec["out_dir"], int(spec["passes"]))
        Path(sys.argv[3]).write_text(json.dumps(report))
    else:
        raise SystemExit(main())
