"""The TravelUAV on-disk layout: the one module that reads and writes it.

    <root>/<Map>/<uuid>/log/NNNNNN.json           one per 0.1 s log tick
    <root>/<Map>/<uuid>/<camera>/NNNNNN.png        RGB, every 5th tick
    <root>/<Map>/<uuid>/<camera>_depth/NNNNNN.png  uint8 depth, value = d / 100 * 255
    <root>/<Map>/<uuid>/mark.json, object_description.json
    <root>/<Map>/<uuid>/scene_objects.json        this toolkit's addition: every object the episode spawned
    split files: trainset.json, seen_valset.json, unseen_valset.json

and the closed-loop evaluation's output in the benchmark's own layout (what its metric script reads):

    <results>/<prefix><uuid>/log/NNNNNN.json, <camera>/NNNNNN.png, ori_info.json, object_description.json
    <sources>/<Map>/<uuid>/merged_data.json       trajectory_raw_detailed: the source's every log tick

Readers are tolerant where the reference marks a fact unverified (only state.position and
state.orientation are relied on), and never follow a path out of the source root. Hot paths (one
call per log tick or image) take and give plain `str` paths: pathlib costs more than the read.
"""

from __future__ import annotations

import json
import math
import os
import struct
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
import orjson
import pyspng

from aerialvla.errors import FrameInputError, LayoutError
from pipeline.atomic import write_bytes_atomic

CAMERAS = ("frontcamera", "leftcamera", "rightcamera", "rearcamera", "downcamera")
DEPTH_SUFFIX = "_depth"
LOG_DIR = "log"
MARK_FILE = "mark.json"
DESCRIPTION_FILE = "object_description.json"
SCENE_FILE = "scene_objects.json"
SPAWN_AREA_FILE = "map_spawnarea_info.json"
MERGED_FILE = "merged_data.json"
ORI_INFO_FILE = "ori_info.json"
# Our addition to the layout (DAgger rounds): the expert's label for every image frame's state.
EXPERT_LABELS_FILE = "expert_labels.json"
EXPERT_LABELS_FORMAT = "aerialvla-expert-labels"
EXPERT_LABELS_VERSION = 1
SCENE_VERSION = 1
LOG_PERIOD_S = 0.1  # implied by the dataset's folder name "replay_data_log0.1_image0.5" (unverified)
IMAGE_EVERY = 5  # an image frame every 5th log tick: one action step is one image step
DEPTH_MAX_M = 100.0


@dataclass(frozen=True)
class SceneObjectSpec:
    """One object spawned for an episode (the target or a distractor), as the recording stores it."""

    name: str
    asset: str
    position: tuple[float, float, float]  # NED metres
    orientation: tuple[float, float, float, float]  # (x, y, z, w)
    scale: tuple[float, float, float]
    is_target: bool = False


# split name -> file name; the last two are this toolkit's refinements of the benchmark's mixed
# unseen file (the embedded world writes them; the real download does not have them).
SPLIT_FILES: dict[str, str] = {
    "train": "trainset.json",
    "test_seen": "seen_valset.json",
    "test_unseen": "unseen_valset.json",
    "test_unseen_object": "unseen_object_valset.json",
    "test_unseen_map": "unseen_map_valset.json",
}


def depth_dir(camera: str) -> str:
    return camera + DEPTH_SUFFIX


def image_step_s(log_period_s: float = LOG_PERIOD_S) -> float:
    """Seconds between two image frames (and the span of one action): IMAGE_EVERY log periods."""
    return IMAGE_EVERY * log_period_s


# ---------------------------------------------------------------- depth encoding

def encode_depth_uint8(depth_m: np.ndarray) -> np.ndarray:
    """Metres -> uint8 counts: clip to [0, 100] m, value = d / 100 * 255 rounded half up
    (so a decode is within half a count, 0.196 m; no data / sky counts as far)."""
    d = np.nan_to_num(np.asarray(depth_m, dtype=np.float64), nan=DEPTH_MAX_M, posinf=DEPTH_MAX_M)
    return np.floor(np.clip(d, 0.0, DEPTH_MAX_M) * 255.0 / DEPTH_MAX_M + 0.5).astype(np.uint8)


def decode_depth_m(values: np.ndarray) -> np.ndarray:
    """uint8 counts -> metres (value * 100 / 255: exact, so count 51 is exactly 20.0 m)."""
    return np.asarray(values, dtype=np.float64) * DEPTH_MAX_M / 255.0


