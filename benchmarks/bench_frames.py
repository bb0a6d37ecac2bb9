"""Frame-extraction benchmark ("Processing"): per-scenario set-up, per-frame time, frames/s.

One worker, in-process. Cases: the two real WOMD scenarios (`../shared/data/womd`, skipped when absent;
file 1 with ego="auto", file 2 with ego="sdc") and a synthetic 20-s scenario: the synth generator's first
scenario (`python -m dipp_til.data synth --scenarios 1 --seed 0`) when available, and the hand-built grid
`tests/unit/data/frames/frame_scenes.grid_scenario` (5 × 5 roads, 436 map features, 73 tracks, 201 steps),
which always runs (quick: only file 1 and the grid).

Timing: set-up = `extract._context` (tracks, ego, map, whole-log route); frame = `extract._frame` per
current step. Each is the minimum over `repeats` runs (the machine is shared), and frames/s per worker
= frames / (set-up + Σ frame), from wall-clock time and from process CPU time (`*_cpu`, steadier on a
loaded machine). Parsing the protobuf record is reported separately (`parse_s`).
`--frames-package DIR` times another copy of the package (the saved "before" code) in the same way.

`--save DIR` writes every frame of every case (one `.npz` per frame plus `skips.json`) as a reference;
`--compare DIR` checks the current frames against such a reference: same frame ids and skip reasons,
same keys, shapes and dtypes, and np.allclose(rtol=1e-5, atol=1e-5).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import logging
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from dipp_til.config import DataConfig
from dipp_til.data.tfrecord import read_records
from dipp_til.data.womd import parse_scenario

LOG = logging.getLogger(__name__)
ROOT = Path(__file__).resolve().parents[1]
WOMD_DIR = ROOT / ".." / "shared" / "data" / "womd"
REAL_CASES = (("motion_data_one_scenario.tfrecord", "auto"), ("womd_scenario_input.tfrecord", "sdc"))
ATOL = RTOL = 1e-5


def _first_record(path: Path) -> tuple[Any, float]:
    """(parsed Scenario, parse seconds) of a file's first record."""
    _, data = next(iter(read_records(path)))
    start = time.perf_counter()
    scenario = parse_scenario(data)
    return scenario, time.perf_counter() - start


def _synth_case(folder: Path) -> list[tuple[str, Any, float]]:
    """[(case name, scenario, parse s)] of the synth generator's scenario 0 (seed 0); [] if unavailable."""
    try:
        from dipp_til.data import synth

        synth.main(["--out", str(folder), "--scenarios", "1", "--seed", "0"])
        path = sorted(p for p in folder.rglob("*") if p.is_file() and "tfrecord" in p.name)[0]
        return [("synth_seed0", *_first_record(path))]
    except Exception as exc:  # generator missing or failing: the hand-built grid still runs
        LOG.warning("synth generator unavailable: %r", exc)
        return []


def _grid_case() -> tuple[str, Any, float]:
    sys.path.insert(0, str(ROOT / "tests" / "unit" / "data" / "frames"))
    from frame_scenes import grid_scenario

    return "grid_seed0", grid_scenario(num_steps=201, seed=0), 0.0


def cases(quick: bool, folder: Path, reference: Path | None) -> list[tuple[str, Any, str, float]]:
    """(case name, scenario, ego mode, parse s) for every available input.

    A case whose reference folder holds `scenario.pb` (written by --save) reuses that exact input, so a
    comparison stays valid while the synthetic generator changes.
    """
    out = []
    for name, ego in REAL_CASES[:1] if quick else REAL_CASES:
        if (WOMD_DIR / name).exists():
            scenario, parse_s = _first_record(WOMD_DIR / name)
            out.append((f"{Path(name).stem}_{ego}", scenario, ego, parse_s))
    synthetic = [_grid_case()] if quick else [*_synth_case(folder), _grid_case()]
    out += [(name, scenario, "sdc", parse_s) for name, scenario, parse_s in synthetic]
    for k, (name, _, ego, _) in enumerate(out):
        saved = reference / name / "scenario.pb" if reference else None
        if saved is not None and saved.exists():
            start = time.perf_counter()
            out[k] = (name, parse_scenario(saved.read_bytes()), ego, time.perf_counter() - start)
    return out


def use_frames_package(folder: str) -> None:
    """Make `dipp_til.data.frames` load from another copy of the package (e.g. the saved "before" code),
    so that before and after run alternately on the same loaded machine. Call before any frames import."""
    init = Path(folder) / "__init__.py"
    spec = importlib.util.spec_from_file_location(
        "dipp_til.data.frames", init, submodule_search_locations=[folder]
    )
    if spec is None or spec.loader is None:
        raise ImportError(f"no package at {folder}")
    module = importlib.util.module_from_spec(spec)
    sys.modules["dipp_til.data.frames"] = module
    spec.loader.exec_module(module)


