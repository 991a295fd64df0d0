"""The embedded AirSim server driven by the unmodified public `cosysairsim` client."""

import math
import os
import subprocess
import sys
import time
from pathlib import Path

import cosysairsim as airsim
import cv2
import numpy as np
import pytest
from msgpackrpc.error import RPCError

from aerialvla.sim.cameras import load_camera_table
from aerialvla.sim.render import camera_pose, render
from aerialvla.sim.server import MAX_COMMAND_S, SimServer
from aerialvla.sim.vehicle import MAX_DEGREE_OF_FREEDOM, Multirotor
from aerialvla.sim.world import Box, World

REPO = Path(__file__).resolve().parents[2]
CAMERAS = load_camera_table()


def tiny_world() -> World:
    """Open ground and one 30 m building (x 20..30, y -10..10): the start (0, 0, 0) is free."""
    return World(name="tiny", seed=0, style="city", half_extent=200.0,
                 static=[Box((20.0, -10.0, -30.0), (30.0, 10.0, 0.0), (200, 0, 0), "building_a", 1)])


@pytest.fixture()
def server():
    with SimServer(tiny_world(), port=0) as srv:
        srv.start()
        yield srv


@pytest.fixture()
def client(server):
    c = airsim.MultirotorClient(port=server.address[1], timeout_value=30)
    yield c
    c.client.close()


def pose(x, y, z, yaw_deg=0.0):
    return airsim.Pose(airsim.Vector3r(x, y, z), airsim.euler_to_quaternion(0, 0, math.radians(yaw_deg)))


def xyz(v):
    return np.array([v.x_val, v.y_val, v.z_val])


def test_binds_loopback_and_confirms_connection(server, client, capsys) -> None:
    assert server.address[0] == "127.0.0.1"
    client.confirmConnection()
    out = capsys.readouterr().out
    assert "Connected!" in out and "Server Ver:4 (Min Req: 4)" in out and "Please upgrade" not in out
    assert client.ping() is True


def test_pose_round_trip_and_nan_keeps_components(client) -> None:
    start = client.simGetVehiclePose()
    assert (start.position.x_val, start.position.y_val, start.position.z_val) == (0.0, 0.0, 0.0)
    client.simSetVehiclePose(pose(5.0, -3.0, -12.5, 90.0), True)
    p = client.simGetVehiclePose()
    assert (p.position.x_val, p.position.y_val, p.position.z_val) == (5.0, -3.0, -12.5)
    q = airsim.euler_to_quaternion(0, 0, math.pi / 2)
    assert p.orientation.z_val == pytest.approx(q.z_val) and p.orientation.w_val == pytest.approx(q.w_val)
    client.simSetVehiclePose(airsim.Pose(airsim.Vector3r(math.nan, 7.0, math.nan), airsim.Quaternionr.nanQuaternionr()), True)
    p = client.simGetVehiclePose()
    assert (p.position.x_val, p.position.y_val, p.position.z_val) == (5.0, 7.0, -12.5)
    assert p.orientation.z_val == pytest.approx(q.z_val)


