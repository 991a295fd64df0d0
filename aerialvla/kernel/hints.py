"""Bearing of the target in the body frame and the paper's fuzzy directional hint."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from aerialvla.kernel import fdlibm
from aerialvla.kernel.geometry import world_to_body

# Below this horizontal distance the bearing is undefined; the released code then gives no hint.
MIN_HORIZONTAL_M = 0.01

HINTS = (
    "straight ahead",
    "forward-right",
    "to your right",
    "to your right rear",
    "forward-left",
    "to your left",
    "to your left rear",
)


def bearing_deg(position: ArrayLike, orientation_xyzw: ArrayLike, target: ArrayLike) -> float | None:
    """theta = atan2(y_body, x_body) in degrees, positive right; None when the target is overhead.

    The body-frame vector uses the full 3D rotation, as the released code does."""
    rel = np.asarray(target, dtype=np.float64) - np.asarray(position, dtype=np.float64)
    x, y, _ = world_to_body(orientation_xyzw, rel)
    if math.hypot(x, y) < MIN_HORIZONTAL_M:
        return None
    return math.degrees(fdlibm.atan2(y, x))


def hint_for_bearing(theta: float | None) -> str:
    """The paper's table, boundaries exactly as written: |theta| <= 15 is straight ahead,
    15 < theta <= 60 forward-right, 60 < theta <= 120 right, beyond that right rear (mirrored
    for the left, where the closed end sits on the negative side: -60 <= theta < -15)."""
    if theta is None:
        return ""
    if not -180.0 <= theta <= 180.0:
        raise ValueError(f"bearing {theta} is outside [-180, 180] degrees")
    if -15.0 <= theta <= 15.0:
        return "straight ahead"
    if theta > 0:
        if theta <= 60.0:
            return "forward-right"
        return "to your right" if theta <= 120.0 else "to your right rear"
    if theta >= -60.0:
        return "forward-left"
    return "to your left" if theta >= -120.0 else "to your left rear"


def noisy_bearing(theta: float | None, sigma_deg: float, rng: np.random.Generator) -> float | None:
    """Add seeded Gaussian estimation error, wrapped back into (-180, 180]."""
    if theta is None or sigma_deg <= 0:
        return theta
    t = theta + float(rng.normal(0.0, sigma_deg))
    t = (t + 180.0) % 360.0 - 180.0
    return 180.0 if t == -180.0 else t


def hint_at(position: ArrayLike, orientation_xyzw: ArrayLike, target: ArrayLike, *, noise_deg: float = 0.0,
            rng: np.random.Generator | None = None) -> tuple[float | None, float | None, str]:
    """(true bearing, bearing after the seeded noise, hint) for one pose: what the curation labels
    a frame with and what the closed loop tells the policy at each step."""
    true = bearing_deg(position, orientation_xyzw, target)
    theta = noisy_bearing(true, noise_deg, rng) if rng is not None else true
    return true, theta, hint_for_bearing(theta)
