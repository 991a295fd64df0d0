import json
import math

import numpy as np
import pytest
from cli_errors import one_error_line
from typer.testing import CliRunner

from aerialvla.cli import app
from aerialvla.kernel.errors import SettingsError
from aerialvla.kernel.geometry import quat_from_euler
from aerialvla.sim.cameras import (
    CAMERA_FOLDERS,
    CameraSpec,
    camera_table_from_settings,
    default_settings_json,
    load_camera_table,
)
from aerialvla.sim.render import camera_pose, render
from aerialvla.sim.world import World


def test_default_table_is_the_benchmarks_five_cameras():
    table = load_camera_table()
    assert list(table) == ["FrontCamera", "RearCamera", "LeftCamera", "RightCamera", "DownCamera"]
    assert table["FrontCamera"] == CameraSpec("FrontCamera", 256, 256, 90.0, (1.0, 0.0, 0.0), 0.0, 0.0, 0.0)
    assert table["RearCamera"] == CameraSpec("RearCamera", 256, 256, 90.0, (-1.0, 0.0, 0.0), 0.0, 0.0, 180.0)
    assert table["LeftCamera"] == CameraSpec("LeftCamera", 256, 256, 90.0, (0.0, -1.0, 0.0), 0.0, 0.0, -90.0)
    assert table["RightCamera"] == CameraSpec("RightCamera", 256, 256, 90.0, (0.0, 1.0, 0.0), 0.0, 0.0, 90.0)
    assert table["DownCamera"] == CameraSpec("DownCamera", 256, 256, 90.0, (0.0, 0.0, 0.0), 0.0, -90.0, 0.0)
    assert set(CAMERA_FOLDERS) == set(table)
    assert CAMERA_FOLDERS["DownCamera"] == "downcamera"


def test_default_settings_shape():
    s = default_settings_json()
    assert s["ClockSpeed"] == 10 and s["SimMode"] == "Multirotor"
    drone = s["Vehicles"]["Drone_1"]
    assert drone["VehicleType"] == "SimpleFlight"
    capture = drone["Cameras"]["FrontCamera"]["CaptureSettings"]
    assert [c["ImageType"] for c in capture] == [0, 2]
    assert capture[0]["Width"] == 256 and capture[0]["FOV_Degrees"] == 90


def test_settings_file_round_trip_and_custom_resolution(tmp_path):
    path = tmp_path / "settings.json"
    path.write_text(json.dumps(default_settings_json()))
    assert load_camera_table(path) == load_camera_table()
    settings = default_settings_json()
    cam = settings["Vehicles"]["Drone_1"]["Cameras"]["FrontCamera"]
    cam["CaptureSettings"] = [{"ImageType": 2, "Width": 64, "Height": 32, "FOV_Degrees": 40},
                              {"ImageType": 0, "Width": 320, "Height": 200, "FOV_Degrees": 60}]
    cam["Z"] = -0.5
    path.write_text(json.dumps(settings))
    front = load_camera_table(path)["FrontCamera"]
    # The Scene entry sets the size even when it is not listed first.
    assert (front.width, front.height, front.fov_deg, front.position) == (320, 200, 60.0, (1.0, 0.0, -0.5))
    assert front.focal_px == pytest.approx(160.0 / math.tan(math.radians(30.0)), rel=1e-12)
    world = World(name="flat", seed=0, style="test", half_extent=10.0, static=[])
    images = render(world, np.array([0.0, 0.0, -5.0]), quat_from_euler(0.0, 0.0, 0.0), front, (0, 2))
    assert images[0].shape == (200, 320, 3) and images[2].shape == (200, 320)


def test_settings_without_cameras_is_an_error():
    with pytest.raises(ValueError, match="Vehicles"):
        camera_table_from_settings({"SettingsVersion": 1.2})
    with pytest.raises(ValueError, match="Cameras"):
        camera_table_from_settings({"Vehicles": {"Drone_1": {"VehicleType": "SimpleFlight"}}})


def _one_camera(**camera: object) -> dict:
    return {"Vehicles": {"Drone_1": {"Cameras": {"FrontCamera": camera}}}}


@pytest.mark.parametrize("settings, message", [
    ([1], "settings.json must be a JSON object, got [1]"),
    ({"Vehicles": 5}, "settings.json Vehicles must be a JSON object, got 5"),
    ({"Vehicles": {"Drone_1": []}}, "settings.json vehicle 'Drone_1' must be a JSON object, got []"),
    ({"Vehicles": {"Drone_1": {"Cameras": "FrontCamera"}}},
     "settings.json vehicle 'Drone_1' Cameras must be a JSON object, got 'FrontCamera'"),
    (_one_camera(X="1"), "settings.json camera 'FrontCamera' X must be a finite number, got '1'"),
    (_one_camera(Yaw=math.nan), "settings.json camera 'FrontCamera' Yaw must be a finite number, got nan"),
    (_one_camera(CaptureSettings=3), "settings.json camera 'FrontCamera' CaptureSettings must be a list, got 3"),
    (_one_camera(CaptureSettings=[7]), "settings.json camera 'FrontCamera' CaptureSettings entry must be a JSON object"),
    (_one_camera(CaptureSettings=[{"Width": 0}]),
     "settings.json camera 'FrontCamera' Width must be a positive integer, got 0"),
    (_one_camera(CaptureSettings=[{"FOV_Degrees": 180}]),
     "settings.json camera 'FrontCamera' FOV_Degrees must be a finite number in (0, 180), got 180"),
])
def test_settings_of_another_shape_are_settings_errors(settings, message):
    with pytest.raises(SettingsError) as e:
        camera_table_from_settings(settings)
    assert str(e.value).startswith(message)


def test_sim_serve_with_settings_of_another_shape_exits_2(tmp_path):
    path = tmp_path / "settings.json"
    path.write_text(json.dumps({"Vehicles": 5}))
    r = CliRunner().invoke(app, ["sim", "serve", "--map", "CityBlocks", "--settings", str(path)])
    one_error_line(r, "settings.json Vehicles must be a JSON object, got 5")
    path.write_text('{"Vehicles"')
    one_error_line(CliRunner().invoke(app, ["sim", "serve", "--map", "CityBlocks", "--settings", str(path)]),
                   f"cannot read settings {path}: ")


@pytest.mark.parametrize(
    "name, axis, image_down",
    [
        ("FrontCamera", (1, 0, 0), (0, 0, 1)),
        ("RearCamera", (-1, 0, 0), (0, 0, 1)),
        ("LeftCamera", (0, -1, 0), (0, 0, 1)),
        ("RightCamera", (0, 1, 0), (0, 0, 1)),
        ("DownCamera", (0, 0, 1), (-1, 0, 0)),  # image top = body forward
    ],
)
def test_camera_axes_in_body_frame(name, axis, image_down):
    r = load_camera_table()[name].rotation_body()
    np.testing.assert_allclose(r @ [1, 0, 0], axis, atol=1e-12)
    np.testing.assert_allclose(r @ [0, 0, 1], image_down, atol=1e-12)


def test_camera_pose_follows_vehicle_yaw():
    front = load_camera_table()["FrontCamera"]
    q = quat_from_euler(0.0, 0.0, math.pi / 2)  # facing east
    pos, orient = camera_pose(np.array([10.0, 20.0, -30.0]), q, front)
    np.testing.assert_allclose(pos, [10.0, 21.0, -30.0], atol=1e-12)
    np.testing.assert_allclose(np.abs(orient), np.abs(q), atol=1e-12)
