import math
import time

import numpy as np
import pytest

from aerialvla.kernel.geometry import quat_from_euler, yaw_of
from aerialvla.sim.vehicle import (
    CONTACT_GAP,
    FORWARD_ONLY,
    GRAVITY,
    MAX_DEGREE_OF_FREEDOM,
    TICK_NS,
    Multirotor,
    yaw_command,
)
from aerialvla.sim.world import Box, Cylinder, Sphere, World

MAX_DOF = MAX_DEGREE_OF_FREEDOM
LEVEL = np.array([0.0, 0.0, 0.0, 1.0])


def tiny_world() -> World:
    """Open ground, one 30 m building (x 20..30, y -10..10), a trunk and a crown far away."""
    return World(
        name="tiny", seed=0, style="city", half_extent=200.0,
        static=[
            Box((20.0, -10.0, -30.0), (30.0, 10.0, 0.0), (200, 0, 0), "building_a", 1),
            Cylinder(-50.0, 50.0, 0.5, -4.0, 0.0, (90, 60, 30), "tree_trunk", 2),
            Sphere((-50.0, 50.0, -6.0), 2.5, (30, 140, 30), "tree_crown", 3),
        ],
    )


def flying(world: World | None = None, position=(0.0, 0.0, -10.0), **kw) -> Multirotor:
    return Multirotor(world or tiny_world(), position, **kw)


def test_starts_landed_on_open_ground_and_flying_in_the_air() -> None:
    assert Multirotor(tiny_world(), (0, 0, 0)).state.landed
    assert not flying().state.landed


def test_velocity_tracking_respects_the_acceleration_limit() -> None:
    m = flying()
    accels = []
    m.on_tick = lambda s: accels.append(np.linalg.norm(s.linear_acceleration))
    m.move_by_velocity((2.0, 0.0, 0.0), 2.0, drivetrain=MAX_DOF)
    s = m.state
    assert s.time_ns == 2_000_000_000
    # 2 m/s for 2 s less the ramp: the first 0.25 s at 4 m/s^2 to 1 m/s, then first-order (tau 0.25 s).
    assert 3.3 < s.position[0] < 3.5
    assert s.position[1] == 0.0 and s.position[2] == -10.0
    assert s.linear_velocity[0] == pytest.approx(2.0, abs=1e-3)
    assert len(accels) == 20
    assert max(accels) <= m.max_accel + 1e-9
    assert accels[0] == pytest.approx(m.max_accel)  # saturated at the start of the ramp
    assert yaw_of(s.orientation) == 0.0  # MaxDegreeOfFreedom with rate 0 holds the heading


def test_five_second_command_runs_on_simulated_time() -> None:
    m = flying()
    t0 = time.perf_counter()
    m.move_by_velocity((3.0, 1.0, 0.0), 5.0)
    wall = time.perf_counter() - t0
    assert m.state.time_ns == 5_000_000_000
    assert wall < 0.5


def test_on_tick_fires_on_exact_tenths_even_when_dt_does_not_divide_them() -> None:
    m = flying(dt=0.03)
    times = []
    m.on_tick = lambda s: times.append(s.time_ns)
    m.move_by_velocity((1.0, 0.0, 0.0), 2.0)
    m.advance(0.35)
    assert times == [k * TICK_NS for k in range(1, 24)]
    assert m.state.time_ns == 2_350_000_000


def test_forward_only_turns_the_nose_along_the_velocity() -> None:
    m = flying()
    m.move_by_velocity((0.0, 3.0, 0.0), 3.0, drivetrain=FORWARD_ONLY)
    assert m.yaw == pytest.approx(math.pi / 2, abs=1e-12)  # 90 deg at 90 deg/s: done after 1 s
    np.testing.assert_allclose(m.state.orientation, quat_from_euler(0, 0, math.pi / 2), atol=1e-12)
    # ForwardOnly with an angle: the angle is an offset from the velocity direction
    m.move_by_velocity((0.0, 3.0, 0.0), 2.0, drivetrain=FORWARD_ONLY, yaw_mode=(False, -45.0))
    assert math.degrees(m.yaw) == pytest.approx(45.0, abs=1e-9)


