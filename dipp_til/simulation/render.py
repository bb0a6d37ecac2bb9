"""Closed-loop animation: one GIF per episode (matplotlib's Pillow writer, no ffmpeg) and a PNG still of
its last frame, in the scene colours of `viz` (world frame, view following the simulated ego).

AV (simulated ego) red with its plan solid and the logged path dotted; the selected neighbours
magenta (vehicles) with their predictions when the policy gives them; other agents black; lanes light
grey, road lines / edges black, crosswalks blue, the logged route green.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.animation import FuncAnimation, PillowWriter  # noqa: E402
from matplotlib.patches import Polygon  # noqa: E402

from dipp_til.simulation.episode import Episode  # noqa: E402
from dipp_til.types import AgentCol, ObjectType  # noqa: E402
from dipp_til.viz import COLORS, _box  # noqa: E402

VIEW = 50.0  # m, half-width of the view around the ego


def _draw_map(ax, ep: Episode) -> None:
    """The map features that come into view along the driven path (the others are never seen)."""
    m, driven = ep.ctx.map, np.array(ep.driven)[:, :2]
    lo, hi = driven.min(axis=0) - 1.5 * VIEW, driven.max(axis=0) + 1.5 * VIEW

    def seen(points: np.ndarray) -> bool:
        return bool(len(points)) and bool((((points[:, :2] >= lo) & (points[:, :2] <= hi)).all(axis=1)).any())

    for lane in m.lanes.values():
        if seen(lane.points):
            ax.plot(lane.points[:, 0], lane.points[:, 1], color=COLORS["lane"], lw=0.6, ls="--", zorder=1)
    for line, _ in m.roads.values():
        if seen(line):
            ax.plot(line[:, 0], line[:, 1], color=COLORS["road_edge"], lw=0.5, alpha=0.6, zorder=1)
    for poly in m.crosswalk_polygons:
        if len(poly) >= 3 and seen(poly):
            ax.add_patch(
                Polygon(poly[:, :2], closed=True, fill=False, edgecolor=COLORS["crosswalk"], zorder=2)
            )
    if ep.ctx.route is not None:
        r = ep.ctx.route.samples
        ax.plot(r[:, 0], r[:, 1], color=COLORS["route"], lw=0.8, alpha=0.5, zorder=1)
    tr = ep.ctx.tracks
    logged = tr.states[ep.ctx.ego, tr.valid[ep.ctx.ego]]
    ax.plot(logged[:, 0], logged[:, 1], color=COLORS["av"], ls=":", lw=1.2, zorder=3)


def _draw_step(ax, ep: Episode, k: int) -> None:
    """Agents, plan and predictions after step k (0-based)."""
    step, tr = ep.steps[k], ep.ctx.tracks
    ego = ep.driven[k + 1]
    near = np.abs(tr.states[:, step.t, :2] - ego[:2]).max(axis=1) < 1.5 * VIEW
    for i in np.flatnonzero(tr.valid[:, step.t] & near):
        if i == ep.ctx.ego:
            continue
        s = tr.states[i, step.t]
        selected = i in step.neighbors and int(tr.types[i]) == ObjectType.VEHICLE
        color = COLORS["predicted"] if selected else COLORS["other"]
        _box(ax, s[0], s[1], s[2], max(s[AgentCol.LENGTH], 0.5), max(s[AgentCol.WIDTH], 0.5), color, 4)
    if step.predictions is not None:
        for pred in step.predictions:
            ax.plot(pred[:, 0], pred[:, 1], color=COLORS["predicted"], lw=1.0, zorder=3)
    _box(ax, ego[0], ego[1], ego[2], ego[AgentCol.LENGTH], ego[AgentCol.WIDTH], COLORS["av"], 5)
    ax.plot(step.plan[:, 0], step.plan[:, 1], color=COLORS["av"], lw=2.0, zorder=6)
    ax.set_xlim(ego[0] - VIEW, ego[0] + VIEW)
    ax.set_ylim(ego[1] - VIEW, ego[1] + VIEW)
    ax.set_title(
        f"{ep.scenario_id} · t = {step.t} · {ep.end_reason if k == len(ep.steps) - 1 else ''}", fontsize=8
    )


def animate(
    ep: Episode, path: str | Path, title: str = "", fps: int = 10, dpi: int = 60
) -> tuple[Path, Path]:
    """Write the GIF of an episode with at least one step, and `<stem>_last.png`; returns both paths."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(6, 6), dpi=dpi)
    ax.set_aspect("equal")
    _draw_map(ax, ep)
    fig.suptitle(title, fontsize=9)
    static = set(ax.get_children())

    def frame(k: int):
        for artist in list(ax.patches) + list(ax.lines):
            if artist not in static:
                artist.remove()
        _draw_step(ax, ep, k)
        return []

    FuncAnimation(fig, frame, frames=len(ep.steps), blit=False).save(
        path, writer=PillowWriter(fps=fps), dpi=dpi
    )
    still = path.with_name(f"{path.stem}_last.png")
    frame(len(ep.steps) - 1)
    fig.savefig(still, dpi=110)
    plt.close(fig)
    return path, still
