"""The embedded simulator's AirSim RPC server: the method subset the toolkit and TravelUAV use.

Wire names, argument order and struct fields are those of the public client (`cosysairsim`,
AirSim 1.8.1 alike): structs travel as maps of their field names (x_val.., w_val, position...).

Time is simulated and lock-step. A motion call (takeoff, land, hover, moveBy*, moveTo*, rotate*)
runs the simulation until the command ends and only then replies, so `.join()` on the client's
future returns with the motion done; a 5 s command takes milliseconds. While paused (simPause(True))
a motion call only installs its command and replies at once: `simContinueForTime(s)` then runs s
seconds under it (and stays paused, as AirSim), and `simPause(False)` runs a still pending command
to its end before replying. A new motion command replaces a pending one; cancelLastTask drops it.
Nothing moves between calls.

Positions are world NED metres (the vehicle starts at `start_position`, not at the origin of an
own frame). Motion needs enableApiControl(True), as AirSim refuses it otherwise.
Images: Scene/Segmentation compressed -> PNG (decodes to the true colours), uncompressed -> raw
H*W*3 bytes in BGR order; depth with pixels_as_float -> image_data_float (flat, row-major,
metres; sky 65504); depth without -> the TravelUAV uint8 encoding (0..100 m -> 0..255) on 3
channels, PNG or raw. Camera names: the settings table's, plus AirSim's defaults ("0"/"front_center",
"1"/"front_right", "2"/"front_left" all look forward -> FrontCamera; "3"/"bottom_center" ->
DownCamera; "4"/"back_center" -> RearCamera).
"""

from __future__ import annotations

import argparse
import ipaddress
import math
import re
import sys
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from aerialvla.kernel.depth import encode_depth_uint8
from aerialvla.kernel.geometry import quat_from_euler, quat_normalize, yaw_of
from aerialvla.sim.cameras import CameraSpec, camera_table_from_settings, read_settings
from aerialvla.sim.catalogue import object_from_asset
from aerialvla.sim.render import DEPTH_PERSPECTIVE, DEPTH_PLANAR, SUPPORTED_IMAGE_TYPES, camera_pose, render
from aerialvla.sim.rpc import RpcError, RpcServer
from aerialvla.sim.vehicle import MAX_SPEED, CollisionInfo, Multirotor
from aerialvla.sim.world import World

DEFAULT_PORT = 41451
SERVER_VERSION = 4  # cosysairsim's getMinRequiredServerVersion() is 4 (AirSim 1.8.1's is 1)
MIN_CLIENT_VERSION = 1  # AirSim 1.8.1's getClientVersion() is 1, cosysairsim's 4
MAX_COMMAND_S = 600.0  # simulated seconds one call may run: durations above are refused, timeouts clipped
MAX_ABS = 1e9  # larger numbers are refused: no map, speed or angle needs them, and float maths stays far from overflow
# With speeds bounded by the vehicle's MAX_SPEED, MAX_COMMAND_S bounds the wall time one call holds
# the world: a 600 s flight at 20 m/s took 7 s on CityBlocks, 10 s on ForestPark (a loaded 2-core
# machine), well inside a client's timeout.
# Poses and goals may lie this far beyond the map's square (and below ground): a benchmark episode's
# 200 steps of at most 5 m can take the vehicle there, and DAgger puts it back where it flew.
MAP_MARGIN_M = 1000.0
MAX_ALTITUDE_M = 2000.0  # and no higher (the tallest building is 120 m; an episode climbs 1000 m at most)
MAX_IMAGE_REQUESTS = 32  # per simGetImages call: each is rendered and encoded while the world is held
HOME_GEO = (47.641468, -122.140165, 122.0)  # AirSim's default home (lat, lon deg, alt m)
_EARTH_RADIUS_M = 6378137.0
_IMU_NAMES = ("", "Imu")
_DEPTH_TYPES = (DEPTH_PLANAR, DEPTH_PERSPECTIVE)
_AIRSIM_CAMERAS = {
    "0": "FrontCamera", "front_center": "FrontCamera",
    "1": "FrontCamera", "front_right": "FrontCamera",
    "2": "FrontCamera", "front_left": "FrontCamera",
    "3": "DownCamera", "bottom_center": "DownCamera",
    "4": "RearCamera", "back_center": "RearCamera",
}


# ---------------------------------------------------------------------- wire values in

