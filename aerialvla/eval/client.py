"""The closed loop's only link to a simulator: public AirSim RPC through a real client package.

`cosysairsim` (a dependency) by default; `airsim` (1.8.1, installed by hand, see the README) with
`client="airsim"`, imported only then. Nothing here knows the embedded world: the same calls fly
a real AirSim (Unreal) at HOST:PORT.

Motion futures are waited on with `.get()`, not `.join()`: join swallows the server's error.
Every RPC goes through `_call`: a refused request (the server answered with an error) becomes a
SimulatorError with the server's message; a connection that breaks or times out becomes
SimulatorLost, which the evaluation answers by marking the attempt `error` and retrying the
episode once on a fresh server.
"""

from __future__ import annotations

import importlib
import math
import socket
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from types import ModuleType
from typing import Any

from aerialvla.formats.traveluav.layout import SceneObjectSpec
from aerialvla.formats.traveluav.recording import make_log_record
from aerialvla.kernel.errors import ConfigError, SimulatorError, SimulatorLost, SimulatorUnreachable
from aerialvla.kernel.geometry import yaw_of

FRONT_CAMERA, DOWN_CAMERA = "FrontCamera", "DownCamera"  # the benchmark's settings.json names
CAMERA_FOLDERS = {FRONT_CAMERA: "frontcamera", DOWN_CAMERA: "downcamera"}
RPC_TIMEOUT_S = 120.0  # one call; a real AirSim at ClockSpeed 1 flies a 5 s step in 5 s
TICK_NS = 100_000_000  # episodes start on a 0.1 s boundary of simulated time (see `align_clock`)
CLIENTS = ("cosysairsim", "airsim")


@dataclass(frozen=True)
class Sample:
    """One state reading: what a `log/NNNNNN.json` record holds."""

    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float]  # (x, y, z, w)
    linear_velocity: tuple[float, float, float]
    linear_acceleration: tuple[float, float, float]
    angular_velocity: tuple[float, float, float]
    angular_acceleration: tuple[float, float, float]
    collided: bool
    collision_object: str
    collision_time_ns: int
    gps: tuple[float, float, float]
    time_ns: int
    imu_angular_velocity: tuple[float, float, float]
    imu_linear_acceleration: tuple[float, float, float]

    def record(self, index: int, t0_ns: int) -> dict[str, Any]:
        """The log record, timestamps relative to the episode's start (so an episode's files do not
        depend on how long its server ran before it)."""
        return make_log_record(
            index, self.position, self.orientation,
            linear_velocity=self.linear_velocity, linear_acceleration=self.linear_acceleration,
            angular_velocity=self.angular_velocity, angular_acceleration=self.angular_acceleration,
            collision=(self.collided, self.collision_object), timestamp_ns=self.time_ns - t0_ns,
            imu_angular_velocity=self.imu_angular_velocity, imu_linear_acceleration=self.imu_linear_acceleration,
            gps_location=self.gps,
        )


def _xyz(v: Any) -> tuple[float, float, float]:
    return float(v.x_val), float(v.y_val), float(v.z_val)


def _xyzw(q: Any) -> tuple[float, float, float, float]:
    return float(q.x_val), float(q.y_val), float(q.z_val), float(q.w_val)


def parse_address(text: str) -> tuple[str, int]:
    """"HOST:PORT" -> (host, port); ValueError otherwise."""
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"--airsim wants HOST:PORT (for example 127.0.0.1:41451), got {text!r}")
    return host, int(port)


def wait_for_port(host: str, port: int, wait_s: float) -> None:
    """Return once a TCP connection to host:port succeeds; SimulatorUnreachable after `wait_s`."""
    deadline = time.monotonic() + wait_s
    while True:
        try:
            with socket.create_connection((host, port), timeout=max(0.1, min(2.0, deadline - time.monotonic()))):
                return
        except OSError as e:
            if time.monotonic() >= deadline:
                raise SimulatorUnreachable(f"no AirSim server answers at {host}:{port} within {wait_s:g} s "
                                           f"({e.strerror or e})") from None
            time.sleep(0.2)


