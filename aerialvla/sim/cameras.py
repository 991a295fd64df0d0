"""Camera table of the embedded world, read from a settings.json of AirSim's shape.

The default table is the TravelUAV benchmark's: five 256x256 cameras with a 90 degree FOV
(FrontCamera x=+1 m, RearCamera x=-1 m yaw 180, LeftCamera y=-1 m yaw -90, RightCamera y=+1 m
yaw 90, DownCamera pitch -90), recording Scene and DepthPerspective.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from aerialvla.kernel import fdlibm
from aerialvla.kernel.errors import SettingsError
from aerialvla.kernel.geometry import quat_from_euler, quat_to_matrix
from aerialvla.kernel.ranges import number_problem

CAMERA_FOLDERS = {
    "FrontCamera": "frontcamera",
    "LeftCamera": "leftcamera",
    "RightCamera": "rightcamera",
    "RearCamera": "rearcamera",
    "DownCamera": "downcamera",
}

# name, body-frame offset (X, Y, Z), Roll, Pitch, Yaw (degrees), as in the benchmark's settings.json.
_BENCHMARK_CAMERAS = (
    ("FrontCamera", (1.0, 0.0, 0.0), 0.0, 0.0, 0.0),
    ("RearCamera", (-1.0, 0.0, 0.0), 0.0, 0.0, 180.0),
    ("LeftCamera", (0.0, -1.0, 0.0), 0.0, 0.0, -90.0),
    ("RightCamera", (0.0, 1.0, 0.0), 0.0, 0.0, 90.0),
    ("DownCamera", (0.0, 0.0, 0.0), 0.0, -90.0, 0.0),
)
_DEFAULT_SIZE = 256
_DEFAULT_FOV = 90.0


@dataclass(frozen=True)
class CameraSpec:
    """One camera: image size, horizontal FOV, and its mount on the body (x fwd, y right, z down)."""

    name: str
    width: int = _DEFAULT_SIZE
    height: int = _DEFAULT_SIZE
    fov_deg: float = _DEFAULT_FOV
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    roll_deg: float = 0.0
    pitch_deg: float = 0.0
    yaw_deg: float = 0.0

    @property
    def focal_px(self) -> float:
        """Focal length in pixels; AirSim's FOV_Degrees is horizontal and pixels are square."""
        return (self.width / 2.0) / fdlibm.tan(math.radians(self.fov_deg) / 2.0)

    def orientation_body(self) -> NDArray[np.float64]:
        """(x, y, z, w) of the camera frame in the body frame (camera x = optical axis)."""
        return quat_from_euler(
            math.radians(self.roll_deg), math.radians(self.pitch_deg), math.radians(self.yaw_deg)
        )

    def rotation_body(self) -> NDArray[np.float64]:
        """3x3 camera-to-body rotation."""
        return quat_to_matrix(self.orientation_body())


def default_settings_json() -> dict[str, Any]:
    """The benchmark's settings.json (TravelUAV's AirSim template, cameras and clock) as a dict."""
    cameras = {}
    for name, (x, y, z), roll, pitch, yaw in _BENCHMARK_CAMERAS:
        capture = [
            {"ImageType": image_type, "Width": _DEFAULT_SIZE, "Height": _DEFAULT_SIZE,
             "FOV_Degrees": _DEFAULT_FOV}
            for image_type in (0, 2)  # Scene and DepthPerspective
        ]
        cameras[name] = {"X": x, "Y": y, "Z": z, "Roll": roll, "Pitch": pitch, "Yaw": yaw,
                         "CaptureSettings": capture}
    return {
        "SettingsVersion": 1.2,
        "SimMode": "Multirotor",
        "ClockSpeed": 10,
        "ViewMode": "NoDisplay",
        "Vehicles": {
            "Drone_1": {
                "VehicleType": "SimpleFlight",
                "LockStep": True,
                "AutoCreate": True,
                "X": 0, "Y": 0, "Z": 0, "Roll": 0, "Pitch": 0, "Yaw": 0,
                "Cameras": cameras,
            }
        },
    }


