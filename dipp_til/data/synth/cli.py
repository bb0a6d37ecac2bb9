"""`python -m dipp_til.data synth`: write sharded synthetic WOMD `Scenario` TFRecords.

Scenario i of a dataset depends only on (seed, i), and shard k holds scenarios [k·K, (k+1)·K), so the
files are byte-identical for a seed whatever the number of workers. A `synth_manifest.json` next to the
shards records each scenario's latent labels (template, ego profile and style, manoeuvre, situation)
for analysis; the processing pipeline never reads it.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import multiprocessing as mp
import os
from pathlib import Path

from tqdm import tqdm

from dipp_til.data.synth.convert import to_proto
from dipp_til.data.synth.scenario import generate
from dipp_til.data.womd import write_scenarios
from dipp_til.entry import setup_entry_point

LOG = logging.getLogger(__name__)
MANIFEST = "synth_manifest.json"


def shard_name(k: int, n: int) -> str:
    return f"synth.tfrecord-{k:05d}-of-{n:05d}"


def _write_shard(job: tuple[str, int, int, int, int, float]) -> list[dict]:
    """Generate scenarios [start, stop) and write them to `path`; returns their manifest entries."""
    path, seed, start, stop, _, duration = job
    protos, entries = [], []
    for i in range(start, stop):
        sc = generate(seed, i, duration)
        protos.append(to_proto(sc))
        entries.append(
            {
                "index": i,
                "scenario_id": sc.scenario_id,
                "file": Path(path).name,
                "template": sc.scene.params.template,
                "ego_profile": sc.ego_profile,
                "ego_move": sc.ego_move,
                "situation": sc.situation,
                "ego_style": dataclasses.asdict(sc.ego_style),
            }
        )
    write_scenarios(path, protos)
    return entries


def write_dataset(
    out: str | os.PathLike,
    scenarios: int,
    seed: int,
    duration: float = 20.0,
    workers: int = 1,
    per_file: int = 10,
    progress: bool = True,
) -> list[Path]:
    """Write `scenarios` scenarios in shards of `per_file`; returns the shard paths."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    n = math.ceil(scenarios / per_file)
    jobs = [
        (str(out / shard_name(k, n)), seed, k * per_file, min((k + 1) * per_file, scenarios), k, duration)
        for k in range(n)
    ]
    entries: list[dict] = []
    bar = tqdm(total=scenarios, desc="synth", unit="scenario", disable=not progress)
    if workers > 1:
        with mp.get_context("spawn").Pool(workers) as pool:
            for part in pool.imap(_write_shard, jobs):
                entries += part
                bar.update(len(part))
    else:
        for job in jobs:
            part = _write_shard(job)
            entries += part
            bar.update(len(part))
    bar.close()
    meta = {
        "seed": seed,
        "scenarios": scenarios,
        "duration": duration,
        "per_file": per_file,
        "entries": entries,
    }
    (out / MANIFEST).write_text(json.dumps(meta, indent=1, sort_keys=True))
    LOG.info("wrote %d scenarios in %d files to %s", scenarios, n, out)
    return [Path(j[0]) for j in jobs]


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m dipp_til.data synth", description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True, help="output folder for the TFRecord shards")
    p.add_argument("--scenarios", type=_positive_int, required=True, help="number of scenarios")
    p.add_argument("--seed", type=int, default=0, help="dataset seed")
    p.add_argument("--duration", type=float, default=20.0, help="seconds per scenario (10 Hz, +1 step)")
    p.add_argument("--workers", type=_positive_int, default=1, help="worker processes")
    p.add_argument("--scenarios_per_file", type=_positive_int, default=10, help="scenarios per shard")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=True, help="tqdm bar")
    return p


def main(argv: list[str] | None = None) -> int:
    """CLI entry point; returns the exit code (argparse exits with 2 on bad arguments)."""
    args = build_parser().parse_args(argv)
    if not 9.0 <= args.duration <= 30.0:
        build_parser().error(f"--duration must be in [9, 30] s, got {args.duration}")
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    setup_entry_point()
    write_dataset(
        args.out,
        args.scenarios,
        args.seed,
        args.duration,
        args.workers,
        args.scenarios_per_file,
        args.progress,
    )
    return 0
