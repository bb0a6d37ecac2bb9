"""PP-TIL fine-tuning step time: one Algorithm-1 step (= one straight + one turn optimiser
step) at N = 64 frames per class step, P = 0.5, TIL, the small network (`ModelConfig.small()`), for each
structure: `nn` (network plan) and `nn_cf` (network + Theseus planner in the loop, training settings,
network and cost weights updated). Median over a few steps after one warm-up step; includes loading the
expert frames from disk. Data: `dipp_til.data.frame_factory.write_style_frames` (straight and turn frames).
quick = N 16 and fewer steps. `--study DIR` times the same step on a reproduction study's frames, users and
pretrained network instead (`python -m dipp_til.experiments reproduce --out DIR`; README benchmark footnote 5,
where it is run once per code version: `PYTHONPATH=<worktree> python -m benchmarks.bench_finetune --study DIR
--threads 1 --full`, from outside the checkout so that the worktree's package is the one imported).
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import torch


def _workspace(root: Path) -> dict[str, Path]:
    from dipp_til.config import ModelConfig
    from dipp_til.data import users
    from dipp_til.data.frame_factory import write_style_frames as write
    from dipp_til.learning.checkpoint import build_state, save_checkpoint
    from dipp_til.model import DIPPPredictor

    expert = [dict(v0=6.0 + 0.3 * i, accel=0.2) for i in range(16)]
    expert += [dict(v0=6.0 + 0.3 * i, curvature=1 / 20, turn_length=31.4) for i in range(16)]
    write(root / "train", expert, prefix="train")
    user = [dict(v0=3.0 + 0.1 * i, accel=1.5) for i in range(8)]
    user += [dict(v0=4.0 + 0.1 * i, accel=1.0, curvature=1 / 12, turn_length=18.8) for i in range(8)]
    write(root / "test", user, prefix="test")
    users.main(
        [
            "--test_set",
            str(root / "test"),
            "--save_path",
            str(root / "users"),
            "--num_users",
            "1",
            "--frames_per_user",
            "8",
        ]
    )
    small = ModelConfig.small()
    save_checkpoint(root / "pre.pth", build_state(DIPPPredictor(small), config={"model": small.to_dict()}))
    return {"train": root / "train", "users": root / "users", "pre": root / "pre.pth"}


def study_workspace(study: Path) -> dict[str, Path]:
    """The paths `_time_structure` reads, from a reproduction study folder (its best pretrained epoch)."""
    best = Path((study / "pretrain" / "BEST").read_text().strip())
    return {"train": study / "frames" / "train", "users": study / "users", "pre": best}


def _time_structure(ws: dict[str, Path], structure: str, batch: int, steps: int, out: Path) -> dict[str, Any]:
    from dipp_til.config import FinetuneConfig
    from dipp_til.learning.finetune import FineTuner, load_inputs
    from dipp_til.learning.finetune_data import expert_classes
    from dipp_til.learning.finetune_model import make_cost_weights
    from dipp_til.planning import make_plan_head
    from dipp_til.style.classify import STYLE_CLASSES

    cfg = FinetuneConfig(
        pretrained=str(ws["pre"]),
        train_set=str(ws["train"]),
        users=str(ws["users"]),
        user="1",
        num_users=1,
        structure=structure,
        update="nn_cf" if structure == "nn_cf" else "nn",
        batch_size=batch,
        out=str(out),
    )
    inputs = load_inputs(cfg)
    files, classes = expert_classes(cfg.train_set)
    model = inputs.pretrained.build_model()
    head = make_plan_head(structure, cfg.planner, "train")
    weights = make_cost_weights(cfg, model, head)
    tuner = FineTuner(cfg, model, weights, head, inputs.users[1], files, classes, 0)
    times, ok = [], 0
    for i in range(steps + 1):
        start = time.perf_counter()
        results = [tuner.class_step(c) for c in STYLE_CLASSES]
        if i:
            times.append(time.perf_counter() - start)
            ok += sum(int(r.get("ok", 0.0)) for r in results)
    return {"step_s_median": statistics.median(times), "step_s_all": times, "class_steps_ok": ok}


def run(quick: bool = False, study: Path | None = None) -> dict[str, Any]:
    batch, steps = (16, 2) if quick else (64, 3)
    result: dict[str, Any] = {
        "batch_size": batch,
        "proportion": 0.5,
        "model": "small" if study is None else f"the pretrained network of {study}",
        "method": "til",
        "threads": torch.get_num_threads(),
    }
    with tempfile.TemporaryDirectory() as tmp:
        ws = _workspace(Path(tmp)) if study is None else study_workspace(study)
        for structure in ("nn", "nn_cf"):
            result[structure] = _time_structure(ws, structure, batch, steps, Path(tmp) / structure)
    return result


if __name__ == "__main__":
    import argparse
    import json

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--study", type=Path, help="a reproduction study folder (default: synthetic frames)")
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    parser.add_argument("--full", action="store_true", help="N = 64, 3 timed steps (default: quick sizes)")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    print(json.dumps(run(quick=not args.full, study=args.study), indent=2))
