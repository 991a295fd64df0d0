"""Reading a source folder in the TravelUAV layout (`layout`): trajectory discovery, tick files,
log records, mark, descriptions, scene, expert labels, spawn areas and depth frames.

Readers are tolerant where the reference marks a fact unverified (only state.position and
state.orientation are relied on), and never follow a path out of the source root. Hot paths (one
call per log tick or image) take and give plain `str` paths: pathlib costs more than the read.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
import orjson

from aerialvla.formats.traveluav.layout import (
    CAMERAS,
    DESCRIPTION_FILE,
    EXPERT_LABELS_FILE,
    EXPERT_LABELS_FORMAT,
    EXPERT_LABELS_VERSION,
    LOG_DIR,
    MARK_FILE,
    SCENE_FILE,
    ExpertLabel,
    SceneObjectSpec,
    depth_dir,
)
from aerialvla.formats.traveluav.png import decode_png, parse_png_header
from aerialvla.kernel.errors import FrameInputError, LayoutError
from aerialvla.kernel.trajectory import SpawnArea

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