def _number(x: Any, what: str, *, finite: bool = True) -> float:
    """A wire number (int or float, not bool); finite=False lets NaN and infinities through."""
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        raise RpcError(f"{what} must be a number, got {type(x).__name__}")
    v = float(x)
    if finite and not math.isfinite(v):
        raise RpcError(f"{what} must be finite, got {v}")
    if math.isfinite(v) and abs(v) > MAX_ABS:
        raise RpcError(f"{what} must be within +-{MAX_ABS:g}, got {v}")
    return v


def _duration(x: Any, what: str) -> float:
    v = _number(x, what)
    if not 0.0 <= v <= MAX_COMMAND_S:
        raise RpcError(f"{what} must be in [0, {MAX_COMMAND_S:g}] s of simulated time, got {v}")
    return v


def _timeout(x: Any) -> float:
    """Any timeout >= 0 (AirSim's default is 3e38), clipped to MAX_COMMAND_S."""
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        raise RpcError(f"timeout_sec must be a number, got {type(x).__name__}")
    v = float(x)
    if math.isnan(v) or v < 0:
        raise RpcError(f"timeout_sec must be >= 0, got {v}")
    return min(v, MAX_COMMAND_S)


def _bool(x: Any, what: str) -> bool:
    if not isinstance(x, bool):
        raise RpcError(f"{what} must be a bool, got {type(x).__name__}")
    return x


def _str(x: Any, what: str) -> str:
    if not isinstance(x, str):
        raise RpcError(f"{what} must be a string, got {type(x).__name__}")
    return x


def _struct(x: Any, what: str) -> dict:
    if not isinstance(x, dict):
        raise RpcError(f"{what} must be a map of fields, got {type(x).__name__}")
    return x


def _vec3_in(x: Any, what: str) -> np.ndarray:
    """Vector3r map -> array; NaN allowed (AirSim's 'leave unchanged'), infinities not."""
    m = _struct(x, what)
    out = np.array([_number(m.get(k), f"{what}.{k}", finite=False) for k in ("x_val", "y_val", "z_val")])
    if np.any(np.isinf(out)):
        raise RpcError(f"{what} must not be infinite")
    return out


def _quat_in(x: Any, what: str) -> np.ndarray:
    m = _struct(x, what)
    out = np.array([_number(m.get(k), f"{what}.{k}", finite=False) for k in ("x_val", "y_val", "z_val", "w_val")])
    if np.any(np.isinf(out)):
        raise RpcError(f"{what} must not be infinite")
    return out


def _yaw_mode_in(x: Any) -> tuple[bool, float]:
    m = _struct(x, "yaw_mode")
    return _bool(m.get("is_rate"), "yaw_mode.is_rate"), _number(m.get("yaw_or_rate"), "yaw_mode.yaw_or_rate")


def _drivetrain_in(x: Any) -> int:
    if isinstance(x, bool) or not isinstance(x, int) or x not in (0, 1):
        raise RpcError(f"drivetrain must be 0 (MaxDegreeOfFreedom) or 1 (ForwardOnly), got {x!r}")
    return x


def _flyable(v: np.ndarray, what: str) -> np.ndarray:
    """A velocity the vehicle model can fly: at most MAX_SPEED m/s."""
    speed = float(np.linalg.norm(v))
    if speed > MAX_SPEED:
        raise RpcError(f"{what} is {speed:g} m/s; the vehicle flies at most {MAX_SPEED:g} m/s")
    return v


# ---------------------------------------------------------------------- wire values out

def _vec3(v: Any) -> dict[str, float]:
    x, y, z = (float(c) for c in v)
    return {"x_val": x, "y_val": y, "z_val": z}


def _quat(q: Any) -> dict[str, float]:
    x, y, z, w = (float(c) for c in q)
    return {"w_val": w, "x_val": x, "y_val": y, "z_val": z}


def _pose(position: Any, orientation: Any) -> dict[str, dict[str, float]]:
    return {"position": _vec3(position), "orientation": _quat(orientation)}


def _collision(info: CollisionInfo | None, position: np.ndarray) -> dict[str, Any]:
    if info is None:
        return {"has_collided": False, "normal": _vec3((0, 0, 0)), "impact_point": _vec3((0, 0, 0)),
                "position": _vec3(position), "penetration_depth": 0.0, "time_stamp": 0,
                "object_name": "", "object_id": -1}
    return {"has_collided": True, "normal": _vec3(info.normal), "impact_point": _vec3(info.impact_point),
            "position": _vec3(info.position), "penetration_depth": float(info.penetration_depth),
            "time_stamp": int(info.time_ns), "object_name": info.object_name, "object_id": -1}


