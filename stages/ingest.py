"""ingest: discover and validate trajectories, join the 10 Hz logs to the image frames.

One task per trajectory. Every image frame found (a tick with a PNG in any RGB folder) gets a
row: kept, or quarantined with the input error. Pose-valid frames are the anchors the binning
stage measures actions between, even when their own images are broken.
"""

from __future__ import annotations

import hashlib
import json
from collections import Counter
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from aerialvla import traveluav as tu
from aerialvla.errors import LayoutError
from aerialvla.geometry import quat_norm, wrap_angle, yaw_of
from aerialvla.trajectory import choose_description, difficulty as difficulty_of, path_length, snap_target
from pipeline.hashing import stable_hash
from pipeline.runner import write_parquet_atomic
from pipeline.stage import KEPT, QUARANTINED, RunContext, Stage, Task, TaskResult
from stages.sources import plan_sources

FRONT, DOWN = "frontcamera", "downcamera"

SCHEMA: dict[str, pl.DataType] = {
    "traj_id": pl.String, "map": pl.String, "uuid": pl.String, "frame": pl.Int64, "frame_index": pl.Int32,
    "timestamp_s": pl.Float64, "pose_ok": pl.Boolean,
    "px": pl.Float64, "py": pl.Float64, "pz": pl.Float64,
    "qx": pl.Float64, "qy": pl.Float64, "qz": pl.Float64, "qw": pl.Float64,
    "yaw": pl.Float64, "yaw_rate": pl.Float64, "yaw_rate_source": pl.String,
    "next_frame": pl.Int64, "anchors_after": pl.Int32, "front_png": pl.String, "down_png": pl.String,
    "target_x": pl.Float64, "target_y": pl.Float64, "target_z": pl.Float64,
    "object_name": pl.String, "description": pl.String, "description_index": pl.Int32,
    "gt_path_length_m": pl.Float64, "difficulty": pl.String, "split": pl.String,
    "status": pl.String, "reason": pl.String, "detail": pl.String,
}

TRAJECTORY_SCHEMA: dict[str, pl.DataType] = {
    "traj_id": pl.String, "map": pl.String, "uuid": pl.String, "status": pl.String, "reason": pl.String,
    "detail": pl.String, "n_frames": pl.Int64, "n_kept": pl.Int64, "split": pl.String, "difficulty": pl.String,
    "gt_path_length_m": pl.Float64, "object_name": pl.String, "description": pl.String,
}