def _table(value: Any, where: str) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise SettingsError(f"settings.json{' ' if where else ''}{where} must be a JSON object, got {value!r}")
    return value


def _number(table: dict[str, Any], key: str, default: float, where: str, *, low: float = -math.inf,
            high: float = math.inf) -> float:
    """table[key] (default when absent): a finite number in (low, high), or a SettingsError."""
    value = table.get(key, default)
    if wanted := number_problem(value, low, high, low_ok=False, high_ok=False):
        raise SettingsError(f"settings.json {where} {key} must be {wanted}, got {value!r}")
    return float(value)


def _size(table: dict[str, Any], key: str, where: str) -> int:
    value = table.get(key, _DEFAULT_SIZE)
    if not (isinstance(value, int) and not isinstance(value, bool) and value > 0):
        raise SettingsError(f"settings.json {where} {key} must be a positive integer, got {value!r}")
    return value


def _capture_entry(camera: dict[str, Any], where: str) -> dict[str, Any]:
    """The CaptureSettings entry that sets the camera's size: Scene's if listed, else the first.

    AirSim lets every image type have its own size; our renderer casts Scene and depth from one
    set of rays, so one size per camera is kept.
    """
    capture = camera.get("CaptureSettings", [])
    if isinstance(capture, dict):
        capture = [capture]
    if not isinstance(capture, list):
        raise SettingsError(f"settings.json {where} CaptureSettings must be a list, got {capture!r}")
    entries = [_table(entry, f"{where} CaptureSettings entry") for entry in capture]
    for entry in entries:
        if entry.get("ImageType", 0) == 0:
            return entry
    return entries[0] if entries else {}


def camera_table_from_settings(settings: Any) -> dict[str, CameraSpec]:
    """Camera table from a parsed settings.json: the first vehicle's Cameras. A settings of
    another shape (a vehicle table that is a number, a size that is text) is a SettingsError."""
    vehicles = _table(settings, "").get("Vehicles") or {}
    if not vehicles:
        raise SettingsError("settings.json has no Vehicles")
    vehicle_name, vehicle = next(iter(_table(vehicles, "Vehicles").items()))
    cameras = _table(vehicle, f"vehicle {vehicle_name!r}").get("Cameras") or {}
    if not cameras:
        raise SettingsError(f"settings.json vehicle {vehicle_name!r} defines no Cameras")
    table = {}
    for name, camera in _table(cameras, f"vehicle {vehicle_name!r} Cameras").items():
        where = f"camera {name!r}"
        entry = _capture_entry(_table(camera, where), where)
        table[name] = CameraSpec(
            name=name,
            width=_size(entry, "Width", where),
            height=_size(entry, "Height", where),
            fov_deg=_number(entry, "FOV_Degrees", _DEFAULT_FOV, where, low=0.0, high=180.0),
            position=(_number(camera, "X", 0.0, where), _number(camera, "Y", 0.0, where),
                      _number(camera, "Z", 0.0, where)),
            roll_deg=_number(camera, "Roll", 0.0, where),
            pitch_deg=_number(camera, "Pitch", 0.0, where),
            yaw_deg=_number(camera, "Yaw", 0.0, where),
        )
    return table


def read_settings(settings_path: Path | None = None) -> dict[str, Any]:
    """The parsed settings.json at `settings_path` (the benchmark's when None); SettingsError
    naming the file when it cannot be read or parsed."""
    if settings_path is None:
        return default_settings_json()
    try:
        return json.loads(Path(settings_path).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise SettingsError(f"cannot read settings {settings_path}: {e}") from None


def load_camera_table(settings_path: Path | None = None) -> dict[str, CameraSpec]:
    """Camera table from `settings_path` (an AirSim settings.json), or the benchmark's five."""
    return camera_table_from_settings(read_settings(settings_path))
