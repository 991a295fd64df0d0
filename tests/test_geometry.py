import math

import numpy as np
import pytest

from aerialvla.kernel.geometry import (body_to_world, euler_of, world_to_heading, quat_from_euler, quat_multiply,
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


def test_yaw_only_quaternion_is_x_y_z_w_with_the_sine_in_z() -> None:
    # a yaw psi about +z (down) is (0, 0, sin(psi/2), cos(psi/2)) in (x, y, z, w) order
    assert quat_from_euler(0, 0, math.pi / 2).tolist() == pytest.approx([0.0, 0.0, math.sqrt(0.5), math.sqrt(0.5)])
    assert quat_from_euler(0, 0, math.pi).tolist() == pytest.approx([0.0, 0.0, 1.0, 0.0], abs=1e-15)


def test_quaternion_product_composes_rotations() -> None:
    a, b = quat_from_euler(0, 0, 0.3), quat_from_euler(0, 0, 0.4)
    assert quat_multiply(a, b).tolist() == pytest.approx([0.0, 0.0, math.sin(0.35), math.cos(0.35)])
    # 90 deg yaw after 90 deg roll: the body x axis (rolled, unchanged) then points east
    q = quat_multiply(quat_from_euler(0, 0, math.pi / 2), quat_from_euler(math.pi / 2, 0, 0))
    assert body_to_world(q, [1, 0, 0]) == pytest.approx([0, 1, 0], abs=1e-12)
    assert body_to_world(q, [0, 1, 0]) == pytest.approx([0, 0, 1], abs=1e-12)  # rolled right: body y points down


def test_wrap_and_normalise() -> None:
    assert wrap_angle(math.pi) == -math.pi and wrap_angle(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    with pytest.raises(ValueError):
        quat_normalize([0, 0, 0, 0])
    # facing east: 2 m east is 2 m forward; z (down) is untouched by the heading frame
    assert world_to_heading(math.pi / 2, np.array([0.0, 2.0, -1.0])) == pytest.approx([2.0, 0.0, -1.0])
    assert world_to_heading(-math.pi / 2, np.array([[3.0, 0.0, 0.5]]))[0] == pytest.approx([0.0, 3.0, 0.5])  # north is right