# ---------------------------------------------------------------- writing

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
        from aerialvla.geometry import quat_to_matrix

        sensors["imu"] = {
            "time_stamp": ts,
            "rotation": quat_to_matrix(q).tolist(),
            "orientation": q,
            "linear_acceleration": _vec(imu_linear_acceleration, 3),
            "angular_velocity": _vec(imu_angular_velocity, 3),
        }
    return {"frame": int(tick), "sensors": sensors}


def _atomic_write_bytes(path: Path, data: bytes) -> None:
    # No fsync: a recording is written into a temporary folder renamed whole when complete.
    write_bytes_atomic(path, data, durable=False)


def _json_bytes(obj: Any) -> bytes:
    return (json.dumps(obj, indent=1, sort_keys=False) + "\n").encode()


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
        _atomic_write_bytes(self.dir / LOG_DIR / f"{tick:06d}.json", _json_bytes(record))

    def write_rgb(self, camera: str, tick: int, rgb: np.ndarray) -> None:
        """`rgb` is HxWx3 uint8 in RGB order; the PNG stores RGB (cv2 wants BGR, hence the flip)."""
        if camera not in CAMERAS:
            raise LayoutError(f"unknown camera {camera!r}; expected one of {CAMERAS}")
        _atomic_write_bytes(self.dir / camera / f"{tick:06d}.png", _png_bytes(np.ascontiguousarray(rgb[..., ::-1])))

    def write_png(self, camera: str, tick: int, png: bytes) -> None:
        """An RGB view as PNG bytes already encoded (a simulator's reply), written as they are."""
        if camera not in CAMERAS:
            raise LayoutError(f"unknown camera {camera!r}; expected one of {CAMERAS}")
        _atomic_write_bytes(self.dir / camera / f"{tick:06d}.png", png)

    def write_depth(self, camera: str, tick: int, depth_m: np.ndarray) -> None:
        if camera not in CAMERAS:
            raise LayoutError(f"unknown camera {camera!r}; expected one of {CAMERAS}")
        _atomic_write_bytes(self.dir / depth_dir(camera) / f"{tick:06d}.png", _png_bytes(encode_depth_uint8(depth_m)))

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
        _atomic_write_bytes(self.dir / MARK_FILE, _json_bytes(mark))

    def write_descriptions(self, descriptions: Sequence[str]) -> None:
        _atomic_write_bytes(self.dir / DESCRIPTION_FILE, _json_bytes([str(d) for d in descriptions]))

    def write_scene(self, objects: Sequence[SceneObjectSpec]) -> None:
        """`scene_objects.json`: every object the episode spawned (target first), so a closed loop
        can spawn the same scene again with simSpawnObject (name, asset, pose, scale)."""
        rows = [{"name": o.name, "asset": o.asset, "role": "target" if o.is_target else "distractor",
                 "position": _vec(o.position, 3), "orientation": _vec(o.orientation, 4), "scale": _vec(o.scale, 3)}
                for o in objects]
        _atomic_write_bytes(self.dir / SCENE_FILE, _json_bytes({"version": SCENE_VERSION, "objects": rows}))


@dataclass(frozen=True)
class ExpertLabel:
    """The expert's answer for the state of one image frame: the action to the next image step
    (dx forward m, dz down m, dpsi rad, in the heading frame of the frame's pose) or LAND, and
    who flew that step ("expert" or "policy")."""

    tick: int
    action: tuple[float, float, float]
    land: bool
    actor: str


def write_expert_labels(folder: Path, provenance: Mapping[str, Any], labels: Sequence[ExpertLabel]) -> None:
    """`expert_labels.json`: {"format", "version", "provenance": {...}, "frames": [{"tick", "action",
    "land", "actor"}]}, one entry per image frame in tick order."""
    frames = [{"tick": int(l.tick), "action": [float(v) for v in l.action], "land": bool(l.land), "actor": str(l.actor)}
              for l in labels]
    doc = {"format": EXPERT_LABELS_FORMAT, "version": EXPERT_LABELS_VERSION, "provenance": dict(provenance), "frames": frames}
    _atomic_write_bytes(Path(folder) / EXPERT_LABELS_FILE, _json_bytes(doc))


