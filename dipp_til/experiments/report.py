"""The reproduction study's cells and outputs: interval tables, step curves with bands, findings, times.

Outputs under the study folder: `table.{md,csv}` (paper rows next to ours), `ablation_alpha.{md,csv}`,
`ablation_proportion.{md,csv}`, `steps.{png,csv}`, `findings.md`, `results.json` (every estimate) and
`cell_times.json` (measured seconds per fine-tuning step and per evaluated model, by structure).
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Sequence
from pathlib import Path

from dipp_til.evaluation.open_loop import load_expectations
from dipp_til.evaluation.summary import json_safe
from dipp_til.evaluation.tables import COLUMN_KEYS, COLUMNS, find_row
from dipp_til.experiments.findings import ResultRow, findings, write_findings
from dipp_til.experiments.grid import Cell, build_cells
from dipp_til.experiments.presets import Preset
from dipp_til.experiments.runner import ExperimentSettings, run_cells
from dipp_til.experiments.stats import Estimate, bootstrap_row, load_units

PARTS = {"table": "table", "ablation-loss": "alpha", "ablation-proportion": "proportion", "steps": "steps"}


def study_cells(p: Preset) -> list[Cell]:
    """Table rows, α / P ablations (the preset's structures and values) and step curves."""
    cells = build_cells("table", p.num_users, p.steps, tuple(p.rows))
    for experiment, values in (("ablation-loss", p.alphas), ("ablation-proportion", p.proportions)):
        cells += [
            c
            for c in build_cells(experiment, p.num_users, p.steps)
            if c.structure in p.ablation_structures and c.x in values
        ]
    if p.curves:
        cells += build_cells("steps", p.num_users, p.steps, step_grid=p.step_grid, curves=tuple(p.curves))
    return cells


def run_study_cells(cells: Sequence[Cell], s: ExperimentSettings) -> dict[str, dict]:
    return run_cells(cells, s)


def result_rows(
    cells: Sequence[Cell], records: dict[str, dict], users: str, num_users: int, replicates: int, seed: int
) -> list[ResultRow]:
    """One ResultRow per cell group: the hierarchical bootstrap over all its cells' frames."""
    expectations = {k: v for k, v in load_expectations(users).items() if k[0] <= num_users}
    groups: dict[str, list[Cell]] = {}
    for c in cells:
        groups.setdefault(c.group, []).append(c)
    rows = []
    for members in groups.values():
        units = [u for c in members for u in load_units(records[c.id]["frames"], expectations)]
        c = members[0]
        rows.append(
            ResultRow(PARTS[c.experiment], c.structure, c.label, c.x, bootstrap_row(units, replicates, seed))
        )
    return rows


def write_ci_table(rows: Sequence[ResultRow], stem: Path, title: str, with_paper: bool = False) -> list[Path]:
    """`{stem}.md` (value [95 % CI] per column; the paper's row under ours) and `{stem}.csv`."""
    with_x = any(r.x is not None for r in rows)
    header = ["structure", "update / method", *(["x"] if with_x else []), "units", *[h for _, h in COLUMNS]]
    lines = [f"### {title}", "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for r in rows:
        units = next(iter(r.estimates.values())).units
        digits = {k: (2 if k in ("red_light", "off_route", "collision") else 4) for k in COLUMN_KEYS}
        cells = [r.estimates[k].fmt(digits[k] + (1 if k.startswith("style") else 0)) for k in COLUMN_KEYS]
        x = [("" if r.x is None else f"{r.x:g}")] if with_x else []
        lines.append("| " + " | ".join([r.structure, r.label, *x, str(units), *cells]) + " |")
        paper = _paper(r) if with_paper else None
        if paper:
            pad = [""] * (2 + with_x)
            lines.append(
                "| " + " | ".join(["", "paper", *pad[1:], *[_num(paper[k]) for k in COLUMN_KEYS]]) + " |"
            )
    lines += ["", "value [95 % CI]; rates in %, errors in m; units = users × repeats (models) behind a row."]
    md = stem.with_suffix(".md")
    md.write_text("\n".join(lines) + "\n")
    path = stem.with_suffix(".csv")
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        ci = [f"{k}{s}" for k in COLUMN_KEYS for s in ("", "_low", "_high")]
        w.writerow(
            [
                "part",
                "structure",
                "label",
                "x",
                "units",
                "frames_out",
                *ci,
                *[f"paper_{k}" for k in COLUMN_KEYS],
            ]
        )
        for r in rows:
            e = r.estimates
            paper = (_paper(r) or {}) if with_paper else {}
            w.writerow(
                [r.part, r.structure, r.label, "" if r.x is None else r.x, e[COLUMN_KEYS[0]].units]
                + [e["style_error_out"].frames]
                + [v for k in COLUMN_KEYS for v in (e[k].value, e[k].low, e[k].high)]
                + [paper.get(k, "") for k in COLUMN_KEYS]
            )
    return [md, path]


def _paper(r: ResultRow) -> dict[str, float] | None:
    try:
        return dict(zip(COLUMN_KEYS, find_row(r.structure, r.label).paper))
    except ValueError:
        return None


def _num(v: float) -> str:
    return "–" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:g}"


def write_step_bands(rows: Sequence[ResultRow], stem: Path) -> list[Path]:
    """steps.png: out-of-domain style error and collision rate vs steps, 95 % bands; steps.csv."""
    from dipp_til.experiments.figures import CURVE_METRICS, draw_step_curves

    series: dict[str, list[tuple[float, dict]]] = {}
    for r in rows:
        est = {k: (r.estimates[k].value, r.estimates[k].low, r.estimates[k].high) for k, _ in CURVE_METRICS}
        series.setdefault(r.label, []).append((r.x, est))
    png = draw_step_curves(series, stem.with_suffix(".png"))
    return [png, write_ci_table(rows, stem, "Step curves")[1]]


def cell_times(records: dict[str, dict]) -> dict:
    """Measured seconds per fine-tuning step of one model (both classes) and per evaluated frame, by
    structure (wall and process CPU), and the share of the capped test frames evaluated (not stationary);
    each record counted once."""
    sums: dict[str, dict[str, float]] = {}
    names = ("steps", "ft", "ft_cpu", "frames", "ev", "ev_cpu", "out", "capped")
    for r in {r["key"]: r for r in records.values() if "frames_evaluated" in r}.values():
        acc = sums.setdefault(r["options"]["structure"], dict.fromkeys(names, 0.0))
        ft = r["settings"].get("finetune")
        if (
            ft and r.get("finetune_run", r["key"]) == r["key"]
        ):  # a cell served by another's run trained nothing
            acc["steps"] += ft["steps"] * ft["repeats"]
            acc["ft"] += r["seconds"]["finetune"]
            acc["ft_cpu"] += r["cpu_seconds"]["finetune"]
        frames = r["frames_evaluated"]
        acc["frames"] += frames["in"] + frames["out"]
        acc["out"] += frames["out"]
        acc["capped"] += r["models"] * r["settings"]["max_frames"]
        acc["ev"] += r["seconds"]["evaluate"]
        acc["ev_cpu"] += r["cpu_seconds"]["evaluate"]
    out = {}
    for structure, a in sums.items():
        steps, frames = a["steps"] or math.nan, a["frames"] or math.nan
        out[structure] = {
            "finetune_step_wall": a["ft"] / steps,
            "finetune_step_cpu": a["ft_cpu"] / steps,
            "evaluate_frame_wall": a["ev"] / frames,
            "evaluate_frame_cpu": a["ev_cpu"] / frames,
            "evaluated_share": a["out"] / a["capped"] if a["capped"] else math.nan,
            "measured_steps": a["steps"],
            "measured_frames": a["frames"],
        }
    return out


def write_report(
    p: Preset, s: ExperimentSettings, cells: Sequence[Cell], records: dict[str, dict], out: Path
) -> dict:
    """Every output file; returns a summary (paths, verdicts, cell times)."""
    rows = result_rows(cells, records, s.finetune.users, s.finetune.num_users, p.replicates, p.seed)
    part = {k: [r for r in rows if r.part == k] for k in PARTS.values()}
    paths = write_ci_table(part["table"], out / "table", "Open-loop results (ours with 95 % CI; paper)", True)
    paths += write_ci_table(part["alpha"], out / "ablation_alpha", "Loss ablation (α)")
    paths += write_ci_table(part["proportion"], out / "ablation_proportion", "Expert proportion ablation (P)")
    if part["steps"]:
        paths += write_step_bands(part["steps"], out / "steps")
    items = findings(rows)
    header = (
        f"Preset `{p.name}`: {p.num_users} users × {p.repeats} repeats, S = {p.steps}, N = {p.batch_size}, "
        f"P = 0.5, α = 100, lr {p.lr:g} / cf lr {p.cf_lr:g}; {p.replicates} bootstrap replicates."
    )
    write_findings(out / "findings.md", items, header)
    results = [
        {"part": r.part, "structure": r.structure, "label": r.label, "x": r.x,
         "estimates": {k: e._asdict() for k, e in r.estimates.items()}}
        for r in rows
    ]  # fmt: skip
    (out / "results.json").write_text(json.dumps(json_safe(results), indent=1))
    times = cell_times(records)
    (out / "cell_times.json").write_text(json.dumps(json_safe(times), indent=2))
    return {
        "outputs": [str(x) for x in paths + [out / "findings.md", out / "results.json"]],
        "findings": [{"claim": f.claim, "verdict": f.verdict} for f in items],
        "cell_times": times,
    }


def read_estimate(d: dict) -> Estimate:
    return Estimate(**{k: (math.nan if v is None else v) for k, v in d.items()})
