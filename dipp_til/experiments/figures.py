"""Step-curve figure (paper: style error and collision rate vs fine-tuning steps)."""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

CURVE_METRICS = (("style_error_out", "style error (out of domain)"), ("collision", "collision rate (%)"))


def write_step_curves(rows: Sequence[dict], path_stem: str | Path) -> tuple[Path, Path]:
    """rows: averaged rows with `label` (curve name), `x` (steps) and the CURVE_METRICS keys.
    Writes `{stem}.png` (two panels) and `{stem}.csv`; returns both paths."""
    stem = Path(path_stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    curves: dict[str, list[dict]] = {}
    for r in rows:
        curves.setdefault(r["label"], []).append(r)
    fig, axes = plt.subplots(1, len(CURVE_METRICS), figsize=(10, 3.8), dpi=120)
    for ax, (key, title) in zip(axes, CURVE_METRICS):
        for name, pts in curves.items():
            pts = sorted(pts, key=lambda r: r["x"])
            ax.plot([p["x"] for p in pts], [p[key] for p in pts], marker="o", label=name)
        ax.set_xlabel("fine-tuning steps")
        ax.set_title(title)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    png = stem.with_suffix(".png")
    fig.savefig(png)
    plt.close(fig)
    csv_path = stem.with_suffix(".csv")
    with csv_path.open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["curve", "steps", *[k for k, _ in CURVE_METRICS]])
        for name, pts in curves.items():
            for p in sorted(pts, key=lambda r: r["x"]):
                writer.writerow([name, int(p["x"]), *[p[k] for k, _ in CURVE_METRICS]])
    return png, csv_path