class Quarantine(Exception):
    """A whole trajectory cannot be used; `reason` is the ledger's reason code."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(detail)
        self.reason, self.detail = reason, detail


def _dir_fingerprint(traj_dir: Path) -> str:
    """Names, sizes and mtimes of everything in the trajectory folder (hashing contents of
    480 GB on every run would cost more than the curation)."""
    h = hashlib.sha256()
    stack = [traj_dir]
    while stack:
        d = stack.pop()
        try:
            entries = sorted(os.scandir(d), key=lambda e: e.name)
        except OSError:
            h.update(b"unreadable:" + str(d).encode())
            continue
        for e in entries:
            st = e.stat(follow_symlinks=False)
            h.update(f"{e.path}|{st.st_size}|{st.st_mtime_ns}|{e.is_symlink()}\n".encode())
            if e.is_dir(follow_symlinks=False):
                stack.append(Path(e.path))
    return h.hexdigest()


class IngestStage(Stage):
    name = "ingest"
    upstream = ()
    chainable = True
    audit_columns = ("yaw_rate", "split")

    def config(self, config: Mapping[str, Any]) -> dict[str, Any]:
        return dict(config["ingest"]) | {"inputs": dict(config.get("inputs", {}))}

    def plan(self, ctx: RunContext) -> list[Task]:
        return plan_sources(ctx)

    def input_fingerprint(self, task: Task, ctx: RunContext) -> str:
        if task.payload.get("error"):  # nothing on disk to read
            return stable_hash(dict(task.payload))
        return stable_hash([_dir_fingerprint(ctx.source_root / task.payload["rel"]), dict(task.payload)])

    def run(self, task: Task, ctx: RunContext) -> TaskResult:
        p = task.payload
        cfg = ctx.config["ingest"]
        traj_dir = ctx.source_root / p["rel"]
        base = {"traj_id": task.key, "map": p["map"], "uuid": p["uuid"], "split": p["split"]}
        if p.get("error"):
            rows: list[dict[str, Any]] = []
            return TaskResult(_frame(rows), {"trajectory": base | _traj_fields(QUARANTINED, p["error"], p["error_detail"], 0, 0)})
        frames = _discover_frames(traj_dir)
        try:
            if not tu.is_inside(ctx.source_root, traj_dir):
                raise Quarantine("path_escapes_root", f"{p['rel']} resolves outside the source root")
            rows, traj = _ingest(traj_dir, ctx, task, frames, cfg)
        except Quarantine as q:
            rows = [base | {"frame": t, "frame_index": i, "timestamp_s": t * cfg["log_period_s"], "pose_ok": False,
                            "status": QUARANTINED, "reason": q.reason, "detail": q.detail} for i, t in enumerate(sorted(frames))]
            traj = _traj_fields(QUARANTINED, q.reason, q.detail, len(rows), 0)
        part = _frame([base | r for r in rows])
        return TaskResult(part, {"trajectory": base | traj})

    def finalize(self, ctx: RunContext, tasks: list[Task], summaries: list[dict[str, Any]]) -> dict[str, Any]:
        rows = [s["trajectory"] for s in summaries]
        df = pl.DataFrame(rows, schema=TRAJECTORY_SCHEMA) if rows else pl.DataFrame(schema=TRAJECTORY_SCHEMA)
        write_parquet_atomic(ctx.out_dir / "trajectories.parquet", df.sort("traj_id"))
        statuses = df.get_column("status").to_list()
        return {"trajectories": {"found": len(rows), "kept": statuses.count(KEPT), "quarantined": statuses.count(QUARANTINED)}}


def _traj_fields(status: str, reason: str | None, detail: str | None, n: int, kept: int, **extra: Any) -> dict[str, Any]:
    return {"status": status, "reason": reason, "detail": detail, "n_frames": n, "n_kept": kept} | extra


def _frame(rows: list[dict[str, Any]]) -> pl.DataFrame:
    if not rows:
        return pl.DataFrame(schema=SCHEMA)
    return pl.DataFrame([{k: r.get(k) for k in SCHEMA} for r in rows], schema=SCHEMA).sort("frame")


def _discover_frames(traj_dir: Path) -> dict[int, dict[str, list[Path]]]:
    """tick -> {camera: [files]} over the RGB folders (a tick is a frame if any view has it)."""
    frames: dict[int, dict[str, list[Path]]] = {}
    for cam in tu.CAMERAS:
        for tick, files in tu.list_ticks(traj_dir / cam, ".png").items():
            frames.setdefault(tick, {})[cam] = files
    return frames


def _check_image(path: Path, root: Path, size: tuple[int, int]) -> tuple[str, str] | None:
    """(reason, detail) when an RGB view cannot be used, from its header alone."""
    if tu.leaves_root(root, path):
        return "path_escapes_root", f"{path.name} in {path.parent.name}/ resolves outside the source root"
    try:
        h = tu.read_png_header(path)
    except LayoutError as e:
        return "bad_image", f"{path.parent.name}/{path.name}: {e}"
    except OSError as e:
        return "bad_image", f"{path.parent.name}/{path.name}: {e.strerror}"
    if (h.width, h.height) != size:
        return "image_size", f"{path.parent.name}/{path.name} is {h.width}x{h.height}, expected {size[0]}x{size[1]}"
    if h.channels != 3 or h.bit_depth != 8:
        return "image_channels", f"{path.parent.name}/{path.name} has {h.channels} channel(s) at {h.bit_depth} bit, expected 3 at 8"
    return None


def _read_logs(traj_dir: Path, root: Path) -> tuple[dict[int, tu.LogTick], dict[int, tuple[str, str]]]:
    """Parsed log ticks, and per-tick errors (reason, detail) for the ones that cannot be used."""
    good: dict[int, tu.LogTick] = {}
    bad: dict[int, tuple[str, str]] = {}
    for tick, files in sorted(tu.list_ticks(traj_dir / tu.LOG_DIR, ".json").items()):
        if len(files) > 1:
            bad[tick] = ("duplicate_frame", f"log tick {tick} has {len(files)} files: {sorted(f.name for f in files)}")
            continue
        path = files[0]
        if tu.leaves_root(root, path):
            bad[tick] = ("path_escapes_root", f"log/{path.name} resolves outside the source root")
            continue
        try:
            rec = tu.read_json(path)
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            bad[tick] = ("log_unparsable", f"log/{path.name}: {e}")
            continue
        except OSError as e:
            bad[tick] = ("log_unparsable", f"log/{path.name}: {e.strerror}")
            continue
        try:
            good[tick] = tu.parse_log_record(tick, rec)
        except LayoutError as e:
            bad[tick] = ("log_fields", f"log/{path.name}: {e}")
    # The 'frame' field must name the tick of its file, and timestamps must increase with it.
    prev_ts: int | None = None
    for tick in sorted(good):
        lt = good[tick]
        if lt.frame_field is not None and lt.frame_field != tick:
            bad[tick] = ("frame_mismatch", f"log/{tick:06d}.json says frame {lt.frame_field}")
            del good[tick]
            continue
        if lt.timestamp_ns is not None:
            if prev_ts is not None and lt.timestamp_ns <= prev_ts:
                bad[tick] = ("non_monotonic", f"log tick {tick} timestamp {lt.timestamp_ns} <= previous {prev_ts}")
                del good[tick]
                continue
            prev_ts = lt.timestamp_ns
    return good, bad


def _pose_error(lt: tu.LogTick, tol: float) -> tuple[str, str] | None:
    if not all(math.isfinite(v) for v in lt.position):
        return "invalid_position", f"position {list(lt.position)} is not finite"
    if not all(math.isfinite(v) for v in lt.orientation):
        return "invalid_quaternion", f"orientation {list(lt.orientation)} is not finite"
    n = quat_norm(lt.orientation)
    if n == 0.0:
        return "zero_quaternion", "orientation quaternion is all zeros"
    if abs(n - 1.0) > tol:
        return "non_unit_quaternion", f"orientation norm {n:.6f} differs from 1 by more than {tol}"
    return None


def _yaw_rates(poses: dict[int, tu.LogTick], dt: float) -> dict[int, tuple[float, str]]:
    """IMU angular velocity z where present; else a central difference of successive yaws."""
    ticks = sorted(poses)
    yaws = {t: yaw_of(poses[t].orientation) for t in ticks}
    out: dict[int, tuple[float, str]] = {}
    for i, t in enumerate(ticks):
        w = poses[t].imu_angular_velocity
        if w is not None and math.isfinite(w[2]):
            out[t] = (float(w[2]), "imu")
            continue
        a = ticks[i - 1] if i > 0 else t
        b = ticks[i + 1] if i + 1 < len(ticks) else t
        out[t] = (float(wrap_angle(yaws[b] - yaws[a])) / ((b - a) * dt), "orientation") if b != a else (0.0, "none")
    return out


def _ingest(traj_dir: Path, ctx: RunContext, task: Task, frames: dict[int, dict[str, list[Path]]],
            cfg: Mapping[str, Any]) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    p = task.payload
    try:
        object_name, target = tu.read_mark_target(traj_dir)
    except LayoutError as e:
        raise Quarantine("missing_target", str(e)) from None
    try:
        descriptions = tu.read_descriptions(traj_dir)
    except LayoutError as e:
        raise Quarantine("no_description", str(e)) from None
    if not frames:
        raise Quarantine("too_few_frames", "no image frames found in any camera folder")
    target = snap_target(target, p.get("spawn_points") or [])
    d_index = choose_description(descriptions, cfg["description_seed"], task.key)
    dt = float(cfg["log_period_s"])
    size = tuple(cfg["image_size"])
    tol = float(cfg["quaternion_tolerance"])

    logs, log_errors = _read_logs(traj_dir, ctx.source_root)
    poses = {t: lt for t, lt in logs.items() if _pose_error(lt, tol) is None}
    path_ticks = sorted(poses)
    gt_len = path_length([poses[t].position for t in path_ticks])
    difficulty = difficulty_of(gt_len, cfg["easy_max_path_m"])
    rates = _yaw_rates(poses, dt)
    missing_cams = [c for c in (FRONT, DOWN) if not (traj_dir / c).is_dir()]

    rows: list[dict[str, Any]] = []
    for index, tick in enumerate(sorted(frames)):
        views = frames[tick]
        row: dict[str, Any] = {"frame": tick, "frame_index": index, "timestamp_s": tick * dt, "pose_ok": False}
        lt = logs.get(tick)
        error = log_errors.get(tick) or (None if lt is None else _pose_error(lt, tol))
        if lt is None and error is None:
            error = ("log_missing", f"log/{tick:06d}.json is missing")
        if error is None:
            row |= _pose_columns(lt, rates[tick])
        if error is None:
            error = _view_error(views, tick, missing_cams, ctx.source_root, size)  # type: ignore[arg-type]
        row |= _view_files(views)
        row |= {"status": KEPT if error is None else QUARANTINED, "reason": error and error[0], "detail": error and error[1]}
        rows.append(row)

    # Anchors: pose-valid image frames, in order; actions run from each to the next.
    anchors = [r for r in rows if r["pose_ok"]]
    for i, r in enumerate(anchors):
        r["next_frame"] = anchors[i + 1]["frame"] if i + 1 < len(anchors) else None
        r["anchors_after"] = len(anchors) - 1 - i
    kept = [r for r in rows if r["status"] == KEPT]
    usable = len(kept)
    if len(kept) < 2:
        for r in kept:
            r |= {"status": QUARANTINED, "reason": "too_few_frames", "detail": f"only {len(kept)} usable image frame(s); at least 2 are needed"}
        kept = []
    common = {"target_x": target[0], "target_y": target[1], "target_z": target[2], "object_name": object_name,
              "description": descriptions[d_index], "description_index": d_index, "gt_path_length_m": gt_len, "difficulty": difficulty}
    rows = [r | common for r in rows]
    status, reason, detail = KEPT, None, None
    if not kept:
        status, reason, detail = QUARANTINED, "too_few_frames", "fewer than 2 usable image frames"
        causes = Counter(r["reason"] for r in rows)
        if usable == 0 and causes:  # nothing usable at all: name the input error, not its consequence
            reason = min(causes, key=lambda c: (-causes[c], c))
            detail = "every image frame is quarantined: " + ", ".join(f"{c} {n}" for c, n in sorted(causes.items()))
    traj = _traj_fields(status, reason, detail, len(rows), len(kept),
                        difficulty=difficulty, gt_path_length_m=gt_len, object_name=object_name, description=descriptions[d_index])
    return rows, traj


def _pose_columns(lt: tu.LogTick, rate: tuple[float, str]) -> dict[str, Any]:
    x, y, z = lt.position
    q = np.asarray(lt.orientation) / quat_norm(lt.orientation)
    return {"pose_ok": True, "px": x, "py": y, "pz": z, "qx": q[0], "qy": q[1], "qz": q[2], "qw": q[3],
            "yaw": yaw_of(q), "yaw_rate": rate[0], "yaw_rate_source": rate[1]}


def _view_error(views: dict[str, list[Path]], tick: int, missing_cams: list[str], root: Path,
                size: tuple[int, int]) -> tuple[str, str] | None:
    if missing_cams:
        return "missing_camera", f"{', '.join(c + '/' for c in missing_cams)} folder is missing"
    for cam in (FRONT, DOWN):
        files = views.get(cam, [])
        if not files:
            return "missing_image", f"{cam}/{tick:06d}.png is missing"
        if len(files) > 1:
            return "duplicate_frame", f"{cam}/ has {len(files)} files for tick {tick}: {sorted(f.name for f in files)}"
        err = _check_image(files[0], root, size)
        if err:
            return err
    return None


def _view_files(views: dict[str, list[Path]]) -> dict[str, str]:
    """Relative names of the two views the mosaic reads (the file found, whatever its padding)."""
    return {f"{cam[:-6]}_png": f"{cam}/{views[cam][0].name}" for cam in (FRONT, DOWN) if len(views.get(cam, [])) == 1}