def geo_point(position: np.ndarray) -> dict[str, float]:
    """NED offset from home -> latitude/longitude/altitude on a local sphere (AirSim's flat-earth approximation)."""
    lat0, lon0, alt0 = HOME_GEO
    lat = lat0 + math.degrees(position[0] / _EARTH_RADIUS_M)
    lon = lon0 + math.degrees(position[1] / (_EARTH_RADIUS_M * math.cos(math.radians(lat0))))
    return {"latitude": lat, "longitude": lon, "altitude": alt0 - float(position[2])}


def _encode(rgb: np.ndarray, compress: bool) -> bytes:
    """RGB uint8 HxWx3 -> PNG (colours preserved) or raw bytes in BGR order, as AirSim sends."""
    bgr = np.ascontiguousarray(rgb[..., ::-1])
    if not compress:
        return bgr.tobytes()
    ok, buf = cv2.imencode(".png", bgr)
    if not ok:
        raise RpcError(f"PNG encoding failed for an image of shape {rgb.shape}")
    return buf.tobytes()


def find_start(world: World, *, clearance: float = 3.0, step: float = 2.0) -> np.ndarray:
    """Nearest ground point to the map centre (rings of `step` m) with `clearance` m free around the body."""
    r = 0.0
    while r <= world.half_extent:
        n = max(1, int(2 * math.pi * r / step))
        a = 2 * math.pi * np.arange(n) / n
        pts = np.stack([r * np.cos(a), r * np.sin(a), np.full(n, -1.0)], axis=1)
        free = np.nonzero(world.clearance(pts) >= clearance)[0]
        if free.size:
            x, y, _ = pts[free[0]]
            return np.array([x, y, 0.0])
        r += step
    raise ValueError(f"map {world.name!r} has no free ground point with {clearance} m clearance")


# ---------------------------------------------------------------------- the API

