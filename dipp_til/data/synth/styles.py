"""Driver styles: three latent ego profiles plus per-scenario noise, and a background population.

A style sets the desired speed relative to the limit, IDM acceleration / comfortable braking, time
headway, the cornering lateral-acceleration limit, the jerk limit, the speed-bump speed and the
largest deceleration accepted to stop at a yellow light.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np


@dataclass(frozen=True)
class DriverStyle:
    speed_factor: float  # desired speed / speed limit
    accel: float  # m/s², IDM maximum acceleration
    brake: float  # m/s², IDM comfortable deceleration
    headway: float  # s, IDM time headway
    lat_acc: float  # m/s², cornering lateral-acceleration limit
    jerk: float  # m/s³, longitudinal jerk limit (outside emergencies)
    min_gap: float  # m, IDM standstill gap
    bump_speed: float  # m/s over a speed bump
    yellow_decel: float  # m/s², stops at yellow if this deceleration suffices


PROFILES: dict[str, DriverStyle] = {
    "cautious": DriverStyle(0.80, 1.1, 1.4, 2.2, 1.4, 1.8, 3.0, 3.5, 3.0),
    "moderate": DriverStyle(0.97, 1.9, 2.3, 1.5, 2.3, 3.5, 2.2, 5.0, 3.6),
    "assertive": DriverStyle(1.12, 3.0, 3.4, 0.95, 3.3, 6.0, 1.6, 7.0, 4.4),
}
PROFILE_NAMES = tuple(PROFILES)
EMERGENCY_DECEL = 7.0  # m/s², hard braking floor for every driver
EMERGENCY_JERK = 25.0  # m/s³, jerk allowed while braking for a hazard


def perturb(style: DriverStyle, rng: np.random.Generator, sigma: float) -> DriverStyle:
    """Multiplicative log-normal noise (relative std `sigma`) on every parameter."""
    values = {f.name: getattr(style, f.name) * float(np.exp(rng.normal(0.0, sigma))) for f in fields(style)}
    values["speed_factor"] = float(np.clip(values["speed_factor"], 0.6, 1.3))
    return replace(style, **values)


def ego_style(rng: np.random.Generator, profile: str | None = None) -> tuple[str, DriverStyle]:
    """Draw the ego's latent profile (uniform) and its noisy parameters."""
    drawn = str(rng.choice(PROFILE_NAMES))  # always drawn, so forcing a profile keeps the stream
    name = profile or drawn
    if name not in PROFILES:
        raise ValueError(f"unknown profile {name!r}; choose from {PROFILE_NAMES}")
    return name, perturb(PROFILES[name], rng, 0.06)


def background_style(rng: np.random.Generator, heavy: bool = False, cyclist: bool = False) -> DriverStyle:
    """A background driver: a random profile with broader noise; heavy vehicles and cyclists are slower."""
    style = perturb(PROFILES[str(rng.choice(PROFILE_NAMES, p=[0.3, 0.5, 0.2]))], rng, 0.12)
    if heavy:
        style = replace(style, accel=0.6 * style.accel, speed_factor=0.9 * style.speed_factor, lat_acc=1.5)
    if cyclist:
        style = replace(style, accel=0.8, brake=1.5, speed_factor=float(rng.uniform(0.3, 0.45)), lat_acc=2.0)
    return style


def style_arrays(styles: list[DriverStyle]) -> dict[str, np.ndarray]:
    """Stack styles into per-parameter arrays (N,) for vectorised simulation."""
    return {f.name: np.array([getattr(s, f.name) for s in styles]) for f in fields(DriverStyle)}
