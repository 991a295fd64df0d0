import math

import numpy as np
import pytest

from aerialvla.kernel.geometry import quat_from_euler
from aerialvla.kernel.hints import bearing_deg, hint_for_bearing, noisy_bearing
from aerialvla.kernel.prompt import build_prompt, instruction


@pytest.mark.parametrize(
    "theta,hint",
    [
        (0.0, "straight ahead"), (15.0, "straight ahead"), (-15.0, "straight ahead"),
        (15.000001, "forward-right"), (60.0, "forward-right"), (60.000001, "to your right"),
        (120.0, "to your right"), (120.000001, "to your right rear"), (180.0, "to your right rear"),
        (-15.000001, "forward-left"), (-60.0, "forward-left"), (-60.000001, "to your left"),
        (-120.0, "to your left"), (-120.000001, "to your left rear"), (-180.0, "to your left rear"),
    ],
)
def test_hint_table_boundaries_exactly_as_the_paper(theta: float, hint: str) -> None:
    assert hint_for_bearing(theta) == hint


def test_no_hint_when_target_is_overhead_and_out_of_range_is_an_error() -> None:
    assert hint_for_bearing(None) == ""
    with pytest.raises(ValueError):
        hint_for_bearing(181.0)


def test_bearing_is_body_frame_positive_right_in_ned() -> None:
    q_north = quat_from_euler(0, 0, 0)
    assert bearing_deg([0, 0, -30], q_north, [100, 0, 0]) == pytest.approx(0.0)
    assert bearing_deg([0, 0, -30], q_north, [0, 100, 0]) == pytest.approx(90.0)  # east is right of north
    assert bearing_deg([0, 0, -30], q_north, [0, -100, 0]) == pytest.approx(-90.0)
    q_east = quat_from_euler(0, 0, math.pi / 2)
    assert bearing_deg([0, 0, -30], q_east, [100, 0, 0]) == pytest.approx(-90.0)  # north is left when facing east
    assert bearing_deg([0, 0, -30], q_east, [-100, 0, 0]) == pytest.approx(90.0)
    assert bearing_deg([5, 5, -30], q_north, [5.001, 5.001, 0]) is None  # under 0.01 m horizontally


def test_noise_is_seeded_and_wrapped() -> None:
    a = noisy_bearing(179.0, 10.0, np.random.default_rng(3))
    b = noisy_bearing(179.0, 10.0, np.random.default_rng(3))
    assert a == b and -180.0 < a <= 180.0
    assert noisy_bearing(10.0, 0.0, np.random.default_rng(0)) == 10.0


def test_prompt_text() -> None:
    assert instruction("forward-right") == "Fly forward-right and find the target."
    assert instruction("") == "Fly and find the target."
    assert build_prompt("to your left", " a red car ") == "<image>\nFly to your left and find the target. a red car\nAction: "
