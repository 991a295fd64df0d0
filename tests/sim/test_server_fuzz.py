"""Seeded fuzzing of the embedded AirSim server: random requests, wrong types, unknown methods,
malformed msgpack and non-rpc bytes. The server must answer every well-framed request (result or
error), drop only connections that do not speak msgpack-rpc, and keep serving."""

import math
import socket
import time

import cosysairsim as airsim
import msgpack
import numpy as np
import pytest

from aerialvla.sim.rpc import MAX_MESSAGE_BYTES
from aerialvla.sim.server import SimServer
from aerialvla.sim.world import Box, World

SEED = 20240611
N_MESSAGES = 500
UNKNOWN = ["", "fly", "simGetImagez", "__init__", "handlers", "moveByVelocityZ", "x" * 300, "ping\x00"]
FIELDS = ["x_val", "y_val", "z_val", "w_val", "position", "orientation", "is_rate", "yaw_or_rate",
          "camera_name", "image_type", "pixels_as_float", "compress", "annotation_name", "linear_velocity"]
ATOMS = [None, True, False, 0, 1, -1, 2, 5, 2**31, 2**63 - 1, -(2**63), 2**64 - 1, 0.0, -0.0, 0.5, 3.0,
         -2.5, 1e308, -1e308, 5e-324, math.nan, math.inf, -math.inf, "", "0", "FrontCamera", "Drone_1",
         "\u00e9\u4e2d", ".*", "(", b"", b"\x00\xff"]


V0 = {"x_val": 0.0, "y_val": 0.0, "z_val": -5.0}
Q0 = {"w_val": 1.0, "x_val": 0.0, "y_val": 0.0, "z_val": 0.0}
YAW = {"is_rate": True, "yaw_or_rate": 0.0}
REQ = {"camera_name": "FrontCamera", "image_type": 0, "pixels_as_float": False, "compress": True, "annotation_name": ""}
# One valid call per served method (short motions): the fuzz mutates these to reach deep argument checks.
TEMPLATES = {
    "ping": [], "getServerVersion": [], "getMinRequiredClientVersion": [], "reset": [], "simIsPaused": [],
    "enableApiControl": [True, ""], "isApiControlEnabled": [""], "armDisarm": [True, ""],
    "simPause": [False], "simContinueForTime": [0.2], "simGetVehiclePose": [""],
    "simSetVehiclePose": [{"position": V0, "orientation": Q0}, True, ""],
    "simSetKinematics": [{"position": V0, "linear_velocity": {"x_val": 1.0, "y_val": 0.0, "z_val": 0.0}}, True, ""],
    "simGetGroundTruthKinematics": [""], "getMultirotorState": [""], "simGetCollisionInfo": [""],
    "getImuData": ["", ""], "simGetObjectPose": ["building_a", True], "simListSceneObjects": [".*"],
    "simSpawnObject": ["obj", "red_car", {"position": V0, "orientation": Q0}, {"x_val": 1, "y_val": 1, "z_val": 1},
                       False, False],
    "simDestroyObject": ["obj"], "takeoff": [2.0, ""], "land": [5.0, ""], "hover": [""],
    "moveByVelocity": [1.0, 0.0, 0.0, 0.5, 0, YAW, ""], "moveByVelocityBodyFrame": [1.0, 0.5, 0.0, 0.5, 1, YAW, ""],
    "moveToZ": [-6.0, 2.0, 3.0, YAW, -1, 1, ""], "moveToPosition": [2.0, 1.0, -5.0, 2.0, 3.0, 0, YAW, -1, 1, ""],
    "rotateToYaw": [30.0, 2.0, 5.0, ""], "rotateByYawRate": [30.0, 0.5, ""], "cancelLastTask": [""],
    "simGetImages": [[REQ], ""], "simGetImage": ["FrontCamera", 0, "", ""],
}


def mutate(rng: np.random.Generator, template):
    """The template with one or two arguments, or fields inside them, replaced by random values."""
    args = [dict(a) if isinstance(a, dict) else list(a) if isinstance(a, list) else a for a in template]
    for _ in range(int(rng.integers(1, 3))):
        if not args:
            break
        i = int(rng.integers(len(args)))
        if isinstance(args[i], dict) and args[i] and rng.random() < 0.7:
            key = sorted(args[i])[int(rng.integers(len(args[i])))]
            args[i][key] = value(rng, 1)
        else:
            args[i] = value(rng)
    return args


def tiny_world() -> World:
    return World(name="tiny", seed=0, style="city", half_extent=200.0,
                 static=[Box((20.0, -10.0, -30.0), (30.0, 10.0, 0.0), (200, 0, 0), "building_a", 1)])


