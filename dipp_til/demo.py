"""`python -m dipp_til.demo --out runs/demo`: the whole PP-TIL chain on synthetic data (`make demo`).

1. synthesise WOMD-format scenarios; 2. process them into frames (train / test split by file);
3. pretrain a small DIPP predictor; 4. extract users (k-means per class); 5. fine-tune and evaluate the
main configurations (None, NN / TIL, NN&CF None, CF / Human, NN&CF / IL, NN&CF / TIL); 6. step curves;
7. render a few scenes; 8. a short closed-loop test (pretrained vs user 1's NN&CF / TIL model on a few
test scenarios). Leaves under --out: results.md / .csv (paper layout, paper next to ours),
dipp_results.md / .csv (the same evaluations in DIPP's metrics and layout), style_expectations.md /
.csv, steps.png / .csv, scenes/*.png, closed_loop.md / .gif, demo_summary.json. Sizes are options;
the defaults keep the demo around 15 minutes on a 2-core CPU. Every stage is skipped when its output
exists (rerun with --fresh to start over).
"""

from __future__ import annotations

import argparse
import json
import logging
import shutil
import sys
import time
from pathlib import Path

from dipp_til.choices import Structure
from dipp_til.config import FinetuneConfig, ModelConfig, TrainConfig
from dipp_til.entry import setup_entry_point
from dipp_til.evaluation.open_loop import OpenLoopConfig, run_open_loop
from dipp_til.evaluation.summary import average_rows
from dipp_til.evaluation.tables import DEMO_ROW_LABELS, write_dipp_table
from dipp_til.experiments.runner import ExperimentSettings

log = logging.getLogger("dipp_til.demo")
DEMO_STEP_CURVES = ("(NN)/NN", "(NN&CF)/NN&CF")
TIL_ROW = "NN&CF / TIL"  # the fine-tuned model of the closed-loop stage


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m dipp_til.demo",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--out", type=Path, default=Path("runs/demo"))
    p.add_argument("--scenarios", type=int, default=48, help="synthetic scenarios (20 s each)")
    p.add_argument("--scenarios_per_file", type=int, default=2, help="scenarios per TFRecord shard")
    p.add_argument(
        "--test_fraction", type=float, default=0.4, help="share of scenario files for the test split"
    )
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--pretrain_epochs", type=int, default=12)
    p.add_argument("--pretrain_batch", type=int, default=32)
    p.add_argument(
        "--pretrain_steps", type=int, default=0, help="optimiser steps per pretraining epoch (0 = all)"
    )
    p.add_argument("--num_users", type=int, default=3, help="k-means users per class")
    p.add_argument("--frames_per_user", type=int, default=16)
    p.add_argument("--finetune_steps", type=int, default=10)
    p.add_argument("--finetune_batch", type=int, default=16, help="N frames per class step")
    p.add_argument("--finetune_lr", type=float, default=1e-4, help="network lr (paper: 1e-5 over 100+ steps)")
    p.add_argument("--finetune_cf_lr", type=float, default=1e-2, help="cost-weight lr (paper: 1e-3)")
    p.add_argument("--step_grid", type=int, nargs="+", default=[0, 5, 10])
    p.add_argument("--test_frames", type=int, default=64, help="test frames per evaluation")
    p.add_argument(
        "--planner_iterations", type=int, default=10, help="test-mode GN iterations (the paper's: 50)"
    )
    p.add_argument("--render", type=int, default=4, help="scenes to draw")
    p.add_argument("--closed_loop_scenarios", type=int, default=4, help="test scenarios in closed loop")
    p.add_argument("--closed_loop_horizon", type=int, default=150, help="closed-loop steps (DIPP: 150)")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--fresh", action=argparse.BooleanOptionalAction, default=False, help="delete --out first")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=False)
    return p


class Stages:
    """Timed, skippable stages (each returns what the next ones need)."""

    def __init__(self) -> None:
        self.times: dict[str, float] = {}
        self.cached: list[str] = []

    def run(self, name: str, done: bool, fn, *args):
        start = time.perf_counter()
        result = None if done else fn(*args)
        if done:
            self.cached.append(name)
        self.times[name] = round(time.perf_counter() - start, 1)
        log.info("stage %s: %s in %.1f s", name, "cached" if done else "done", self.times[name])
        return result


def synthesise(a: argparse.Namespace, scen: Path) -> None:
    from dipp_til.data.synth import main as synth_main

    argv = [
        "--out",
        str(scen),
        "--scenarios",
        str(a.scenarios),
        "--seed",
        str(a.seed),
        "--workers",
        str(a.workers),
        "--scenarios_per_file",
        str(a.scenarios_per_file),
        "--no-progress",
    ]
    if synth_main(argv) != 0:
        raise RuntimeError("synthetic scenario generation failed")


