"""Loading benchmark ("Loading"): DataLoader frames/s vs. what a pretraining step consumes.

In one run: (1) frames are made with the frame extractor from synthetic scenarios
(`python -m dipp_til.data synth`, falling back to the hand-built grid scene) and the real WOMD files
when present, and written with `process_io.write_frame` (np.savez_compressed, the pipeline's format)
and, for comparison, with np.savez (uncompressed, upstream DIPP's format); (2) the
`torch.utils.data.DataLoader` over `FrameDataset` + `collate_frames` with `TrainConfig().num_workers`
workers (2) and batch 32 is timed on both folders (steady state: after the first batch, which pays the
worker start-up; that start-up is reported too); (3) one pretraining step of `DIPPPredictor` at the
default config, B = 32, without the planner (the fastest step, i.e. the highest demand), forward + MFMA
loss + backward + Adam, median after a warm-up. Ratio = loader frames/s ÷ (32 / step s); goal ≥ 4.
Also: bytes per frame on disk and the per-frame cost split (np.load + decompress + checks; collate).
"""

from __future__ import annotations

import logging
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from dipp_til.config import DataConfig, ModelConfig, TrainConfig
from dipp_til.types import FRAME_SHAPES

LOG = logging.getLogger(__name__)
ROOT = Path(__file__).resolve().parents[1]
WOMD_DIR = ROOT / ".." / "shared" / "data" / "womd"
RAW_FLOAT32_BYTES = 4 * sum(int(np.prod(s)) for s in FRAME_SHAPES.values())  # DIPP uncompressed ≈ 0.53 MB
BATCH = 32


def _scenarios(folder: Path, count: int) -> list[Any]:
    """Synthetic scenarios (synth generator, else the hand-built grid) plus the real WOMD ones."""
    from dipp_til.data.womd import read_scenarios

    out: list[Any] = []
    try:
        from dipp_til.data import synth

        synth.main(["--out", str(folder), "--scenarios", str(count), "--seed", "0"])
        for path in sorted(p for p in folder.rglob("*") if p.is_file() and "tfrecord" in p.name):
            out.extend(read_scenarios(path))
    except Exception as exc:  # generator missing or failing: use the hand-built scene
        LOG.warning("synth generator unavailable (%r); using the grid scene", exc)
        sys.path.insert(0, str(ROOT / "tests" / "unit" / "data" / "frames"))
        from frame_scenes import grid_scenario

        out.extend(grid_scenario(num_steps=201, seed=s) for s in range(count))
    for path in sorted(WOMD_DIR.glob("*.tfrecord")) if WOMD_DIR.is_dir() else []:
        out.extend(read_scenarios(path))
    return out


def make_frames(folder: Path, count: int) -> list[dict[str, np.ndarray]]:
    """Frames (arrays) of `count` synthetic scenarios and the real ones."""
    from dipp_til.data.frames import scenario_frames

    frames = []
    for scenario in _scenarios(folder, count):
        frames.extend(r.arrays for r in scenario_frames(scenario, DataConfig(), ego="auto") if r.arrays)
    return frames


def write_folders(frames: list[dict[str, np.ndarray]], root: Path) -> dict[str, Path]:
    """The same frames as compressed (pipeline) and uncompressed (np.savez) files."""
    from dipp_til.data.process_io import write_frame

    folders = {"compressed": root / "compressed", "uncompressed": root / "uncompressed"}
    for folder in folders.values():
        folder.mkdir(parents=True)
    for i, arrays in enumerate(frames):
        write_frame(folders["compressed"] / f"frame_{i:05d}.npz", arrays)
        np.savez(folders["uncompressed"] / f"frame_{i:05d}.npz", **{k: arrays[k] for k in FRAME_SHAPES})
    return folders


def _mean_size(folder: Path) -> float:
    return float(np.mean([p.stat().st_size for p in folder.glob("*.npz")]))


def per_frame_costs(folder: Path, count: int) -> dict[str, float]:
    """One process: ms per frame for FrameDataset.__getitem__ and for collate (per frame of a batch)."""
    from dipp_til.data.dataset import FrameDataset, collate_frames

    ds = FrameDataset(folder)
    count = min(count, len(ds))
    start = time.perf_counter()
    items = [ds[i] for i in range(count)]
    load = (time.perf_counter() - start) / count
    start = time.perf_counter()
    collate_frames(items[:BATCH])
    collate = (time.perf_counter() - start) / min(BATCH, count)
    return {"load_ms_per_frame": 1e3 * load, "collate_ms_per_frame": 1e3 * collate}