def value(rng: np.random.Generator, depth: int = 0):
    r = rng.random()
    if r < 0.45 or depth >= 2:
        return ATOMS[rng.integers(len(ATOMS))] if rng.random() < 0.7 else float(rng.normal(0, 5))
    if r < 0.6:
        return [value(rng, depth + 1) for _ in range(rng.integers(0, 4))]
    if r < 0.9:  # a struct-like map: mostly real field names, values of any type
        keys = rng.choice(FIELDS, size=rng.integers(0, 5), replace=False)
        return {str(k): value(rng, depth + 1) for k in keys}
    return {value(rng, 2) if rng.random() < 0.3 else "k": 1}  # odd keys: ints, None, bytes...


def params(rng: np.random.Generator, method):
    r = rng.random()
    if method in TEMPLATES and r < 0.3:
        return list(TEMPLATES[method])
    if method in TEMPLATES and r < 0.8:
        return mutate(rng, TEMPLATES[method])
    if r < 0.85:
        return value(rng, 1)  # not an array (mostly)
    return [value(rng) for _ in range(rng.integers(0, 11))]


def is_notification(msg) -> bool:
    return isinstance(msg, list) and len(msg) == 3 and type(msg[0]) is int and msg[0] == 2


def is_answered(msg) -> bool:
    """The server's rule for a message it answers (see aerialvla.sim.rpc): a msgid in second place,
    unless the message is a notification or a response."""
    return (isinstance(msg, list) and len(msg) >= 2 and type(msg[1]) is int and 0 <= msg[1] <= 2**32 - 1
            and not is_notification(msg) and not (type(msg[0]) is int and msg[0] == 1))


def connect(port: int) -> socket.socket:
    s = socket.create_connection(("127.0.0.1", port), timeout=30)
    s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    return s


def read_message(sock: socket.socket, unpacker: msgpack.Unpacker):
    """Next message, or None when the server closed the connection."""
    while True:
        try:
            return next(unpacker)
        except StopIteration:
            pass
        data = sock.recv(1 << 20)
        if not data:
            return None
        unpacker.feed(data)


def closed_by_server(sock: socket.socket) -> bool:
    try:
        return sock.recv(1 << 16) == b""
    except ConnectionResetError:
        return True


@pytest.fixture()
def server():
    with SimServer(tiny_world(), port=0) as srv:
        srv.start()
        yield srv


def test_fuzzed_traffic_gets_answers_or_drops_and_the_server_keeps_serving(server) -> None:
    rng = np.random.default_rng(SEED)
    port = server.address[1]
    methods = sorted(server.api.handlers())
    assert sorted(TEMPLATES) == methods
    main = connect(port)
    unpacker = msgpack.Unpacker(raw=False, strict_map_key=False)
    counts = {"answered": 0, "errors": 0, "results": 0, "notified": 0, "dropped": 0, "garbage": 0}
    msgid = 0
    t0 = time.perf_counter()
    for _ in range(N_MESSAGES):
        r = rng.random()
        method = methods[rng.integers(len(methods))] if rng.random() < 0.8 else UNKNOWN[rng.integers(len(UNKNOWN))]
        if r < 0.70:  # a well-framed request on the long-lived connection: always answered
            msgid += 1
            if rng.random() < 0.05:
                method = value(rng, 2)  # a method name that is not a string
            main.sendall(msgpack.packb([0, msgid, method, params(rng, method)], use_bin_type=True))
            reply = read_message(main, unpacker)
            assert reply is not None, "the server dropped a well-framed request"
            assert reply[:2] == [1, msgid] and len(reply) == 4
            assert reply[2] is None or isinstance(reply[2], str)
            if not isinstance(method, str) or method not in methods:
                assert reply[2] is not None
            counts["answered"] += 1
            counts["errors"] += reply[2] is not None
            counts["results"] += reply[2] is None
        elif r < 0.78:  # a notification: never answered (the next reply proves the order)
            main.sendall(msgpack.packb([2, method, params(rng, method)], use_bin_type=True))
            counts["notified"] += 1
        elif r < 0.88:  # valid msgpack that may not be a request: answered or dropped by the rule
            msg = [value(rng, 1) for _ in range(rng.integers(0, 6))] if rng.random() < 0.8 else value(rng, 1)
            if isinstance(msg, list) and msg and rng.random() < 0.5:
                msg[0] = 0
            with connect(port) as s:
                s.sendall(msgpack.packb(msg, use_bin_type=True))
                if is_answered(msg):
                    reply = read_message(s, msgpack.Unpacker(raw=False, strict_map_key=False))
                    assert reply is not None and reply[:2] == [1, msg[1]]
                    assert len(reply) == 4 and (reply[2] is None or isinstance(reply[2], str))
                    if not (len(msg) == 4 and type(msg[0]) is int and msg[0] == 0):  # not a request: an error
                        assert reply[2].startswith("invalid message:") and reply[3] is None
                    counts["answered"] += 1
                elif not is_notification(msg):
                    assert closed_by_server(s)
                    counts["dropped"] += 1
        else:  # random bytes or a truncated request, then the peer hangs up
            if rng.random() < 0.5:
                data = rng.bytes(int(rng.integers(1, 200)))
            else:
                full = msgpack.packb([0, 7, method, params(rng, method)], use_bin_type=True)
                data = full[: int(rng.integers(1, len(full)))]
            with connect(port) as s:
                s.sendall(data)
                s.shutdown(socket.SHUT_WR)
                while s.recv(1 << 16):  # whatever it answers, it must then close
                    pass
            counts["garbage"] += 1
    elapsed = time.perf_counter() - t0

    main.sendall(msgpack.packb([0, msgid + 1, "ping", []]))
    assert read_message(main, unpacker) == [1, msgid + 1, None, True]
    c = airsim.MultirotorClient(port=port, timeout_value=30)
    c.confirmConnection()
    assert c.ping() is True
    position = c.simGetVehiclePose().position
    assert not any(math.isinf(v) for v in (position.x_val, position.y_val, position.z_val))
    c.client.close()
    main.close()
    deadline = time.monotonic() + 5
    while server.rpc.connection_count and time.monotonic() < deadline:
        time.sleep(0.01)
    assert server.rpc.connection_count == 0  # every fuzz connection was closed cleanly
    assert counts["answered"] > 300 and counts["errors"] > 150 and counts["results"] > 80 and counts["dropped"] > 10
    assert counts["garbage"] > 20 and counts["notified"] > 10
    assert elapsed < 20