def time_case(scenario, ego: str, cfg: DataConfig, repeats: int) -> tuple[dict[str, Any], dict]:
    """Timings (min over repeats; wall and process CPU) and outputs {frame_id: arrays or skip reason}."""
    from dipp_til.data.frames import extract

    setup, setup_cpu, frame_times, frame_cpu, outputs = [], [], [], [], {}
    for _ in range(repeats):
        start, cpu = time.perf_counter(), time.process_time()
        ctx = extract._context(scenario, cfg, ego)
        setup.append(time.perf_counter() - start)
        setup_cpu.append(time.process_time() - cpu)
        if isinstance(ctx, str):
            raise RuntimeError(f"scenario {scenario.scenario_id}: {ctx}")
        times, cpus = [], []
        for t in extract.frame_steps(ctx.tracks.num_steps, cfg):
            start, cpu = time.perf_counter(), time.process_time()
            out = extract._frame(ctx, t, cfg)
            times.append(time.perf_counter() - start)
            cpus.append(time.process_time() - cpu)
            outputs[f"{scenario.scenario_id}_{t}"] = out
        frame_times.append(times)
        frame_cpu.append(cpus)
    per_frame = np.min(np.array(frame_times), axis=0)
    per_frame_cpu = np.min(np.array(frame_cpu), axis=0)
    ok = sum(not isinstance(v, str) for v in outputs.values())
    total = min(setup) + float(per_frame.sum())
    total_cpu = min(setup_cpu) + float(per_frame_cpu.sum())
    return {
        "steps": len(per_frame), "frames": ok, "setup_s": min(setup),
        "frame_s_mean": float(per_frame.mean()), "frame_s_max": float(per_frame.max()),
        "total_s": total, "frames_per_s_per_worker": ok / total if ok else None,
        "setup_cpu_s": min(setup_cpu), "frame_cpu_s_mean": float(per_frame_cpu.mean()),
        "frames_per_s_per_worker_cpu": ok / total_cpu if ok and total_cpu > 0 else None,
    }, outputs  # fmt: skip


def save_outputs(outputs: dict, folder: Path) -> None:
    """One `<frame_id>.npz` (uncompressed) per frame and `skips.json` {frame_id: reason}."""
    folder.mkdir(parents=True, exist_ok=True)
    skips = {fid: out for fid, out in outputs.items() if isinstance(out, str)}
    for fid, out in outputs.items():
        if not isinstance(out, str):
            np.savez(folder / f"{fid}.npz", **out)
    (folder / "skips.json").write_text(json.dumps(skips, indent=1, sort_keys=True))


def compare_outputs(outputs: dict, folder: Path) -> dict[str, Any]:
    """Differences of `outputs` against a saved reference folder; "identical" is the overall verdict."""
    ref_skips = json.loads((folder / "skips.json").read_text())
    ref_ids = {p.stem for p in folder.glob("*.npz")} | set(ref_skips)
    problems, max_abs = [], 0.0
    if ref_ids != set(outputs):
        problems.append(f"frame ids differ: {sorted(ref_ids ^ set(outputs))}")
    for fid in sorted(ref_ids & set(outputs)):
        out = outputs[fid]
        if fid in ref_skips or isinstance(out, str):
            if ref_skips.get(fid) != (out if isinstance(out, str) else None):
                now = out if isinstance(out, str) else "frame"
                problems.append(f"{fid}: skip {ref_skips.get(fid)!r} → {now}")
            continue
        with np.load(folder / f"{fid}.npz") as ref:
            if sorted(ref.files) != sorted(out):
                problems.append(f"{fid}: keys {sorted(ref.files)} → {sorted(out)}")
                continue
            for key in ref.files:
                a, b = ref[key], out[key]
                if a.shape != b.shape or a.dtype != b.dtype:
                    problems.append(f"{fid}/{key}: {a.dtype}{a.shape} → {b.dtype}{b.shape}")
                    continue
                max_abs = max(max_abs, float(np.max(np.abs(a.astype(np.float64) - b), initial=0.0)))
                if not np.allclose(a, b, rtol=RTOL, atol=ATOL):
                    problems.append(f"{fid}/{key}: not allclose (max |Δ| {np.max(np.abs(a - b)):.3g})")
    return {"identical": not problems, "frames_compared": len(ref_ids & set(outputs)),
            "max_abs_diff": max_abs, "problems": problems[:20]}  # fmt: skip


def run(
    quick: bool = False,
    save_dir: str | None = None,
    compare_dir: str | None = None,
    repeats: int | None = None,
) -> dict[str, Any]:
    """Per-case timings (+ reference save / comparison); JSON-serialisable."""
    repeats = repeats or (1 if quick else 3)
    cfg = DataConfig()
    result: dict[str, Any] = {"repeats": repeats, "load_average_before": list(os.getloadavg()), "cases": {}}
    with tempfile.TemporaryDirectory() as tmp:
        inputs = cases(quick, Path(tmp), Path(compare_dir) if compare_dir else None)
    for name, scenario, ego, parse_s in inputs:
        timing, outputs = time_case(scenario, ego, cfg, repeats)
        entry: dict[str, Any] = {"ego": ego, "parse_s": parse_s, **timing}
        if save_dir:
            save_outputs(outputs, Path(save_dir) / name)
            (Path(save_dir) / name / "scenario.pb").write_bytes(scenario.SerializeToString())
        if compare_dir:
            ref = Path(compare_dir) / name
            entry["compare"] = compare_outputs(outputs, ref) if ref.is_dir() else {"skipped": f"no {ref}"}
        result["cases"][name] = entry
        LOG.info(
            "%s: %s",
            name,
            {k: round(v, 4) if isinstance(v, float) else v for k, v in entry.items() if k != "compare"},
        )
    result["load_average_after"] = list(os.getloadavg())
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--repeats", type=int, default=None)
    parser.add_argument("--save", default=None, help="write every frame here as the reference")
    parser.add_argument("--compare", default=None, help="compare every frame with this reference folder")
    parser.add_argument("--json", default=None, help="also write the result JSON here")
    parser.add_argument("--frames-package", default=None, help="time this copy of dipp_til/data/frames")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    if args.frames_package:
        use_frames_package(args.frames_package)
    result = run(args.quick, args.save, args.compare, args.repeats)
    text = json.dumps(result, indent=2, default=float)
    if args.json:
        Path(args.json).write_text(text)
    print(text)
    ok = all(c.get("compare", {}).get("identical", True) for c in result["cases"].values())
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
