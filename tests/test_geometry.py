import math

import numpy as np
import pytest

from aerialvla.geometry import (body_to_world, euler_of, heading_to_body, quat_from_euler, quat_multiply,
                                quat_normalize, quat_to_matrix, world_to_body, wrap_angle)


def test_yaw_positive_turns_right_in_ned() -> None:
    q = quat_from_euler(0, 0, math.pi / 2)
    assert body_to_world(q, [1, 0, 0]) == pytest.approx([0, 1, 0])  # nose points east
    assert world_to_body(q, [0, 1, 0]) == pytest.approx([1, 0, 0])


def test_pitch_minus_90_points_down_with_image_top_forward() -> None:
    q = quat_from_euler(0, -math.pi / 2, 0)  # the down camera
    assert body_to_world(q, [1, 0, 0]) == pytest.approx([0, 0, 1], abs=1e-12)  # optical axis: +z is down
    assert body_to_world(q, [0, 0, -1]) == pytest.approx([1, 0, 0], abs=1e-12)  # image up = forward


@pytest.mark.parametrize("rpy", [(0.1, -0.2, 2.5), (-0.3, 0.4, -3.0), (0.0, 0.0, 0.0)])
def test_euler_round_trip_and_rotation_is_orthonormal(rpy) -> None:
    q = quat_from_euler(*rpy)
    assert euler_of(q) == pytest.approx(rpy)
    r = quat_to_matrix(q)
    assert r @ r.T == pytest.approx(np.eye(3))


def test_quaternion_product_composes_rotations() -> None:
    a, b = quat_from_euler(0, 0, 0.3), quat_from_euler(0, 0, 0.4)
    assert quat_multiply(a, b) == pytest.approx(quat_from_euler(0, 0, 0.7))


def test_wrap_and_normalise() -> None:
    assert wrap_angle(math.pi) == -math.pi and wrap_angle(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    with pytest.raises(ValueError):
        quat_normalize([0, 0, 0, 0])
    assert heading_to_body(math.pi / 2, np.array([0.0, 2.0, -1.0])) == pytest.approx([2.0, 0.0, -1.0])