def read_expert_labels(folder: Path) -> tuple[dict[str, Any], dict[int, ExpertLabel]] | None:
    """(provenance, tick -> label) of a trajectory folder, None without the file; LayoutError for
    a file that is not a valid label addition (one line naming what is wrong)."""
    path = Path(folder) / EXPERT_LABELS_FILE
    if not path.is_file():
        return None
    try:
        doc = read_json(path)
    except (json.JSONDecodeError, UnicodeDecodeError, OSError) as e:
        raise LayoutError(f"{EXPERT_LABELS_FILE} does not parse: {e}") from None
    if not isinstance(doc, dict) or doc.get("format") != EXPERT_LABELS_FORMAT:
        raise LayoutError(f"{EXPERT_LABELS_FILE} is not an {EXPERT_LABELS_FORMAT} file")
    if doc.get("version") != EXPERT_LABELS_VERSION:
        raise LayoutError(f"{EXPERT_LABELS_FILE} has version {doc.get('version')!r}, this toolkit reads {EXPERT_LABELS_VERSION}")
    provenance, frames = doc.get("provenance"), doc.get("frames")
    if not isinstance(provenance, dict) or not isinstance(frames, list):
        raise LayoutError(f"{EXPERT_LABELS_FILE} needs a provenance object and a frames list")
    labels: dict[int, ExpertLabel] = {}
    for i, f in enumerate(frames):
        ok = (isinstance(f, dict) and isinstance(f.get("tick"), int) and not isinstance(f["tick"], bool)
              and f["tick"] >= 0 and isinstance(f.get("action"), list) and len(f["action"]) == 3
              and all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in f["action"])
              and isinstance(f.get("land"), bool) and f.get("actor") in ("expert", "policy"))
        if not ok:
            raise LayoutError(f"{EXPERT_LABELS_FILE} frame {i} is not {{tick >= 0, action [3 finite numbers], "
                              "land bool, actor expert|policy}")
        if f["tick"] in labels:
            raise LayoutError(f"{EXPERT_LABELS_FILE} labels tick {f['tick']} twice")
        labels[f["tick"]] = ExpertLabel(f["tick"], tuple(float(v) for v in f["action"]), f["land"], f["actor"])  # type: ignore[arg-type]
    return provenance, labels


class EvalEpisodeWriter:
    """One closed-loop episode folder in the benchmark's results layout (evaluation.md):
    `log/NNNNNN.json` for every sample, `<camera>/NNNNNN.png` where the sample carried images,
    `ori_info.json` pointing at the folder holding the source's merged_data.json, and the
    source's `object_description.json`."""

    def __init__(self, folder: Path) -> None:
        self.dir = Path(folder)

    def write_log(self, index: int, record: Mapping[str, Any]) -> None:
        _atomic_write_bytes(self.dir / LOG_DIR / f"{index:06d}.json", _json_bytes(record))

    def write_png(self, camera: str, index: int, png: bytes) -> None:
        """PNG bytes exactly as the simulator sent them (no re-encoding)."""
        if camera not in CAMERAS and camera.removesuffix(DEPTH_SUFFIX) not in CAMERAS:
            raise LayoutError(f"unknown camera folder {camera!r}; expected one of {CAMERAS} (or their _depth twins)")
        _atomic_write_bytes(self.dir / camera / f"{index:06d}.png", png)

    def write_ori_info(self, source_dir: Path) -> None:
        """`{"ori_traj_dir": ...}`: absolute, as the benchmark writes it (its metric script opens the
        path as given, so a relative one would only work from one working directory)."""
        _atomic_write_bytes(self.dir / ORI_INFO_FILE, _json_bytes({"ori_traj_dir": os.path.abspath(source_dir)}))

    def write_descriptions(self, descriptions: Sequence[str]) -> None:
        _atomic_write_bytes(self.dir / DESCRIPTION_FILE, _json_bytes([str(d) for d in descriptions]))


