import numpy as np
import pytest

from aerialvla.kernel.errors import ConfigError
from aerialvla.kernel.mosaic import compose, decode_jpeg_rgb, encode_jpeg, mosaic_jpeg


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


def _blocks(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A 448x448 view made of 4-row x 2-column blocks whose mean is known: each block is its value
    plus a +-10 checker that sums to zero over the block. Returns (view, block values)."""
    values = rng.integers(20, 236, (112, 224, 3)).astype(np.int16)
    checker = np.array([[10, -10], [-10, 10], [10, -10], [-10, 10]], np.int16)
    view = np.kron(values, np.ones((4, 2, 1), np.int16)) + np.tile(checker, (112, 224))[..., None]
    return view.astype(np.uint8), values.astype(np.uint8)


def test_direct_mode_is_the_area_mean_of_each_view() -> None:
    """448 -> 224 wide and 448 -> 112 high: every output pixel is the mean of one 4x2 block."""
    rng = np.random.default_rng(1)
    (front, fv), (down, dv) = _blocks(rng), _blocks(rng)
    m = compose(front, down, size=224, mode="direct")
    assert np.array_equal(m[:112], fv) and np.array_equal(m[112:], dv)


def _bicubic(x: float) -> float:
    a = -0.5  # the Keys kernel PIL uses for BICUBIC
    x = abs(x)
    if x < 1:
        return ((a + 2) * x - (a + 3)) * x * x + 1
    if x < 2:
        return (((x - 5) * x + 8) * x - 4) * a
    return 0.0


def _pil_coefficients(n_in: int, n_out: int) -> np.ndarray:
    """(n_out, n_in) integer weights of PIL's 8-bit resampling: the kernel widened by the scale
    factor when shrinking, normalised, then fixed point with 22 fractional bits rounded away from 0."""
    scale = n_in / n_out
    filterscale = max(scale, 1.0)
    support = 2.0 * filterscale
    out = np.zeros((n_out, n_in), np.int64)
    for xx in range(n_out):
        center = (xx + 0.5) * scale
        lo, hi = max(int(center - support + 0.5), 0), min(int(center + support + 0.5), n_in)
        w = np.array([_bicubic((x - center + 0.5) / filterscale) for x in range(lo, hi)])
        w /= w.sum()
        out[xx, lo:hi] = [int(0.5 + k * (1 << 22)) if k >= 0 else int(-0.5 + k * (1 << 22)) for k in w]
    return out


def _pil_pass(image: np.ndarray, coef: np.ndarray, axis: int) -> np.ndarray:
    acc = np.tensordot(coef, image.astype(np.int64), axes=([1], [axis]))
    acc = np.moveaxis(acc, 0, axis)
    return np.clip((acc + (1 << 21)) >> 22, 0, 255).astype(np.uint8)


def _pil_resize(image: np.ndarray, width: int, height: int) -> np.ndarray:
    """PIL's bicubic resize written out: horizontal pass (rounded to 8 bit), then vertical."""
    h, w = image.shape[:2]
    if w != width:
        image = _pil_pass(image, _pil_coefficients(w, width), axis=1)
    if h != height:
        image = _pil_pass(image, _pil_coefficients(h, height), axis=0)
    return image


def test_aerovla_mode_is_the_released_codes_pil_bicubic_double_resampling() -> None:
    """Each 256x256 view bicubic to 224x224, stacked 224 wide x 448 high, squashed to 224x224, with
    PIL's kernel (derived here from PIL's algorithm, not by calling it)."""
    rng = np.random.default_rng(2)
    y, x = np.mgrid[0:256, 0:256]
    smooth = np.stack([x, y, (x + y) // 2], axis=-1).astype(np.int16)
    front = np.clip(smooth + rng.integers(-30, 30, smooth.shape), 0, 255).astype(np.uint8)
    down = np.clip(255 - smooth + rng.integers(-30, 30, smooth.shape), 0, 255).astype(np.uint8)
    tall = np.concatenate([_pil_resize(front, 224, 224), _pil_resize(down, 224, 224)], axis=0)
    expected = _pil_resize(tall, 224, 224)
    assert np.array_equal(compose(front, down, size=224, mode="aerovla"), expected)


def test_channel_order_is_the_encoders_business() -> None:
    """The same views as BGR or as RGB give the same JPEG bytes when the encoder is told the order."""
    rng = np.random.default_rng(3)
    front, down = rng.integers(0, 255, (256, 256, 3), np.uint8), rng.integers(0, 255, (256, 256, 3), np.uint8)
    for mode in ("direct", "aerovla"):
        bgr = mosaic_jpeg(front, down, size=224, mode=mode, quality=95)
        rgb = mosaic_jpeg(front[..., ::-1].copy(), down[..., ::-1].copy(), size=224, mode=mode, quality=95, channels="rgb")
        assert bgr == rgb


def test_jpeg_has_no_metadata_and_keeps_colour_order() -> None:
    img = _solid((250, 0, 0), 224)  # pure red, RGB
    data = encode_jpeg(img, channels="rgb")
    assert data[:2] == b"\xff\xd8" and b"Exif" not in data and data[-2:] == b"\xff\xd9"
    back = decode_jpeg_rgb(data)
    assert back[100, 100, 0] > 240 and back[100, 100, 2] < 10
    with pytest.raises(ConfigError):
        encode_jpeg(img, quality=0)