class AirSimApi:
    """AirSim RPC methods over one World and one Multirotor; every call holds one lock."""

    def __init__(
        self,
        world: World,
        cameras: dict[str, CameraSpec],
        *,
        vehicle_name: str = "Drone_1",
        start_position: np.ndarray | None = None,
        start_yaw: float = 0.0,
        imu_noise_std: float = 0.0,
        seed: int = 0,
    ) -> None:
        self.world = world
        self.cameras = cameras
        self.vehicle_name = vehicle_name
        self.start_position = find_start(world) if start_position is None else np.asarray(start_position, float)
        self.start_yaw = float(start_yaw)
        self.vehicle = Multirotor(world, self.start_position, self.start_yaw, imu_noise_std=imu_noise_std, seed=seed)
        self.lock = threading.RLock()
        self.paused = False
        self.api_control = False
        self.armed = False

    def handlers(self) -> dict[str, Callable[..., Any]]:
        """Wire method name -> handler; all but the stateless three hold the lock, so a ping
        answers even while another connection's motion command is being simulated."""
        stateless = {
            "ping": self.ping, "getServerVersion": self.get_server_version,
            "getMinRequiredClientVersion": self.get_min_required_client_version,
        }
        stateful = {
            "enableApiControl": self.enable_api_control, "isApiControlEnabled": self.is_api_control_enabled,
            "armDisarm": self.arm_disarm, "reset": self.reset, "simPause": self.sim_pause,
            "simIsPaused": self.sim_is_paused, "simContinueForTime": self.sim_continue_for_time,
            "simGetVehiclePose": self.sim_get_vehicle_pose, "simSetVehiclePose": self.sim_set_vehicle_pose,
            "simSetKinematics": self.sim_set_kinematics, "simGetGroundTruthKinematics": self.sim_get_kinematics,
            "getMultirotorState": self.get_multirotor_state, "simGetCollisionInfo": self.sim_get_collision_info,
            "getImuData": self.get_imu_data, "simGetObjectPose": self.sim_get_object_pose,
            "simListSceneObjects": self.sim_list_scene_objects, "simSpawnObject": self.sim_spawn_object,
            "simDestroyObject": self.sim_destroy_object,
            "takeoff": self.takeoff, "land": self.land, "hover": self.hover,
            "moveByVelocity": self.move_by_velocity, "moveByVelocityBodyFrame": self.move_by_velocity_body_frame,
            "moveToZ": self.move_to_z, "moveToPosition": self.move_to_position, "rotateToYaw": self.rotate_to_yaw,
            "rotateByYawRate": self.rotate_by_yaw_rate, "cancelLastTask": self.cancel_last_task,
            "simGetImages": self.sim_get_images, "simGetImage": self.sim_get_image,
        }
        return stateless | {name: self._locked(fn) for name, fn in stateful.items()}

    def _locked(self, fn: Callable[..., Any]) -> Callable[..., Any]:
        def call(*args: Any) -> Any:
            with self.lock:
                return fn(*args)

        call.__name__ = fn.__name__
        return call

    def _vehicle(self, name: Any) -> Multirotor:
        if _str(name, "vehicle_name") not in ("", self.vehicle_name):
            raise RpcError(f"unknown vehicle {name!r}; this simulator flies {self.vehicle_name!r}")
        return self.vehicle

    def _controlled(self, name: Any) -> Multirotor:
        vehicle = self._vehicle(name)
        if not self.api_control:
            raise RpcError("vehicle cannot be controlled because it is not in API control mode (enableApiControl)")
        return vehicle

    def _on_map(self, position: np.ndarray, what: str, axes: str = "xyz") -> np.ndarray:
        """`position` when its `axes` lie on the map: x and y within MAP_MARGIN_M of its square, z
        from MAX_ALTITUDE_M up to MAP_MARGIN_M below ground; else an RpcError. A pose or goal far
        off the map is no flight this world serves."""
        half = self.world.half_extent + MAP_MARGIN_M
        bounds = {"x": (-half, half), "y": (-half, half), "z": (-MAX_ALTITUDE_M, MAP_MARGIN_M)}
        for axis, value in zip("xyz", position):
            low, high = bounds[axis]
            if axis in axes and not low <= value <= high:
                raise RpcError(f"{what} {axis} = {value:g} m is off the map {self.world.name!r} (x and y within "
                               f"+-{half:g} m, z within [{-MAX_ALTITUDE_M:g}, {MAP_MARGIN_M:g}] m)")
        return position

    # -------------------------------------------------------------- session

    def ping(self) -> bool:
        return True

    def get_server_version(self) -> int:
        return SERVER_VERSION

    def get_min_required_client_version(self) -> int:
        return MIN_CLIENT_VERSION

    def enable_api_control(self, is_enabled: Any, vehicle_name: Any = "") -> None:
        self._vehicle(vehicle_name)
        self.api_control = _bool(is_enabled, "is_enabled")

    def is_api_control_enabled(self, vehicle_name: Any = "") -> bool:
        self._vehicle(vehicle_name)
        return self.api_control

    def arm_disarm(self, arm: Any, vehicle_name: Any = "") -> bool:
        self._vehicle(vehicle_name)
        self.armed = _bool(arm, "arm")
        return True

    def reset(self) -> None:
        """Back to the start pose at rest, collision cleared, API control and arming off (AirSim); the clock runs on."""
        self.vehicle.set_pose(self.start_position, quat_from_euler(0.0, 0.0, self.start_yaw), True)
        self.api_control = self.armed = False

    def sim_pause(self, is_paused: Any) -> None:
        paused = _bool(is_paused, "is_paused")
        if self.paused and not paused:
            self.vehicle.wait(MAX_COMMAND_S)
        self.paused = paused

    def sim_is_paused(self) -> bool:
        return self.paused

    def sim_continue_for_time(self, seconds: Any) -> None:
        self.vehicle.advance(_duration(seconds, "seconds"))

    # -------------------------------------------------------------- state

    def sim_get_vehicle_pose(self, vehicle_name: Any = "") -> dict:
        s = self._vehicle(vehicle_name).state
        return _pose(s.position, s.orientation)

    def sim_set_vehicle_pose(self, pose: Any, ignore_collision: Any, vehicle_name: Any = "") -> None:
        vehicle = self._vehicle(vehicle_name)
        p = _struct(pose, "pose")
        position = _vec3_in(p.get("position"), "pose.position")
        orientation = _quat_in(p.get("orientation"), "pose.orientation")
        ignore = _bool(ignore_collision, "ignore_collision")
        cur = vehicle.state
        position = self._on_map(np.where(np.isnan(position), cur.position, position), "pose.position")
        orientation = cur.orientation if np.any(np.isnan(orientation)) else _unit(orientation)
        vehicle.set_pose(position, orientation, ignore)

    def sim_set_kinematics(self, state: Any, ignore_collision: Any, vehicle_name: Any = "") -> None:
        """Fields missing from the map keep the current value (position, orientation) or become zero (velocities)."""
        vehicle = self._vehicle(vehicle_name)
        m = _struct(state, "state")
        ignore = _bool(ignore_collision, "ignore_collision")
        cur = vehicle.state
        position = cur.position
        if "position" in m:
            position = _vec3_in(m["position"], "state.position")
            position = self._on_map(np.where(np.isnan(position), cur.position, position), "state.position")
        orientation = cur.orientation
        if "orientation" in m:
            q = _quat_in(m["orientation"], "state.orientation")
            orientation = cur.orientation if np.any(np.isnan(q)) else _unit(q)
        velocities = {}
        for key in ("linear_velocity", "angular_velocity"):
            if key in m:
                v = _vec3_in(m[key], f"state.{key}")
                if np.any(np.isnan(v)):
                    raise RpcError(f"state.{key} must not be NaN")
                velocities[key] = _flyable(v, f"state.{key}") if key == "linear_velocity" else v
        vehicle.set_kinematics(position, orientation, ignore_collision=ignore, **velocities)

    def _kinematics(self) -> dict:
        s = self.vehicle.state
        return {"position": _vec3(s.position), "orientation": _quat(s.orientation),
                "linear_velocity": _vec3(s.linear_velocity), "angular_velocity": _vec3(s.angular_velocity),
                "linear_acceleration": _vec3(s.linear_acceleration),
                "angular_acceleration": _vec3(s.angular_acceleration)}

    def sim_get_kinematics(self, vehicle_name: Any = "") -> dict:
        self._vehicle(vehicle_name)
        return self._kinematics()

    def get_multirotor_state(self, vehicle_name: Any = "") -> dict:
        s = self._vehicle(vehicle_name).state
        return {
            "collision": _collision(s.collision, s.position),
            "kinematics_estimated": self._kinematics(),
            "gps_location": geo_point(s.position),
            "timestamp": int(s.time_ns),
            "landed_state": 0 if s.landed else 1,  # LandedState.Landed / Flying
            "rc_data": {"timestamp": 0, "pitch": 0.0, "roll": 0.0, "throttle": 0.0, "yaw": 0.0,
                        **{f"switch{i}": 0 for i in range(1, 9)}, "is_initialized": False, "is_valid": False},
            "ready": True, "ready_message": "", "can_arm": True,
        }

    def sim_get_collision_info(self, vehicle_name: Any = "") -> dict:
        s = self._vehicle(vehicle_name).state
        return _collision(s.collision, s.position)

    def get_imu_data(self, imu_name: Any = "", vehicle_name: Any = "") -> dict:
        vehicle = self._vehicle(vehicle_name)
        if _str(imu_name, "imu_name") not in _IMU_NAMES:
            raise RpcError(f"unknown IMU {imu_name!r}; known: {list(_IMU_NAMES)}")
        imu = vehicle.imu()
        return {"time_stamp": int(imu["time_ns"]), "orientation": _quat(imu["orientation"]),
                "angular_velocity": _vec3(imu["angular_velocity"]),
                "linear_acceleration": _vec3(imu["linear_acceleration"])}

    def sim_get_object_pose(self, object_name: Any, ned: Any = True) -> dict:
        """World pose of a scene object or static item; all-NaN for an unknown name, as AirSim."""
        name = _str(object_name, "object_name")
        if not _bool(ned, "ned"):
            raise RpcError("only NED poses are served (ned=True)")
        pose = self.world.object_pose(name)
        if pose is None:
            return _pose((math.nan,) * 3, (math.nan,) * 4)
        return _pose(*pose)

    def sim_list_scene_objects(self, name_regex: Any = ".*") -> list[str]:
        regex = _str(name_regex, "name_regex")
        try:
            return self.world.list_objects(regex)
        except re.error as e:
            raise RpcError(f"bad name_regex {regex!r}: {e}") from None

    def sim_spawn_object(self, object_name: Any, asset_name: Any, pose: Any, scale: Any,
                         physics_enabled: Any = False, is_blueprint: Any = False) -> str:
        """Spawn a catalogue object: asset "<colour>_<category>" ("red_pickup_truck") or "<category>"
        (its first colour), standing at pose.position with pose's yaw (snapped to 90 degrees by the
        catalogue). Only unit scale and no physics are served; the name must be new."""
        name = _str(object_name, "object_name")
        asset = _str(asset_name, "asset_name")
        p = _struct(pose, "pose")
        position = _vec3_in(p.get("position"), "pose.position")
        orientation = _unit(_quat_in(p.get("orientation"), "pose.orientation"))
        if np.any(np.isnan(position)):
            raise RpcError("pose.position must not be NaN")
        self._on_map(position, "pose.position")
        if _vec3_in(scale, "scale").tolist() != [1.0, 1.0, 1.0]:
            raise RpcError("only scale (1, 1, 1) is served")
        if _bool(physics_enabled, "physics_enabled"):
            raise RpcError("physics_enabled=True is not served (objects are static)")
        _bool(is_blueprint, "is_blueprint")
        try:
            self.world.spawn_object(object_from_asset(name, asset, position, yaw_of(orientation)))
        except ValueError as e:
            raise RpcError(str(e)) from None
        return name

    def sim_destroy_object(self, object_name: Any) -> bool:
        return self.world.destroy_object(_str(object_name, "object_name"))

    # -------------------------------------------------------------- motion

    def _run(self, start: Callable[[bool], None]) -> bool:
        """Start a motion with blocking unless paused (see the module doc); AirSim's calls return True."""
        start(not self.paused)
        return True

    def takeoff(self, timeout_sec: Any = 20, vehicle_name: Any = "") -> bool:
        vehicle = self._controlled(vehicle_name)
        timeout = _timeout(timeout_sec)
        return self._run(lambda b: vehicle.takeoff(timeout_s=timeout, blocking=b))

    def land(self, timeout_sec: Any = 60, vehicle_name: Any = "") -> bool:
        vehicle = self._controlled(vehicle_name)
        timeout = _timeout(timeout_sec)
        return self._run(lambda b: vehicle.land(timeout_s=timeout, blocking=b))

    def hover(self, vehicle_name: Any = "") -> bool:
        vehicle = self._controlled(vehicle_name)
        return self._run(lambda b: vehicle.hover(blocking=b))

    def _move_by_velocity(self, frame: str, vx: Any, vy: Any, vz: Any, duration: Any, drivetrain: Any,
                          yaw_mode: Any, vehicle_name: Any) -> bool:
        vehicle = self._controlled(vehicle_name)
        v = _flyable(np.array([_number(vx, "vx"), _number(vy, "vy"), _number(vz, "vz")]), "the velocity (vx, vy, vz)")
        d, dt, ym = _duration(duration, "duration"), _drivetrain_in(drivetrain), _yaw_mode_in(yaw_mode)
        return self._run(lambda b: vehicle.move_by_velocity(
            v, d, frame=frame, drivetrain=dt, yaw_mode=ym, blocking=b))

    def move_by_velocity(self, vx: Any, vy: Any, vz: Any, duration: Any, drivetrain: Any = 0,
                         yaw_mode: Any = None, vehicle_name: Any = "") -> bool:
        return self._move_by_velocity("world", vx, vy, vz, duration, drivetrain, _default_yaw(yaw_mode), vehicle_name)

    def move_by_velocity_body_frame(self, vx: Any, vy: Any, vz: Any, duration: Any, drivetrain: Any = 0,
                                    yaw_mode: Any = None, vehicle_name: Any = "") -> bool:
        return self._move_by_velocity("body", vx, vy, vz, duration, drivetrain, _default_yaw(yaw_mode), vehicle_name)

    def move_to_position(self, x: Any, y: Any, z: Any, velocity: Any, timeout_sec: Any = 3e38, drivetrain: Any = 0,
                         yaw_mode: Any = None, lookahead: Any = -1, adaptive_lookahead: Any = 1,
                         vehicle_name: Any = "") -> bool:
        """lookahead and adaptive_lookahead are AirSim path-follower tuning: checked as numbers, not used."""
        vehicle = self._controlled(vehicle_name)
        goal = self._on_map(np.array([_number(x, "x"), _number(y, "y"), _number(z, "z")]), "the goal")
        speed, timeout = _speed(velocity), _timeout(timeout_sec)
        dt, ym = _drivetrain_in(drivetrain), _yaw_mode_in(_default_yaw(yaw_mode))
        _number(lookahead, "lookahead")
        _number(adaptive_lookahead, "adaptive_lookahead")
        return self._run(lambda b: vehicle.move_to_position(
            goal, speed, timeout_s=timeout, drivetrain=dt, yaw_mode=ym, blocking=b))

    def move_to_z(self, z: Any, velocity: Any, timeout_sec: Any = 3e38, yaw_mode: Any = None, lookahead: Any = -1,
                  adaptive_lookahead: Any = 1, vehicle_name: Any = "") -> bool:
        vehicle = self._controlled(vehicle_name)
        zz, speed, timeout = _number(z, "z"), _speed(velocity), _timeout(timeout_sec)
        self._on_map(np.array([0.0, 0.0, zz]), "the goal", axes="z")
        ym = _yaw_mode_in(_default_yaw(yaw_mode))
        _number(lookahead, "lookahead")
        _number(adaptive_lookahead, "adaptive_lookahead")
        return self._run(lambda b: vehicle.move_to_z(zz, speed, timeout_s=timeout, yaw_mode=ym, blocking=b))

    def rotate_to_yaw(self, yaw: Any, timeout_sec: Any = 3e38, margin: Any = 5, vehicle_name: Any = "") -> bool:
        """The turn ends exactly on `yaw` (degrees); `margin` is checked as a number, not needed."""
        vehicle = self._controlled(vehicle_name)
        target, timeout = _number(yaw, "yaw"), _timeout(timeout_sec)
        _number(margin, "margin")
        return self._run(lambda b: vehicle.rotate_to_yaw(target, timeout_s=timeout, blocking=b))

    def rotate_by_yaw_rate(self, yaw_rate: Any, duration: Any, vehicle_name: Any = "") -> bool:
        vehicle = self._controlled(vehicle_name)
        rate, d = _number(yaw_rate, "yaw_rate"), _duration(duration, "duration")
        return self._run(lambda b: vehicle.rotate_by_yaw_rate(rate, d, blocking=b))

    def cancel_last_task(self, vehicle_name: Any = "") -> None:
        self._vehicle(vehicle_name).cancel()

    # -------------------------------------------------------------- images

    def _camera(self, name: Any) -> CameraSpec:
        name = _str(name, "camera_name")
        spec = self.cameras.get(name) or self.cameras.get(_AIRSIM_CAMERAS.get(name, ""))
        if spec is None:
            raise RpcError(f"unknown camera {name!r}; cameras: {sorted(self.cameras)} "
                           f"and AirSim's {sorted(_AIRSIM_CAMERAS)}")
        return spec

    def sim_get_images(self, requests: Any, vehicle_name: Any = "", external: Any = False) -> list[dict]:
        """`external` is AirSim 1.8.1's third argument (cosysairsim sends two): only vehicle cameras are served."""
        vehicle = self._vehicle(vehicle_name)
        if _bool(external, "external"):
            raise RpcError("external cameras are not served (external=False)")
        if not isinstance(requests, list):
            raise RpcError(f"requests must be an array of ImageRequest, got {type(requests).__name__}")
        if len(requests) > MAX_IMAGE_REQUESTS:
            raise RpcError(f"{len(requests)} image requests in one call; at most {MAX_IMAGE_REQUESTS} are served")
        parsed = [_image_request(r, i) for i, r in enumerate(requests)]
        specs = [self._camera(r["camera_name"]) for r in parsed]
        s = vehicle.state
        images: dict[str, dict[int, np.ndarray]] = {}
        for spec in dict.fromkeys(specs):  # one render per camera for all its requested types
            types = [r["image_type"] for r, sp in zip(parsed, specs) if sp is spec]
            images[spec.name] = render(self.world, s.position, s.orientation, spec, types)
        return [self._response(r, spec, images[spec.name][r["image_type"]], s.position, s.orientation, s.time_ns)
                for r, spec in zip(parsed, specs)]

    def _response(self, req: dict, spec: CameraSpec, image: np.ndarray, position: np.ndarray,
                  orientation: np.ndarray, time_ns: int) -> dict:
        cam_pos, cam_q = camera_pose(position, orientation, spec)
        kind = req["image_type"]
        data_float: list[float] = []
        data_uint8 = b""
        if req["pixels_as_float"]:
            data_float = image.astype(np.float32).ravel().tolist()
        elif kind in _DEPTH_TYPES:
            data_uint8 = _encode(np.repeat(encode_depth_uint8(image)[..., None], 3, axis=2), req["compress"])
        else:
            data_uint8 = _encode(image, req["compress"])
        return {
            "image_data_uint8": data_uint8, "image_data_float": data_float,
            "camera_position": _vec3(cam_pos), "camera_orientation": _quat(cam_q),
            "time_stamp": int(time_ns), "message": "", "pixels_as_float": req["pixels_as_float"],
            "compress": req["compress"], "width": spec.width, "height": spec.height, "image_type": kind,
            "annotation_name": req["annotation_name"], "camera_name": spec.name,
        }

    def sim_get_image(self, camera_name: Any, image_type: Any, vehicle_name: Any = "",
                      annotation_name: Any = "") -> bytes:
        """One image as PNG bytes (depth in the TravelUAV uint8 encoding)."""
        req = {"camera_name": camera_name, "image_type": image_type, "pixels_as_float": False, "compress": True,
               "annotation_name": annotation_name}
        return self.sim_get_images([req], vehicle_name)[0]["image_data_uint8"]


