import cv2
import numpy as np
import pytest

from aerialvla.errors import ConfigError
from aerialvla.mosaic import compose, decode_jpeg_rgb, encode_jpeg


def _solid(color: tuple[int, int, int], size: int = 256) -> np.ndarray:
    return np.full((size, size, 3), color, np.uint8)


@pytest.mark.parametrize("mode", ["direct", "aerovla"])
def test_front_on_top_down_below_seam_at_row_112(mode: str) -> None:
    m = compose(_solid((200, 10, 10)), _solid((10, 10, 200)), size=224, mode=mode)
    assert m.shape == (224, 224, 3)
    # away from the seam, rows hold their own view exactly (solid colours survive resampling)
    assert (m[:110] == (200, 10, 10)).all() and (m[114:] == (10, 10, 200)).all()
    if mode == "direct":  # one resampling per view: the seam is a clean cut between rows 111 and 112
        assert (m[111] == (200, 10, 10)).all() and (m[112] == (10, 10, 200)).all()


def test_modes_differ_on_texture_and_sizes_are_configurable() -> None:
    rng = np.random.default_rng(0)
    a, b = rng.integers(0, 255, (256, 256, 3), np.uint8), rng.integers(0, 255, (256, 256, 3), np.uint8)
    assert not np.array_equal(compose(a, b, mode="direct"), compose(a, b, mode="aerovla"))
    assert compose(a, b, size=112).shape == (112, 112, 3)
    with pytest.raises(ConfigError):
        compose(a, b, size=223)
    with pytest.raises(ConfigError):
        compose(a, b, mode="bilinear")  # type: ignore[arg-type]


def test_direct_mode_is_area_resampling_of_each_view() -> None:
    rng = np.random.default_rng(1)
    front, down = rng.integers(0, 255, (256, 256, 3), np.uint8), rng.integers(0, 255, (256, 256, 3), np.uint8)
    m = compose(front, down)
    assert np.array_equal(m[:112], cv2.resize(front, (224, 112), interpolation=cv2.INTER_AREA))
    assert np.array_equal(m[112:], cv2.resize(down, (224, 112), interpolation=cv2.INTER_AREA))


def test_jpeg_is_deterministic_and_keeps_colour_order() -> None:
    img = _solid((250, 0, 0), 224)  # pure red, RGB
    data = encode_jpeg(img, channels="rgb")
    assert data == encode_jpeg(img, channels="rgb")
    assert data[:2] == b"\xff\xd8" and b"Exif" not in data
    back = decode_jpeg_rgb(data)
    assert back[100, 100, 0] > 240 and back[100, 100, 2] < 10
    with pytest.raises(ConfigError):
        encode_jpeg(img, quality=0)
