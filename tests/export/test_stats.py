"""Exact feature statistics: vectors by hand, pixel histograms against numpy over every pixel."""

from __future__ import annotations

import math

import numpy as np
import pytest

from aerialvla.export.stats import STAT_KEYS, PixelHistogram, to_json, vector_stats


def test_vector_stats_by_hand() -> None:
    s = vector_stats(np.array([[1.0, 10.0], [2.0, 10.0], [4.0, 10.0], [9.0, 10.0]], dtype=np.float32))
    assert list(s) == list(STAT_KEYS)
    assert s["min"].dtype == np.float32 and s["min"].tolist() == [1.0, 10.0]
    assert s["max"].tolist() == [9.0, 10.0]
    assert s["mean"].tolist() == [4.0, 10.0]
    assert s["std"].tolist() == [math.sqrt((9 + 4 + 0 + 25) / 4), 0.0]  # population std
    assert s["count"].tolist() == [4]
    # linear interpolation between order statistics 1, 2, 4, 9 at position q * 3
    assert s["q50"][0] == 3.0  # halfway between 2 and 4
    assert s["q10"][0] == pytest.approx(1.3, rel=1e-15)
    assert s["q90"][0] == pytest.approx(7.5, rel=1e-15)  # 4 + 0.7 * 5
    assert s["q01"][0] == pytest.approx(1.03, rel=1e-15) and s["q99"][0] == pytest.approx(8.85, rel=1e-15)
    assert s["q99"][1] == 10.0


def test_vector_stats_of_one_frame_and_of_bools() -> None:
    one = vector_stats(np.array([[3]], dtype=np.int64))
    assert to_json(one) == {"min": [3], "max": [3], "mean": [3.0], "std": [0.0], "count": [1],
                            "q01": [3.0], "q10": [3.0], "q50": [3.0], "q90": [3.0], "q99": [3.0]}
    flags = to_json(vector_stats(np.array([[False], [True], [False], [False]])))
    assert (flags["min"], flags["max"], flags["mean"]) == ([False], [True], [0.25])
    with pytest.raises(ValueError):
        vector_stats(np.zeros((0, 3)))


def test_pixel_histogram_is_exact_over_every_pixel() -> None:
    rng = np.random.default_rng(7)
    frames = [rng.integers(0, 256, (9, 11, 3), dtype=np.uint8) for _ in range(5)]
    frames[0][..., 2] = 17  # a channel with few distinct values exercises ties in the quantiles
    frames[1][..., 2] = 200
    hist = PixelHistogram()
    for f in frames:
        hist.add(f)
    s = hist.stats()
    assert list(s) == list(STAT_KEYS)
    pixels = np.stack(frames).reshape(-1, 3).astype(np.float64) / 255.0
    assert s["count"].tolist() == [5]
    assert s["min"].shape == (3, 1, 1)
    assert s["min"].ravel().tolist() == pixels.min(axis=0).tolist()
    assert s["max"].ravel().tolist() == pixels.max(axis=0).tolist()
    np.testing.assert_allclose(s["mean"].ravel(), pixels.mean(axis=0), rtol=1e-13, atol=0)
    np.testing.assert_allclose(s["std"].ravel(), pixels.std(axis=0), rtol=1e-12, atol=0)
    for key, q in (("q01", 0.01), ("q10", 0.1), ("q50", 0.5), ("q90", 0.9), ("q99", 0.99)):
        np.testing.assert_allclose(s[key].ravel(), np.quantile(pixels, q, axis=0), rtol=1e-13, atol=0)


def test_pixel_histogram_merge_equals_one_histogram() -> None:
    rng = np.random.default_rng(3)
    frames = [rng.integers(0, 256, (4, 4, 3), dtype=np.uint8) for _ in range(4)]
    whole, a, b = PixelHistogram(), PixelHistogram(), PixelHistogram()
    for i, f in enumerate(frames):
        whole.add(f)
        (a if i < 1 else b).add(f)
    a.merge(b)
    assert a.frames == 4
    assert to_json(a.stats()) == to_json(whole.stats())


def test_pixel_histogram_boundaries() -> None:
    hist = PixelHistogram()
    black_white = np.zeros((2, 1, 3), dtype=np.uint8)
    black_white[1] = 255
    hist.add(black_white)
    s = to_json(hist.stats())
    assert s["min"] == [[[0.0]]] * 3 and s["max"] == [[[1.0]]] * 3
    assert s["mean"] == [[[0.5]]] * 3 and s["std"] == [[[0.5]]] * 3
    assert s["q50"] == [[[0.5]]] * 3 and s["q01"] == [[[0.01]]] * 3
    with pytest.raises(ValueError, match="uint8"):
        hist.add(np.zeros((2, 2, 3), dtype=np.float32))
    with pytest.raises(ValueError, match="no frames"):
        PixelHistogram().stats()


def test_pixel_histogram_channel_order_and_both_counting_paths(monkeypatch) -> None:
    import aerialvla.export.stats as stats

    rng = np.random.default_rng(11)
    rgb = rng.integers(0, 256, (13, 7, 3), dtype=np.uint8)
    rgb[..., 0] = 3  # red differs from the other channels
    as_rgb, as_bgr, slow = PixelHistogram(), PixelHistogram(), PixelHistogram()
    as_rgb.add(rgb)
    as_bgr.add(np.ascontiguousarray(rgb[..., ::-1]), channels="bgr")
    monkeypatch.setattr(stats, "FLOAT32_EXACT_PIXELS", 1)  # every image takes the numpy path
    slow.add(rgb)
    expected = np.stack([np.bincount(rgb[..., c].ravel(), minlength=256) for c in range(3)])
    assert (as_rgb.counts == expected).all() and (as_bgr.counts == expected).all() and (slow.counts == expected).all()
    assert as_rgb.counts[0, 3] == 13 * 7
