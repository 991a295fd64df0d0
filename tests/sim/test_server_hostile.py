"""The embedded AirSim server under hostile clients: no call can hold the world for long (speeds
the vehicle cannot fly, poses and goals far off the map, floods of image requests are refused), a
message that is not a request is answered with an error where it carries a msgid, and serving
beyond loopback warns that the protocol has no authentication."""

import math
import socket
import subprocess
import sys
import time
from pathlib import Path

import msgpack
import pytest

from aerialvla.sim.server import MAX_IMAGE_REQUESTS, SimServer
from aerialvla.sim.world import Box, World

REPO = Path(__file__).resolve().parents[2]
YAW = {"is_rate": True, "yaw_or_rate": 0.0}
Q0 = {"w_val": 1.0, "x_val": 0.0, "y_val": 0.0, "z_val": 0.0}
REQ = {"camera_name": "FrontCamera", "image_type": 0, "pixels_as_float": False, "compress": True, "annotation_name": ""}


def vec(x, y, z):
    return {"x_val": x, "y_val": y, "z_val": z}


@pytest.fixture()
def server():
    world = World(name="tiny", seed=0, style="city", half_extent=200.0,
                  static=[Box((20.0, -10.0, -30.0), (30.0, 10.0, 0.0), (200, 0, 0), "building_a", 1)])
    with SimServer(world, port=0) as srv:
        srv.api.api_control = True
        srv.start()
        yield srv


class Conn:
    """One raw msgpack-rpc connection; every wait is bounded, so a call that holds the world fails."""

    def __init__(self, port: int) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=10)
        self.unpacker = msgpack.Unpacker(raw=False, strict_map_key=False)

    def send(self, message) -> None:
        self.sock.sendall(msgpack.packb(message, use_bin_type=True))

    def read(self):
        """The next message, or None when the server closed the connection."""
        while True:
            try:
                return next(self.unpacker)
            except StopIteration:
                pass
            try:
                data = self.sock.recv(1 << 20)
            except ConnectionResetError:
                return None
            if not data:
                return None
            self.unpacker.feed(data)

    def call(self, msgid: int, method: str, params: list):
        self.send([0, msgid, method, params])
        return self.read()


@pytest.mark.parametrize("method, params, needle", [
    ("moveByVelocity", [0.0, 0.0, -1e9, 600.0, 0, YAW, ""], "is 1e+09 m/s; the vehicle flies at most 20 m/s"),
    ("moveByVelocity", [15.0, 15.0, 0.0, 1.0, 0, YAW, ""], "is 21.2132 m/s; the vehicle flies at most 20 m/s"),
    ("moveByVelocityBodyFrame", [1e6, 0.0, 0.0, 600.0, 0, YAW, ""], "the vehicle flies at most 20 m/s"),
    ("moveByVelocity", [math.nan, 0.0, 0.0, 1.0, 0, YAW, ""], "vx must be finite"),
    ("moveByVelocity", [math.inf, 0.0, 0.0, 1.0, 0, YAW, ""], "vx must be finite"),
    ("moveByVelocity", [1.0, 0.0, 0.0, 601.0, 0, YAW, ""], "duration must be in [0, 600] s of simulated time"),
    ("moveToPosition", [50.0, 0.0, -5.0, 1e9, 600.0, 0, YAW, -1, 1, ""], "at most 20 (the vehicle's top speed)"),
    ("moveToZ", [-50.0, 1e3, 600.0, YAW, -1, 1, ""], "at most 20 (the vehicle's top speed)"),
    ("simSetKinematics", [{"linear_velocity": vec(0.0, 0.0, -1e9)}, True, ""],
     "state.linear_velocity is 1e+09 m/s; the vehicle flies at most 20 m/s"),
])
def test_speeds_the_vehicle_cannot_fly_are_refused_at_once(server, method, params, needle):
    c = Conn(server.address[1])
    t0 = time.monotonic()
    reply = c.call(1, method, params)
    assert reply[:2] == [1, 1] and needle in reply[2] and reply[3] is None, reply
    assert time.monotonic() - t0 < 5
    assert server.api.vehicle.state.time_ns == 0  # nothing was flown
    assert c.call(2, "ping", []) == [1, 2, None, True]


def test_a_flight_at_the_top_speed_is_served(server):
    c = Conn(server.address[1])
    assert c.call(1, "moveByVelocity", [0.0, 0.0, -20.0, 2.0, 0, YAW, ""]) == [1, 1, None, True]
    assert c.call(2, "moveToPosition", [-30.0, 0.0, -20.0, 20.0, 600.0, 0, YAW, -1, 1, ""]) == [1, 2, None, True]


