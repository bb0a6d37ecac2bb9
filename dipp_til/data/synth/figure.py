"""Figure of generated scenes: `python -m dipp_til.data.synth.figure --out assets/synth_scenes.png`.

One panel per layout template: lanes (grey), road lines (yellow / white dashed), road edges (black),
crosswalks (blue), speed bump (orange), stop sign (red octagon), signal stop points coloured by their
state at the current step, the ego's 20-s track (red, box at t = 1 s) and the other agents' tracks
(vehicles blue, cyclists green, pedestrians magenta).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from dipp_til.data.synth.scenario import SynthScenario, generate
from dipp_til.data.synth.signals import CAUTION_STATES, STOP_STATES
from dipp_til.data.synth.templates import TEMPLATES
from dipp_til.types import ObjectType

COLORS = {int(ObjectType.VEHICLE): "tab:blue", int(ObjectType.CYCLIST): "tab:green"}


def _map(ax, sc: SynthScenario) -> None:
    rm = sc.scene.roadmap
    for lane in rm.lanes.values():
        ax.plot(*lane.points.T, color="0.75", lw=0.5, zorder=1)
    for line in rm.lines.values():
        style = (
            dict(color="k", lw=0.9)
            if line.edge
            else dict(
                color="gold" if line.line_type >= 4 else "0.55",
                lw=0.7,
                ls="-" if line.line_type != 1 else "--",
            )
        )
        ax.plot(*line.points.T, zorder=2, **style)
    for area in rm.areas.values():
        poly = np.vstack([area.polygon, area.polygon[:1]])
        ax.fill(*poly.T, color="tab:blue" if area.kind == "crosswalk" else "tab:orange", alpha=0.35, zorder=2)
    for sign in rm.stop_signs.values():
        ax.plot(*sign.position, marker="8", color="red", ms=7, zorder=5)
    state = sc.signal_states[10]
    for sig, code in zip(rm.signals, state):
        color = "red" if code in STOP_STATES else "orange" if code in CAUTION_STATES else "limegreen"
        ax.plot(*sig.stop_point, marker="o", ms=3, color=color, zorder=5)


def _box(ax, xy, heading, length, width, color) -> None:
    c, s = np.cos(heading), np.sin(heading)
    u, v = np.array([c, s]) * length / 2, np.array([-s, c]) * width / 2
    corners = np.stack([xy + u + v, xy + u - v, xy - u - v, xy - u + v, xy + u + v])
    ax.fill(*corners.T, color=color, alpha=0.9, zorder=6)


def draw(ax, sc: SynthScenario) -> None:
    """Draw one scenario (map + tracks) on a matplotlib axis, centred on the ego's path."""
    _map(ax, sc)
    r, t = sc.result, 10
    for i, agent in enumerate(sc.agents):
        v = r.valid[i]
        if not v.any():
            continue
        color = "red" if i == 0 else COLORS.get(agent.object_type, "tab:blue")
        ax.plot(*r.xy[i, v].T, color=color, lw=2.0 if i == 0 else 0.8, zorder=7 if i == 0 else 4)
        if v[t]:
            _box(ax, r.xy[i, t], r.heading[i, t], agent.size[0], agent.size[1], color)
    warm = sc.peds.obstacles.xy.shape[1] - sc.num_steps
    for j in range(sc.peds.sizes.shape[0]):
        v = sc.ped_valid[j]
        if v.any():
            ax.plot(*sc.peds.obstacles.xy[j, warm:][v].T, color="m", lw=0.8, zorder=4)
    ego = r.xy[0]
    mid = 0.5 * (ego.min(axis=0) + ego.max(axis=0))
    half = max(60.0, 0.55 * float(np.max(ego.max(axis=0) - ego.min(axis=0))))
    ax.set_xlim(mid[0] - half, mid[0] + half)
    ax.set_ylim(mid[1] - half, mid[1] + half)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_title(
        f"{sc.scene.params.template}: ego {sc.ego_profile}, {sc.ego_move}, {sc.situation}", fontsize=9
    )


def find_examples(seed: int, per_template: int = 1, limit: int = 200) -> list[SynthScenario]:
    """The first scenarios of dataset `seed` covering each template (and several manoeuvres)."""
    found: dict[str, list[SynthScenario]] = {t: [] for t in TEMPLATES}
    moves: set[str] = set()
    for i in range(limit):
        sc = generate(seed, i)
        bucket = found[sc.scene.params.template]
        if len(bucket) < per_template and (sc.ego_move not in moves or len(moves) == 3):
            bucket.append(sc)
            moves.add(sc.ego_move)
        if all(len(b) == per_template for b in found.values()):
            break
    return [sc for t in TEMPLATES for sc in found[t]]


def main(argv: list[str] | None = None) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    p = argparse.ArgumentParser(description="Figure of synthetic scenes (one per layout template).")
    p.add_argument("--out", default="assets/synth_scenes.png")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    scenes = find_examples(args.seed)
    fig, axes = plt.subplots(1, len(scenes), figsize=(4.2 * len(scenes), 4.4))
    for ax, sc in zip(np.atleast_1d(axes), scenes):
        draw(ax, sc)
    fig.tight_layout()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
