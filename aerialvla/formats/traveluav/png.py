"""PNG header parsing (size and channels without decoding) and decoding."""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
import pyspng

from aerialvla.kernel.errors import LayoutError

# PNG header: 8-byte signature, then the IHDR chunk (length, "IHDR", width, height, bit depth, colour type).
_PNG_SIG = b"\x89PNG\r\n\x1a\n"
_PNG_CHANNELS = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}


@dataclass(frozen=True)
class PngHeader:
    width: int
    height: int
    channels: int
    bit_depth: int


def read_png_header(path: Path) -> PngHeader:
    """Size and channels from the IHDR chunk without decoding (cheap validation of every file)."""
    with open(path, "rb") as f:
        return parse_png_header(f.read(33))


def parse_png_header(data: bytes) -> PngHeader:
    """`read_png_header` of PNG bytes already read (only the first 33 are looked at)."""
    head = data[:33]
    if len(head) == 0:
        raise LayoutError("zero-byte PNG")
    if len(head) < 33 or head[:8] != _PNG_SIG or head[12:16] != b"IHDR":
        raise LayoutError("not a PNG (bad signature or truncated header)")
    width, height, bit_depth, colour_type = struct.unpack(">IIBB", head[16:26])
    if colour_type not in _PNG_CHANNELS:
        raise LayoutError(f"PNG has unknown colour type {colour_type}")
    return PngHeader(width, height, _PNG_CHANNELS[colour_type], bit_depth)


def _png_kind(data: bytes) -> tuple[int, int, bool] | None:
    """(bit depth, colour type, has a tRNS chunk) from the chunks before the first IDAT; None when
    the bytes do not start like a PNG."""
    if data[:8] != _PNG_SIG or data[12:16] != b"IHDR":
        return None
    bit_depth, colour_type = data[24], data[25]
    pos, trns = 8, False
    while pos + 8 <= len(data):
        length = int.from_bytes(data[pos:pos + 4], "big")
        kind = data[pos + 4:pos + 8]
        if kind == b"IDAT":
            break
        trns = trns or kind == b"tRNS"
        pos += 12 + length
    return bit_depth, colour_type, trns


def decode_png(data: bytes, *, grayscale: bool = False, channels: Literal["bgr", "rgb"] = "bgr") -> np.ndarray:
    """PNG bytes -> array: colour H x W x 3 in `channels` order (BGR by default, as cv2 gives),
    grayscale as stored (H x W for a 1-channel PNG); LayoutError when truncated or corrupt.

    The layout's own kinds (8-bit RGB, 8-bit gray, no transparency) decode with libspng, about
    1.3x faster than OpenCV's libpng with identical pixels (PNG is lossless); every other kind goes
    through OpenCV's own conversions (IMREAD_COLOR, IMREAD_UNCHANGED), so the pixels never depend
    on which decoder ran."""
    # A file cut short has no IEND chunk; catching that here also spares the user libpng's own
    # "input buffer is incomplete" line on stderr for every truncated file.
    if b"IEND" not in data[-64:]:
        raise LayoutError("PNG cannot be decoded (truncated or corrupt)")
    if _png_kind(data) == (8, 0 if grayscale else 2, False):
        try:
            img = pyspng.load(data)
        except RuntimeError:
            raise LayoutError("PNG cannot be decoded (truncated or corrupt)") from None
        return cv2.cvtColor(img, cv2.COLOR_RGB2BGR) if not grayscale and channels == "bgr" else img
    flag = cv2.IMREAD_UNCHANGED if grayscale else cv2.IMREAD_COLOR
    img = cv2.imdecode(np.frombuffer(data, np.uint8), flag)
    if img is None:
        raise LayoutError("PNG cannot be decoded (truncated or corrupt)")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB) if not grayscale and channels == "rgb" else img