def loader_throughput(folder: Path, workers: int, batches: int) -> dict[str, float]:
    """DataLoader frames/s over a dataset of `batches` batches (the folder's files repeated)."""
    from torch.utils.data import DataLoader

    from dipp_til.data.dataset import FrameDataset, collate_frames

    files = FrameDataset(folder).files
    ds = FrameDataset([files[i % len(files)] for i in range(BATCH * batches)])
    loader = DataLoader(ds, batch_size=BATCH, shuffle=False, num_workers=workers, collate_fn=collate_frames)
    start = time.perf_counter()
    stamps = []
    for _ in loader:
        stamps.append(time.perf_counter())
    steady = (len(stamps) - 1) * BATCH / (stamps[-1] - stamps[0]) if len(stamps) > 1 else float("nan")
    return {
        "workers": workers,
        "batches": len(stamps),
        "first_batch_s": stamps[0] - start,
        "frames_per_s": steady,
        "frames_per_s_incl_startup": len(stamps) * BATCH / (stamps[-1] - start),
    }


def pretrain_step(folder: Path, repeats: int) -> dict[str, Any]:
    """Median seconds of one default-config DIPP pretraining step at B = 32 (no planner) on real frames."""
    from dipp_til.data.dataset import FrameDataset, collate_frames
    from dipp_til.learning.pretrain import forward_losses
    from dipp_til.model import DIPPPredictor
    from dipp_til.planning import make_plan_head

    ds = FrameDataset(folder)
    batch = collate_frames([ds[i % len(ds)] for i in range(BATCH)])
    torch.manual_seed(0)
    model = DIPPPredictor(ModelConfig()).train()
    optimizer = torch.optim.Adam(model.parameters(), lr=2e-4)
    head = make_plan_head("nn")

    def step() -> float:
        start = time.perf_counter()
        optimizer.zero_grad(set_to_none=True)
        loss, _ = forward_losses(model, head, batch, train=True)
        loss.backward()
        optimizer.step()
        return time.perf_counter() - start

    step()  # warm-up
    times = [step() for _ in range(repeats)]
    median = statistics.median(times)
    return {"batch": BATCH, "threads": torch.get_num_threads(), "step_s": median, "step_s_all": times,
            "frames_per_s_consumed": BATCH / median}  # fmt: skip


def run(quick: bool = False) -> dict[str, Any]:
    """Loader throughput (compressed and uncompressed), step demand, their ratio, bytes per frame."""
    workers = TrainConfig().num_workers
    result: dict[str, Any] = {"load_average_before": list(os.getloadavg())}
    with tempfile.TemporaryDirectory() as tmp:
        frames = make_frames(Path(tmp) / "scenarios", 1 if quick else 4)
        folders = write_folders(frames, Path(tmp))
        result["frames_on_disk"] = len(frames)
        result["bytes_per_frame"] = {
            "raw_float32": RAW_FLOAT32_BYTES,
            "compressed_npz": _mean_size(folders["compressed"]),
            "uncompressed_npz": _mean_size(folders["uncompressed"]),
        }
        batches = 4 if quick else 12
        for name, folder in folders.items():
            result[name] = {
                **per_frame_costs(folder, 2 * BATCH),
                **loader_throughput(folder, workers, batches),
            }
        result["pretrain_step"] = pretrain_step(folders["compressed"], 1 if quick else 3)
    demand = result["pretrain_step"]["frames_per_s_consumed"]
    for name in folders:
        result[name]["ratio_to_step_demand"] = result[name]["frames_per_s"] / demand
        # the goal holds for any step at least this long (e.g. a faster machine or a GPU step)
        result[name]["min_step_s_for_goal"] = 4 * BATCH / result[name]["frames_per_s"]
    result["goal"] = "compressed ratio_to_step_demand >= 4"
    result["load_average_after"] = list(os.getloadavg())
    return result


if __name__ == "__main__":
    import argparse
    import json

    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    print(json.dumps(run(quick=args.quick), indent=2, default=float))