def write_merged_data(folder: Path, ticks: Sequence[LogTick], image_ticks: Sequence[int], instruction: str) -> Path:
    """`merged_data.json` as the benchmark's tools generate it: `trajectory_raw_detailed` (position and
    orientation of every log tick, in tick order: what the metric script reads), `trajectory_raw` and
    `index` (the image ticks), `length`, and the instruction in `conversations`."""
    by_tick = {t.tick: t for t in ticks}
    detailed = [{"position": list(t.position), "orientation": list(t.orientation)} for t in ticks]
    raw = [{"position": list(by_tick[k].position), "orientation": list(by_tick[k].orientation)} for k in image_ticks]
    merged = {
        "trajectory_raw": raw,
        "trajectory_raw_detailed": detailed,
        "index": list(image_ticks),
        "length": len(image_ticks),
        "conversations": [{"from": "human", "value": instruction}, {"from": "gpt", "value": ""}],
    }
    path = Path(folder) / MERGED_FILE
    _atomic_write_bytes(path, (json.dumps(merged) + "\n").encode())
    return path


def write_split_files(directory: Path, splits: Mapping[str, Sequence[tuple[str, int]]]) -> list[Path]:
    """Split files as the benchmark ships them: `{"json": "<Map>/<uuid>/merged_data.json", "frame": k}`,
    k 1-based and contiguous per trajectory (one entry per image frame)."""
    written = []
    for split, entries in splits.items():
        if split not in SPLIT_FILES:
            raise LayoutError(f"unknown split {split!r}; expected one of {sorted(SPLIT_FILES)}")
        rows = [{"json": f"{traj}/merged_data.json", "frame": k} for traj, n in entries for k in range(1, n + 1)]
        path = Path(directory) / SPLIT_FILES[split]
        _atomic_write_bytes(path, (json.dumps(rows) + "\n").encode())
        written.append(path)
    return written


# ---------------------------------------------------------------- reading

@dataclass(frozen=True)
class TrajectoryRef:
    map: str
    uuid: str
    path: Path  # the trajectory folder, inside the source root

    @property
    def traj_id(self) -> str:
        return f"{self.map}/{self.uuid}"


def is_inside(root: Path, path: Path) -> bool:
    """True when `path`, with every symlink resolved, stays inside `root` (also resolved)."""
    try:
        Path(os.path.realpath(path)).relative_to(os.path.realpath(root))
    except ValueError:
        return False
    return True


def leaves_root(root: Path | str, path: Path | str, *, is_link: bool | None = None) -> bool:
    """True when a symlink (the file itself, or one on its folder's way) takes `path` out of `root`.

    A plain entry in a folder that stays inside stays inside too, so only symlinks and each
    folder once pay for resolving the path (resolving every file costs more than reading it).
    `is_link`: whether `path` itself is a symlink, when the caller's directory scan knows."""
    link = os.path.islink(path) if is_link is None else is_link
    if link or _folder_leaves(str(root), os.path.dirname(path)):
        return not is_inside(Path(root), Path(path))
    return False


@lru_cache(maxsize=4096)
def _folder_leaves(root: str, folder: str) -> bool:
    return not is_inside(Path(root), Path(folder))


def looks_like_trajectory(path: Path) -> bool:
    return (path / LOG_DIR).exists() or any((path / c).exists() for c in CAMERAS) or (path / MARK_FILE).exists()


def discover_trajectories(root: Path) -> Iterator[TrajectoryRef]:
    """Every `<root>/<Map>/<uuid>/` that looks like a trajectory, in sorted order.

    Symlinked folders are yielded too (ingest quarantines those that leave the root)."""
    root = Path(root)
    if not root.is_dir():
        raise LayoutError(f"source folder {root} does not exist or is not a folder")
    for map_dir in sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith(".")):
        for traj_dir in sorted(p for p in map_dir.iterdir() if p.is_dir() and not p.name.startswith(".")):
            if looks_like_trajectory(traj_dir):
                yield TrajectoryRef(map_dir.name, traj_dir.name, traj_dir)


def tick_of(name: str) -> int | None:
    """`000005.png` -> 5; None for names that are not a tick number."""
    stem = name.split(".", 1)[0]
    return int(stem) if stem.isdigit() else None


def list_ticks(folder: Path, suffix: str) -> dict[int, list[Path]]:
    """tick -> files in `folder` with that tick (more than one means a duplicate: '5.png' and '000005.png')."""
    return {tick: [Path(f.path) for f in files] for tick, files in scan_ticks(str(folder), suffix).items()}


@dataclass(frozen=True)
class TickFile:
    path: str
    name: str
    is_link: bool