def _image_request(x: Any, i: int) -> dict:
    m = _struct(x, f"requests[{i}]")
    kind = m.get("image_type")
    if isinstance(kind, bool) or not isinstance(kind, int) or kind not in SUPPORTED_IMAGE_TYPES:
        raise RpcError(f"requests[{i}].image_type {kind!r} is not served; served: {list(SUPPORTED_IMAGE_TYPES)} "
                       "(Scene, DepthPlanar, DepthPerspective, Segmentation)")
    req = {
        "camera_name": _str(m.get("camera_name"), f"requests[{i}].camera_name"),
        "image_type": kind,
        "pixels_as_float": _bool(m.get("pixels_as_float", False), f"requests[{i}].pixels_as_float"),
        "compress": _bool(m.get("compress", True), f"requests[{i}].compress"),
        "annotation_name": _str(m.get("annotation_name", ""), f"requests[{i}].annotation_name"),
    }
    if req["pixels_as_float"] and kind not in _DEPTH_TYPES:
        raise RpcError(f"requests[{i}]: pixels_as_float is served for depth images only (types 1, 2)")
    return req


def _default_yaw(yaw_mode: Any) -> Any:
    return {"is_rate": True, "yaw_or_rate": 0.0} if yaw_mode is None else yaw_mode


def _speed(x: Any) -> float:
    v = _number(x, "velocity")
    if not 0 < v <= MAX_SPEED:
        raise RpcError(f"velocity must be > 0 m/s and at most {MAX_SPEED:g} (the vehicle's top speed), got {v}")
    return v


