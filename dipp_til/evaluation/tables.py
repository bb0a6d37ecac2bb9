"""The paper's open-loop table layout, its reference numbers (README: open loop) and the table writers.

A result row is a dict keyed by `COLUMNS` (plus `structure` and `label`); rates are percentages.
`write_table` writes Markdown + CSV with, for each row, our numbers and the paper's next to them.
`write_dipp_table` writes DIPP's open-loop layout (`DIPP_COLUMNS`, DIPP's own metric definitions,
`dipp_metrics`); DIPP publishes no reference numbers for it, so it holds ours only.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from dipp_til.evaluation.dipp_metrics import DIPP_FLAG_KEYS, DIPP_METRIC_KEYS

# Stable column keys, in the paper's order, with the paper's headers.
COLUMNS: tuple[tuple[str, str], ...] = (
    ("plan_error_1s", "@1s (m)"),
    ("plan_error_3s", "@3s (m)"),
    ("style_error_in", "style in"),
    ("red_light", "red light %"),
    ("off_route", "off route %"),
    ("collision", "collision %"),
    ("prediction_ade", "ADE@5s (m)"),
    ("prediction_fde", "FDE@5s (m)"),
    ("style_error_out", "style out"),
)
COLUMN_KEYS = tuple(k for k, _ in COLUMNS)
RATE_KEYS = ("red_light", "off_route", "collision")


@dataclass(frozen=True)
class PaperRow:
    """One row of the paper's table and the finetune_til.py options that produce it."""

    structure: str  # "NN" | "NN&CF" (paper label)
    label: str  # "update / method" as printed in the paper
    options: dict[str, str] = field(default_factory=dict)  # finetune_til.py option values
    paper: tuple[float, ...] = ()  # the paper's numbers in COLUMN_KEYS order (nan = "–")

    @property
    def key(self) -> str:
        """Stable id, e.g. "nn_cf-nn-til-human"."""
        o = self.options
        return "-".join(
            [o["structure"], o["update"], o.get("method", "none"), o.get("cost_weights", "equal")]
        )


def _row(structure: str, label: str, update: str, method: str, weights: str, *paper: float) -> PaperRow:
    options = {
        "structure": "nn" if structure == "NN" else "nn_cf",
        "update": update,
        "method": method,
        "cost_weights": weights,
    }
    return PaperRow(structure, label, options, tuple(paper))


_NA = math.nan
# fmt: off
PAPER_ROWS: tuple[PaperRow, ...] = (
    _row("NN", "None", "none", "none", "equal", .2044, .5994, .08321, .12, .42, 3.14, .6857, 1.7015, .06892),
    _row("NN", "NN / IL", "nn", "il", "equal", .1991, .4637, .06793, .78, .42, 3.80, .7086, 1.7273, .06545),
    _row("NN", "NN / IRL", "nn", "irl", "equal", .2124, .7064, .02050, .22, .42, 3.86, .7000, 1.7154, .05255),
    _row("NN", "NN / TIL", "nn", "til", "equal", .2038, .5076, .03950, .19, .42, 2.87, .6753, 1.6579, .04448),
    _row("NN&CF", "None", "none", "none", "equal",
         .5861, 4.0462, .07570, .01, .27, 9.05, .6857, 1.7015, .05911),
    _row("NN&CF", "CF / Human", "none", "none", "human",
         .2136, .8657, .01748, .02, .39, 1.94, _NA, _NA, .03389),
    _row("NN&CF", "CF / IL", "cf", "il", "equal", .2162, .8579, .03073, .02, .40, 3.90, _NA, _NA, .04329),
    _row("NN&CF", "CF / IRL (LfD)", "cf", "irl", "equal",
         .4131, 1.4857, .04460, .01, .42, 6.06, _NA, _NA, .04070),
    _row("NN&CF", "CF / TIL", "cf", "til", "equal", .2725, .9494, .01695, .02, .39, 2.82, _NA, _NA, .04247),
    _row("NN&CF", "NN / IL + CF / Human", "nn", "il", "human",
         .2284, .8787, .01724, .01, .37, 1.95, .7158, 1.7255, .03355),
    _row("NN&CF", "NN / IRL + CF / Human", "nn", "irl", "human",
         .2135, .8843, .01522, .02, .38, 1.92, .7573, 1.7725, .03312),
    _row("NN&CF", "NN / TIL + CF / Human", "nn", "til", "human",
         .2224, .8455, .01675, .02, .38, 1.77, .6865, 1.6682, .03342),
    _row("NN&CF", "NN&CF / IL (DIPP)", "nn_cf", "il", "equal",
         .2458, .8199, .02173, .03, .35, 4.69, .7173, 1.7359, .03796),
    _row("NN&CF", "NN&CF / IRL", "nn_cf", "irl", "equal",
         .5738, 1.7309, .04342, .01, .42, 8.69, .6919, 1.6929, .05499),
    _row("NN&CF", "NN&CF / TIL", "nn_cf", "til", "equal",
         .2568, .7813, .02063, .02, .36, 3.58, .6837, 1.6756, .03585),
)
# fmt: on

# The configurations the demo fine-tunes (README "The pipeline").
DEMO_ROW_LABELS: tuple[tuple[str, str], ...] = (
    ("NN", "None"),
    ("NN", "NN / TIL"),
    ("NN&CF", "None"),
    ("NN&CF", "CF / Human"),
    ("NN&CF", "NN&CF / IL (DIPP)"),
    ("NN&CF", "NN&CF / TIL"),
)