def scan_ticks(folder: str, suffix: str) -> dict[int, list[TickFile]]:
    """`list_ticks` for hot paths: str paths, and whether each entry is a symlink (from the
    directory scan itself, no extra system call); empty when the folder does not exist."""
    out: dict[int, list[TickFile]] = {}
    try:
        it = os.scandir(folder)
    except (FileNotFoundError, NotADirectoryError):
        return out
    with it:
        for entry in it:
            if entry.name.endswith(suffix):
                tick = tick_of(entry.name)
                if tick is not None:
                    out.setdefault(tick, []).append(TickFile(entry.path, entry.name, entry.is_symlink()))
    return out


def read_json(path: Path | str) -> Any:
    """Parsed JSON; json.JSONDecodeError when the file is not valid UTF-8 JSON.

    orjson parses log records several times faster than json, but rejects the NaN / Infinity that
    Python's json writes for non-finite floats (a log may hold them in an optional field); such a
    file is parsed again by json, which reads them."""
    with open(path, "rb") as f:
        data = f.read()
    try:
        return orjson.loads(data)
    except orjson.JSONDecodeError:
        return json.loads(data)


@dataclass(frozen=True)
class LogTick:
    tick: int
    frame_field: int | None
    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float]
    timestamp_ns: int | None
    imu_angular_velocity: tuple[float, float, float] | None


def parse_log_record(tick: int, record: Any) -> LogTick:
    """Validate the fields the toolkit relies on; raise LayoutError naming what is wrong."""
    if not isinstance(record, dict):
        raise LayoutError("log record is not a JSON object")
    try:
        state = record["sensors"]["state"]
        pos = state["position"]
        ori = state["orientation"]
    except (KeyError, TypeError):
        raise LayoutError("log record lacks sensors.state.position/orientation") from None
    position = _floats(pos, 3, "position")
    orientation = _floats(ori, 4, "orientation")
    ts = state.get("timestamp")
    imu = record["sensors"].get("imu") if isinstance(record["sensors"], dict) else None
    w = None
    if isinstance(imu, dict) and imu.get("angular_velocity") is not None:
        try:  # optional field: unusable means absent (the yaw rate then comes from orientations)
            w = _floats(imu["angular_velocity"], 3, "imu.angular_velocity")
        except LayoutError:
            w = None
    frame_field = record.get("frame")
    return LogTick(
        tick=tick,
        frame_field=int(frame_field) if isinstance(frame_field, (int, float)) and not isinstance(frame_field, bool) else None,
        position=position,  # type: ignore[arg-type]
        orientation=orientation,  # type: ignore[arg-type]
        timestamp_ns=int(ts) if isinstance(ts, (int, float)) and not isinstance(ts, bool) and math.isfinite(ts) else None,
        imu_angular_velocity=w,  # type: ignore[arg-type]
    )


def _floats(v: Any, n: int, what: str) -> tuple[float, ...]:
    if isinstance(v, dict):  # AirSim struct form {"x_val": ..} (tolerated)
        keys = ("x_val", "y_val", "z_val", "w_val")[:n]
        v = [v.get(k) for k in keys]
    if not isinstance(v, (list, tuple)) or len(v) != n:
        raise LayoutError(f"{what} is not a list of {n} numbers")
    try:
        return tuple(map(float, v))
    except (TypeError, ValueError):
        raise LayoutError(f"{what} holds a non-number") from None


def read_mark_target(traj_dir: Path) -> tuple[str, tuple[float, float, float]]:
    """(object_name, target position) from mark.json; LayoutError when missing or unusable."""
    _, name, pos = _read_mark(traj_dir)
    return name, pos


def _read_mark(traj_dir: Path) -> tuple[dict[str, Any], str, tuple[float, float, float]]:
    """mark.json parsed once: (the dict, object_name, target position), validated."""
    path = traj_dir / MARK_FILE
    if not path.is_file():
        raise LayoutError("mark.json is missing")
    try:
        mark = read_json(path)
        target = mark["target"]["position"]
    except (json.JSONDecodeError, UnicodeDecodeError):
        raise LayoutError("mark.json is not valid JSON") from None
    except (KeyError, TypeError):
        raise LayoutError("mark.json has no target.position") from None
    pos = _floats(target, 3, "mark.json target.position")
    if not all(math.isfinite(x) for x in pos):
        raise LayoutError("mark.json target.position is not finite")
    name = mark.get("object_name", "") if isinstance(mark, dict) else ""
    return mark, str(name), pos  # type: ignore[return-value]


