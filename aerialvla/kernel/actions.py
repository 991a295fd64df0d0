"""The action space: heading-frame offsets between image frames, 99-level bins, and their text.

a = (dx, dz, dpsi): forward metres, vertical metres (NED: positive is down), yaw change radians,
from one image frame to the next (one image step, 5 log ticks), in the heading (yaw-only) frame of
the earlier frame. The paper says "body frame"; we drop roll and pitch on purpose: a multirotor
tilts to accelerate, and in the tilted body frame part of the forward motion would show as dz (and
climbing as dx). The heading frame keeps dz vertical, and it is the frame the closed loop executes
(level velocity along the heading, vertical along NED z).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from aerialvla.kernel.errors import ConfigError
from aerialvla.kernel.geometry import world_to_heading, wrap_angle

N_BINS = 99
LAND_TEXT = " LAND"
AXES = ("dx", "dz", "dpsi")


@dataclass(frozen=True)
class ActionSpace:
    """Ranges per axis and how many trailing frames carry LAND."""

    name: str
    dx: tuple[float, float]
    dz: tuple[float, float]
    dpsi: tuple[float, float]
    land_frames: int  # how many trailing frames carry LAND: paper the terminal frame only, released code the last two

    def bounds(self) -> np.ndarray:
        return np.array([self.dx, self.dz, self.dpsi], dtype=np.float64)

    def yaw_bin_width(self) -> float:
        return (self.dpsi[1] - self.dpsi[0]) / (N_BINS - 1)


PRESETS: dict[str, ActionSpace] = {
    "paper": ActionSpace("paper", (0.0, 5.0), (-5.0, 5.0), (-math.pi, math.pi), land_frames=1),
    "aerovla": ActionSpace("aerovla", (0.0, 5.0), (-5.0, 5.0), (-1.1, 1.1), land_frames=2),
}


def preset(name: str) -> ActionSpace:
    try:
        return PRESETS[name]
    except KeyError:
        raise ConfigError(f"unknown preset {name!r}; choose one of {sorted(PRESETS)}") from None


def is_terminal(frames_after: int, land_frames: int) -> bool:
    """A frame with fewer than `land_frames` pose-valid image frames after it is terminal: it
    carries the zero action and LAND (never a straight-flight label)."""
    return frames_after < land_frames


def body_offsets(p0: ArrayLike, yaw0: float, p1: ArrayLike, yaw1: float) -> tuple[float, float, float]:
    """(dx, dz, dpsi) from pose 0 to pose 1, in the heading frame of pose 0 (see the module note)."""
    (x0, y0, z0), (x1, y1, z1) = map(float, p0), map(float, p1)  # type: ignore[misc]
    d = world_to_heading(yaw0, (x1 - x0, y1 - y0, z1 - z0))
    return float(d[0]), float(d[2]), float(wrap_angle(yaw1 - yaw0))


def step_yaw_rate(yaw0: float, yaw1: float, step_s: float) -> float:
    """The label's own turn rate: the action's dpsi (yaw change to the next image frame, wrapped)
    divided by the image step."""
    return float(wrap_angle(yaw1 - yaw0)) / step_s


def quantize(values: ArrayLike, space: ActionSpace) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Truncating quantizer: bin = int((clip(v) - min) / (max - min) * 98).

    Returns (bins int16 (..., 3), clipped_low bool (..., 3), clipped_high bool (..., 3))."""
    v = np.asarray(values, dtype=np.float64)
    b = space.bounds()
    lo, hi = b[:, 0], b[:, 1]
    low, high = v < lo, v > hi
    frac = (np.clip(v, lo, hi) - lo) / (hi - lo)
    bins = np.floor(frac * (N_BINS - 1)).astype(np.int16)
    return bins, low, high


def dequantize(bins: ArrayLike, space: ActionSpace) -> np.ndarray:
    """value = bin / 98 * (max - min) + min, so that quantize(dequantize(b)) == b.

    The formula lands on a bin's lower edge, and float rounding puts it just below the edge for
    about one bin in six (which the truncating quantizer then maps to the bin below); such a value
    is nudged up by the float spacing of the axis range, a few times at most (a few 1e-15)."""
    bb = np.asarray(bins, dtype=np.float64)
    b = space.bounds()
    width = b[:, 1] - b[:, 0]
    v = bb / (N_BINS - 1) * width + b[:, 0]
    for _ in range(8):
        below = quantize(v, space)[0] < bb
        if not below.any():
            break
        v = np.where(below, v + np.spacing(width), v)
    return v


def zero_bins(space: ActionSpace) -> tuple[int, int, int]:
    """The bins of the zero action ("00 49 49" for both presets)."""
    bins, _, _ = quantize([0.0, 0.0, 0.0], space)
    return tuple(int(x) for x in bins)  # type: ignore[return-value]


def is_near_zero(bins: tuple[int, int, int], space: ActionSpace) -> bool:
    """The closed loop's "(near) zero" landing rule: every axis within one bin of the zero action
    ("00 49 49"): dx <= 0.051 m, |dz| <= 0.102 m, |dpsi| <= 0.064 rad for the paper preset.
    "02 49 49" (0.102 m forward) is a move."""
    return all(abs(int(b) - z) <= 1 for b, z in zip(bins, zero_bins(space)))


def action_text(bins: ArrayLike, land: bool) -> str:
    """'76 58 54', or '00 49 49 LAND' for a terminal frame."""
    text = " ".join(f"{int(b):02d}" for b in np.asarray(bins).reshape(3))
    return text + LAND_TEXT if land else text


# The whole landing answer, "00 49 49 LAND": the zero action has these bins in every preset.
LAND = action_text(zero_bins(PRESETS["paper"]), True)


_ACTION_RE = re.compile(r"Action:(.*)$", re.S)


def parse_action_text(text: str) -> tuple[tuple[int, int, int] | None, bool]:
    """The last three integers after 'Action:' (or in the whole text) and whether LAND appears.

    Returns (None, land) when fewer than three numbers in 0..98 are there."""
    m = _ACTION_RE.search(text)
    tail = m.group(1) if m else text
    nums = [int(n) for n in re.findall(r"\d+", tail)]
    land = "LAND" in tail
    if len(nums) < 3 or any(n >= N_BINS for n in nums[-3:]):
        return None, land
    return (nums[-3], nums[-2], nums[-1]), land
