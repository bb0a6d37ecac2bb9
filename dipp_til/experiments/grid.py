"""The paper's experiment grids as cells (README "Open-loop evaluation"; README "Experiments").

A cell is one (configuration, user): fine-tune that user's model(s) for every repeat with the cell's
finetune_til.py options, then evaluate them open loop. Configurations without training (`update
none`) are one cell with user 0: the pretrained network (inside the planner with the initial cost
weights for NN&CF), compared with every user. Cell ids name a cell's place in a grid; the runner records
results under `runner.cell_key` (the settings' hash), so finished cells are recognised and skipped when a
grid is run again with the same settings.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

from dipp_til.evaluation.tables import PAPER_ROWS, PaperRow, find_row

EXPERIMENTS = ("table", "ablation-loss", "ablation-proportion", "steps")
ALPHAS = (1.0, 10.0, 100.0, 1000.0)
PROPORTIONS = (0.0, 0.25, 0.5, 0.75, 1.0)
# Ablations are run for (NN)/NN and (NN&CF)/NN&CF with TIL (paper).
ABLATION_ROWS = (("NN", "NN / TIL"), ("NN&CF", "NN&CF / TIL"))
# Step curves: paper legend name → table row.
STEP_CURVES: dict[str, tuple[str, str]] = {
    "LfD": ("NN&CF", "CF / IRL (LfD)"),
    "DIPP": ("NN&CF", "NN&CF / IL (DIPP)"),
    "(NN)/NN": ("NN", "NN / TIL"),
    "(NN&CF)/CF": ("NN&CF", "CF / TIL"),
    "(NN&CF)/NN&CF": ("NN&CF", "NN&CF / TIL"),
}
# Further curves a grid may ask for by name (not in the paper's figure).
EXTRA_CURVES: dict[str, tuple[str, str]] = {"NN / IL": ("NN", "NN / IL")}
ALL_CURVES = {**STEP_CURVES, **EXTRA_CURVES}
STEP_GRID = (0, 100, 200, 400, 600, 800, 1000)
QUICK_STEP_GRID = (0, 2, 4)


@dataclass(frozen=True)
class Cell:
    """experiment; structure / label: the table row; options: FinetuneConfig fields for this cell;
    user: 1-based, 0 = no fine-tuning; x: the swept value (α, P or steps), None for the table."""

    experiment: str
    structure: str
    label: str
    options: dict = field(default_factory=dict)
    user: int = 0
    x: float | None = None

    @property
    def trains(self) -> bool:
        return self.options["update"] != "none" and self.options.get("steps", 1) > 0

    @property
    def group(self) -> str:
        """Id shared by the users of one configuration (the averaged row)."""
        x = "" if self.x is None else f"@{self.x:g}"
        return f"{self.experiment}/{slug(self.structure)}-{slug(self.label)}{x}"

    @property
    def id(self) -> str:
        return f"{self.group}/u{self.user}"


def slug(text: str) -> str:
    return re.sub(r"[^a-z0-9]+", "_", text.lower()).strip("_")


def _cells(
    experiment: str, row: PaperRow, users: int, x: float | None = None, label: str | None = None, **overrides
) -> list[Cell]:
    options = {**row.options, **overrides}
    make = [0] if options["update"] == "none" or options.get("steps", 1) == 0 else range(1, users + 1)
    return [Cell(experiment, row.structure, label or row.label, options, u, x) for u in make]


def build_cells(
    experiment: str,
    num_users: int = 3,
    steps: int = 100,
    rows: tuple[str, ...] = (),
    step_grid: tuple[int, ...] = STEP_GRID,
    curves: tuple[str, ...] = (),
) -> list[Cell]:
    """All cells of an experiment. rows: optional "STRUCTURE: label" filter for the table; curves: optional
    names from ALL_CURVES for the step curves (default: the paper's STEP_CURVES)."""
    if experiment == "table":
        chosen = [r for r in PAPER_ROWS if not rows or f"{r.structure}: {r.label}" in rows]
        if rows and len(chosen) != len(rows):
            valid = [f"{r.structure}: {r.label}" for r in PAPER_ROWS]
            raise ValueError(f"unknown rows {sorted(set(rows) - set(valid))}; valid: {valid}")
        return [c for r in chosen for c in _cells(experiment, r, num_users, steps=steps)]
    if experiment == "ablation-loss":
        return [
            c
            for s, l in ABLATION_ROWS
            for a in ALPHAS
            for c in _cells(experiment, find_row(s, l), num_users, a, f"{l} α={a:g}", alpha=a, steps=steps)
        ]
    if experiment == "ablation-proportion":
        return [
            c
            for s, l in ABLATION_ROWS
            for p in PROPORTIONS
            for c in _cells(
                experiment, find_row(s, l), num_users, p, f"{l} P={p:g}", proportion=p, steps=steps
            )
        ]
    if experiment == "steps":
        unknown = set(curves) - set(ALL_CURVES)
        if unknown:
            raise ValueError(f"unknown curves {sorted(unknown)}; valid: {list(ALL_CURVES)}")
        chosen = [(n, sl) for n, sl in ALL_CURVES.items() if n in curves or (not curves and n in STEP_CURVES)]
        return [
            c
            for name, (s, l) in chosen
            for n in step_grid
            for c in _cells(experiment, find_row(s, l), num_users, float(n), name, steps=int(n))
        ]
    raise ValueError(f"unknown experiment {experiment!r}; choose from {EXPERIMENTS}")
