"""Scene rendering in the paper's colours (README "Experiments"), ego frame, one PNG per frame.

AV (ego) red, predicted vehicles magenta, other agents black, crosswalks blue, speed bumps orange,
road edges black, lane centres and road lines light grey; ground truth dotted, plan and predictions
solid. A frame (.npz) holds no speed bumps, so they are drawn only when the caller passes polygons.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Polygon, Rectangle  # noqa: E402
from matplotlib.transforms import Affine2D  # noqa: E402

from dipp_til.types import AgentCol, LaneCol, ObjectType  # noqa: E402

COLORS = {
    "av": "red",
    "predicted": "magenta",
    "other": "black",
    "crosswalk": "blue",
    "speed_bump": "orange",
    "road_edge": "black",
    "lane": "lightgrey",
    "route": "green",
}
ROAD_EDGE_TYPE_MIN = 8  # boundary types ≥ 8 encode road edges (upstream DIPP data_process.py)


def _box(ax, x: float, y: float, heading: float, length: float, width: float, color: str, z: int) -> None:
    rect = Rectangle(
        (x - length / 2, y - width / 2), length, width, facecolor=color, edgecolor=color, alpha=0.8, zorder=z
    )
    rect.set_transform(Affine2D().rotate_around(x, y, heading) + ax.transData)
    ax.add_patch(rect)


def _draw_map(ax, map_lanes: np.ndarray, map_crosswalks: np.ndarray) -> None:
    """Lanes (11, 6, 100, 17) and crosswalks (11, 4, 100, 3) of all agents (zeros = absent)."""
    for lane in map_lanes.reshape(-1, *map_lanes.shape[-2:]):
        pts = lane[lane[:, LaneCol.X] != 0]
        if len(pts) < 2:
            continue
        ax.plot(pts[:, LaneCol.X], pts[:, LaneCol.Y], color=COLORS["lane"], lw=0.6, ls="--", zorder=1)
        for xs, ys, ts in (
            (LaneCol.LEFT_X, LaneCol.LEFT_Y, LaneCol.LEFT_TYPE),
            (LaneCol.RIGHT_X, LaneCol.RIGHT_Y, LaneCol.RIGHT_TYPE),
        ):
            edge = pts[(pts[:, ts] >= ROAD_EDGE_TYPE_MIN) & (pts[:, xs] != 0)]
            if len(edge):
                ax.scatter(edge[:, xs], edge[:, ys], s=0.6, color=COLORS["road_edge"], zorder=2)
    for cw in map_crosswalks.reshape(-1, *map_crosswalks.shape[-2:]):
        pts = cw[cw[:, 0] != 0]
        if len(pts) >= 3:
            ax.add_patch(
                Polygon(pts[:, :2], closed=True, fill=False, edgecolor=COLORS["crosswalk"], lw=1.0, zorder=2)
            )


def render_scene(
    path: str | Path,
    frame: dict[str, np.ndarray],
    plan: np.ndarray | None = None,
    predictions: np.ndarray | None = None,
    speed_bumps: Sequence[np.ndarray] = (),
    title: str = "",
    extent: float = 60.0,
) -> Path:
    """Draw one frame and save a PNG.

    frame: the frame arrays (`ego` (20, 8), `neighbors` (10, 20, 9), `map_lanes`, `map_crosswalks`,
    `ref_line` (1200, 5), `gt_future_states` (11, 50, 5)); plan: (50, ≥2) ego plan [m];
    predictions: (10, 50, ≥2) neighbours' predicted positions of the chosen mode;
    speed_bumps: polygons (P, 2) in the ego frame; extent: half-width of the view [m].
    """
    fig, ax = plt.subplots(figsize=(6, 6), dpi=110)
    _draw_map(ax, np.asarray(frame["map_lanes"]), np.asarray(frame["map_crosswalks"]))
    for bump in speed_bumps:
        ax.add_patch(
            Polygon(np.asarray(bump)[:, :2], closed=True, facecolor=COLORS["speed_bump"], alpha=0.6, zorder=2)
        )
    ref = np.asarray(frame["ref_line"])
    ref = ref[(ref[:, 0] != 0) | (ref[:, 1] != 0)]
    ax.plot(ref[:, 0], ref[:, 1], color=COLORS["route"], lw=0.8, alpha=0.5, zorder=1)
    gt = np.asarray(frame["gt_future_states"])
    ego = np.asarray(frame["ego"])[-1]
    _box(ax, 0.0, 0.0, 0.0, ego[AgentCol.LENGTH], ego[AgentCol.WIDTH], COLORS["av"], 5)
    ax.plot(gt[0, :, 0], gt[0, :, 1], color=COLORS["av"], ls=":", lw=1.5, zorder=4)
    neighbors = np.asarray(frame["neighbors"])
    for i, nbr in enumerate(neighbors[:, -1]):
        if nbr[AgentCol.X] == 0 and nbr[AgentCol.Y] == 0:
            continue
        predicted = predictions is not None and int(nbr[AgentCol.TYPE]) == ObjectType.VEHICLE
        color = COLORS["predicted"] if predicted else COLORS["other"]
        _box(
            ax,
            nbr[AgentCol.X],
            nbr[AgentCol.Y],
            nbr[AgentCol.HEADING],
            max(nbr[AgentCol.LENGTH], 0.5),
            max(nbr[AgentCol.WIDTH], 0.5),
            color,
            4,
        )
        valid = gt[i + 1, :, 0] != 0
        ax.plot(gt[i + 1, valid, 0], gt[i + 1, valid, 1], color=COLORS["other"], ls=":", lw=1.0, zorder=3)
        if predictions is not None:
            ax.plot(predictions[i, :, 0], predictions[i, :, 1], color=COLORS["predicted"], lw=1.2, zorder=3)
    if plan is not None:
        ax.plot(plan[:, 0], plan[:, 1], color=COLORS["av"], lw=2.0, zorder=6)
    ax.set_xlim(-extent / 3, extent * 5 / 3)
    ax.set_ylim(-extent, extent)
    ax.set_aspect("equal")
    ax.set_title(title, fontsize=8)
    ax.set_xlabel("x (m, ego frame)")
    ax.set_ylabel("y (m)")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)
    return path
