"""Step-curve figure (paper: style error and collision rate vs fine-tuning steps)."""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

CURVE_METRICS = (("style_error_out", "style error (out of domain)"), ("collision", "collision rate (%)"))


def draw_step_curves(series: dict[str, list[tuple[float, dict]]], png: Path) -> Path:
    """The two-panel step-curve figure. series: {curve label: [(steps, {CURVE_METRICS key: (value, low,
    high)})]}; low / high None draws no band. Returns `png`."""
    fig, axes = plt.subplots(1, len(CURVE_METRICS), figsize=(10, 3.8), dpi=120)
    for ax, (key, title) in zip(axes, CURVE_METRICS):
        for name, pts in series.items():
            pts = sorted(pts, key=lambda p: p[0])
            x = [p[0] for p in pts]
            ax.plot(x, [p[1][key][0] for p in pts], marker="o", label=name)
            if pts and pts[0][1][key][1] is not None:
                ax.fill_between(x, [p[1][key][1] for p in pts], [p[1][key][2] for p in pts], alpha=0.2)
        ax.set_xlabel("fine-tuning steps")
        ax.set_title(title)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(png)
    plt.close(fig)
    return png


def write_step_curves(rows: Sequence[dict], path_stem: str | Path) -> tuple[Path, Path]:
    """rows: averaged rows with `label` (curve name), `x` (steps) and the CURVE_METRICS keys.
    Writes `{stem}.png` (two panels) and `{stem}.csv`; returns both paths."""
    stem = Path(path_stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    curves: dict[str, list[dict]] = {}
    for r in rows:
        curves.setdefault(r["label"], []).append(r)
    series = {
        name: [(r["x"], {k: (r[k], None, None) for k, _ in CURVE_METRICS}) for r in pts]
        for name, pts in curves.items()
    }
    png = draw_step_curves(series, stem.with_suffix(".png"))
    csv_path = stem.with_suffix(".csv")
    with csv_path.open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["curve", "steps", *[k for k, _ in CURVE_METRICS]])
        for name, pts in curves.items():
            for p in sorted(pts, key=lambda r: r["x"]):
                writer.writerow([name, int(p["x"]), *[p[k] for k, _ in CURVE_METRICS]])
    return png, csv_path
