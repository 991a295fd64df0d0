"""The depth codec: metres <-> the uint8 counts of a TravelUAV `<camera>_depth/` PNG (the geometry
filter decides in metres; the simulator and the recording writer encode)."""

from __future__ import annotations

import numpy as np

DEPTH_MAX_M = 100.0


def encode_depth_uint8(depth_m: np.ndarray) -> np.ndarray:
    """Metres -> uint8 counts: clip to [0, 100] m, value = d / 100 * 255 rounded half up
    (so a decode is within half a count, 0.196 m; no data / sky counts as far)."""
    d = np.nan_to_num(np.asarray(depth_m, dtype=np.float64), nan=DEPTH_MAX_M, posinf=DEPTH_MAX_M)
    return np.floor(np.clip(d, 0.0, DEPTH_MAX_M) * 255.0 / DEPTH_MAX_M + 0.5).astype(np.uint8)


def decode_depth_m(values: np.ndarray) -> np.ndarray:
    """uint8 counts -> metres (value * 100 / 255: exact, so count 51 is exactly 20.0 m)."""
    return np.asarray(values, dtype=np.float64) * DEPTH_MAX_M / 255.0