def client_package(client: str) -> ModuleType:
    """The AirSim client package named `client`, imported; a ConfigError when it is not one of
    CLIENTS, a SimulatorError when it is not installed (checked before an evaluation flies)."""
    if client not in CLIENTS:
        raise ConfigError(f"unknown AirSim client package {client!r}; choose one of {', '.join(CLIENTS)}")
    try:
        return importlib.import_module(client)
    except ImportError as e:
        raise SimulatorError(f"the {client} client package is not installed ({e}); see the README") from None


class AirSimLink:
    """One client connection and the handful of calls the loop makes."""

    def __init__(self, host: str, port: int, *, client: str = "cosysairsim", timeout_s: float = RPC_TIMEOUT_S) -> None:
        self.airsim = client_package(client)
        from msgpackrpc import error as rpc_error  # the RPC layer both client packages use

        self._rpc_error = rpc_error.RPCError
        self._lost = (rpc_error.TransportError, rpc_error.TimeoutError, OSError, EOFError)
        self.address = f"{host}:{port}"
        self.client = self._call(lambda: self.airsim.MultirotorClient(ip=host, port=port, timeout_value=timeout_s))
        self.requests = [self.airsim.ImageRequest(name, self.airsim.ImageType.Scene, False, True)
                         for name in CAMERA_FOLDERS]
        self.spawned: list[str] = []

    def _call(self, fn: Callable[[], Any]) -> Any:
        try:
            return fn()
        except self._lost as e:
            raise SimulatorLost(f"the AirSim server at {self.address} stopped answering ({type(e).__name__}: {e})") from None
        except self._rpc_error as e:
            if "timed out" in str(e):  # the RPC layer reports some timeouts as a plain error string
                raise SimulatorLost(f"the AirSim server at {self.address} stopped answering ({e})") from None
            raise SimulatorError(f"the AirSim server at {self.address} refused a request: {e}") from None

    def close(self) -> None:
        try:
            self.client.client.close()
        except Exception:  # noqa: BLE001 - closing a connection that is already gone
            pass

    # ------------------------------------------------------------------ session and scene

    def ping(self) -> bool:
        return bool(self._call(self.client.ping))

    def start_episode(self, position: Sequence[float], orientation: Sequence[float],
                      objects: Sequence[SceneObjectSpec]) -> Sample:
        """Place the vehicle at the start pose (collisions ignored, three times as the benchmark
        does), put the clock on a 0.1 s boundary, spawn the episode's objects, take API control."""
        a = self.airsim
        pose = a.Pose(a.Vector3r(*position), a.Quaternionr(*orientation))
        c = self.client
        for _ in range(3):
            self._call(lambda: c.simSetVehiclePose(pose, True))
        self.align_clock()
        self._call(lambda: c.simSetVehiclePose(pose, True))
        for o in objects:
            self._call(lambda o=o: c.simDestroyObject(o.name))  # a leftover of an interrupted attempt
            obj_pose = a.Pose(a.Vector3r(*o.position), a.Quaternionr(*o.orientation))
            name = self._call(lambda o=o, p=obj_pose: c.simSpawnObject(o.name, o.asset, p, a.Vector3r(*o.scale),
                                                                      False, False))
            self.spawned.append(str(name) or o.name)
        self._call(lambda: c.enableApiControl(True))
        self._call(lambda: c.armDisarm(True))
        return self.sample()

    def end_episode(self) -> None:
        """Destroy what `start_episode` spawned, so the next episode starts from the bare map."""
        c = self.client
        while self.spawned:
            name = self.spawned.pop()
            self._call(lambda: c.simDestroyObject(name))

    def align_clock(self) -> None:
        """Run the paused simulation up to the next 0.1 s boundary: the embedded world integrates in
        steps that land on those boundaries, so an episode started on one flies the same steps
        (and bytes) whatever its server did before."""
        c = self.client
        t = int(self._call(c.getMultirotorState).timestamp)
        rest = -t % TICK_NS
        if rest:
            self._call(lambda: c.simPause(True))
            self._call(lambda: c.simContinueForTime(rest / 1e9))
            self._call(lambda: c.simPause(False))

    # ------------------------------------------------------------------ sensing

    def images(self) -> tuple[bytes, bytes]:
        """Front and down Scene views as the PNG bytes the server sent."""
        responses = self._call(lambda: self.client.simGetImages(self.requests))
        if len(responses) != len(self.requests) or not all(r.image_data_uint8 for r in responses):
            raise SimulatorError(f"simGetImages returned {len(responses)} image(s) for {len(self.requests)} requests, "
                                 f"or an empty one (cameras {', '.join(CAMERA_FOLDERS)} must exist)")
        return bytes(responses[0].image_data_uint8), bytes(responses[1].image_data_uint8)

    def sample(self) -> Sample:
        c = self.client
        s = self._call(c.getMultirotorState)
        imu = self._call(c.getImuData)
        k, col, gps = s.kinematics_estimated, s.collision, s.gps_location
        return Sample(
            position=_xyz(k.position), orientation=_xyzw(k.orientation),
            linear_velocity=_xyz(k.linear_velocity), linear_acceleration=_xyz(k.linear_acceleration),
            angular_velocity=_xyz(k.angular_velocity), angular_acceleration=_xyz(k.angular_acceleration),
            collided=bool(col.has_collided), collision_object=str(col.object_name), collision_time_ns=int(col.time_stamp),
            gps=(float(gps.latitude), float(gps.longitude), float(gps.altitude)), time_ns=int(s.timestamp),
            imu_angular_velocity=_xyz(imu.angular_velocity), imu_linear_acceleration=_xyz(imu.linear_acceleration),
        )

    # ------------------------------------------------------------------ motion

    def move(self, vx: float, vy: float, vz: float, duration_s: float, yaw: float) -> None:
        """World-frame velocity for `duration_s`, heading turning to the absolute `yaw` (radians)
        meanwhile: MaxDegreeOfFreedom, so yaw and motion are independent (the paper's free yaw)."""
        a = self.airsim
        ym = a.YawMode(False, math.degrees(yaw))
        self._call(lambda: self.client.moveByVelocityAsync(vx, vy, vz, duration_s, a.DrivetrainType.MaxDegreeOfFreedom,
                                                           ym).get())

    def place(self, position: Sequence[float], orientation: Sequence[float]) -> Sample:
        """Put the vehicle at a pose, at rest (collisions ignored), and hover one log tick, so the
        next state sample has a later timestamp than the last; the state after it."""
        a = self.airsim
        pose = a.Pose(a.Vector3r(*position), a.Quaternionr(*orientation))
        self._call(lambda: self.client.simSetVehiclePose(pose, True))
        self.move(0.0, 0.0, 0.0, TICK_NS / 1e9, yaw_of(orientation))
        return self.sample()

    def rotate_to(self, yaw: float) -> None:
        self._call(lambda: self.client.rotateToYawAsync(math.degrees(yaw)).get())


def connect(host: str, port: int, *, client: str = "cosysairsim", wait_s: float = 20.0,
            timeout_s: float = RPC_TIMEOUT_S) -> AirSimLink:
    """A link to a server that answers a ping, or SimulatorUnreachable within `wait_s`."""
    wait_for_port(host, port, wait_s)
    link = AirSimLink(host, port, client=client, timeout_s=timeout_s)
    try:
        link.ping()
    except SimulatorError as e:
        link.close()
        raise SimulatorUnreachable(f"the server at {host}:{port} accepts connections but does not answer: {e}") from None
    return link