def process(a: argparse.Namespace, scen: Path, frames: Path) -> None:
    from dipp_til.data.process import main as process_main

    rc = process_main(
        [
            "--load_path",
            str(scen),
            "--save_path",
            str(frames),
            "--workers",
            str(a.workers),
            "--test_fraction",
            str(a.test_fraction),
        ]
    )
    if rc != 0 or not any((frames / "test").glob("*.npz")) or not any((frames / "train").glob("*.npz")):
        raise RuntimeError(f"processing left no train/test frames under {frames}")


def pretrain_model(a: argparse.Namespace, frames: Path, log_dir: Path) -> str:
    from dipp_til.learning.pretrain import pretrain

    cfg = TrainConfig(
        name="demo",
        train_set=str(frames / "train"),
        valid_set=str(frames / "test"),
        seed=a.seed,
        num_workers=0,
        pretrain_epochs=a.pretrain_epochs,
        train_epochs=a.pretrain_epochs,
        batch_size=a.pretrain_batch,
        learning_rate=1e-3,
        log_dir=str(log_dir),
        max_steps_per_epoch=a.pretrain_steps,
        model=ModelConfig.small(),
    )
    return str(pretrain(cfg)["last_checkpoint"])


def make_users(a: argparse.Namespace, frames: Path, users: Path) -> None:
    from dipp_til.data.users import build_users

    build_users(
        str(frames / "test"),
        str(users),
        num_users=a.num_users,
        frames_per_user=a.frames_per_user,
        seed=a.seed,
    )


def experiment_settings(
    a: argparse.Namespace, pretrained: str, frames: Path, users: Path, out: Path
) -> ExperimentSettings:
    """The demo's fine-tuning and evaluation templates (one repeat, the demo's sizes)."""
    finetune = FinetuneConfig(
        pretrained=pretrained,
        train_set=str(frames / "train"),
        users=str(users),
        num_users=a.num_users,
        repeats=1,
        steps=a.finetune_steps,
        batch_size=a.finetune_batch,
        lr=a.finetune_lr,
        cf_lr=a.finetune_cf_lr,
        seed=a.seed,
    )
    evaluation = OpenLoopConfig(
        test_set=str(frames / "test"), max_frames=a.test_frames, planner_iterations=a.planner_iterations
    )
    return ExperimentSettings(finetune=finetune, evaluation=evaluation, out=str(out), progress=a.progress)


def run_grids(a: argparse.Namespace, s: ExperimentSettings) -> dict:
    """Results table (demo rows, 3 users) and the step curves (user 1, two curves)."""
    from dipp_til.experiments.__main__ import run_experiment

    rows = tuple(f"{st}: {label}" for st, label in DEMO_ROW_LABELS)
    table = run_experiment("table", s.replace(out=str(Path(s.out) / "table")), rows)
    steps = run_experiment(
        "steps",
        s.tuned({"num_users": 1}, out=str(Path(s.out) / "steps")),
        (),
        tuple(a.step_grid),
        DEMO_STEP_CURVES,
    )
    return {"table": [str(p) for p in table], "steps": [str(p) for p in steps]}


def render(a: argparse.Namespace, s: ExperimentSettings, out: Path) -> None:
    """Draw scenes with the NN&CF / TIL model of user 1 (falls back to the pretrained network)."""
    records = [json.loads(x) for x in (Path(s.out) / "table" / "cells.jsonl").read_text().splitlines() if x]
    til = [r for r in records if r["row"]["label"] == "NN&CF / TIL" and r["row"]["user"] == 1]
    ckpt, structure = (
        (til[0]["checkpoints"][0], Structure.NN_CF) if til else (s.finetune.pretrained, Structure.NN)
    )
    run_open_loop(
        OpenLoopConfig(
            checkpoints=(ckpt,),
            test_set=s.evaluation.test_set,
            users="",
            out=str(out / "render_eval"),
            structure=structure,
            max_frames=4 * a.render,  # some frames are stationary (not drawn)
            batch_size=4 * a.render,
            render=a.render,
            planner_iterations=a.planner_iterations,
        )
    )
    (out / "scenes").mkdir(exist_ok=True)
    for png in (out / "render_eval" / "scenes").glob("*.png"):
        shutil.copy(png, out / "scenes" / png.name)


