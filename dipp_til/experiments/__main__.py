"""`python -m dipp_til.experiments {table,ablation-loss,ablation-proportion,steps}`: the paper's grids;
`python -m dipp_til.experiments reproduce --out runs/reproduce [--quick|--full]`: the whole study with
95 % intervals and findings (see `dipp_til.experiments.reproduce`).

    python -m dipp_til.experiments table --pretrained PRE.pth --train_set F/train --test_set F/test \
        --users USERS --out runs/experiments [--repeats 3 --steps 100] [--quick] [--rows "NN: NN / TIL"]

Runs every (configuration, user) cell not yet recorded in {out}/{experiment}/cells.jsonl, averages over
users × repeats and writes {out}/{experiment}/table.md / .csv (the paper's numbers next to ours for
`table`), or steps.png / steps.csv for `steps`.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from dipp_til.entry import setup_entry_point
from dipp_til.evaluation.tables import write_table
from dipp_til.experiments.figures import write_step_curves
from dipp_til.experiments.grid import EXPERIMENTS, QUICK_STEP_GRID, STEP_CURVES, STEP_GRID, build_cells
from dipp_til.experiments.runner import ExperimentSettings, averaged_rows, check_cells, run_cells

log = logging.getLogger("dipp_til.experiments")


# size flags → (template, field) of ExperimentSettings (None: the study's own field)
FLAGS: dict[str, tuple[str | None, str, type]] = {
    "num_users": ("finetune", "num_users", int),
    "repeats": ("finetune", "repeats", int),
    "steps": ("finetune", "steps", int),
    "batch_size": ("finetune", "batch_size", int),
    "max_frames": ("evaluation", "max_frames", int),
    "eval_batch_size": ("evaluation", "batch_size", int),
    "planner_iterations": ("evaluation", "planner_iterations", int),
    "seed": ("finetune", "seed", int),
    "lr": ("finetune", "lr", float),
    "cf_lr": ("finetune", "cf_lr", float),
    "jobs": (None, "jobs", int),
}


def _default(s: ExperimentSettings, flag: str):
    part, name, _ = FLAGS[flag]
    return getattr(getattr(s, part) if part else s, name)


def build_parser() -> argparse.ArgumentParser:
    d = ExperimentSettings()
    p = argparse.ArgumentParser(
        prog="python -m dipp_til.experiments",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("experiment", choices=EXPERIMENTS)
    for name in ("pretrained", "train_set", "test_set", "users"):
        p.add_argument(f"--{name}", type=Path, required=True)
    p.add_argument("--out", type=Path, default=Path(d.out))
    for name, (part, field, kind) in FLAGS.items():
        where = f"{part}.{field}" if part else field
        p.add_argument(
            f"--{name}",
            type=kind,
            default=None,
            help=f"{where}, default {_default(d, name)} (smaller with --quick)",
        )
    p.add_argument(
        "--step_grid", type=int, nargs="+", default=None, help=f"steps curve points (default {STEP_GRID})"
    )
    p.add_argument(
        "--curves", nargs="+", default=(), help=f"step curves to run (default all: {list(STEP_CURVES)})"
    )
    p.add_argument(
        "--rows", nargs="+", default=(), help='table rows to run, e.g. "NN: NN / TIL" (default all)'
    )
    p.add_argument(
        "--quick",
        action=argparse.BooleanOptionalAction,
        default=False,
        help="1 repeat, 2 steps, N = 8, 16 test frames, 5 GN iterations, step grid (0, 2, 4)",
    )
    p.add_argument("--device", default=d.finetune.device, help="fine-tuning and evaluation device")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=True)
    return p


def settings_from_args(a: argparse.Namespace) -> ExperimentSettings:
    """The settings the parsed flags give (ValueError for a bad value): --quick sizes, then the flags."""
    d = ExperimentSettings()
    base = d.tuned(
        dict(pretrained=str(a.pretrained), train_set=str(a.train_set), users=str(a.users), device=a.device),
        dict(test_set=str(a.test_set), device=a.device),
        out=str(a.out / a.experiment),
        progress=a.progress,
    )
    base = base.quick() if a.quick else base
    changes: dict[str | None, dict] = {"finetune": {}, "evaluation": {}, None: {}}
    for flag, (part, name, _) in FLAGS.items():
        if getattr(a, flag) is not None:
            changes[part][name] = getattr(a, flag)
    return base.tuned(changes["finetune"], changes["evaluation"], **changes[None])


def parse_settings(argv: list[str] | None = None) -> tuple[argparse.Namespace, ExperimentSettings]:
    p = build_parser()
    a = p.parse_args(argv)
    for name in ("train_set", "test_set", "users"):
        if not getattr(a, name).is_dir():
            p.error(f"--{name} {getattr(a, name)} is not a folder")
    if not a.pretrained.is_file():
        p.error(f"--pretrained {a.pretrained} not found")
    a.step_grid = tuple(a.step_grid or (QUICK_STEP_GRID if a.quick else STEP_GRID))
    try:  # every bad setting stops here, before any cell runs
        s = settings_from_args(a)
        ft = s.finetune
        cells = build_cells(a.experiment, ft.num_users, ft.steps, tuple(a.rows), a.step_grid, tuple(a.curves))
        check_cells(cells, s)
    except ValueError as exc:  # e.g. lr 0, an unknown --rows entry, a missing user set
        p.error(str(exc))
    return a, s


def run_experiment(
    experiment: str,
    s: ExperimentSettings,
    rows: tuple[str, ...] = (),
    step_grid: tuple[int, ...] = STEP_GRID,
    curves: tuple[str, ...] = (),
) -> list[Path]:
    """Run one grid; returns the written table / figure paths."""
    ft = s.finetune
    cells = build_cells(experiment, ft.num_users, ft.steps, tuple(rows), step_grid, tuple(curves))
    records = run_cells(cells, s)
    averaged = averaged_rows(cells, records)
    out = Path(s.out)
    if experiment == "steps":
        return list(write_step_curves(averaged, out / "steps"))
    title = {
        "table": "Compare fine-tuning methods in open-loop testing",
        "ablation-loss": "Loss ablation (α)",
        "ablation-proportion": "Expert proportion ablation (P)",
    }[experiment]
    return list(write_table(averaged, out / "table", with_paper=experiment == "table", title=title))


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["reproduce"]:
        from dipp_til.experiments.reproduce_cli import main as reproduce_main

        return reproduce_main(argv[1:])
    a, s = parse_settings(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    setup_entry_point()
    paths = run_experiment(a.experiment, s, tuple(a.rows), a.step_grid, tuple(a.curves))
    log.info("wrote %s", ", ".join(map(str, paths)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