def test_scene_png_raw_bgr_and_segmentation_match_the_renderer(server, client) -> None:
    client.simSetVehiclePose(pose(0.0, 0.0, -15.0, 0.0), True)
    front, down = CAMERAS["FrontCamera"], CAMERAS["DownCamera"]
    position, orientation = np.array([0.0, 0.0, -15.0]), np.array([0.0, 0.0, 0.0, 1.0])
    expected = render(server.api.world, position, orientation, front, [0, 5])
    r_png, r_raw, r_seg, r_alias = client.simGetImages([
        airsim.ImageRequest("FrontCamera", airsim.ImageType.Scene, False, True),
        airsim.ImageRequest("FrontCamera", airsim.ImageType.Scene, False, False),
        airsim.ImageRequest("FrontCamera", airsim.ImageType.Segmentation, False, True),
        airsim.ImageRequest("0", airsim.ImageType.Scene, False, False),
    ])
    assert r_png.image_data_uint8[:8] == b"\x89PNG\r\n\x1a\n"
    png = cv2.imdecode(np.frombuffer(r_png.image_data_uint8, np.uint8), cv2.IMREAD_COLOR)  # BGR
    np.testing.assert_array_equal(png[..., ::-1], expected[0])
    assert (r_raw.width, r_raw.height, len(r_raw.image_data_uint8)) == (256, 256, 256 * 256 * 3)
    raw = np.frombuffer(r_raw.image_data_uint8, np.uint8).reshape(256, 256, 3)
    np.testing.assert_array_equal(raw, expected[0][..., ::-1])  # BGR order
    seg = cv2.imdecode(np.frombuffer(r_seg.image_data_uint8, np.uint8), cv2.IMREAD_COLOR)
    np.testing.assert_array_equal(seg[..., ::-1], expected[5])
    assert r_alias.image_data_uint8 == r_raw.image_data_uint8  # AirSim's "0" is the front camera
    assert client.simGetImage("FrontCamera", airsim.ImageType.Scene) == r_png.image_data_uint8
    cam_pos, cam_q = camera_pose(position, orientation, front)
    np.testing.assert_allclose(xyz(r_png.camera_position), cam_pos)
    assert (r_png.image_type, r_seg.image_type, r_png.time_stamp) == (0, 5, 0)
    # the red building is ahead of the front camera: red dominates the image centre
    centre = png[128, 128][::-1]
    assert centre[0] > 2 * centre[1] and centre[0] > 2 * centre[2]
    assert down.name == "DownCamera"


def test_depth_looking_down_over_open_ground(client) -> None:
    client.simSetVehiclePose(pose(-40.0, -60.0, -20.0), True)
    persp, planar, as_uint8 = client.simGetImages([
        airsim.ImageRequest("DownCamera", airsim.ImageType.DepthPerspective, True, False),
        airsim.ImageRequest("bottom_center", airsim.ImageType.DepthPlanar, True, False),
        airsim.ImageRequest("DownCamera", airsim.ImageType.DepthPerspective, False, False),
    ])
    d = np.asarray(persp.image_data_float, dtype=np.float64).reshape(persp.height, persp.width)
    assert d.shape == (256, 256) and persp.image_data_uint8 == b""
    half_px = 0.5 / 128.0  # centre pixels sit half a pixel off the axis (f = 128 px for 90 deg)
    assert d[127:129, 127:129] == pytest.approx(20.0 * math.sqrt(1 + 2 * half_px ** 2), rel=1e-6)
    assert d[0, 0] == pytest.approx(20.0 * math.sqrt(1 + 2 * (127.5 / 128) ** 2), rel=1e-6)
    p = np.asarray(planar.image_data_float).reshape(256, 256)
    np.testing.assert_allclose(p, 20.0, rtol=1e-6)  # flat ground seen straight down: planar depth is constant
    raw = np.frombuffer(as_uint8.image_data_uint8, np.uint8).reshape(256, 256, 3)
    assert raw[128, 128].tolist() == [51, 51, 51]  # TravelUAV encoding: round(20 / 100 * 255)


def test_four_cameras_one_call(client) -> None:
    client.simSetVehiclePose(pose(0.0, 0.0, -30.0, 45.0), True)
    names = ["FrontCamera", "LeftCamera", "RightCamera", "RearCamera"]
    responses = client.simGetImages([airsim.ImageRequest(n, 0, False, True) for n in names])
    assert len(responses) == 4
    images = [cv2.imdecode(np.frombuffer(r.image_data_uint8, np.uint8), cv2.IMREAD_COLOR) for r in responses]
    assert all(img.shape == (256, 256, 3) for img in images)
    q = airsim.euler_to_quaternion(0, 0, math.radians(45)).to_numpy_array().astype(np.float64)
    for n, r in zip(names, responses):
        np.testing.assert_allclose(xyz(r.camera_position), camera_pose((0, 0, -30), q, CAMERAS[n])[0], atol=1e-6)