def test_forward_only_refuses_a_yaw_rate() -> None:
    with pytest.raises(ValueError, match="ForwardOnly"):
        yaw_command(FORWARD_ONLY, (True, 10.0))
    assert yaw_command(FORWARD_ONLY, (True, 0.0)).mode == "forward"
    with pytest.raises(ValueError, match="drivetrain"):
        yaw_command(2, (True, 0.0))


def test_body_frame_velocity_after_a_right_turn_flies_east() -> None:
    m = flying()
    m.rotate_to_yaw(90.0)
    assert m.state.time_ns == 1_000_000_000
    assert m.yaw == pytest.approx(math.pi / 2, abs=1e-12)
    x0, y0, _ = m.state.position
    m.move_by_velocity((2.0, 0.0, 0.0), 2.0, frame="body", drivetrain=MAX_DOF)
    x1, y1, z1 = m.state.position
    assert abs(x1 - x0) < 1e-9 and z1 == -10.0
    assert 3.3 < y1 - y0 < 3.5


def test_yaw_rate_mode_and_rate_limit() -> None:
    m = flying()
    m.move_by_velocity((0, 0, 0), 2.0, drivetrain=MAX_DOF, yaw_mode=(True, 45.0))
    assert math.degrees(m.yaw) == pytest.approx(90.0, abs=1e-9)
    np.testing.assert_allclose(m.state.angular_velocity, (0, 0, math.radians(45)), atol=1e-12)
    np.testing.assert_allclose(m.imu()["angular_velocity"], (0, 0, math.radians(45)), atol=1e-12)
    m.rotate_by_yaw_rate(-180.0, 1.0)  # clipped to the 90 deg/s limit
    assert math.degrees(m.yaw) == pytest.approx(0.0, abs=1e-9)
    m.move_by_velocity((0, 0, 0), 1.0, drivetrain=MAX_DOF, yaw_mode=(False, -30.0))
    assert math.degrees(m.yaw) == pytest.approx(-30.0, abs=1e-9)


def test_collision_with_a_building_stops_and_is_recorded() -> None:
    m = flying()
    m.move_by_velocity((5.0, 0.0, 0.0), 10.0, drivetrain=MAX_DOF)
    s = m.state
    c = s.collision
    assert c is not None and c.object_name == "building_a"
    assert s.time_ns < 10_000_000_000  # the command was aborted at the impact
    assert not m.busy
    np.testing.assert_array_equal(s.linear_velocity, 0.0)
    assert 20.0 - m.radius - 0.26 < s.position[0] < 20.0 - m.radius  # stopped within one probe of the wall
    np.testing.assert_allclose(c.normal, (-1.0, 0.0, 0.0))
    assert c.impact_point[0] == pytest.approx(20.0)
    assert c.time_ns == s.time_ns
    # the record persists while flying away, and a teleport clears it
    m.move_by_velocity((-2.0, 0.0, 0.0), 1.0, drivetrain=MAX_DOF)
    assert m.state.position[0] < s.position[0] and m.state.collision == c
    m.set_pose((0, 0, -10), LEVEL)
    assert m.state.collision is None


def test_collision_with_trees_and_ground() -> None:
    m = flying(position=(-50.0, 40.0, -6.0))
    m.move_by_velocity((0.0, 3.0, 0.0), 5.0, drivetrain=MAX_DOF)
    assert m.state.collision.object_name == "tree_crown"
    m = flying(position=(-50.0, 40.0, -2.0))
    m.move_by_velocity((0.0, 3.0, 0.0), 5.0, drivetrain=MAX_DOF)
    assert m.state.collision.object_name == "tree_trunk"
    m = flying(position=(0.0, 0.0, -5.0))
    m.move_by_velocity((0.0, 0.0, 3.0), 5.0)
    c = m.state.collision
    assert c.object_name == "ground"
    np.testing.assert_allclose(c.normal, (0, 0, -1))
    assert c.impact_point[2] == 0.0
    assert -0.2 < m.state.position[2] < CONTACT_GAP


def test_set_pose_into_an_obstacle_records_only_without_ignore_collision() -> None:
    m = flying()
    m.set_pose((25.0, 0.0, -10.0), LEVEL, ignore_collision=True)
    assert m.state.collision is None
    m.set_pose((25.0, 0.0, -10.0), LEVEL, ignore_collision=False)
    assert m.state.collision.object_name == "building_a"