@pytest.mark.parametrize("method, params", [
    ("simSetVehiclePose", [{"position": vec(1e6, 0.0, -10.0), "orientation": Q0}, True, ""]),
    ("simSetVehiclePose", [{"position": vec(0.0, -1201.0, -10.0), "orientation": Q0}, True, ""]),
    ("simSetVehiclePose", [{"position": vec(math.nan, 0.0, -2001.0), "orientation": Q0}, True, ""]),
    ("simSetVehiclePose", [{"position": vec(0.0, 0.0, 1001.0), "orientation": Q0}, True, ""]),
    ("simSetKinematics", [{"position": vec(0.0, 1e6, -10.0)}, True, ""]),
    ("simSpawnObject", ["far", "red_car", {"position": vec(1e6, 0.0, 0.0), "orientation": Q0}, vec(1, 1, 1), False,
                        False]),
    ("moveToPosition", [1e6, 0.0, -10.0, 5.0, 600.0, 0, YAW, -1, 1, ""]),
    ("moveToZ", [-1e5, 5.0, 600.0, YAW, -1, 1, ""]),
    ("moveToZ", [1001.0, 5.0, 600.0, YAW, -1, 1, ""]),
])
def test_poses_and_goals_off_the_map_are_refused(server, method, params):
    c = Conn(server.address[1])
    reply = c.call(1, method, params)
    assert reply[:2] == [1, 1] and "is off the map 'tiny' (x and y within +-1200 m, z within [-2000, 1000] m)" in reply[2]
    assert server.api.vehicle.state.time_ns == 0 and server.api.world.get_object("far") is None
    assert c.call(2, "simGetVehiclePose", [""])[3]["position"] == vec(0.0, 0.0, 0.0)


def test_poses_near_the_map_are_served(server):
    c = Conn(server.address[1])
    near = vec(1199.0, -1199.0, -1999.0)  # as far as a benchmark episode can fly from the map
    assert c.call(1, "simSetVehiclePose", [{"position": near, "orientation": Q0}, True, ""])[2] is None
    assert c.call(2, "simGetVehiclePose", [""])[3]["position"] == near


def test_a_flood_of_image_requests_is_refused(server):
    c = Conn(server.address[1])
    reply = c.call(1, "simGetImages", [[REQ] * (MAX_IMAGE_REQUESTS + 1), ""])
    assert reply[:2] == [1, 1] and f"at most {MAX_IMAGE_REQUESTS} are served" in reply[2]
    reply = c.call(2, "simGetImages", [[REQ] * 2, ""])
    assert reply[2] is None and len(reply[3]) == 2


def test_a_message_with_a_msgid_that_is_not_a_request_gets_an_error_reply(server):
    c = Conn(server.address[1])
    for i, message in enumerate([[0, 1], [7, 2, "ping", []], [0, 3, "ping"], [0, 4, "ping", [], 5], [True, 5, "ping", []],
                                 ["x" * 1000, 6, "ping", []]]):
        c.send(message)
        reply = c.read()
        assert reply is not None and reply[:2] == [1, message[1]] and reply[3] is None, (message, reply)
        assert reply[2].startswith("invalid message: a request is [0, msgid, method, params], got "), reply
        assert "x" * 100 not in reply[2]  # the message is not echoed back
        assert c.call(100 + i, "ping", []) == [1, 100 + i, None, True]  # and the connection still serves


@pytest.mark.parametrize("message", [[0, "1", "ping", []], [0, -1, "ping", []], [0, 2**32, "ping", []], [0],
                                     [1, 7, None, None], {"msgid": 1}, 5])
def test_a_message_without_a_msgid_or_a_response_closes_the_connection(server, message):
    c = Conn(server.address[1])
    c.send(message)
    assert c.read() is None
    assert Conn(server.address[1]).call(1, "ping", []) == [1, 1, None, True]


@pytest.mark.parametrize("host, warned", [("0.0.0.0", True), ("127.0.0.1", False)])
def test_serving_beyond_loopback_warns_that_there_is_no_authentication(host, warned):
    proc = subprocess.Popen([sys.executable, "-m", "aerialvla.sim.server", "--map", "LowTown", "--port", "0",
                             "--host", host, "--exit-with-stdin"], cwd=REPO, stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().startswith(f"serving LowTown on {host}:")
        proc.stdin.close()
        assert proc.wait(timeout=20) == 0
        lines = proc.stderr.read().splitlines()
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.stdout.close()
        proc.stderr.close()
    if warned:
        assert len(lines) == 1 and lines[0].startswith(f"warning: {host}:") and "no authentication" in lines[0], lines
    else:
        assert lines == []
