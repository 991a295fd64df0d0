"""The dual-view mosaic: front view on top, down view below, one square image.

Channel-agnostic: it only resizes (each channel on its own) and stacks, so a view decoded as BGR
or as RGB gives the same mosaic in that order; `channels` tells the JPEG encoder which it is.
"""

from __future__ import annotations

from typing import Literal

import cv2
import numpy as np
from PIL import Image

from aerialvla.kernel.errors import ConfigError

MosaicMode = Literal["direct", "aerovla"]
MODES = ("direct", "aerovla")
Channels = Literal["bgr", "rgb"]


def _pil_bicubic(image: np.ndarray, width: int, height: int) -> np.ndarray:
    """PIL's bicubic resize, as the released code's PIL images and its processor's resize do it
    (an antialiasing kernel widened by the scale factor: not cv2's INTER_CUBIC)."""
    return np.asarray(Image.fromarray(image).resize((width, height), Image.Resampling.BICUBIC))


def compose(front: np.ndarray, down: np.ndarray, *, size: int = 224, mode: MosaicMode = "direct") -> np.ndarray:
    """size x size x 3 mosaic; the seam is row size // 2 (112 for 224, a multiple of 14 and 16).

    direct:  each view straight to size x size/2 (cv2 area interpolation, one resampling).
    aerovla: the released code's double resampling with PIL bicubic: each view to size x size,
             stacked to size x 2*size, then squashed to size x size by the model's processor."""
    if size % 2:
        raise ConfigError(f"mosaic size must be even so the seam falls on a row boundary, got {size}")
    half = size // 2
    if mode == "direct":
        top = cv2.resize(front, (size, half), interpolation=cv2.INTER_AREA)
        bottom = cv2.resize(down, (size, half), interpolation=cv2.INTER_AREA)
        return np.concatenate([top, bottom], axis=0)
    if mode == "aerovla":
        tall = np.concatenate([_pil_bicubic(front, size, size), _pil_bicubic(down, size, size)], axis=0)
        return _pil_bicubic(tall, size, size)
    raise ConfigError(f"unknown mosaic mode {mode!r}; choose one of {MODES}")


def encode_jpeg(image: np.ndarray, *, quality: int = 95, channels: Channels = "bgr") -> bytes:
    """Baseline JPEG bytes (no EXIF, no timestamp: identical input gives identical bytes)."""
    if not 1 <= quality <= 100:
        raise ConfigError(f"JPEG quality must be in 1..100, got {quality}")
    bgr = cv2.cvtColor(image, cv2.COLOR_RGB2BGR) if channels == "rgb" else image
    ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(bgr), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise ValueError(f"JPEG encoding failed for an array of shape {image.shape}")
    return buf.tobytes()


def mosaic_jpeg(front: np.ndarray, down: np.ndarray, *, size: int, mode: MosaicMode, quality: int,
                channels: Channels = "bgr") -> bytes:
    """The mosaic JPEG exactly as a shard's `image` column holds it: what curation writes for a
    recorded frame and what the closed loop shows the policy for a live one. Pass the views as
    `aerialvla.formats.traveluav.png.decode_png` gives them (BGR by default; `channels="rgb"` with views
    decoded as RGB gives the same bytes)."""
    return encode_jpeg(compose(front, down, size=size, mode=mode), quality=quality, channels=channels)


def decode_jpeg_rgb(data: bytes) -> np.ndarray:
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise ValueError("JPEG cannot be decoded")
    return img[..., ::-1]
