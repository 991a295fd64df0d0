import math

import numpy as np
import pytest

from aerialvla.kernel.actions import (LAND, PRESETS, action_text, body_offsets, dequantize, is_near_zero, is_terminal,
                               parse_action_text, quantize, step_yaw_rate, zero_bins)


def test_zero_action_is_00_49_49_for_both_presets() -> None:
    for space in PRESETS.values():
        assert zero_bins(space) == (0, 49, 49)
        assert action_text(zero_bins(space), land=True) == "00 49 49 LAND" == LAND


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
    # hand values: 76/98*5 m, 58/98*10-5 = 90/98 m, 54/98*2pi-pi = 10pi/98 rad, each within one float
    # step of the axis range
    v = dequantize([76, 58, 54], PRESETS["paper"])
    expected = np.array([380 / 98, 90 / 98, 10 * math.pi / 98])
    assert (np.abs(v - expected) <= np.spacing(np.array([5.0, 10.0, 2 * math.pi]))).all()
    assert dequantize([0, 0, 0], PRESETS["aerovla"]).tolist() == [0.0, -5.0, -1.1]
    assert dequantize([98, 98, 98], PRESETS["aerovla"]).tolist() == [5.0, 5.0, 1.1]


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_every_bin_round_trips_exactly(name: str) -> None:
    """quantize(dequantize(b)) == b for all 99 bins of every axis: no tolerance. The plain formula
    lands one float below the bin's edge for about one bin in six (bin 1 of dx, 1/98*5 m, truncates to
    bin 0)."""
    space = PRESETS[name]
    bins = np.repeat(np.arange(99)[:, None], 3, axis=1)
    assert quantize(dequantize(bins, space), space)[0].tolist() == bins.tolist()
    assert quantize([[1 / 98 * 5, 0.0, 0.0]], PRESETS["paper"])[0].tolist() == [[0, 49, 49]]


def test_step_yaw_rate_is_the_wrapped_yaw_change_over_the_step() -> None:
    assert step_yaw_rate(0.1, 0.3, 0.5) == pytest.approx(0.4)
    assert step_yaw_rate(3.1, -3.1, 0.5) == pytest.approx((2 * math.pi - 6.2) / 0.5)  # across +-pi: a small right turn
    assert step_yaw_rate(1.0, 1.0, 0.5) == 0.0


def test_terminal_is_the_last_land_frames() -> None:
    assert [is_terminal(after, PRESETS["paper"].land_frames) for after in (0, 1, 2)] == [True, False, False]
    assert [is_terminal(after, PRESETS["aerovla"].land_frames) for after in (0, 1, 2)] == [True, True, False]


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
