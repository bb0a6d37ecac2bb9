"""Layout templates: randomised parameters of a signalised 4-way junction with a stop-controlled side street.

Templates (`TEMPLATES`) differ in arm angles, bends, lane counts and medians; every scene has one
signalised 4-way junction, a side street with a stop sign, crosswalks on all arms and a speed bump.
Arm `i` points outward at angle `angles[i]` (counter-clockwise order); roads "A" (arms 0, 2) and
"B" (arms 1, 3) each have one lane count, lane width, median and speed limit [mph].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

TEMPLATES = ("orthogonal", "skewed", "curved", "boulevard")


@dataclass(frozen=True)
class RoadParams:
    lanes: int  # lanes per direction
    width: float  # m
    median: float  # m, 0 = double yellow line
    limit_mph: float


@dataclass(frozen=True)
class LayoutParams:
    template: str
    angles: tuple[float, float, float, float]  # rad, outward arm directions
    lengths: tuple[float, float, float, float]  # m, from the junction centre
    bend_at: tuple[float, float, float, float]  # m along the arm where a bend starts
    bend_curv: tuple[float, float, float, float]  # 1/m, signed
    roads: tuple[RoadParams, RoadParams]  # road A (arms 0, 2), road B (arms 1, 3)
    crosswalk_width: float  # m
    side_arm: int  # arm carrying the stop-controlled side street
    side_at: float  # m along that arm
    side_sign: int  # +1: side street on the inbound side of the arm, -1: outbound side
    side_length: float  # m
    side_limit_mph: float
    bump_arm: int
    bump_at: float  # m along that arm
    split_at: tuple[float, float, float, float]  # m, where arm lanes are split into two segments

    def road(self, arm: int) -> RoadParams:
        return self.roads[arm % 2]


def _road(
    rng: np.random.Generator, lanes: tuple[int, ...], median: bool, limits: tuple[float, ...]
) -> RoadParams:
    return RoadParams(
        lanes=int(rng.choice(lanes)),
        width=float(rng.uniform(3.3, 3.8)),
        median=float(rng.uniform(1.5, 4.0)) if median else 0.0,
        limit_mph=float(rng.choice(limits)),
    )


def sample_layout(rng: np.random.Generator, template: str | None = None) -> LayoutParams:
    """Draw a layout: template, geometry, lane counts, speed limits and feature placement."""
    template = template or str(rng.choice(TEMPLATES))
    if template not in TEMPLATES:
        raise ValueError(f"unknown template {template!r}; choose from {TEMPLATES}")
    base = rng.uniform(-np.pi, np.pi)
    skew = np.deg2rad(rng.uniform(-3, 3, 4))
    if template == "skewed":
        skew = np.deg2rad(rng.uniform(-18, 18, 4))
    angles = base + np.arange(4) * np.pi / 2 + skew
    curv = np.zeros(4)
    if template == "curved":
        curv = rng.choice([-1, 1], 4) * rng.uniform(1 / 400, 1 / 180, 4)
    elif template == "skewed":
        curv = rng.choice([-1, 0, 1], 4) * rng.uniform(1 / 600, 1 / 300, 4)
    if template == "boulevard":
        roads = (_road(rng, (2, 3), True, (35, 40, 45)), _road(rng, (1, 2), False, (25, 30)))
    else:
        roads = (
            _road(rng, (1, 2, 2, 3), rng.random() < 0.2, (25, 30, 35, 40)),
            _road(rng, (1, 2), False, (25, 30, 35)),
        )
    if rng.random() < 0.5:
        roads = roads[::-1]
        angles = np.roll(angles, 1)
    side_arm = int(rng.integers(4))
    bump_arm = int((side_arm + rng.integers(1, 4)) % 4)
    lengths = rng.uniform(290.0, 340.0, 4)
    return LayoutParams(
        template=template,
        angles=tuple(float(a) for a in angles),
        lengths=tuple(float(x) for x in lengths),
        bend_at=tuple(float(x) for x in rng.uniform(50.0, 90.0, 4)),
        bend_curv=tuple(float(c) for c in curv),
        roads=roads,
        crosswalk_width=float(rng.uniform(3.0, 4.5)),
        side_arm=side_arm,
        side_at=float(rng.uniform(55.0, 90.0)),
        side_sign=int(rng.choice([-1, 1])),
        side_length=float(rng.uniform(60.0, 90.0)),
        side_limit_mph=float(rng.choice([15, 20, 25])),
        bump_arm=bump_arm,
        bump_at=float(rng.uniform(60.0, 140.0)),
        split_at=tuple(float(x) for x in rng.uniform(100.0, 180.0, 4)),
    )