def test_land_on_ground_and_roof_then_take_off() -> None:
    m = flying()
    m.land()
    s = m.state
    assert s.landed and s.collision is None
    assert s.position[2] == 0.0
    np.testing.assert_array_equal(s.linear_velocity, 0.0)
    # a landed vehicle is held up by the ground: pushing down is not a crash
    m.move_by_velocity((0, 0, 1.0), 1.0)
    assert m.state.position[2] == 0.0 and m.state.collision is None and m.state.landed
    m.takeoff()
    assert not m.state.landed
    assert m.state.position[2] == pytest.approx(-3.0, abs=0.1)
    roof = flying(position=(25.0, 0.0, -40.0))
    roof.land()
    assert roof.state.landed and roof.state.collision is None
    assert roof.state.position[2] == pytest.approx(-30.0, abs=1e-5)


def test_move_to_position_arrives_without_overshoot() -> None:
    m = flying()
    dist = []
    m.on_tick = lambda s: dist.append(float(np.linalg.norm(s.position - (10.0, -5.0, -15.0))))
    m.move_to_position((10.0, -5.0, -15.0), 5.0, drivetrain=MAX_DOF)
    assert np.linalg.norm(m.state.position - (10.0, -5.0, -15.0)) <= 0.1
    assert all(b <= a + 1e-12 for a, b in zip(dist, dist[1:]))  # monotone approach
    m.move_to_z(-20.0, 2.0)
    assert m.state.position[2] == pytest.approx(-20.0, abs=0.1)
    assert m.state.position[0] == pytest.approx(10.0, abs=0.1)


def test_imu_specific_force_and_seeded_noise() -> None:
    m = flying()
    imu = m.imu()
    np.testing.assert_array_equal(imu["linear_acceleration"], (0.0, 0.0, -GRAVITY))
    np.testing.assert_array_equal(imu["angular_velocity"], 0.0)
    a = flying(imu_noise_std=0.05, seed=7)
    b = flying(imu_noise_std=0.05, seed=7)
    c = flying(imu_noise_std=0.05, seed=8)
    ra = [a.imu()["linear_acceleration"] for _ in range(200)]
    rb = [b.imu()["linear_acceleration"] for _ in range(200)]
    rc = [c.imu()["linear_acceleration"] for _ in range(200)]
    np.testing.assert_array_equal(ra, rb)
    assert not np.array_equal(ra, rc)
    noise = np.array(ra) - (0.0, 0.0, -GRAVITY)
    assert 0.04 < noise.std() < 0.06


def test_non_blocking_command_runs_under_advance() -> None:
    m = flying()
    m.move_by_velocity((1.0, 0.0, 0.0), 2.0, blocking=False)
    assert m.busy and m.state.time_ns == 0
    m.advance(1.0)
    assert m.busy and m.state.time_ns == 1_000_000_000 and m.state.position[0] > 0
    m.advance(1.5)
    assert not m.busy and m.state.time_ns == 2_500_000_000
    assert m.state.linear_velocity[0] < 1.0  # hovering: braking after the command ended at 2 s
    m.move_by_velocity((1.0, 0.0, 0.0), 2.0, blocking=False)
    m.cancel()
    assert not m.busy
    m.hover()
    assert np.linalg.norm(m.state.linear_velocity) <= 1e-3


def test_invalid_commands_raise() -> None:
    m = flying()
    with pytest.raises(ValueError):
        m.move_by_velocity((math.nan, 0, 0), 1.0)
    with pytest.raises(ValueError):
        m.move_by_velocity((1, 0, 0), -1.0)
    with pytest.raises(ValueError):
        m.move_to_position((1, 0, 0), 0.0)
    with pytest.raises(ValueError):
        m.set_pose((0, 0, 0), (0, 0, 0, 0))
    assert m.state.time_ns == 0


def test_an_unreachable_goal_times_out_instead_of_stalling() -> None:
    m = Multirotor(tiny_world(), (0.0, 0.0, 0.0))
    assert m.state.landed
    m.move_to_z(5.0, 1.0)  # below the ground: the support holds the vehicle, the default timeout ends it
    assert m.state.position[2] == 0.0 and m.state.collision is None
    assert m.state.time_ns == 20_000_000_000  # 2 * 5 m / 1 m/s + 10 s
