"""Kinematic multirotor on simulated time: what the embedded simulator flies.

Frames follow `aerialvla.kernel.geometry` (NED world, x-forward/y-right/z-down body, (x, y, z, w) quaternions).
`position` is the vehicle's ground-contact reference point, so a vehicle resting on open ground has
z = 0 as a landed AirSim drone does; the collision body is a sphere of `radius` whose bottom sits
`CONTACT_GAP` above that point (a resting vehicle therefore does not touch its support surface).

Dynamics are kinematic: the velocity follows the commanded velocity first-order (time constant
`velocity_tau`) with |dv| <= max_accel * dt per step; yaw follows its command with |yaw rate| <=
max_yaw_rate. Roll and pitch are never driven: they stay as the last `set_pose` left them (level
by default). Simulated time advances only inside commands and `advance`, in steps of at most `dt`
that land exactly on every 0.1 s boundary, so `on_tick` sees the state at exact 10 Hz instants.

Collisions (anything `World.collides` reports, the ground included) stop the vehicle at its last
collision-free position, abort the running command and are kept in `state.collision` until
`set_pose(..., ignore_collision=True)`, `set_kinematics(..., ignore_collision=True)` or
`clear_collision`. Touching down inside `land()` is not a collision.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Literal, Protocol
from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from aerialvla.kernel import fdlibm
from aerialvla.kernel.geometry import (
    body_to_world,
    euler_of,
    quat_from_euler,
    quat_normalize,
    vec_dot,
    vec_norm,
    world_to_body,
    wrap_angle,
)
from aerialvla.sim.world import GROUND_NAME

Vec = NDArray[np.float64]

GRAVITY = 9.80665  # m/s^2, AirSim's value; NED gravity vector is (0, 0, +g)
TICK_NS = 100_000_000  # on_tick period: 0.1 s of simulated time
CONTACT_GAP = 0.01  # m between the collision sphere's bottom and the reference point
TAKEOFF_HEIGHT = 3.0  # m climbed by takeoff, as AirSim's
TAKEOFF_SPEED = 1.0  # m/s
LAND_SPEED = 1.0  # m/s descent rate of land()
POSITION_TOLERANCE = 0.1  # m: move_to_position is done this close to its goal
POSITION_TAU = 1.0  # s: position-loop time constant (critically damped with velocity_tau <= 0.25)
FORWARD_MIN_SPEED = 0.05  # m/s: below this horizontal speed ForwardOnly holds the heading
HOVER_REST_SPEED = 1e-3  # m/s: hover() is done when the vehicle is this still
# m/s: the fastest the model is flown (a fast multirotor's top speed; the expert cruises at 8 at
# most). The server refuses faster commands: collision sweeps cost time in proportion to speed.
MAX_SPEED = 20.0

FORWARD_ONLY = 1  # AirSim DrivetrainType
MAX_DEGREE_OF_FREEDOM = 0


class WorldLike(Protocol):
    """What the vehicle needs of `aerialvla.sim.world.World`."""

    def collides(self, position: np.ndarray, radius: float) -> str | None: ...

    def ray_cast(self, origins: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, ...]: ...


@dataclass(frozen=True)
class CollisionInfo:
    object_name: str
    position: Vec  # vehicle reference position when the contact happened
    impact_point: Vec  # world point of the contact
    normal: Vec  # unit surface normal at the contact, pointing from the obstacle towards the vehicle
    penetration_depth: float  # m the body sphere would have entered the obstacle
    time_ns: int


@dataclass(frozen=True)
class VehicleState:
    position: Vec
    orientation: Vec  # (x, y, z, w), body-to-world
    linear_velocity: Vec  # world frame, m/s
    linear_acceleration: Vec  # world frame, m/s^2 (kinematic, gravity not included)
    angular_velocity: Vec  # body frame, rad/s
    angular_acceleration: Vec  # body frame, rad/s^2
    time_ns: int
    collision: CollisionInfo | None
    landed: bool


@dataclass(frozen=True)
class _Yaw:
    """Yaw command: 'rate' (value rad/s), 'angle' (value rad, world), 'forward' (value = offset rad), 'hold'."""

    mode: Literal["rate", "angle", "forward", "hold"]
    value: float = 0.0


def yaw_command(drivetrain: int, yaw_mode: tuple[bool, float]) -> _Yaw:
    """AirSim (drivetrain, YawMode(is_rate, degrees)) -> yaw command; AirSim's rules.

    ForwardOnly points the nose along the velocity, the YawMode angle being an offset; a non-zero
    rate is refused there, as AirSim refuses it.
    """
    is_rate, degrees = yaw_mode
    if not math.isfinite(degrees):
        raise ValueError(f"yaw_or_rate must be finite, got {degrees}")
    if drivetrain == FORWARD_ONLY:
        if is_rate and degrees != 0.0:
            raise ValueError("a yaw rate cannot be combined with DrivetrainType.ForwardOnly")
        return _Yaw("forward", 0.0 if is_rate else math.radians(degrees))
    if drivetrain == MAX_DEGREE_OF_FREEDOM:
        if is_rate:
            return _Yaw("rate", math.radians(degrees)) if degrees != 0.0 else _Yaw("hold")
        return _Yaw("angle", math.radians(degrees))
    raise ValueError(f"unknown drivetrain {drivetrain!r} (0 MaxDegreeOfFreedom, 1 ForwardOnly)")


class _Command:
    """One running command: `finished` retires it (no time passes), `setpoint` drives each step."""

    remaining_ns: int | None = None  # time-limited commands count this down to 0

    def finished(self, vehicle: Multirotor) -> bool:
        return False

    def setpoint(self, vehicle: Multirotor) -> tuple[Vec, _Yaw]:
        return _ZERO, _HOLD


_ZERO = np.zeros(3)
_HOLD = _Yaw("hold")


class _Hover(_Command):
    def finished(self, vehicle: Multirotor) -> bool:
        return vec_norm(vehicle.state.linear_velocity) <= HOVER_REST_SPEED


class _Velocity(_Command):
    def __init__(self, velocity: Vec, duration_ns: int, yaw: _Yaw) -> None:
        self.velocity, self.remaining_ns, self.yaw = velocity, duration_ns, yaw

    def setpoint(self, vehicle: Multirotor) -> tuple[Vec, _Yaw]:
        return self.velocity, self.yaw


class _ToPosition(_Command):
    def __init__(self, goal: Vec, speed: float, timeout_ns: int | None, yaw: _Yaw) -> None:
        self.goal, self.speed, self.remaining_ns, self.yaw = goal, speed, timeout_ns, yaw

    def finished(self, vehicle: Multirotor) -> bool:
        return vec_norm(self.goal - vehicle.state.position) <= POSITION_TOLERANCE

    def setpoint(self, vehicle: Multirotor) -> tuple[Vec, _Yaw]:
        delta = self.goal - vehicle.state.position
        dist = vec_norm(delta)
        # Slow down early enough to brake at half the acceleration limit, so the goal is not overshot.
        speed = min(self.speed, dist / POSITION_TAU, math.sqrt(vehicle.max_accel * dist))
        return delta / dist * speed, self.yaw


class _YawTo(_Command):
    def __init__(self, yaw: float, timeout_ns: int | None) -> None:
        self.yaw, self.remaining_ns = yaw, timeout_ns

    def finished(self, vehicle: Multirotor) -> bool:
        return abs(wrap_angle(self.yaw - vehicle.yaw)) <= 1e-9

    def setpoint(self, vehicle: Multirotor) -> tuple[Vec, _Yaw]:
        return _ZERO, _Yaw("angle", self.yaw)


class _YawRate(_Command):
    def __init__(self, rate: float, duration_ns: int) -> None:
        self.rate, self.remaining_ns = rate, duration_ns

    def setpoint(self, vehicle: Multirotor) -> tuple[Vec, _Yaw]:
        return _ZERO, _Yaw("rate", self.rate)


class _Land(_Command):
    def __init__(self, timeout_ns: int | None) -> None:
        self.remaining_ns = timeout_ns

    def finished(self, vehicle: Multirotor) -> bool:
        return vehicle.state.landed

    def setpoint(self, vehicle: Multirotor) -> tuple[Vec, _Yaw]:
        return np.array([0.0, 0.0, LAND_SPEED]), _HOLD


def _seconds_to_ns(seconds: float, what: str) -> int:
    if not math.isfinite(seconds) or seconds < 0:
        raise ValueError(f"{what} must be a finite number of seconds >= 0, got {seconds}")
    return int(round(seconds * 1e9))


def _timeout_ns(seconds: float) -> int | None:
    if math.isnan(seconds) or seconds < 0:
        raise ValueError(f"timeout must be >= 0 seconds, got {seconds}")
    return None if math.isinf(seconds) else int(round(seconds * 1e9))


def _vector(v: ArrayLike, what: str) -> Vec:
    a = np.asarray(v, dtype=np.float64).reshape(-1)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{what} must be 3 finite numbers, got {np.asarray(v).tolist()}")
    return a


class Multirotor:
    def __init__(
        self,
        world: WorldLike,
        position: ArrayLike,
        yaw: float = 0.0,
        *,
        dt: float = 0.02,
        max_accel: float = 4.0,
        max_yaw_rate_deg: float = 90.0,
        imu_noise_std: float = 0.0,
        seed: int = 0,
        radius: float = 0.5,
        velocity_tau: float = 0.25,
    ) -> None:
        if not (dt > 0 and max_accel > 0 and max_yaw_rate_deg > 0 and radius > 0 and velocity_tau > 0):
            raise ValueError("dt, max_accel, max_yaw_rate_deg, radius and velocity_tau must be > 0")
        self.world = world
        self.dt_ns = int(round(dt * 1e9))
        self.max_accel = float(max_accel)
        self.max_yaw_rate = math.radians(max_yaw_rate_deg)
        self.imu_noise_std = float(imu_noise_std)
        self.radius = float(radius)
        self.velocity_tau = float(velocity_tau)
        self._rng = np.random.default_rng(seed)
        self.on_tick: Callable[[VehicleState], None] | None = None
        self._command: _Command | None = None
        self._roll = self._pitch = 0.0
        self.yaw = float(wrap_angle(yaw))
        self.state = self._still(_vector(position, "position"), time_ns=0, collision=None)

    # ------------------------------------------------------------------ geometry helpers

    def _orientation(self) -> Vec:
        return quat_from_euler(self._roll, self._pitch, self.yaw)

    def body_centre(self, position: ArrayLike) -> Vec:
        return np.asarray(position, dtype=np.float64) - (0.0, 0.0, self.radius + CONTACT_GAP)

    def _still(self, position: Vec, *, time_ns: int, collision: CollisionInfo | None) -> VehicleState:
        """The state of a vehicle standing (or hovering) still at `position` with the current attitude."""
        return VehicleState(position=position, orientation=self._orientation(), linear_velocity=np.zeros(3),
                            linear_acceleration=np.zeros(3), angular_velocity=np.zeros(3),
                            angular_acceleration=np.zeros(3), time_ns=time_ns, collision=collision,
                            landed=self._resting(position))

    def _resting(self, position: Vec) -> bool:
        """Free now, but touching something when lowered by twice the contact gap: it stands on it."""
        lowered = self.body_centre(position) + (0.0, 0.0, 2.0 * CONTACT_GAP)
        return self._hit(position) is None and self.world.collides(lowered, self.radius) is not None

    def _hit(self, position: Vec) -> str | None:
        return self.world.collides(self.body_centre(position), self.radius)

    # ------------------------------------------------------------------ state setters

    def set_pose(self, position: ArrayLike, orientation_xyzw: ArrayLike, ignore_collision: bool = True) -> None:
        """Teleport and stop. ignore_collision=False records a collision when the new pose is inside something."""
        p = _vector(position, "position")
        self._roll, self._pitch, yaw = euler_of(quat_normalize(orientation_xyzw))
        self.yaw = float(wrap_angle(yaw))
        self._command = None
        collision = None if ignore_collision else self.state.collision
        self.state = self._still(p, time_ns=self.state.time_ns, collision=collision)
        if not ignore_collision:
            name = self._hit(p)
            if name is not None:
                self._record_collision(name, p, p, np.zeros(3))

    def set_kinematics(
        self,
        position: ArrayLike | None = None,
        orientation_xyzw: ArrayLike | None = None,
        linear_velocity: ArrayLike | None = None,
        angular_velocity: ArrayLike | None = None,
        ignore_collision: bool = True,
    ) -> None:
        """simSetKinematics: each given part replaces the current one, the velocities zero otherwise.

        The linear velocity is where the next step's velocity tracking starts; the angular velocity
        is reported until the next step, which derives it from the yaw command again."""
        s = self.state
        self.set_pose(
            s.position if position is None else position,
            s.orientation if orientation_xyzw is None else orientation_xyzw,
            ignore_collision,
        )
        v = np.zeros(3) if linear_velocity is None else _vector(linear_velocity, "linear_velocity")
        w = np.zeros(3) if angular_velocity is None else _vector(angular_velocity, "angular_velocity")
        self.state = replace(self.state, linear_velocity=v, angular_velocity=w, landed=self.state.landed and not v.any())

    def clear_collision(self) -> None:
        self.state = replace(self.state, collision=None)

    # ------------------------------------------------------------------ commands

    def move_by_velocity(
        self,
        v: ArrayLike,
        duration_s: float,
        *,
        frame: Literal["world", "body"] = "world",
        drivetrain: int = FORWARD_ONLY,
        yaw_mode: tuple[bool, float] = (True, 0.0),
        blocking: bool = True,
    ) -> None:
        """Fly at velocity v for duration_s. frame="body": v is in the heading frame at the command's start (AirSim)."""
        v = _vector(v, "velocity")
        if frame == "body":
            v = body_to_world(quat_from_euler(0.0, 0.0, self.yaw), v)
        elif frame != "world":
            raise ValueError(f"frame must be 'world' or 'body', got {frame!r}")
        self._start(_Velocity(v, _seconds_to_ns(duration_s, "duration"), yaw_command(drivetrain, yaw_mode)), blocking)

    def move_to_position(
        self,
        position: ArrayLike,
        speed: float,
        *,
        timeout_s: float | None = None,
        drivetrain: int = FORWARD_ONLY,
        yaw_mode: tuple[bool, float] = (True, 0.0),
        blocking: bool = True,
    ) -> None:
        """Fly to `position` at up to `speed`, braking into it; done within POSITION_TOLERANCE.

        timeout_s None: twice the cruise time plus 10 s, ample for the braking tail, so a goal the
        vehicle cannot reach (below its support surface, say) cannot stall the caller forever."""
        if not (math.isfinite(speed) and speed > 0):
            raise ValueError(f"speed must be > 0, got {speed}")
        goal = _vector(position, "position")
        if timeout_s is None:
            timeout_s = 2.0 * vec_norm(goal - self.state.position) / speed + 10.0
        self._start(_ToPosition(goal, float(speed), _timeout_ns(timeout_s), yaw_command(drivetrain, yaw_mode)), blocking)

    def move_to_z(
        self,
        z: float,
        speed: float,
        *,
        timeout_s: float | None = None,
        yaw_mode: tuple[bool, float] = (True, 0.0),
        blocking: bool = True,
    ) -> None:
        x, y, _ = self.state.position
        self.move_to_position(
            (x, y, z), speed, timeout_s=timeout_s, drivetrain=MAX_DEGREE_OF_FREEDOM, yaw_mode=yaw_mode, blocking=blocking
        )

    def rotate_to_yaw(self, yaw_deg: float, *, timeout_s: float = math.inf, blocking: bool = True) -> None:
        """Turn to an absolute heading (degrees) at up to max_yaw_rate; ends exactly on it."""
        if not math.isfinite(yaw_deg):
            raise ValueError(f"yaw must be finite, got {yaw_deg}")
        self._start(_YawTo(float(wrap_angle(math.radians(yaw_deg))), _timeout_ns(timeout_s)), blocking)

    def rotate_by_yaw_rate(self, yaw_rate_deg: float, duration_s: float, *, blocking: bool = True) -> None:
        """Turn at yaw_rate_deg deg/s (clipped to max_yaw_rate) for duration_s."""
        if not math.isfinite(yaw_rate_deg):
            raise ValueError(f"yaw rate must be finite, got {yaw_rate_deg}")
        self._start(_YawRate(math.radians(yaw_rate_deg), _seconds_to_ns(duration_s, "duration")), blocking)

    def takeoff(self, *, timeout_s: float = 20.0, blocking: bool = True) -> None:
        """A landed vehicle climbs TAKEOFF_HEIGHT straight up; a flying one just hovers."""
        if not self.state.landed:
            self.hover(blocking=blocking)
            return
        goal = self.state.position - (0.0, 0.0, TAKEOFF_HEIGHT)
        self._start(_ToPosition(goal, TAKEOFF_SPEED, _timeout_ns(timeout_s), _HOLD), blocking)

    def land(self, *, timeout_s: float = 60.0, blocking: bool = True) -> None:
        """Descend at LAND_SPEED until the body touches what is below (ground, roof, crown): landed=True.

        Any contact while descending counts as the touchdown, not as a collision."""
        self._start(_Land(_timeout_ns(timeout_s)), blocking)

    def hover(self, *, blocking: bool = True) -> None:
        """Stop and hold position and heading; blocking runs until the vehicle is at rest."""
        self._start(_Hover(), blocking)

    def cancel(self) -> None:
        """Drop the running command; the vehicle hovers."""
        self._command = None

    @property
    def busy(self) -> bool:
        return self._active() is not None

    def advance(self, seconds: float) -> None:
        """Run simulated time forward under the running command (hover once it ends or is aborted)."""
        end = self.state.time_ns + _seconds_to_ns(seconds, "time")
        while self.state.time_ns < end:
            self._step_ns(self._step_length(end - self.state.time_ns))

    def wait(self, max_s: float = math.inf) -> None:
        """Run the running command to its end (at most max_s simulated seconds)."""
        end = None if math.isinf(max_s) else self.state.time_ns + _seconds_to_ns(max_s, "max_s")
        while self._active() is not None and (end is None or self.state.time_ns < end):
            self._step_ns(self._step_length(None if end is None else end - self.state.time_ns))

    def _start(self, cmd: _Command, blocking: bool) -> None:
        self._command = cmd
        if blocking:
            while self._active() is cmd:
                self._step_ns(self._step_length(None))

    def _active(self) -> _Command | None:
        """The running command, once a finished or timed-out one has been retired (no time passes)."""
        cmd = self._command
        if cmd is not None and (cmd.remaining_ns == 0 or cmd.finished(self)):
            self._command = None
        return self._command

    # ------------------------------------------------------------------ integration

    def _step_length(self, limit_ns: int | None) -> int:
        """dt, shortened to land on the next 0.1 s tick, the command's end and `limit_ns`."""
        n = min(self.dt_ns, TICK_NS - self.state.time_ns % TICK_NS)
        cmd = self._active()
        if cmd is not None and cmd.remaining_ns is not None:
            n = min(n, cmd.remaining_ns)
        return n if limit_ns is None else min(n, limit_ns)

    def step(self, dt: float) -> None:
        """One integration step of dt seconds under the running command (collision check included)."""
        dt_ns = _seconds_to_ns(dt, "dt")
        if dt_ns > 0:
            self._step_ns(dt_ns)

    def _step_ns(self, dt_ns: int) -> None:
        cmd = self._active()
        v_cmd, yaw_cmd = cmd.setpoint(self) if cmd is not None else (_ZERO, _HOLD)
        dt = dt_ns * 1e-9
        s = self.state

        dv = (v_cmd - s.linear_velocity) * min(1.0, dt / self.velocity_tau)
        dv_norm = vec_norm(dv)
        if dv_norm > self.max_accel * dt:
            dv *= self.max_accel * dt / dv_norm
        v = s.linear_velocity + dv
        if s.landed and v[2] > 0.0:  # the support surface holds a landed vehicle up
            v[2] = 0.0
        yaw_rate = self._yaw_rate(yaw_cmd, v_cmd, dt)

        p = s.position + 0.5 * (s.linear_velocity + v) * dt
        motion = p - s.position
        name, p_free, probe = self._sweep(s.position, p)
        touchdown = name is not None and isinstance(cmd, _Land) and motion[2] > 0.0
        if touchdown:  # rest with the body CONTACT_GAP above what it touched, as on open ground
            p = self._contact(p_free, probe) - (0.0, 0.0, CONTACT_GAP)
            if name == GROUND_NAME:
                p[2] = 0.0  # exactly on the plane, not within the bisection's precision of it
            v, name = np.zeros(3), None
        elif name is not None:
            p, v = p_free, np.zeros(3)

        self.yaw = float(wrap_angle(self.yaw + yaw_rate * dt))
        q = self._orientation()
        w_body = world_to_body(q, (0.0, 0.0, yaw_rate))
        self.state = VehicleState(
            position=p,
            orientation=q,
            linear_velocity=v,
            linear_acceleration=(v - s.linear_velocity) / dt,
            angular_velocity=w_body,
            angular_acceleration=(w_body - s.angular_velocity) / dt,
            time_ns=s.time_ns + dt_ns,
            collision=s.collision,
            landed=touchdown or (s.landed and not np.any(p != s.position)),
        )
        if cmd is not None and cmd.remaining_ns is not None:
            cmd.remaining_ns -= dt_ns
        if name is not None:
            self._record_collision(name, p_free, probe, motion)
            self._command = None
        if self.on_tick is not None and self.state.time_ns % TICK_NS == 0:
            self.on_tick(self.state)

    def _yaw_rate(self, cmd: _Yaw, v_cmd: Vec, dt: float) -> float:
        if cmd.mode == "rate":
            rate = cmd.value
        elif cmd.mode == "angle":
            rate = wrap_angle(cmd.value - self.yaw) / dt
        elif cmd.mode == "forward" and math.hypot(v_cmd[0], v_cmd[1]) > FORWARD_MIN_SPEED:
            rate = wrap_angle(fdlibm.atan2(v_cmd[1], v_cmd[0]) + cmd.value - self.yaw) / dt
        else:
            rate = 0.0
        return float(np.clip(rate, -self.max_yaw_rate, self.max_yaw_rate))

    def _sweep(self, start: Vec, end: Vec) -> tuple[str | None, Vec, Vec]:
        """First collision along start->end, probed every radius/2: (name, last free point, colliding point)."""
        n = max(1, math.ceil(vec_norm(end - start) / (0.5 * self.radius)))
        free = start
        for i in range(1, n + 1):
            probe = start + (end - start) * (i / n)
            name = self._hit(probe)
            if name is not None:
                return name, free, probe
            free = probe
        return None, end, end

    def _contact(self, free: Vec, hit: Vec, iterations: int = 12) -> Vec:
        """Bisect the free->hit segment down to the last free point (~segment / 4096)."""
        for _ in range(iterations):
            mid = 0.5 * (free + hit)
            if self._hit(mid) is None:
                free = mid
            else:
                hit = mid
        return free

    def _record_collision(self, name: str, position: Vec, probe: Vec, motion: Vec) -> None:
        """Contact point and normal: straight down for the ground, else from a ray along the motion.

        A teleport into an obstacle has no motion: its contact point is the body centre and its normal is zero.
        """
        centre, probe_centre = self.body_centre(position), self.body_centre(probe)
        m = vec_norm(motion)
        if name == GROUND_NAME:
            impact = np.array([probe_centre[0], probe_centre[1], 0.0])
            normal = np.array([0.0, 0.0, -1.0])
            depth = max(0.0, float(probe_centre[2]) + self.radius)
        elif m == 0.0:
            impact, normal, depth = probe_centre, np.zeros(3), 0.0
        else:
            direction = motion / m
            t, _, normals, _ = self.world.ray_cast(centre[None, :], direction[None, :])
            reach = float(t[0])
            if math.isfinite(reach):
                impact, normal = centre + direction * reach, np.asarray(normals[0], dtype=np.float64)
                depth = max(0.0, self.radius - (reach - vec_dot(probe_centre - centre, direction)))
            else:  # a grazing contact the centre ray misses: the probe point and the reversed motion
                impact, normal, depth = probe_centre, -direction, 0.0
        info = CollisionInfo(name, position.copy(), impact, normal, depth, self.state.time_ns)
        self.state = replace(self.state, collision=info)

    # ------------------------------------------------------------------ sensors

    def imu(self) -> dict:
        """IMU in the body frame: angular_velocity (rad/s) and specific force linear_acceleration
        (m/s^2, (0, 0, -g) at rest, as AirSim's), plus the orientation; seeded Gaussian noise of
        imu_noise_std on both vectors."""
        s = self.state
        gyro = s.angular_velocity.copy()
        accel = world_to_body(s.orientation, s.linear_acceleration - (0.0, 0.0, GRAVITY))
        if self.imu_noise_std > 0:
            gyro = gyro + self._rng.normal(0.0, self.imu_noise_std, 3)
            accel = accel + self._rng.normal(0.0, self.imu_noise_std, 3)
        return {
            "time_ns": s.time_ns,
            "orientation": s.orientation.copy(),
            "angular_velocity": gyro,
            "linear_acceleration": accel,
        }