def test_framing_split_batched_notified_and_oversized(server) -> None:
    port = server.address[1]
    with connect(port) as s:
        unpacker = msgpack.Unpacker(raw=False)
        one = msgpack.packb([0, 1, "ping", []])
        for i in range(len(one)):  # byte by byte
            s.sendall(one[i:i + 1])
        assert read_message(s, unpacker) == [1, 1, None, True]
        batch = (msgpack.packb([2, "ping", []]) + msgpack.packb([0, 2, "getServerVersion", []])
                 + msgpack.packb([0, 3, "nope", []]) + msgpack.packb([0, 4, "ping", [1]]))
        s.sendall(batch)
        assert read_message(s, unpacker) == [1, 2, None, 4]
        assert read_message(s, unpacker) == [1, 3, "rpc method not found: 'nope'", None]
        reply = read_message(s, unpacker)
        assert reply[:2] == [1, 4] and "TypeError" in reply[2]
        s.sendall(msgpack.packb([0, 5, 42, []]) + msgpack.packb([0, 6, "ping", {}]))
        assert read_message(s, unpacker)[2].startswith("invalid request: method name")
        assert read_message(s, unpacker)[2].startswith("invalid request: params")
        # a response sent to the server is never answered: the connection is dropped
        s.sendall(msgpack.packb([1, 7, None, None]))
        assert closed_by_server(s)
    with connect(port) as s:
        s.sendall(msgpack.packb([0, 1, "ping", [b"\x00" * (MAX_MESSAGE_BYTES + 1)]]))
        assert closed_by_server(s)
    with connect(port) as s:
        s.sendall(b"\xc1")  # the one byte msgpack never uses
        assert closed_by_server(s)
    with connect(port) as s:
        s.sendall(msgpack.packb([0, 1, "ping", []]))
        assert read_message(s, msgpack.Unpacker(raw=False)) == [1, 1, None, True]


def test_wrong_argument_types_are_errors_not_state_changes(server) -> None:
    port = server.address[1]
    calls = [
        ["simSetVehiclePose", [{"position": {"x_val": "a", "y_val": 0, "z_val": 0}}, True, ""]],
        ["simSetVehiclePose", [{"position": {"x_val": math.inf, "y_val": 0, "z_val": 0},
                                "orientation": {"x_val": 0, "y_val": 0, "z_val": 0, "w_val": 1}}, True, ""]],
        ["simSetVehiclePose", [{"position": {"x_val": 1, "y_val": 0, "z_val": 0},
                                "orientation": {"x_val": 0, "y_val": 0, "z_val": 0, "w_val": 0}}, True, ""]],
        ["enableApiControl", [1, ""]],
        ["enableApiControl", [True, "OtherDrone"]],
        ["simGetImages", [{"camera_name": "FrontCamera"}, ""]],
        ["simGetImages", [[{"camera_name": "FrontCamera", "image_type": True}], ""]],
    ]
    with connect(port) as s:
        unpacker = msgpack.Unpacker(raw=False)
        for i, (method, args) in enumerate(calls):
            s.sendall(msgpack.packb([0, i, method, args]))
            reply = read_message(s, unpacker)
            assert reply[0:2] == [1, i] and isinstance(reply[2], str) and reply[3] is None, (method, reply)
        s.sendall(msgpack.packb([0, 99, "simGetVehiclePose", [""]]))
        position = read_message(s, unpacker)[3]["position"]
        assert position == {"x_val": 0.0, "y_val": 0.0, "z_val": 0.0}
        assert server.api.api_control is False
