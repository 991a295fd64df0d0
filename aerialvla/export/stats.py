"""Feature statistics in LeRobot's layout (min, max, mean, std, count, q01 q10 q50 q90 q99), exact.

LeRobot estimates quantiles from 5,000-bin running histograms and image statistics from a sample
of downscaled frames; these are exact instead: vectors keep every value (a few numbers per frame),
and images are counted per channel in 256-bin histograms of their uint8 pixels, from which the
minimum, maximum, mean, standard deviation and quantiles of all pixels of all frames follow
without approximation. Quantiles interpolate linearly between order statistics (numpy's default);
std is the population one (ddof 0), as LeRobot's.
"""

from __future__ import annotations

from typing import Any, Literal

import cv2
import numpy as np

QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
QUANTILE_KEYS = tuple(f"q{round(q * 100):02d}" for q in QUANTILES)
STAT_KEYS = ("min", "max", "mean", "std", "count", *QUANTILE_KEYS)
FLOAT32_EXACT_PIXELS = 2**24  # cv2.calcHist counts in float32: exact below this many pixels per image


def vector_stats(values: np.ndarray) -> dict[str, np.ndarray]:
    """values: (frames, dims). min and max keep the values' dtype; the rest are float64."""
    if values.ndim != 2 or not len(values):
        raise ValueError(f"expected a non-empty (frames, dims) array, got shape {values.shape}")
    as_float = values.astype(np.float64)
    out = {"min": values.min(axis=0), "max": values.max(axis=0), "mean": as_float.mean(axis=0),
           "std": as_float.std(axis=0), "count": np.array([len(values)], dtype=np.int64)}
    for key, q in zip(QUANTILE_KEYS, np.quantile(as_float, QUANTILES, axis=0)):
        out[key] = q
    return out


class PixelHistogram:
    """Per-channel counts of the 256 uint8 values over every pixel of every frame added."""

    def __init__(self, channels: int = 3) -> None:
        self.counts = np.zeros((channels, 256), dtype=np.int64)
        self.frames = 0

    def add(self, image: np.ndarray, *, channels: Literal["rgb", "bgr"] = "rgb") -> None:
        """image: (height, width, 3) uint8, channels in the named order (cv2 decodes BGR); counted as RGB."""
        if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != len(self.counts):
            raise ValueError(f"expected a (h, w, {len(self.counts)}) uint8 image, got {image.dtype} {image.shape}")
        fast = image.shape[0] * image.shape[1] < FLOAT32_EXACT_PIXELS
        for c in range(len(self.counts)):
            src = c if channels == "rgb" else len(self.counts) - 1 - c
            if fast:
                self.counts[c] += cv2.calcHist([image], [src], None, [256], [0, 256]).ravel().astype(np.int64)
            else:
                self.counts[c] += np.bincount(image[..., src].ravel(), minlength=256)
        self.frames += 1

    def merge(self, other: PixelHistogram) -> None:
        self.counts += other.counts
        self.frames += other.frames

    def stats(self) -> dict[str, np.ndarray]:
        """Pixel values scaled to [0, 1] as loaders hand them out; (channels, 1, 1) arrays, count = frames."""
        if not self.frames:
            raise ValueError("no frames counted")
        levels = np.arange(256, dtype=np.float64) / 255.0
        per_channel: dict[str, list[float]] = {k: [] for k in STAT_KEYS if k != "count"}
        for counts in self.counts:
            n = int(counts.sum())
            used = np.flatnonzero(counts)
            mean = float(counts @ levels) / n
            per_channel["min"].append(levels[used[0]])
            per_channel["max"].append(levels[used[-1]])
            per_channel["mean"].append(mean)
            per_channel["std"].append(float(np.sqrt(counts @ (levels - mean) ** 2 / n)))
            cumulative = np.cumsum(counts)
            for key, q in zip(QUANTILE_KEYS, QUANTILES):
                per_channel[key].append(_histogram_quantile(cumulative, levels, q))
        out = {k: np.array(v, dtype=np.float64).reshape(-1, 1, 1) for k, v in per_channel.items()}
        out["count"] = np.array([self.frames], dtype=np.int64)
        return {k: out[k] for k in STAT_KEYS}


def _histogram_quantile(cumulative: np.ndarray, levels: np.ndarray, q: float) -> float:
    """numpy's linear quantile of the sorted values the histogram stands for."""
    n = int(cumulative[-1])
    position = q * (n - 1)
    lo = int(np.floor(position))
    hi = min(lo + 1, n - 1)

    def order_statistic(k: int) -> float:  # the k-th smallest value, 0-based
        return float(levels[int(np.searchsorted(cumulative, k, side="right"))])

    a, b = order_statistic(lo), order_statistic(hi)
    return a + (b - a) * (position - lo)


def to_json(stats: dict[str, np.ndarray]) -> dict[str, Any]:
    """Plain lists (float32 values become the doubles they are exactly; bools stay bools)."""
    return {k: v.tolist() for k, v in stats.items()}
