"""Writing recordings in the TravelUAV layout (`layout`): trajectory folders, the expert labels of a
DAgger round and the split files. The simulator's recorder, DAgger and the test factories write
through it; the curation only reads (`reader`).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from aerialvla.formats.traveluav.layout import (
    CAMERAS,
    DESCRIPTION_FILE,
    EXPERT_LABELS_FILE,
    EXPERT_LABELS_FORMAT,
    EXPERT_LABELS_VERSION,
    LOG_DIR,
    LOG_PERIOD_S,
    MARK_FILE,
    MERGED_FILE,
    SCENE_FILE,
    ExpertLabel,
    SceneObjectSpec,
    depth_dir,
)
from aerialvla.formats.traveluav.splits import SPLIT_FILES
from aerialvla.formats.traveluav.writing import json_bytes, write_file
from aerialvla.kernel.depth import encode_depth_uint8
from aerialvla.kernel.errors import LayoutError

SCENE_VERSION = 1  # of scene_objects.json


def _vec(v: Sequence[float] | np.ndarray | None, n: int) -> list[float]:
    if v is None:
        return [0.0] * n
    return [float(x) for x in np.asarray(v, dtype=np.float64).reshape(n)]


def make_log_record(
    tick: int,
    position: Sequence[float] | np.ndarray,
    orientation_xyzw: Sequence[float] | np.ndarray,
    *,
    linear_velocity: Sequence[float] | np.ndarray | None = None,
    linear_acceleration: Sequence[float] | np.ndarray | None = None,
    angular_velocity: Sequence[float] | np.ndarray | None = None,
    angular_acceleration: Sequence[float] | np.ndarray | None = None,
    collision: tuple[bool, str] | None = None,
    timestamp_ns: int | None = None,
    imu_angular_velocity: Sequence[float] | np.ndarray | None = None,
    imu_linear_acceleration: Sequence[float] | np.ndarray | None = None,
    gps_location: Sequence[float] | np.ndarray | None = None,
) -> dict[str, Any]:
    """One `log/NNNNNN.json` record with the benchmark's field names (`gps_location`
    [lat, lon, alt] only when given: the recorder has none, the closed loop reads AirSim's)."""
    q = _vec(orientation_xyzw, 4)
    ts = int(timestamp_ns) if timestamp_ns is not None else int(round(tick * LOG_PERIOD_S * 1e9))
    has_collided, object_name = collision if collision is not None else (False, "")
    state = {
        "position": _vec(position, 3),
        "orientation": q,
        "linear_velocity": _vec(linear_velocity, 3),
        "linear_acceleration": _vec(linear_acceleration, 3),
        "angular_velocity": _vec(angular_velocity, 3),
        "angular_acceleration": _vec(angular_acceleration, 3),
        "collision": {"has_collided": bool(has_collided), "object_name": str(object_name)},
    }
    if gps_location is not None:
        state["gps_location"] = _vec(gps_location, 3)
    state["timestamp"] = ts
    sensors: dict[str, Any] = {"state": state}
    if imu_angular_velocity is not None:
        from aerialvla.kernel.geometry import quat_to_matrix

        sensors["imu"] = {
            "time_stamp": ts,
            "rotation": quat_to_matrix(q).tolist(),
            "orientation": q,
            "linear_acceleration": _vec(imu_linear_acceleration, 3),
            "angular_velocity": _vec(imu_angular_velocity, 3),
        }
    return {"frame": int(tick), "sensors": sensors}



