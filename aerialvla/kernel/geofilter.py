"""The paper's geometry-consistent filter, as one small deciding function.

A frame whose target is to the side (|theta| > 60 deg) while its label flies straight
(|yaw rate| <= eps) pairs a lateral hint with a straight-flight label. If the side view on the
target's side is clear (min depth > 20 m), nothing justified flying straight: DROP
("lateral_clear"). If something is within 20 m, flying straight was an evasion: KEEP and tag it.

"Flies straight" is a property of the label: by default (`yaw_rate_source = "step"`) the rate is
the action's own turn, the yaw change to the next image frame divided by the image step; "imu"
uses the instantaneous IMU yaw rate at the frame instead. A terminal frame is labelled LAND, not
straight flight, so it is never a candidate.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from aerialvla.kernel.depth import decode_depth_m
from aerialvla.kernel.errors import ConfigError

LATERAL_CLEAR = "lateral_clear"
YawRateSource = Literal["step", "imu"]
YAW_RATE_SOURCES: tuple[str, ...] = ("step", "imu")
_RATE_NAMES = {"step": "step yaw rate", "imu": "IMU yaw rate"}


@dataclass(frozen=True)
class FilterParams:
    bearing_threshold_deg: float = 60.0
    yaw_rate_eps_rad_s: float = 0.128
    depth_threshold_m: float = 20.0
    region: tuple[float, float, float, float] = (0.0, 1.0, 0.0, 1.0)  # y0, y1, x0, x1 fractions
    yaw_rate_source: YawRateSource = "step"

    @classmethod
    def from_config(cls, geofilter: Mapping[str, Any]) -> FilterParams:
        """From a resolved config's `geofilter` section (eps filled in): the one place the stage,
        the data card and the viewer get their parameters from."""
        source = geofilter["yaw_rate_source"]
        if source not in YAW_RATE_SOURCES:
            raise ConfigError(f"geofilter.yaw_rate_source must be one of {YAW_RATE_SOURCES}, got {source!r}")
        return cls(float(geofilter["bearing_threshold_deg"]), float(geofilter["yaw_rate_eps_rad_s"]),
                   float(geofilter["depth_threshold_m"]), tuple(float(v) for v in geofilter["region"]),  # type: ignore[arg-type]
                   source)

    @property
    def rate_name(self) -> str:
        return _RATE_NAMES[self.yaw_rate_source]


@dataclass(frozen=True)
class Decision:
    """What the filter decided for one frame, and why: `reason` is the drop reason (None when
    kept), `explanation` the rule applied to the measured values (the ledger's detail of a
    dropped frame, the decision text of the Rerun view)."""

    candidate: bool
    drop: bool
    reason: str | None
    explanation: str
    side: str | None = None  # "left" | "right": the side view that decided
    min_lateral_depth_m: float | None = None

    @property
    def evasion(self) -> bool:
        return self.candidate and not self.drop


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


def not_candidate_because(bearing_deg: float | None, yaw_rate: float | None, terminal: bool, p: FilterParams) -> str | None:
    """Why a frame is not a candidate (None when it is one)."""
    if terminal:
        return "terminal frame (LAND label)"
    if bearing_deg is None:
        return "no bearing (target overhead)"
    if abs(bearing_deg) <= p.bearing_threshold_deg:
        return f"|bearing| {abs(bearing_deg):.1f} <= {p.bearing_threshold_deg:g} deg"
    if yaw_rate is None:
        return f"no {p.rate_name}"
    if abs(yaw_rate) > p.yaw_rate_eps_rad_s:
        return f"|{p.rate_name}| {abs(yaw_rate):.4f} > eps {p.yaw_rate_eps_rad_s:.4f} rad/s"
    return None


def decide(bearing_deg: float | None, yaw_rate: float | None, side_depth: Callable[[str], np.ndarray],
           p: FilterParams, *, terminal: bool = False) -> Decision:
    """`yaw_rate` is the rate of `p.yaw_rate_source`; `side_depth(side)` returns the uint8 depth
    counts of that side view and is only called for candidates, so non-candidates never pay for
    decoding a depth map."""
    why_not = not_candidate_because(bearing_deg, yaw_rate, terminal, p)
    if why_not is not None:
        return Decision(candidate=False, drop=False, reason=None, explanation=f"not a candidate: {why_not}")
    assert bearing_deg is not None and yaw_rate is not None
    side = side_of(bearing_deg)
    d = min_depth_m(side_depth(side), p.region)
    drop = d > p.depth_threshold_m
    measured = (f"|bearing| {abs(bearing_deg):.1f} > {p.bearing_threshold_deg:g} deg, |{p.rate_name}| "
                f"{abs(yaw_rate):.4f} <= {p.yaw_rate_eps_rad_s:.4f} rad/s, min {side} depth {d:.2f} m "
                f"{'>' if drop else '<='} {p.depth_threshold_m:g} m")
    if drop:
        return Decision(True, True, LATERAL_CLEAR, f"DROP {LATERAL_CLEAR}: {measured}", side, d)
    return Decision(True, False, None, f"KEEP evasion: {measured}", side, d)