def closed_loop(a: argparse.Namespace, s: ExperimentSettings, scen: Path, out: Path) -> dict:
    """Drive the first test scenarios with the pretrained network and user 1's NN&CF / TIL model (its
    planner and learned weights); writes closed_loop.md and closed_loop.gif (the fine-tuned model)."""
    from dipp_til.data.process_io import assign_splits, resolve_inputs
    from dipp_til.data.womd import read_scenarios, write_scenarios
    from dipp_til.simulation.runner import ClosedLoopConfig, run_closed_loop

    splits = assign_splits(resolve_inputs(str(scen)), a.test_fraction)
    test_files = [f for f, split in splits if split == "test"]
    scenarios = [sc for f in test_files for sc in read_scenarios(f)][: a.closed_loop_scenarios]
    folder = out / "closed_loop"
    folder.mkdir(exist_ok=True)
    write_scenarios(folder / "test_scenarios.tfrecord", scenarios)
    records = [json.loads(x) for x in (Path(s.out) / "table" / "cells.jsonl").read_text().splitlines() if x]
    til = [r["checkpoints"][0] for r in records if (r["row"]["label"], r["row"]["user"]) == (TIL_ROW, 1)]
    cfg = ClosedLoopConfig(
        name="runs",
        test_set=str(folder / "test_scenarios.tfrecord"),
        checkpoints=(s.finetune.pretrained, *til[:1]),
        out=str(folder),
        users=s.finetune.users,
        user=1,
        render=1,
        batch_scenarios=a.closed_loop_scenarios,
        planner_iterations=a.planner_iterations,
        horizon=a.closed_loop_horizon,
    )
    summary = run_closed_loop(cfg)
    shutil.copy(folder / "runs" / "summary.md", out / "closed_loop.md")
    gifs = sorted((folder / "runs" / "animations").glob("*.gif"))
    if gifs:
        shutil.copy(gifs[-1], out / "closed_loop.gif")
    return summary


def collect(out: Path, grids: dict) -> None:
    """Copy the headline files to the top of --out."""
    table = Path(grids["table"][0]).parent
    shutil.copy(table / "table.md", out / "results.md")
    shutil.copy(table / "table.csv", out / "results.csv")
    shutil.copy(out / "users" / "user_expectations.md", out / "style_expectations.md")
    shutil.copy(out / "users" / "user_expectations.csv", out / "style_expectations.csv")
    steps = Path(grids["steps"][0]).parent
    shutil.copy(steps / "steps.png", out / "steps.png")
    shutil.copy(steps / "steps.csv", out / "steps.csv")


def collect_dipp(out: Path, table_dir: Path) -> None:
    """DIPP's table of the results-table evaluations (each evaluation's `dipp_row` in its
    summary.json), averaged over users per configuration, in the demo's row order."""
    by_row: dict[tuple[str, str], list[dict]] = {}
    for path in sorted(table_dir.rglob("summary.json")):
        report = json.loads(path.read_text())
        if "dipp_row" not in report:
            continue
        key = (report["config"]["structure_label"], report["config"]["label"])
        row = {k: (float("nan") if v is None else v) for k, v in report["dipp_row"].items()}
        by_row.setdefault(key, []).append(dict(row, structure=key[0], label=f"{key[0]}: {key[1]}"))
    rows = [average_rows(by_row[k]) for k in DEMO_ROW_LABELS if k in by_row]
    write_dipp_table(rows, out / "dipp_results", title="Open-loop results, DIPP's metrics (mean over users)")


def main(argv: list[str] | None = None) -> int:
    a = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    setup_entry_point()
    out = a.out
    if a.fresh and out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    scen, frames, users = out / "scenarios", out / "frames", out / "users"
    st = Stages()
    # 1-4. data, pretraining, users
    st.run("synthesise", any(scen.glob("*")), synthesise, a, scen)
    st.run("process", (frames / "test").is_dir(), process, a, scen, frames)
    ckpts = sorted((out / "training_log" / "demo").glob("model_*.pth"))
    pretrained = st.run("pretrain", bool(ckpts), pretrain_model, a, frames, out / "training_log")
    # the last epoch's checkpoint (names are model_{epoch}_{valADE}.pth; file times change when copied)
    pretrained = pretrained or str(max(ckpts, key=lambda p: int(p.stem.split("_")[1])))
    st.run("users", (users / "user_expectations.json").is_file(), make_users, a, frames, users)
    # 5-6. fine-tune + evaluate the main configurations; step curves (cells are resumable)
    s = experiment_settings(a, pretrained, frames, users, out / "experiments")
    grids = st.run("finetune+evaluate", False, run_grids, a, s)
    # 7. scenes, then the headline files and one summary
    st.run("render", False, render, a, s, out)
    if a.closed_loop_scenarios > 0:
        st.run("closed_loop", False, closed_loop, a, s, scen, out)
    collect(out, grids)
    collect_dipp(out, Path(s.out) / "table")
    summary = {
        "out": str(out),
        "pretrained": pretrained,
        "stage_seconds": st.times,
        "cached_stages": st.cached,
        "total_seconds": round(sum(st.times.values()), 1),
    }
    (out / "demo_summary.json").write_text(json.dumps(summary, indent=2))
    print((out / "results.md").read_text())  # the demo is an edge: one summary on stdout
    print((out / "dipp_results.md").read_text())
    if (out / "closed_loop.md").is_file():
        print("closed loop (user 1):\n" + (out / "closed_loop.md").read_text())
    print(
        f"style expectations: {out / 'style_expectations.md'}; step curves: {out / 'steps.png'}; "
        f"scenes: {out / 'scenes'}; stage times (s): {st.times}; total {summary['total_seconds']} s"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
