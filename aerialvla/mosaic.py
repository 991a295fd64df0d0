"""The dual-view mosaic: front view on top, down view below, one square image.

Channel-agnostic: it only resizes and stacks, so curation can keep cv2's BGR arrays from PNG
decoding all the way to the JPEG encoder, and the closed loop can pass RGB arrays with
`channels="rgb"` when encoding.
"""

from __future__ import annotations

from typing import Literal

import cv2
import numpy as np

from aerialvla.errors import ConfigError

MosaicMode = Literal["direct", "aerovla"]
MODES = ("direct", "aerovla")


def compose(front: np.ndarray, down: np.ndarray, *, size: int = 224, mode: MosaicMode = "direct") -> np.ndarray:
    """size x size x 3 mosaic; the seam is row size // 2 (112 for 224, a multiple of 14 and 16).

    direct:  each view straight to size x size/2 (area interpolation, one resampling).
    aerovla: the released code's double resampling: each view bicubic to size x size, stacked to
             size x 2*size, then squashed bicubic to size x size by the model's processor."""
    if size % 2:
        raise ConfigError(f"mosaic size must be even so the seam falls on a row boundary, got {size}")
    half = size // 2
    if mode == "direct":
        top = cv2.resize(front, (size, half), interpolation=cv2.INTER_AREA)
        bottom = cv2.resize(down, (size, half), interpolation=cv2.INTER_AREA)
        return np.concatenate([top, bottom], axis=0)
    if mode == "aerovla":
        tall = np.concatenate(
            [cv2.resize(front, (size, size), interpolation=cv2.INTER_CUBIC),
             cv2.resize(down, (size, size), interpolation=cv2.INTER_CUBIC)],
            axis=0,
        )
        return cv2.resize(tall, (size, size), interpolation=cv2.INTER_CUBIC)
    raise ConfigError(f"unknown mosaic mode {mode!r}; choose one of {MODES}")


def encode_jpeg(image: np.ndarray, *, quality: int = 95, channels: Literal["bgr", "rgb"] = "bgr") -> bytes:
    """Baseline JPEG bytes (no EXIF, no timestamp: identical input gives identical bytes)."""
    if not 1 <= quality <= 100:
        raise ConfigError(f"JPEG quality must be in 1..100, got {quality}")
    bgr = image[..., ::-1] if channels == "rgb" else image
    ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(bgr), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise ValueError(f"JPEG encoding failed for an array of shape {image.shape}")
    return buf.tobytes()


def mosaic_jpeg(front: np.ndarray, down: np.ndarray, *, size: int, mode: MosaicMode, quality: int) -> bytes:
    """The mosaic JPEG exactly as a shard's `image` column holds it: what curation writes for a
    recorded frame and what the closed loop shows the policy for a live one (both pass the views
    as cv2 decodes PNGs, BGR)."""
    return encode_jpeg(compose(front, down, size=size, mode=mode), quality=quality)


def decode_jpeg_rgb(data: bytes) -> np.ndarray:
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise ValueError("JPEG cannot be decoded")
    return img[..., ::-1]
