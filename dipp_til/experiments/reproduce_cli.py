"""`python -m dipp_til.experiments reproduce --out runs/reproduce [--quick | --full] [--estimate]`.

Runs (or resumes) the reproduction study (`reproduce`); `--estimate` instead prints the time the
default and full presets need, extrapolated from the times measured in --out (`estimate`);
`--export-cells DIR` / `--import-cells DIR` carry finished cells to another copy of the study (`transfer`).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from dataclasses import fields
from pathlib import Path

from dipp_til.entry import setup_entry_point
from dipp_til.experiments import reproduce
from dipp_til.experiments.presets import PRESETS, Preset

log = logging.getLogger("dipp_til.experiments.reproduce")
OVERRIDES = (
    "scenarios", "valid_scenarios", "workers", "seed", "max_epochs", "patience", "steps_per_epoch",
    "num_users", "repeats", "steps", "batch_size", "lr", "cf_lr", "test_frames", "planner_iterations",
    "replicates", "model_config", "frames_per_user", "min_test_frames", "min_class_frames", "jobs",
)  # fmt: skip


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m dipp_til.experiments reproduce",
        description=reproduce.__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--out", type=Path, default=Path("runs/reproduce"))
    size = p.add_mutually_exclusive_group()
    size.add_argument("--quick", action="store_true", help="tiny sizes: checks the chain (tests, < 2 min)")
    size.add_argument("--full", action="store_true", help="all 15 rows, α / P grids, 1000-step curves")
    types = {f.name: f.type for f in fields(Preset)}
    for name in OVERRIDES:
        kind = {"int": int, "float": float, "str": str}[str(types[name])]
        p.add_argument(
            f"--{name}", type=kind, default=None, help=f"default {getattr(PRESETS['default'], name)}"
        )
    p.add_argument("--step_grid", type=int, nargs="+", default=None, help="step-curve points")
    p.add_argument("--device", default="cpu")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=True)
    p.add_argument("--estimate", action="store_true", help="print the default / full time estimate and exit")
    p.add_argument(
        "--export-cells", type=Path, default=None, metavar="DIR",
        help="write the finished cells and pretrained network of --out to the bundle DIR, exit (`transfer`)",
    )  # fmt: skip
    p.add_argument(
        "--import-cells", type=Path, default=None, metavar="DIR",
        help="run, taking the pretrained network and finished cells of the bundle DIR (same --out path)",
    )  # fmt: skip
    return p


def parse(argv: list[str] | None = None) -> tuple[argparse.Namespace, Preset]:
    """Arguments and the preset; every bad setting is rejected here, before anything runs."""
    parser = build_parser()
    a = parser.parse_args(argv)
    base = PRESETS["quick" if a.quick else "full" if a.full else "default"]
    changes = {k: getattr(a, k) for k in OVERRIDES if getattr(a, k) is not None}
    if a.step_grid:
        changes["step_grid"] = tuple(a.step_grid)
    try:
        preset = base.replace(**changes)
        check_preset(preset, a.out, a.device)
    except ValueError as exc:
        parser.error(str(exc))
    return a, preset


def check_preset(p: Preset, out: Path, device: str) -> None:
    """ValueError for settings any cell would reject (so a grid never stops half-way)."""
    from dipp_til.experiments.report import study_cells
    from dipp_til.experiments.runner import finetune_config

    s = reproduce.settings(p, out, out / "pretrain" / "best.pth", device, False)
    for cell in study_cells(p):
        if cell.trains:
            finetune_config(cell, s, Path(""))


def main(argv: list[str] | None = None) -> int:
    a, preset = parse(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    setup_entry_point()
    if a.estimate:
        from dipp_til.experiments.estimate import estimate_presets

        try:
            print(json.dumps(estimate_presets(a.out), indent=2))  # CLI edge: the estimate on stdout
        except FileNotFoundError as exc:
            log.error("%s", exc)
            return 2
        return 0
    if a.export_cells:
        from dipp_til.experiments.transfer import export_study

        log.info("exported %d cells to %s", export_study(a.out, a.export_cells), a.export_cells)
        return 0
    if a.import_cells and not (a.import_cells / "study.json").is_file():
        log.error("%s is not a study bundle (no study.json; made by --export-cells)", a.import_cells)
        return 2
    from dipp_til.experiments.transfer import BundleMismatch

    try:
        summary = reproduce.run(preset, a.out, a.device, a.progress, bundle=a.import_cells)
    except BundleMismatch as exc:  # a bundle of another study
        log.error("%s", exc)
        return 2
    for f in summary.get("findings", []):
        log.info("%s: %s", f["verdict"], f["claim"])
    log.info("outputs in %s (findings.md, table.md, …); %.0f s", a.out, summary["total_wall_seconds"])
    return 0


if __name__ == "__main__":
    sys.exit(main())
