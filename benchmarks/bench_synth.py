"""Synthetic data: generation time (simulation + protobuf) per scenario, file size, and processing time
through the real frame pipeline (`dipp_til.data.frames.scenario_frames`) when it is available."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

from dipp_til.data.synth import write_dataset
from dipp_til.data.womd import read_scenarios


def run(quick: bool = False) -> dict:
    n = 4 if quick else 20
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        paths = write_dataset(tmp, n, seed=0, workers=1, per_file=10, progress=False)
        gen_s = time.perf_counter() - start
        size = sum(Path(p).stat().st_size for p in paths)
        result = {
            "scenarios": n,
            "generate_s_per_scenario": gen_s / n,
            "bytes_per_scenario": size / n,
            "estimated_200_scenarios_2_workers_s": 200 * gen_s / n / 2,
        }
        try:
            from dipp_til.data.frames import scenario_frames
        except ImportError:
            return result
        frames = skipped = 0
        start = time.perf_counter()
        for k, scenario in enumerate(s for p in paths for s in read_scenarios(p)):
            if k >= (2 if quick else 6):
                break
            for fr in scenario_frames(scenario):
                frames += 1
                skipped += fr.arrays is None
        proc_s = time.perf_counter() - start
        result.update(
            {
                "processed_frames": frames,
                "skipped_frames": skipped,
                "process_s_per_frame": proc_s / max(frames, 1),
            }
        )
        return result