def read_descriptions(traj_dir: Path) -> list[str]:
    path = traj_dir / DESCRIPTION_FILE
    if not path.is_file():
        raise LayoutError("object_description.json is missing")
    try:
        data = read_json(path)
    except (json.JSONDecodeError, UnicodeDecodeError):
        raise LayoutError("object_description.json is not valid JSON") from None
    if isinstance(data, str):
        data = [data]
    if not isinstance(data, list):
        raise LayoutError("object_description.json is not a list of strings")
    out = [d.strip() for d in data if isinstance(d, str) and d.strip()]
    if not out:
        raise LayoutError("object_description.json holds no description")
    return out


def read_scene(traj_dir: Path) -> tuple[SceneObjectSpec, ...] | None:
    """The episode's spawned objects from `scene_objects.json`; None for a recording without one
    (older embedded recordings, the TravelUAV download)."""
    path = traj_dir / SCENE_FILE
    if not path.is_file():
        return None
    try:
        data = read_json(path)
        rows = data["objects"]
        out = tuple(SceneObjectSpec(
            name=str(r["name"]), asset=str(r["asset"]),
            position=_floats(r["position"], 3, "scene position"),  # type: ignore[arg-type]
            orientation=_floats(r["orientation"], 4, "scene orientation"),  # type: ignore[arg-type]
            scale=_floats(r["scale"], 3, "scene scale"),  # type: ignore[arg-type]
            is_target=r["role"] == "target") for r in rows)
    except (json.JSONDecodeError, UnicodeDecodeError):
        raise LayoutError(f"{SCENE_FILE} is not valid JSON") from None
    except (KeyError, TypeError):
        raise LayoutError(f"{SCENE_FILE} lacks objects[].name/asset/role/position/orientation/scale") from None
    if sum(o.is_target for o in out) != 1:
        raise LayoutError(f"{SCENE_FILE} must name exactly one target, it names {sum(o.is_target for o in out)}")
    return out


def read_mark(traj_dir: Path) -> dict[str, Any]:
    """mark.json as a dict (validated like `read_mark_target`)."""
    return _read_mark(traj_dir)[0]


def read_log_ticks(traj_dir: Path) -> list[LogTick]:
    """Every log record of a trajectory in tick order; LayoutError naming the first bad file."""
    files = list_ticks(traj_dir / LOG_DIR, ".json")
    if not files:
        raise LayoutError(f"{traj_dir / LOG_DIR} holds no log record")
    out = []
    for tick in sorted(files):
        if len(files[tick]) > 1:
            raise LayoutError(f"log tick {tick} has {len(files[tick])} files ({', '.join(p.name for p in files[tick])})")
        path = files[tick][0]
        name = f"{LOG_DIR}/{path.name}"  # relative to the trajectory folder the caller names
        try:
            out.append(parse_log_record(tick, read_json(path)))
        except (OSError, json.JSONDecodeError, UnicodeDecodeError):
            raise LayoutError(f"log record {name} cannot be read as JSON") from None
        except LayoutError as e:
            raise LayoutError(f"log record {name}: {e}") from None
        if not all(math.isfinite(v) for v in out[-1].position + out[-1].orientation):
            raise LayoutError(f"log record {name}: position or orientation is not finite")
    return out


def read_split_files(directory: Path) -> dict[str, list[str]]:
    """split name -> the `<Map>/<uuid>` keys its file names (in file order, deduplicated).

    Only the `<Map>/<uuid>` part of each entry's "json" path identifies the trajectory."""
    out: dict[str, list[str]] = {}
    for split, fname in SPLIT_FILES.items():
        path = Path(directory) / fname
        if not path.is_file():
            continue
        try:
            entries = read_json(path)
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise LayoutError(f"split file {path} is not valid JSON: {e}") from None
        if not isinstance(entries, list):
            raise LayoutError(f"split file {path} is not a JSON list")
        seen: dict[str, None] = {}
        for i, entry in enumerate(entries):
            ref = entry.get("json") if isinstance(entry, dict) else entry
            if not isinstance(ref, str):
                raise LayoutError(f"split file {path} entry {i} has no 'json' path")
            parts = [p for p in ref.replace("\\", "/").split("/") if p]
            if parts and parts[-1].endswith(".json"):
                parts = parts[:-1]
            seen.setdefault("/".join(parts[-2:]) if ".." not in parts else "/".join(parts), None)
        out[split] = list(seen)
    return out


