"""ingest: discover and validate trajectories, join the 10 Hz logs to the image frames.

One task per trajectory. Every image frame found (a tick with a PNG in any RGB folder) gets a
row: kept, dropped or quarantined with the input error. Pose-valid frames are the trajectory's
anchors: the last `land_frames` of them are terminal (they carry LAND). Every other frame's action
spans exactly one image step: it is measured to the log pose IMAGE_EVERY ticks later (the next
image frame's, or the log's own when that frame is missing); without such a pose the frame is
dropped as `next_frame_gap`, so an action never silently spans two steps. The same pose gives the
step yaw rate (the label's own turn) beside the IMU's instantaneous one.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from collections import Counter
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import polars as pl

from aerialvla.formats.traveluav.layout import CAMERAS, EXPERT_LABELS_FILE, IMAGE_EVERY, LOG_DIR, ExpertLabel, image_step_s
from aerialvla.formats.traveluav.png import read_png_header
from aerialvla.formats.traveluav.reader import (
    LogTick,
    TickFile,
    is_inside,
    leaves_root,
    parse_log_record,
    read_descriptions,
    read_expert_labels,
    read_json,
    read_mark_target,
    scan_ticks,
)
from aerialvla.kernel.actions import is_terminal, step_yaw_rate
from aerialvla.kernel.errors import LayoutError
from aerialvla.kernel.geometry import quat_norm, yaw_of
from aerialvla.kernel.trajectory import SpawnArea, choose_description, difficulty as difficulty_of, instantaneous_yaw_rates, path_length, snap_target
from pipeline.atomic import write_parquet_atomic
from pipeline.hashing import stable_hash
from pipeline.stage import DROPPED, KEPT, QUARANTINED, RunContext, Task, TaskResult
from stages.common import CurationStage
from stages.sources import plan_sources

FRONT, DOWN = "frontcamera", "downcamera"
NEXT_FRAME_GAP = "next_frame_gap"
NO_EXPERT_LABEL = "no_expert_label"
TRAJECTORIES_FILE = "trajectories.parquet"

SCHEMA: dict[str, pl.DataType] = {
    "traj_id": pl.String, "map": pl.String, "uuid": pl.String, "frame": pl.Int64, "frame_index": pl.Int32,
    "timestamp_s": pl.Float64, "pose_ok": pl.Boolean,
    "px": pl.Float64, "py": pl.Float64, "pz": pl.Float64,
    "qx": pl.Float64, "qy": pl.Float64, "qz": pl.Float64, "qw": pl.Float64, "yaw": pl.Float64,
    "frames_after": pl.Int32, "terminal": pl.Boolean,
    "next_frame": pl.Int64, "next_px": pl.Float64, "next_py": pl.Float64, "next_pz": pl.Float64, "next_yaw": pl.Float64,
    "yaw_rate_step": pl.Float64, "yaw_rate_imu": pl.Float64, "yaw_rate_imu_source": pl.String,
    "label_dx": pl.Float64, "label_dz": pl.Float64, "label_dpsi": pl.Float64,  # the label addition's action, or null
    "front_png": pl.String, "down_png": pl.String,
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


def dir_fingerprint(traj_dir: str) -> str:
    """Relative names, sizes and mtimes of every file in the trajectory folder (and each
    symlink's target): hashing contents of 480 GB on every run would cost more than the curation,
    and relative names let a moved source re-run nothing."""
    h = hashlib.sha256()
    stack = [""]
    while stack:
        rel = stack.pop()
        try:
            entries = sorted(os.scandir(os.path.join(traj_dir, rel) if rel else traj_dir), key=lambda e: e.name)
        except OSError:
            h.update(b"unreadable:" + rel.encode() + b"\n")
            continue
        for e in entries:
            name = f"{rel}/{e.name}" if rel else e.name
            if e.is_dir(follow_symlinks=False):
                h.update(f"d|{name}\n".encode())
                stack.append(name)
                continue
            st = e.stat(follow_symlinks=False)
            link = os.readlink(e.path) if e.is_symlink() else ""
            h.update(f"f|{name}|{st.st_size}|{st.st_mtime_ns}|{link}\n".encode())
    return h.hexdigest()


class IngestStage(CurationStage):
    name = "ingest"
    upstream = ()
    chainable = True
    audit_columns = ("map", "uuid", "split", "terminal", "yaw_rate_step", "yaw_rate_imu")

    def config(self, config: Mapping[str, Any]) -> dict[str, Any]:
        # which frames are terminal (and so never next_frame_gap) follows the preset's land_frames
        return dict(config["ingest"]) | {"land_frames": config["binning"]["land_frames"]}

    def plan(self, ctx: RunContext) -> list[Task]:
        return plan_sources(ctx)

    def input_fingerprint(self, task: Task, ctx: RunContext) -> str:
        if task.payload.get("error"):  # nothing on disk to read
            return stable_hash(dict(task.payload))
        return stable_hash([dir_fingerprint(os.path.join(ctx.source_root, task.payload["rel"])), dict(task.payload)])

    def run(self, task: Task, ctx: RunContext) -> TaskResult:
        p = task.payload
        cfg = ctx.config["ingest"]
        land_frames = int(ctx.config["binning"]["land_frames"])
        traj_dir = os.path.join(ctx.source_root, p["rel"])
        base = {"traj_id": task.key, "map": p["map"], "uuid": p["uuid"], "split": p["split"]}
        if p.get("error"):
            return TaskResult(_frame([]), {"trajectory": base | _traj_fields(QUARANTINED, p["error"], p["error_detail"], 0, 0)})
        frames = _discover_frames(traj_dir)
        try:
            if not is_inside(ctx.source_root, Path(traj_dir)):
                raise Quarantine("path_escapes_root", f"{p['rel']} resolves outside the source root")
            rows, traj, labelled = _ingest(traj_dir, ctx, task, frames, cfg, land_frames)
        except Quarantine as q:
            rows = [{"frame": t, "frame_index": i, "timestamp_s": t * cfg["log_period_s"], "pose_ok": False,
                     "status": QUARANTINED, "reason": q.reason, "detail": q.detail} for i, t in enumerate(sorted(frames))]
            traj, labelled = _traj_fields(QUARANTINED, q.reason, q.detail, len(rows), 0), None
        summary = {"trajectory": base | traj} | ({"labels": labelled} if labelled else {})
        return TaskResult(_frame([base | r for r in rows]), summary)

    def finalize(self, ctx: RunContext, tasks: list[Task], summaries: list[dict[str, Any]]) -> dict[str, Any]:
        rows = [s["trajectory"] for s in summaries]
        df = pl.DataFrame(rows, schema=TRAJECTORY_SCHEMA) if rows else pl.DataFrame(schema=TRAJECTORY_SCHEMA)
        write_parquet_atomic(ctx.out_dir / TRAJECTORIES_FILE, df.sort("traj_id"))
        statuses = df.get_column("status").to_list()
        out: dict[str, Any] = {"trajectories": {"found": len(rows), "kept": statuses.count(KEPT),
                                                "quarantined": statuses.count(QUARANTINED)}}
        rounds: dict[str, dict[str, Any]] = {}
        for s in summaries:  # DAgger rounds (the label addition): what each contributed, for the card
            if "labels" in s:
                lab = s["labels"]
                r = rounds.setdefault(str(lab["round"]), {"trajectories": 0, "frames": 0, "expert_frames": 0,
                                                          "beta": set(), "parent": set()})
                r["trajectories"] += 1
                r["frames"] += lab["frames"]
                r["expert_frames"] += lab["expert_frames"]
                r["beta"].add(lab["beta"])
                r["parent"].add(lab["parent"])
        if rounds:
            out["label_rounds"] = {k: v | {"beta": sorted(v["beta"]), "parent": sorted(v["parent"])}
                                   for k, v in sorted(rounds.items(), key=lambda kv: int(kv[0]))}
        return out


def _traj_fields(status: str, reason: str | None, detail: str | None, n: int, kept: int, **extra: Any) -> dict[str, Any]:
    return {"status": status, "reason": reason, "detail": detail, "n_frames": n, "n_kept": kept} | extra


def _frame(rows: list[dict[str, Any]]) -> pl.DataFrame:
    if not rows:
        return pl.DataFrame(schema=SCHEMA)
    return pl.DataFrame({k: [r.get(k) for r in rows] for k in SCHEMA}, schema=SCHEMA)  # rows come in frame order


def _discover_frames(traj_dir: str) -> dict[int, dict[str, list[TickFile]]]:
    """tick -> {camera: [files]} over the RGB folders (a tick is a frame if any view has it)."""
    frames: dict[int, dict[str, list[TickFile]]] = {}
    for cam in CAMERAS:
        for tick, files in scan_ticks(os.path.join(traj_dir, cam), ".png").items():
            frames.setdefault(tick, {})[cam] = files
    return frames


def _check_image(f: TickFile, cam: str, root: Path, size: tuple[int, int]) -> tuple[str, str] | None:
    """(reason, detail) when an RGB view cannot be used, from its header alone."""
    where = f"{cam}/{f.name}"
    if leaves_root(root, f.path, is_link=f.is_link):
        return "path_escapes_root", f"{f.name} in {cam}/ resolves outside the source root"
    try:
        h = read_png_header(f.path)
    except LayoutError as e:
        return "bad_image", f"{where}: {e}"
    except OSError as e:
        return "bad_image", f"{where}: {e.strerror}"
    if (h.width, h.height) != size:
        return "image_size", f"{where} is {h.width}x{h.height}, expected {size[0]}x{size[1]}"
    if h.channels != 3 or h.bit_depth != 8:
        return "image_channels", f"{where} has {h.channels} channel(s) at {h.bit_depth} bit, expected 3 at 8"
    return None


def _read_logs(traj_dir: str, root: Path) -> tuple[dict[int, LogTick], dict[int, tuple[str, str]]]:
    """Parsed log ticks, and per-tick errors (reason, detail) for the ones that cannot be used."""
    good: dict[int, LogTick] = {}
    bad: dict[int, tuple[str, str]] = {}
    for tick, files in sorted(scan_ticks(os.path.join(traj_dir, LOG_DIR), ".json").items()):
        if len(files) > 1:
            bad[tick] = ("duplicate_frame", f"log tick {tick} has {len(files)} files: {sorted(f.name for f in files)}")
            continue
        f = files[0]
        if leaves_root(root, f.path, is_link=f.is_link):
            bad[tick] = ("path_escapes_root", f"log/{f.name} resolves outside the source root")
            continue
        try:
            rec = read_json(f.path)
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            bad[tick] = ("log_unparsable", f"log/{f.name}: {e}")
            continue
        except OSError as e:
            bad[tick] = ("log_unparsable", f"log/{f.name}: {e.strerror}")
            continue
        try:
            good[tick] = parse_log_record(tick, rec)
        except LayoutError as e:
            bad[tick] = ("log_fields", f"log/{f.name}: {e}")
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


def _pose_error(lt: LogTick, tol: float) -> tuple[str, str] | None:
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


def _ingest(traj_dir: str, ctx: RunContext, task: Task, frames: dict[int, dict[str, list[TickFile]]],
            cfg: Mapping[str, Any], land_frames: int
            ) -> tuple[list[dict[str, Any]], dict[str, Any], dict[str, Any] | None]:
    p = task.payload
    folder = Path(traj_dir)
    try:
        object_name, target = read_mark_target(folder)
    except LayoutError as e:
        raise Quarantine("missing_target", str(e)) from None
    try:
        descriptions = read_descriptions(folder)
    except LayoutError as e:
        raise Quarantine("no_description", str(e)) from None
    try:
        addition = read_expert_labels(folder)
    except LayoutError as e:
        raise Quarantine("bad_expert_labels", str(e)) from None
    if not frames:
        raise Quarantine("too_few_frames", "no image frames found in any camera folder")
    target = snap_target(target, [SpawnArea(**a) for a in p.get("spawn_areas", [])])
    d_index = choose_description(descriptions, cfg["description_seed"], task.key)
    dt = float(cfg["log_period_s"])
    step_s = image_step_s(dt)
    size = tuple(cfg["image_size"])
    tol = float(cfg["quaternion_tolerance"])

    logs, log_errors = _read_logs(traj_dir, ctx.source_root)
    pose_errors = {t: e for t, lt in logs.items() if (e := _pose_error(lt, tol)) is not None}
    poses = {t: lt for t, lt in logs.items() if t not in pose_errors}
    path_ticks = sorted(poses)
    gt_len = path_length([poses[t].position for t in path_ticks])
    difficulty = difficulty_of(gt_len, cfg["easy_max_path_m"])
    yaws = {t: yaw_of(poses[t].orientation) for t in path_ticks}
    imu = instantaneous_yaw_rates(path_ticks, [yaws[t] for t in path_ticks],
                                  [None if (w := poses[t].imu_angular_velocity) is None else w[2] for t in path_ticks], dt)
    rates = dict(zip(path_ticks, imu))
    missing_cams = [c for c in (FRONT, DOWN) if not os.path.isdir(os.path.join(traj_dir, c))]

    rows: list[dict[str, Any]] = []
    for index, tick in enumerate(sorted(frames)):
        views = frames[tick]
        row: dict[str, Any] = {"frame": tick, "frame_index": index, "timestamp_s": tick * dt, "pose_ok": False}
        lt = poses.get(tick)
        error = log_errors.get(tick) or pose_errors.get(tick)
        if lt is None and error is None:
            error = ("log_missing", f"log/{tick:06d}.json is missing")
        if lt is not None:
            row |= _pose_columns(lt, yaws[tick], rates[tick])
        if error is None:
            error = _view_error(views, tick, missing_cams, ctx.source_root, size)  # type: ignore[arg-type]
        row |= _view_files(views)
        row |= {"status": KEPT if error is None else QUARANTINED, "reason": error and error[0], "detail": error and error[1]}
        rows.append(row)

    # Anchors: pose-valid image frames, in order; the last land_frames of them are terminal.
    anchors = [r for r in rows if r["pose_ok"]]
    labelled = None
    if addition is not None:
        _apply_labels(anchors, addition[1], step_s)
        provenance, labels = addition
        labelled = {"round": provenance.get("round"), "beta": provenance.get("beta"), "parent": provenance.get("parent"),
                    "frames": len(labels), "expert_frames": sum(1 for l in labels.values() if l.actor == "expert")}
        anchors = []
    for i, r in enumerate(anchors):
        r["frames_after"] = after = len(anchors) - 1 - i
        r["terminal"] = is_terminal(after, land_frames)
        t1 = r["frame"] + IMAGE_EVERY
        nxt = poses.get(t1)
        if nxt is not None:
            r |= {"next_frame": t1, "next_px": nxt.position[0], "next_py": nxt.position[1], "next_pz": nxt.position[2],
                  "next_yaw": yaws[t1], "yaw_rate_step": step_yaw_rate(r["yaw"], yaws[t1], step_s)}
        elif not r["terminal"] and r["status"] == KEPT:
            why = log_errors.get(t1) or pose_errors.get(t1) or ("log_missing", f"log/{t1:06d}.json is missing")
            r |= {"status": DROPPED, "reason": NEXT_FRAME_GAP,
                  "detail": f"no pose one image step later (tick {t1}) to measure the action to: {why[1]}"}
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
            detail = "every image frame is quarantined or dropped: " + ", ".join(f"{c} {n}" for c, n in sorted(causes.items()))
    traj = _traj_fields(status, reason, detail, len(rows), len(kept),
                        difficulty=difficulty, gt_path_length_m=gt_len, object_name=object_name, description=descriptions[d_index])
    return rows, traj, labelled


def _apply_labels(anchors: list[dict[str, Any]], labels: Mapping[int, ExpertLabel], step_s: float) -> None:
    """A trajectory with the label addition (a DAgger round): every frame's action and LAND are
    the expert's answer for its state, not the motion flown after it (which may be the policy's),
    so no next pose is needed; a frame the addition does not label is dropped."""
    for i, r in enumerate(anchors):
        r["frames_after"] = len(anchors) - 1 - i
        label = labels.get(r["frame"])
        if label is None:
            r["terminal"] = False
            if r["status"] == KEPT:
                r |= {"status": DROPPED, "reason": NO_EXPERT_LABEL,
                      "detail": f"{EXPERT_LABELS_FILE} has no label for tick {r['frame']}"}
            continue
        dx, dz, dpsi = label.action
        r |= {"terminal": label.land, "label_dx": dx, "label_dz": dz, "label_dpsi": dpsi,
              "yaw_rate_step": 0.0 if label.land else dpsi / step_s}


def _pose_columns(lt: LogTick, yaw: float, rate: tuple[float, str]) -> dict[str, Any]:
    x, y, z = lt.position
    n = quat_norm(lt.orientation)
    qx, qy, qz, qw = (v / n for v in lt.orientation)
    return {"pose_ok": True, "px": x, "py": y, "pz": z, "qx": qx, "qy": qy, "qz": qz, "qw": qw,
            "yaw": yaw, "yaw_rate_imu": rate[0], "yaw_rate_imu_source": rate[1]}


def _view_error(views: dict[str, list[TickFile]], tick: int, missing_cams: list[str], root: Path,
                size: tuple[int, int]) -> tuple[str, str] | None:
    if missing_cams:
        return "missing_camera", f"{', '.join(c + '/' for c in missing_cams)} folder is missing"
    for cam in (FRONT, DOWN):
        files = views.get(cam, [])
        if not files:
            return "missing_image", f"{cam}/{tick:06d}.png is missing"
        if len(files) > 1:
            return "duplicate_frame", f"{cam}/ has {len(files)} files for tick {tick}: {sorted(f.name for f in files)}"
        err = _check_image(files[0], cam, root, size)
        if err:
            return err
    return None


def _view_files(views: dict[str, list[TickFile]]) -> dict[str, str]:
    """Relative names of the two views the mosaic reads (the file found, whatever its padding)."""
    return {f"{cam[:-6]}_png": f"{cam}/{views[cam][0].name}" for cam in (FRONT, DOWN) if len(views.get(cam, [])) == 1}