def test_settings_json_sets_cameras_and_vehicle_name(tmp_path) -> None:
    import json

    settings = {"Vehicles": {"Uav": {"VehicleType": "SimpleFlight", "Cameras": {
        "Cam": {"X": 0.5, "Y": 0, "Z": 0, "Pitch": -90,
                "CaptureSettings": [{"ImageType": 0, "Width": 64, "Height": 48, "FOV_Degrees": 60}]}}}}}
    path = tmp_path / "settings.json"
    path.write_text(json.dumps(settings))
    with SimServer(tiny_world(), port=0, settings_path=path) as srv:
        srv.start()
        c = airsim.MultirotorClient(port=srv.address[1], timeout_value=30)
        c.simSetVehiclePose(pose(0.0, 0.0, -10.0), True, "Uav")
        (r,) = c.simGetImages([airsim.ImageRequest("Cam", airsim.ImageType.DepthPlanar, True, False)], "Uav")
        assert (r.width, r.height) == (64, 48)
        np.testing.assert_allclose(r.image_data_float, 10.0, rtol=1e-6)
        with pytest.raises(RPCError, match="unknown vehicle"):
            c.simGetVehiclePose("Drone_1")
        with pytest.raises(RPCError, match="unknown camera"):
            c.simGetImages([airsim.ImageRequest("FrontCamera", 0)])
        c.client.close()