def find_row(structure: str, label: str) -> PaperRow:
    """The paper row with this structure and label (ValueError listing the valid ones on a miss)."""
    for row in PAPER_ROWS:
        if row.structure == structure and row.label == label:
            return row
    valid = ", ".join(f"{r.structure}: {r.label}" for r in PAPER_ROWS)
    raise ValueError(f"no paper row {structure!r} / {label!r}; valid: {valid}")


def _fmt(key: str, value: float | None) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "–"
    if key in RATE_KEYS:
        return f"{value:.2f}"
    return f"{value:.5f}" if key.startswith("style") else f"{value:.4f}"


def _paper_values(structure: str, label: str) -> dict[str, float] | None:
    try:
        row = find_row(structure, label)
    except ValueError:
        return None
    return dict(zip(COLUMN_KEYS, row.paper))


def write_table(
    rows: Sequence[dict], path_stem: str | Path, with_paper: bool = True, title: str = "Open-loop results"
) -> tuple[Path, Path]:
    """Write rows (dicts with `structure`, `label`, COLUMN_KEYS; extra keys kept in the CSV) as
    `{path_stem}.md` and `{path_stem}.csv`. With `with_paper`, each row known to the paper is
    followed by the paper's row (Markdown) / `paper_*` columns (CSV). Returns both paths."""
    stem = Path(path_stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    header = ["structure", "update / method", "source"] + [h for _, h in COLUMNS]
    lines = [f"### {title}", "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for r in rows:
        ours = [r["structure"], r["label"], "ours"] + [_fmt(k, r.get(k)) for k in COLUMN_KEYS]
        lines.append("| " + " | ".join(ours) + " |")
        paper = _paper_values(r["structure"], r["label"]) if with_paper else None
        if paper is not None:
            lines.append(
                "| " + " | ".join(["", "", "paper"] + [_fmt(k, paper[k]) for k in COLUMN_KEYS]) + " |"
            )
    lines += ["", "Rates in %, errors in m; `–` = not applicable. Paper: PP-TIL (IROS 2024), WOMD."]
    md = stem.with_suffix(".md")
    md.write_text("\n".join(lines) + "\n")
    csv_path = stem.with_suffix(".csv")
    extra = sorted({k for r in rows for k in r} - set(COLUMN_KEYS) - {"structure", "label"})
    fields = ["structure", "label", *COLUMN_KEYS, *extra] + (
        [f"paper_{k}" for k in COLUMN_KEYS] if with_paper else []
    )
    with csv_path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=fields)
        writer.writeheader()
        for r in rows:
            out = {k: r.get(k, "") for k in fields if not k.startswith("paper_")}
            paper = _paper_values(r["structure"], r["label"]) if with_paper else None
            if paper is not None:
                out.update({f"paper_{k}": v for k, v in paper.items()})
            writer.writerow(out)
    return md, csv_path


# DIPP's open-loop table (DIPP utils/test_utils.py): keys of `dipp_metrics.DIPP_METRIC_KEYS`, in order.
DIPP_HEADERS = (
    "Collision %",
    "Red light %",
    "Off route %",
    "Acc (m/s²)",
    "Jerk (m/s³)",
    "Lat. acc (m/s²)",
    "Human Acc",
    "Human Jerk",
    "Human Lat. acc",
    "@1s (m)",
    "@3s (m)",
    "@5s (m)",
    "Pred. ADE (m)",
    "Pred. FDE (m)",
)
DIPP_COLUMNS: tuple[tuple[str, str], ...] = tuple(zip(DIPP_METRIC_KEYS, DIPP_HEADERS, strict=True))


def _fmt_dipp(key: str, value: float | None) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "–"
    return f"{value:.2f}" if key in DIPP_FLAG_KEYS else f"{value:.4f}"


def dipp_table_lines(rows: Sequence[dict], title: str) -> list[str]:
    """Markdown lines of DIPP's table: one line per row (`label`, `frames`, DIPP_METRIC_KEYS)."""
    header = ["model", "frames", *DIPP_HEADERS]
    lines = [f"### {title}", "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for r in rows:
        frames = r.get("frames", "")
        frames = int(frames) if isinstance(frames, float) and frames.is_integer() else frames
        cells = [str(r.get("label", "")), str(frames)]
        lines.append("| " + " | ".join(cells + [_fmt_dipp(k, r.get(k)) for k in DIPP_METRIC_KEYS]) + " |")
    return lines + [
        "",
        "Rates in %; Acc / Lat. acc in m/s², Jerk in m/s³ (Human: the logged ego future); plan errors",
        "= L2 to the logged ego at 1 / 3 / 5 s; `–` = not available. Definitions: DIPP's open-loop test.",
    ]


def write_dipp_table(
    rows: Sequence[dict], path_stem: str | Path, title: str = "Open-loop results, DIPP's metrics"
) -> tuple[Path, Path]:
    """Write rows (dicts with `label`, `frames` and DIPP_METRIC_KEYS, rates in %) as
    `{path_stem}.md` and `{path_stem}.csv` in DIPP's column order. Returns both paths."""
    stem = Path(path_stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    md = stem.with_suffix(".md")
    md.write_text("\n".join(dipp_table_lines(rows, title)) + "\n")
    csv_path = stem.with_suffix(".csv")
    extra = sorted({k for r in rows for k in r} - set(DIPP_METRIC_KEYS) - {"label", "frames"})
    with csv_path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=["label", "frames", *DIPP_METRIC_KEYS, *extra])
        writer.writeheader()
        writer.writerows([{k: r.get(k, "") for k in writer.fieldnames} for r in rows])
    return md, csv_path
