import math

import numpy as np
import pytest

from aerialvla.actions import (PRESETS, action_text, body_offsets, dequantize, is_near_zero, parse_action_text, quantize,
                               zero_bins)


def test_zero_action_is_00_49_49_for_both_presets() -> None:
    for space in PRESETS.values():
        assert zero_bins(space) == (0, 49, 49)
        assert action_text(zero_bins(space), land=True) == "00 49 49 LAND"


def test_truncating_quantizer_exact_values() -> None:
    paper = PRESETS["paper"]
    bins, low, high = quantize([[5.0, 5.0, math.pi], [0.0, -5.0, -math.pi], [2.5, 0.0, 0.0], [0.051, 0.1, 0.0641]], paper)
    assert bins.tolist() == [[98, 98, 98], [0, 0, 0], [49, 49, 49], [0, 49, 49]]
    # 0.051 m * 98 / 5 = 0.9996 truncates to 0; 0.1 m -> (5.1/10)*98 = 49.98 -> 49
    assert not low.any() and not high.any()
    bins, low, high = quantize([[-0.5, 7.0, 2.0]], PRESETS["aerovla"])
    assert bins.tolist() == [[0, 98, 98]]
    assert low.tolist() == [[True, False, False]] and high.tolist() == [[False, True, True]]


def test_dequantize_is_bin_over_98_of_the_range() -> None:
    v = dequantize([76, 58, 54], PRESETS["paper"])
    assert v.tolist() == pytest.approx([76 / 98 * 5, 58 / 98 * 10 - 5, 54 / 98 * 2 * math.pi - math.pi])
    assert quantize(dequantize([76, 58, 54], PRESETS["aerovla"]) + 1e-9, PRESETS["aerovla"])[0].tolist() == [76, 58, 54]


def test_body_offsets_in_heading_frame_ned() -> None:
    # facing east (yaw +90 deg), moving 3 m east and climbing 1 m: forward 3, dz -1 (up is negative)
    dx, dz, dpsi = body_offsets([0, 0, -10], math.pi / 2, [0, 3, -11], math.pi / 2 + 0.2)
    assert (dx, dz, dpsi) == pytest.approx((3.0, -1.0, 0.2))
    # yaw change wraps across +-pi
    assert body_offsets([0, 0, 0], 3.1, [0, 0, 0], -3.1)[2] == pytest.approx(2 * math.pi - 6.2)


def test_text_and_parse() -> None:
    assert action_text(np.array([76, 58, 54]), land=False) == "76 58 54"
    assert action_text([7, 0, 98], land=False) == "07 00 98"
    assert parse_action_text("<image>\nFly and find the target. x\nAction: 76 58 54") == ((76, 58, 54), False)
    assert parse_action_text("Action: 00 49 49 LAND</s>") == ((0, 49, 49), True)
    assert parse_action_text("Action: 12 99 03") == (None, False)  # 99 is no bin
    assert parse_action_text("Action: 12 40") == (None, False)


def test_near_zero_is_within_one_bin_of_the_zero_action_on_every_axis() -> None:
    paper = PRESETS["paper"]
    for bins in [(0, 49, 49), (1, 48, 50), (1, 50, 48), (0, 48, 48)]:
        assert is_near_zero(bins, paper), bins
    for bins in [(2, 49, 49), (0, 47, 49), (0, 51, 49), (0, 49, 47), (0, 49, 51), (98, 49, 49)]:
        assert not is_near_zero(bins, paper), bins
    assert dequantize([1, 48, 50], paper).tolist() == pytest.approx([5 / 98, -10 / 98, 2 * math.pi / 98])