# The most specific split wins when a trajectory is named twice (the benchmark's unseen file mixes
# unseen-object and unseen-map episodes; the embedded world's refined files tell them apart).
SPLIT_PRIORITY = ("test_unseen_map", "test_unseen_object", "test_unseen", "test_seen", "train")
# The maps the benchmark's metric script counts as unseen scenes (utils/metric.py split_data).
UNSEEN_SCENE_MAPS = ("Carla_Town03", "ModularPark")


def split_of_trajectories(names: Mapping[str, Sequence[str]]) -> dict[str, str]:
    """`<Map>/<uuid>` -> its split, from `read_split_files`' output, the most specific first."""
    out: dict[str, str] = {}
    for split in reversed(SPLIT_PRIORITY):
        for key in names.get(split, []):
            out[key] = split
    return out


@dataclass(frozen=True)
class SpawnArea:
    """One 18-field entry of `map_spawnarea_info.json` (box min xyz, box max xyz, euler, object
    xyz [9:12], quaternion w x y z [12:16], asset name [16], scale [17])."""

    key: tuple[float, float, float]  # where the benchmark measures the distance from mark.json's target
    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float]  # (x, y, z, w)
    asset: str
    scale: float


def read_spawn_objects(path: Path) -> dict[str, list[SpawnArea]]:
    """map -> the spawnable entries of `map_spawnarea_info.json`, as the benchmark's evaluation
    uses them: entries with fewer than 18 fields are skipped (as it skips them); the key is the
    box's min corner + (1, 1, 0.5), the point the benchmark snaps mark.json's target to
    (src/vlnce_src/env_uav.py find_closest_area), not the object position."""
    try:
        data = read_json(path)
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as e:
        raise LayoutError(f"spawn-area table {path} cannot be read: {e}") from None
    if not isinstance(data, dict):
        raise LayoutError(f"spawn-area table {path} is not a JSON object of map -> list")
    out: dict[str, list[SpawnArea]] = {}
    for map_name, areas in data.items():
        rows = []
        for i, a in enumerate(areas if isinstance(areas, list) else []):
            if not isinstance(a, list) or len(a) < 18:
                continue
            where = f"spawn-area table {path}: {map_name}[{i}]"
            lo = _floats(a[0:3], 3, f"{where} box min")
            w, x, y, z = _floats(a[12:16], 4, f"{where} quaternion")
            (scale,) = _floats(a[17:18], 1, f"{where} scale")
            if not isinstance(a[16], str):
                raise LayoutError(f"{where}: field 16 (asset name) is not a string")
            rows.append(SpawnArea(key=(lo[0] + 1.0, lo[1] + 1.0, lo[2] + 0.5),
                                  position=_floats(a[9:12], 3, f"{where} object xyz"),  # type: ignore[arg-type]
                                  orientation=(x, y, z, w), asset=a[16], scale=scale))
        out[map_name] = rows
    return out


# PNG header: 8-byte signature, then the IHDR chunk (length, "IHDR", width, height, bit depth, colour type).
_PNG_SIG = b"\x89PNG\r\n\x1a\n"
_PNG_CHANNELS = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}


@dataclass(frozen=True)
class PngHeader:
    width: int
    height: int
    channels: int
    bit_depth: int


def read_png_header(path: Path) -> PngHeader:
    """Size and channels from the IHDR chunk without decoding (cheap validation of every file)."""
    with open(path, "rb") as f:
        return parse_png_header(f.read(33))


def parse_png_header(data: bytes) -> PngHeader:
    """`read_png_header` of PNG bytes already read (only the first 33 are looked at)."""
    head = data[:33]
    if len(head) == 0:
        raise LayoutError("zero-byte PNG")
    if len(head) < 33 or head[:8] != _PNG_SIG or head[12:16] != b"IHDR":
        raise LayoutError("not a PNG (bad signature or truncated header)")
    width, height, bit_depth, colour_type = struct.unpack(">IIBB", head[16:26])
    if colour_type not in _PNG_CHANNELS:
        raise LayoutError(f"PNG has unknown colour type {colour_type}")
    return PngHeader(width, height, _PNG_CHANNELS[colour_type], bit_depth)