def test_bad_image_requests_get_errors_and_the_server_keeps_serving(client) -> None:
    with pytest.raises(RPCError, match="unknown camera"):
        client.simGetImages([airsim.ImageRequest("NoSuchCamera", 0)])
    with pytest.raises(RPCError, match="not served"):
        client.simGetImages([airsim.ImageRequest("FrontCamera", airsim.ImageType.SurfaceNormals)])
    with pytest.raises(RPCError, match="depth images only"):
        client.simGetImages([airsim.ImageRequest("FrontCamera", 0, True, False)])
    # AirSim 1.8.1's client sends a third argument, `external`: vehicle cameras are served, external ones not
    request = airsim.ImageRequest("FrontCamera", 0, False, True)
    (r,) = client.client.call("simGetImages", [request], "", False)
    assert r["width"] == 256 and r["image_data_uint8"][:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(RPCError, match="external cameras are not served"):
        client.client.call("simGetImages", [request], "", True)
    assert client.ping() is True


def test_motion_needs_api_control(client) -> None:
    with pytest.raises(RPCError, match="API control"):
        client.moveByVelocityAsync(1, 0, 0, 1).get()  # join() waits but does not raise; get() does
    client.enableApiControl(True)
    assert client.isApiControlEnabled() is True
    assert client.armDisarm(True) is True


def fly_in_process(steps) -> Multirotor:
    m = Multirotor(tiny_world(), (0.0, 0.0, 0.0))
    for step in steps:
        step(m)
    return m


def test_world_and_body_velocity_flights_match_the_vehicle_model(client) -> None:
    client.enableApiControl(True)
    client.armDisarm(True)
    t0 = time.perf_counter()
    client.takeoffAsync().join()
    client.moveByVelocityAsync(2, 0, 0, 2).join()
    after_north = xyz(client.getMultirotorState().kinematics_estimated.position)
    client.rotateToYawAsync(90).join()  # meanwhile braking from 2 m/s north to rest
    client.hoverAsync().join()
    after_turn = xyz(client.simGetVehiclePose().position)
    client.moveByVelocityBodyFrameAsync(2, 0, 0, 2).join()
    wall = time.perf_counter() - t0
    state = client.getMultirotorState()
    after_east = xyz(state.kinematics_estimated.position)
    m = fly_in_process([
        lambda m: m.takeoff(),
        lambda m: m.move_by_velocity((2, 0, 0), 2, drivetrain=MAX_DEGREE_OF_FREEDOM),
    ])
    np.testing.assert_array_equal(after_north, m.state.position)
    assert 3.3 < after_north[0] < 3.6 and after_north[2] == pytest.approx(-3.0, abs=0.15)
    assert after_turn[0] > after_north[0]
    d = after_east - after_turn
    assert 3.3 < d[1] < 3.6 and abs(d[0]) < 1e-2  # yawed 90 deg right: body forward is east
    assert state.landed_state == airsim.LandedState.Flying
    assert wall < 1.0  # about 9 s of simulated flight
    assert state.timestamp > 8_000_000_000


def test_position_z_and_yaw_commands_with_the_client_defaults(client) -> None:
    client.enableApiControl(True)
    client.simSetVehiclePose(pose(0.0, 0.0, -10.0), True)
    client.moveToPositionAsync(-10.0, 5.0, -12.0, 4.0).join()  # default timeout_sec=3e38
    p = xyz(client.simGetVehiclePose().position)
    assert np.linalg.norm(p - (-10.0, 5.0, -12.0)) <= 0.1
    client.moveToZAsync(-20.0, 3.0).join()
    assert client.simGetVehiclePose().position.z_val == pytest.approx(-20.0, abs=0.1)
    forward = airsim.DrivetrainType.ForwardOnly
    client.moveByVelocityAsync(0, -3, 0, 2, forward, airsim.YawMode(False, 0)).join()
    yaw = airsim.quaternion_to_euler_angles(client.simGetVehiclePose().orientation)[2]
    assert yaw == pytest.approx(-math.pi / 2, abs=1e-6)  # nose west, along the velocity
    with pytest.raises(RPCError, match="ForwardOnly"):
        client.moveByVelocityAsync(1, 0, 0, 1, forward, airsim.YawMode(True, 10)).get()
    k = airsim.KinematicsState()
    k.position = airsim.Vector3r(1.0, 2.0, -8.0)
    k.linear_velocity = airsim.Vector3r(3.0, 0.0, 0.0)
    client.simSetKinematics(k, True)
    ks = client.simGetGroundTruthKinematics()
    assert xyz(ks.position).tolist() == [1.0, 2.0, -8.0] and xyz(ks.linear_velocity).tolist() == [3.0, 0.0, 0.0]


def test_collision_by_flying_into_a_building(client) -> None:
    client.enableApiControl(True)
    client.simSetVehiclePose(pose(0.0, 0.0, -10.0), True)
    assert client.simGetCollisionInfo().has_collided is False
    client.moveByVelocityAsync(5, 0, 0, 10).join()
    info = client.simGetCollisionInfo()
    assert info.has_collided is True and info.object_name == "building_a"
    assert xyz(info.normal).tolist() == [-1.0, 0.0, 0.0]
    assert info.impact_point.x_val == pytest.approx(20.0)
    assert info.position.x_val < 19.5
    assert client.getMultirotorState().collision.object_name == "building_a"
    client.reset()
    assert client.simGetCollisionInfo().has_collided is False
    assert client.isApiControlEnabled() is False
    assert xyz(client.simGetVehiclePose().position).tolist() == [0.0, 0.0, 0.0]


def test_land_and_imu(client) -> None:
    client.enableApiControl(True)
    client.simSetVehiclePose(pose(-30.0, 0.0, -8.0), True)
    client.landAsync().join()
    state = client.getMultirotorState()
    assert state.landed_state == airsim.LandedState.Landed
    assert state.kinematics_estimated.position.z_val == 0.0
    assert client.simGetCollisionInfo().has_collided is False
    client.rotateByYawRateAsync(30, 1).join()
    imu = client.getImuData()
    assert imu.angular_velocity.z_val == pytest.approx(math.radians(30))
    assert imu.linear_acceleration.z_val == pytest.approx(-9.80665)
    with pytest.raises(RPCError, match="unknown IMU"):
        client.getImuData("NoImu")


def test_pause_installs_the_command_and_continue_for_time_runs_it(client) -> None:
    client.enableApiControl(True)
    client.simSetVehiclePose(pose(0.0, 0.0, -10.0), True)
    t0 = client.getMultirotorState().timestamp
    client.simPause(True)
    assert client.simIsPause() is True
    client.moveByVelocityAsync(0, 2, 0, 1.0).join()  # replies at once: nothing moved
    assert client.getMultirotorState().timestamp == t0
    client.simContinueForTime(0.5)
    s = client.getMultirotorState()
    assert s.timestamp == t0 + 500_000_000 and s.kinematics_estimated.position.y_val > 0
    assert client.simIsPause() is True
    client.simPause(False)  # the pending command runs to its end
    assert client.getMultirotorState().timestamp == t0 + 1_000_000_000
    with pytest.raises(RPCError, match="simulated time"):
        client.simContinueForTime(MAX_COMMAND_S + 1)


def test_objects_list_pose_and_destroy(client) -> None:
    assert client.simListSceneObjects() == ["building_a"]
    assert client.simListSceneObjects("build.*") == ["building_a"]
    p = client.simGetObjectPose("building_a")
    assert xyz(p.position).tolist() == [25.0, 0.0, -15.0]
    assert math.isnan(client.simGetObjectPose("nothing").position.x_val)
    with pytest.raises(RPCError, match="name_regex"):
        client.simListSceneObjects("(")
    assert client.simDestroyObject("nothing") is False


def test_spawn_a_catalogue_object_see_it_and_destroy_it(client) -> None:
    spot = pose(-20.0, 30.0, 0.0, 90.0)
    unit = airsim.Vector3r(1, 1, 1)
    assert client.simSpawnObject("target_red_car", "red_car", spot, unit) == "target_red_car"
    assert client.simListSceneObjects("target_.*") == ["target_red_car"]
    p = client.simGetObjectPose("target_red_car")
    assert xyz(p.position).tolist() == [-20.0, 30.0, 0.0]
    assert p.orientation.z_val == pytest.approx(math.sqrt(0.5))
    client.simSetVehiclePose(pose(-20.0, 30.0, -10.0), True)
    (seg,) = client.simGetImages([airsim.ImageRequest("DownCamera", airsim.ImageType.Segmentation, False, False)])
    centre = np.frombuffer(seg.image_data_uint8, np.uint8).reshape(256, 256, 3)[128, 128]
    assert centre.tolist() != [0, 0, 0]  # not the ground's black: the car is right below
    with pytest.raises(RPCError, match="already exists"):
        client.simSpawnObject("target_red_car", "car", spot, unit)
    with pytest.raises(RPCError, match="unknown asset"):
        client.simSpawnObject("x", "plaid_car", spot, unit)
    with pytest.raises(RPCError, match="scale"):
        client.simSpawnObject("y", "car", spot, airsim.Vector3r(2, 2, 2))
    assert client.simDestroyObject("target_red_car") is True
    assert client.simListSceneObjects("target_.*") == []


def test_a_server_started_with_exit_with_stdin_stops_when_its_stdin_closes() -> None:
    proc = subprocess.Popen([sys.executable, "-m", "aerialvla.sim.server", "--map", "LowTown", "--port", "0",
                             "--exit-with-stdin"], cwd=REPO, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        assert line.startswith("serving LowTown on 127.0.0.1:")
        assert proc.poll() is None
        proc.stdin.close()  # what a parent's death does to the pipe
        assert proc.wait(timeout=10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.stdout.close()


def test_server_module_runs_as_a_subprocess_on_a_real_map() -> None:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-m", "aerialvla.sim.server", "--map", "CityBlocks", "--port", str(port)],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        line = proc.stdout.readline()
        assert line.strip() == f"serving CityBlocks on 127.0.0.1:{port}", proc.stderr.read() if not line else line
        c = airsim.MultirotorClient(port=port, timeout_value=30)
        c.confirmConnection()
        c.simSetVehiclePose(pose(0.0, 0.0, -60.0), True)
        (r,) = c.simGetImages([airsim.ImageRequest("DownCamera", airsim.ImageType.DepthPerspective, True, False)])
        d = np.asarray(r.image_data_float).reshape(r.height, r.width)
        assert d.shape == (256, 256) and np.all(d > 0) and np.all(d <= 60.0 * math.sqrt(3) + 1e-3)
        c.client.close()
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def test_ping_answers_while_another_connection_runs_a_long_command(server) -> None:
    import socket
    import threading

    import msgpack

    port = server.address[1]
    server.api.api_control = True
    done = threading.Event()

    def long_move():
        with socket.create_connection(("127.0.0.1", port), timeout=60) as s:
            s.sendall(msgpack.packb([0, 1, "moveByVelocity", [0.0, 0.0, 0.0, 150.0, 0,
                                                             {"is_rate": True, "yaw_or_rate": 0.0}, ""]]))
            s.recv(1 << 16)
            done.set()

    worker = threading.Thread(target=long_move)
    worker.start()
    try:
        deadline = time.monotonic() + 5
        while server.api.vehicle.state.time_ns == 0 and time.monotonic() < deadline:  # flying now
            time.sleep(0.001)
        with socket.create_connection(("127.0.0.1", port), timeout=60) as s:
            s.sendall(msgpack.packb([0, 9, "ping", []]))
            assert msgpack.unpackb(s.recv(1 << 16)) == [1, 9, None, True]
        assert not done.is_set()  # 150 simulated seconds were still being flown
    finally:
        worker.join(timeout=60)
    assert done.is_set() and server.api.vehicle.state.time_ns == 150_000_000_000
