"""The paper's geometry-consistent filter, as one small deciding function.

A frame whose target is to the side (|theta| > 60 deg) while the expert flies straight
(|yaw rate| <= eps) pairs a lateral hint with a straight label. If the side view on the target's
side is clear (min depth > 20 m), nothing justified flying straight: DROP ("lateral_clear").
If something is within 20 m, flying straight was an evasion: KEEP and tag it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from aerialvla.traveluav import decode_depth_m

LATERAL_CLEAR = "lateral_clear"


@dataclass(frozen=True)
class FilterParams:
    bearing_threshold_deg: float = 60.0
    yaw_rate_eps_rad_s: float = 0.128
    depth_threshold_m: float = 20.0
    region: tuple[float, float, float, float] = (0.0, 1.0, 0.0, 1.0)  # y0, y1, x0, x1 fractions


@dataclass(frozen=True)
class Decision:
    candidate: bool
    side: str | None = None  # "left" | "right": the side view that decided
    min_lateral_depth_m: float | None = None
    drop: bool = False

    @property
    def evasion(self) -> bool:
        return self.candidate and not self.drop


def is_candidate(bearing_deg: float | None, yaw_rate: float | None, p: FilterParams) -> bool:
    if bearing_deg is None or yaw_rate is None:
        return False
    return abs(bearing_deg) > p.bearing_threshold_deg and abs(yaw_rate) <= p.yaw_rate_eps_rad_s


def side_of(bearing_deg: float) -> str:
    return "right" if bearing_deg > 0 else "left"


def region_slice(shape: Sequence[int], region: Sequence[float]) -> tuple[slice, slice]:
    """Pixel rows/columns of a fractional region; never empty."""
    h, w = shape[:2]
    y0, y1, x0, x1 = region
    r0, c0 = min(int(y0 * h), h - 1), min(int(x0 * w), w - 1)
    return slice(r0, max(r0 + 1, int(round(y1 * h)))), slice(c0, max(c0 + 1, int(round(x1 * w))))


def min_depth_m(depth_counts: np.ndarray, region: Sequence[float]) -> float:
    rows, cols = region_slice(depth_counts.shape, region)
    return float(decode_depth_m(depth_counts[rows, cols].min()))


def decide(bearing_deg: float | None, yaw_rate: float | None, side_depth: Callable[[str], np.ndarray],
           p: FilterParams) -> Decision:
    """`side_depth(side)` returns the uint8 depth counts of that side view; it is only called
    for candidates, so non-candidate frames never pay for decoding a depth map."""
    if not is_candidate(bearing_deg, yaw_rate, p):
        return Decision(candidate=False)
    side = side_of(bearing_deg)  # type: ignore[arg-type]
    d = min_depth_m(side_depth(side), p.region)
    return Decision(candidate=True, side=side, min_lateral_depth_m=d, drop=d > p.depth_threshold_m)