def _png_bytes(image: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", image)
    if not ok:
        raise LayoutError(f"PNG encoding failed for an array of shape {image.shape}")
    return buf.tobytes()


class TrajectoryWriter:
    """Writes one trajectory folder `<root>/<map>/<uuid>/` in the TravelUAV layout."""

    def __init__(self, root: Path, map_name: str, uuid: str) -> None:
        self.dir = Path(root) / map_name / uuid

    def write_log(self, tick: int, record: Mapping[str, Any]) -> None:
        write_file(self.dir / LOG_DIR / f"{tick:06d}.json", json_bytes(record))

    def write_rgb(self, camera: str, tick: int, rgb: np.ndarray) -> None:
        """`rgb` is HxWx3 uint8 in RGB order; the PNG stores RGB (cv2 wants BGR, hence the flip)."""
        if camera not in CAMERAS:
            raise LayoutError(f"unknown camera {camera!r}; expected one of {CAMERAS}")
        write_file(self.dir / camera / f"{tick:06d}.png", _png_bytes(np.ascontiguousarray(rgb[..., ::-1])))

    def write_png(self, camera: str, tick: int, png: bytes) -> None:
        """An RGB view as PNG bytes already encoded (a simulator's reply), written as they are."""
        if camera not in CAMERAS:
            raise LayoutError(f"unknown camera {camera!r}; expected one of {CAMERAS}")
        write_file(self.dir / camera / f"{tick:06d}.png", png)

    def write_depth(self, camera: str, tick: int, depth_m: np.ndarray) -> None:
        if camera not in CAMERAS:
            raise LayoutError(f"unknown camera {camera!r}; expected one of {CAMERAS}")
        write_file(self.dir / depth_dir(camera) / f"{tick:06d}.png", _png_bytes(encode_depth_uint8(depth_m)))

    def write_mark(
        self,
        object_name: str,
        target_position: Sequence[float] | np.ndarray,
        target_rotation: Sequence[float] | np.ndarray | None = None,
        start: Any = None,
        end: Any = None,
    ) -> None:
        mark = {
            "object_name": object_name,
            "target": {"position": _vec(target_position, 3), "rotation": _vec(target_rotation, 3) if target_rotation is not None else [0.0, 0.0, 0.0]},
            "start": start,
            "end": end,
        }
        write_file(self.dir / MARK_FILE, json_bytes(mark))

    def write_descriptions(self, descriptions: Sequence[str]) -> None:
        write_file(self.dir / DESCRIPTION_FILE, json_bytes([str(d) for d in descriptions]))

    def write_scene(self, objects: Sequence[SceneObjectSpec]) -> None:
        """`scene_objects.json`: every object the episode spawned (target first), so a closed loop
        can spawn the same scene again with simSpawnObject (name, asset, pose, scale)."""
        rows = [{"name": o.name, "asset": o.asset, "role": "target" if o.is_target else "distractor",
                 "position": _vec(o.position, 3), "orientation": _vec(o.orientation, 4), "scale": _vec(o.scale, 3)}
                for o in objects]
        write_file(self.dir / SCENE_FILE, json_bytes({"version": SCENE_VERSION, "objects": rows}))



def write_expert_labels(folder: Path, provenance: Mapping[str, Any], labels: Sequence[ExpertLabel]) -> None:
    """`expert_labels.json`: {"format", "version", "provenance": {...}, "frames": [{"tick", "action",
    "land", "actor"}]}, one entry per image frame in tick order."""
    frames = [{"tick": int(l.tick), "action": [float(v) for v in l.action], "land": bool(l.land), "actor": str(l.actor)}
              for l in labels]
    doc = {"format": EXPERT_LABELS_FORMAT, "version": EXPERT_LABELS_VERSION, "provenance": dict(provenance), "frames": frames}
    write_file(Path(folder) / EXPERT_LABELS_FILE, json_bytes(doc))


def write_split_files(directory: Path, splits: Mapping[str, Sequence[tuple[str, int]]]) -> list[Path]:
    """Split files as the benchmark ships them: `{"json": "<Map>/<uuid>/merged_data.json", "frame": k}`,
    k 1-based and contiguous per trajectory (one entry per image frame)."""
    written = []
    for split, entries in splits.items():
        if split not in SPLIT_FILES:
            raise LayoutError(f"unknown split {split!r}; expected one of {sorted(SPLIT_FILES)}")
        rows = [{"json": f"{traj}/{MERGED_FILE}", "frame": k} for traj, n in entries for k in range(1, n + 1)]
        path = Path(directory) / SPLIT_FILES[split]
        write_file(path, (json.dumps(rows) + "\n").encode())
        written.append(path)
    return written