def _unit(q: np.ndarray) -> np.ndarray:
    try:
        return quat_normalize(q)
    except ValueError as e:
        raise RpcError(str(e)) from None


# ---------------------------------------------------------------------- serving

class SimServer:
    """An AirSimApi behind an RpcServer; `start()` serves on a thread (tests), `serve_forever()` blocks."""

    def __init__(self, world: World, *, port: int = DEFAULT_PORT, host: str = "127.0.0.1",
                 settings_path: Path | None = None, **api_kwargs: Any) -> None:
        settings = read_settings(settings_path)
        cameras = camera_table_from_settings(settings)  # checks the shape: a first vehicle is there
        self.api = AirSimApi(world, cameras, vehicle_name=next(iter(settings["Vehicles"])), **api_kwargs)
        self.rpc = RpcServer(self.api.handlers(), host, port)

    @property
    def address(self) -> tuple[str, int]:
        return self.rpc.address

    def start(self) -> SimServer:
        self.rpc.start()
        return self

    def serve_forever(self) -> None:
        self.rpc.serve_forever()

    def close(self) -> None:
        self.rpc.close()

    def __enter__(self) -> SimServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def serve(map_name: str, *, port: int = DEFAULT_PORT, host: str = "127.0.0.1",
          settings_path: Path | None = None, exit_with_stdin: bool = False) -> None:
    """Build `map_name` and serve it until interrupted; prints "serving <map> on host:port" once
    listening. `exit_with_stdin`: also stop when stdin reaches its end (the parent process that
    started this server died or closed the pipe), so no server outlives its evaluation worker."""
    from aerialvla.sim.maps import build_world

    server = SimServer(build_world(map_name), port=port, host=host, settings_path=settings_path)
    bound_host, bound_port = server.address
    if exit_with_stdin:
        def watch() -> None:
            while sys.stdin.buffer.read(65536):
                pass
            server.close()

        threading.Thread(target=watch, name="stdin-watch", daemon=True).start()
    print(f"serving {map_name} on {bound_host}:{bound_port}", flush=True)
    if not ipaddress.ip_address(bound_host).is_loopback:
        print(f"warning: {bound_host}:{bound_port} is reachable from other machines and the AirSim protocol has no "
              "authentication: anyone who reaches it can drive the vehicle and hold the simulator", file=sys.stderr,
              flush=True)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.close()


def main_serve(map_name: str, port: int, host: str, settings: Path | None) -> None:
    serve(map_name, port=port, host=host, settings_path=settings)


def _main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m aerialvla.sim.server", description=__doc__.split("\n\n")[0])
    ap.add_argument("--map", required=True, help="map name, e.g. CityBlocks")
    ap.add_argument("--port", type=int, default=DEFAULT_PORT)
    ap.add_argument("--host", default="127.0.0.1", help="bind address (loopback unless given)")
    ap.add_argument("--settings", type=Path, default=None, help="AirSim settings.json for the camera table")
    ap.add_argument("--exit-with-stdin", action="store_true", help="stop when stdin closes (a parent's pipe)")
    args = ap.parse_args(argv)
    serve(args.map, port=args.port, host=args.host, settings_path=args.settings, exit_with_stdin=args.exit_with_stdin)


if __name__ == "__main__":
    _main()