def _png_kind(data: bytes) -> tuple[int, int, bool] | None:
    """(bit depth, colour type, has a tRNS chunk) from the chunks before the first IDAT; None when
    the bytes do not start like a PNG."""
    if data[:8] != _PNG_SIG or data[12:16] != b"IHDR":
        return None
    bit_depth, colour_type = data[24], data[25]
    pos, trns = 8, False
    while pos + 8 <= len(data):
        length = int.from_bytes(data[pos:pos + 4], "big")
        kind = data[pos + 4:pos + 8]
        if kind == b"IDAT":
            break
        trns = trns or kind == b"tRNS"
        pos += 12 + length
    return bit_depth, colour_type, trns


def decode_png(data: bytes, *, grayscale: bool = False, channels: Literal["bgr", "rgb"] = "bgr") -> np.ndarray:
    """PNG bytes -> array: colour H x W x 3 in `channels` order (BGR by default, as cv2 gives),
    grayscale as stored (H x W for a 1-channel PNG); LayoutError when truncated or corrupt.

    The layout's own kinds (8-bit RGB, 8-bit gray, no transparency) decode with libspng, about
    1.3x faster than OpenCV's libpng with identical pixels (PNG is lossless); every other kind goes
    through OpenCV's own conversions (IMREAD_COLOR, IMREAD_UNCHANGED), so the pixels never depend
    on which decoder ran."""
    # A file cut short has no IEND chunk; catching that here also spares the user libpng's own
    # "input buffer is incomplete" line on stderr for every truncated file.
    if b"IEND" not in data[-64:]:
        raise LayoutError("PNG cannot be decoded (truncated or corrupt)")
    if _png_kind(data) == (8, 0 if grayscale else 2, False):
        try:
            img = pyspng.load(data)
        except RuntimeError:
            raise LayoutError("PNG cannot be decoded (truncated or corrupt)") from None
        return cv2.cvtColor(img, cv2.COLOR_RGB2BGR) if not grayscale and channels == "bgr" else img
    flag = cv2.IMREAD_UNCHANGED if grayscale else cv2.IMREAD_COLOR
    img = cv2.imdecode(np.frombuffer(data, np.uint8), flag)
    if img is None:
        raise LayoutError("PNG cannot be decoded (truncated or corrupt)")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB) if not grayscale and channels == "rgb" else img


def scan_depth_folder(traj_dir: Path, camera: str) -> dict[int, list[TickFile]]:
    """tick -> files of `<camera>_depth/` (scan once, then read several ticks with `read_depth_counts`)."""
    return scan_ticks(str(traj_dir / depth_dir(camera)), ".png")


def read_depth_counts(traj_dir: Path, root: Path, camera: str, tick: int, *,
                      listing: Mapping[int, list[TickFile]] | None = None) -> np.ndarray:
    """The uint8 counts of `<camera>_depth/<tick>.png` (metres: `decode_depth_m`); FrameInputError
    with the ledger's reason when the file is missing, duplicated, outside the root, not a
    1-channel 8-bit PNG, or undecodable. `listing`: the folder's `scan_depth_folder`, if at hand."""
    folder = traj_dir / depth_dir(camera)
    files = (scan_depth_folder(traj_dir, camera) if listing is None else listing).get(tick, [])
    if not files:
        missing = f"{folder.name}/ folder" if not folder.is_dir() else f"{folder.name}/{tick:06d}.png"
        raise FrameInputError("missing_depth", f"{missing} is missing")
    if len(files) > 1:
        raise FrameInputError("duplicate_frame", f"{folder.name}/ has {len(files)} files for tick {tick}")
    f = files[0]
    if leaves_root(root, f.path, is_link=f.is_link):
        raise FrameInputError("path_escapes_root", f"{folder.name}/{f.name} resolves outside the source root")
    try:
        with open(f.path, "rb") as fh:
            data = fh.read()
        header = parse_png_header(data)
        if header.channels != 1 or header.bit_depth != 8:
            raise FrameInputError("depth_channels", f"{folder.name}/{f.name} has {header.channels} channel(s) at "
                                                    f"{header.bit_depth} bit, expected 1 at 8")
        return decode_png(data, grayscale=True)
    except FrameInputError:
        raise
    except LayoutError as e:
        raise FrameInputError("decode_failed", f"{folder.name}/{f.name}: {e}") from None
    except OSError as e:
        raise FrameInputError("decode_failed", f"{folder.name}/{f.name}: {e.strerror}") from None
