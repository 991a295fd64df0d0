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

from aerialvla.geometry import quat_from_euler, quat_to_matrix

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
        return (self.width / 2.0) / math.tan(math.radians(self.fov_deg) / 2.0)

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


def _capture_entry(camera: dict[str, Any]) -> dict[str, Any]:
    """The CaptureSettings entry that sets the camera's size: Scene's if listed, else the first.

    AirSim lets every image type have its own size; our renderer casts Scene and depth from one
    set of rays, so one size per camera is kept.
    """
    capture = camera.get("CaptureSettings", [])
    if isinstance(capture, dict):
        capture = [capture]
    for entry in capture:
        if int(entry.get("ImageType", 0)) == 0:
            return entry
    return capture[0] if capture else {}


def camera_table_from_settings(settings: dict[str, Any]) -> dict[str, CameraSpec]:
    """Camera table from a parsed settings.json: the first vehicle's Cameras."""
    vehicles = settings.get("Vehicles") or {}
    if not vehicles:
        raise ValueError("settings.json has no Vehicles")
    vehicle_name, vehicle = next(iter(vehicles.items()))
    cameras = vehicle.get("Cameras") or {}
    if not cameras:
        raise ValueError(f"settings.json vehicle {vehicle_name!r} defines no Cameras")
    table = {}
    for name, camera in cameras.items():
        entry = _capture_entry(camera)
        table[name] = CameraSpec(
            name=name,
            width=int(entry.get("Width", _DEFAULT_SIZE)),
            height=int(entry.get("Height", _DEFAULT_SIZE)),
            fov_deg=float(entry.get("FOV_Degrees", _DEFAULT_FOV)),
            position=(float(camera.get("X", 0.0)), float(camera.get("Y", 0.0)),
                      float(camera.get("Z", 0.0))),
            roll_deg=float(camera.get("Roll", 0.0)),
            pitch_deg=float(camera.get("Pitch", 0.0)),
            yaw_deg=float(camera.get("Yaw", 0.0)),
        )
    return table


def load_camera_table(settings_path: Path | None = None) -> dict[str, CameraSpec]:
    """Camera table from `settings_path` (an AirSim settings.json), or the benchmark's five."""
    if settings_path is None:
        return camera_table_from_settings(default_settings_json())
    return camera_table_from_settings(json.loads(Path(settings_path).read_text()))
