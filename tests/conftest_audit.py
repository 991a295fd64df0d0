"""A small, hand-built curation run folder (RUN/ per the run contract) for the audit tests.

Three trajectories, 18 input frames:
  TestMap/aaaa-1111 (train, easy), frames 0..45: frame 20 dropped lateral_clear (right side),
      frame 25 kept as an evasion (right), frame 35 quarantined at mosaic (decode_failed), rest kept.
  TestMap/bbbb-2222 (test_seen, hard), frames 0..25: frame 10 dropped lateral_clear (left), rest kept.
  OtherMap/cccc-3333 (train): frames 0 and 5 quarantined at ingest (log_missing).
Totals: 18 in, 13 kept, 2 dropped, 3 quarantined; geofilter 3 candidates, 2 drops (11.11% of input).
"""

from __future__ import annotations

import hashlib
import io
import json
import math
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import polars as pl
import pyarrow as pa
import pyarrow.parquet as pq

from aerialvla.formats.curation_config import resolve
from aerialvla.kernel.depth import encode_depth_uint8
from pipeline.hashing import task_id
from pipeline.parts import part_path

EPS = 2 * math.pi / 98 / 0.5  # the paper preset's derived epsilon: one yaw bin per image step
REGION = [0.25, 0.75, 0.0, 1.0]
RUN_FINGERPRINT = "abc123def4567890"
# each stage's own code fingerprint, none the run's: a card printing the run's on every row fails
STAGE_FINGERPRINTS = {"ingest": "1111aaaa2222bbbb", "mosaic": "3333cccc4444dddd", "hints": "5555eeee6666ffff",
                      "geofilter": "7777000088881111", "binning": "9999222200003333", "shards": "aaaa4444bbbb5555"}
TRAJ_A, TRAJ_B, TRAJ_C = "TestMap/aaaa-1111", "TestMap/bbbb-2222", "OtherMap/cccc-3333"

# (traj_id, frame, status, stage, reason, detail, bearing_deg, hint, yaw_rate, candidate, side, min_depth, evasion)
_A = [
    (0, "kept", 10.0, "straight ahead", 0.0),
    (5, "kept", 20.0, "forward-right", 0.05),
    (10, "kept", 35.0, "forward-right", 0.2),
    (15, "kept", 50.0, "forward-right", 0.3),
    (20, "dropped", 74.2, "to your right", 0.01),
    (25, "kept", 81.0, "to your right", -0.02),
    (30, "kept", 95.0, "to your right", 0.5),
    (35, "quarantined", None, None, None),
    (40, "kept", 130.0, "to your right rear", 0.4),
    (45, "kept", 150.0, "to your right rear", 0.3),
]
_B = [
    (0, "kept", -5.0, "straight ahead", 0.0),
    (5, "kept", -30.0, "forward-left", 0.2),
    (10, "dropped", -95.5, "to your left", 0.03),
    (15, "kept", -100.0, "to your left", 0.6),
    (20, "kept", -70.0, "to your left", -0.3),
    (25, "kept", None, "", 0.0),
]
# candidate frames: (traj, frame) -> (side, min depth m); the depth PNG holds this minimum in the region
CANDIDATES = {(TRAJ_A, 20): ("right", 35.3), (TRAJ_A, 25): ("right", 12.5), (TRAJ_B, 10): ("left", 48.2)}
# the filter's explanation of each candidate, as the geofilter stage writes it into the ledger
EXPLANATIONS = {
    (TRAJ_A, 20): "DROP lateral_clear: |bearing| 74.2 > 60 deg, |step yaw rate| 0.0100 <= 0.1282 rad/s, "
                  "min right depth 35.30 m > 20 m",
    (TRAJ_A, 25): "KEEP evasion: |bearing| 81.0 > 60 deg, |step yaw rate| 0.0200 <= 0.1282 rad/s, "
                  "min right depth 12.50 m <= 20 m",
    (TRAJ_B, 10): "DROP lateral_clear: |bearing| 95.5 > 60 deg, |step yaw rate| 0.0300 <= 0.1282 rad/s, "
                  "min left depth 48.20 m > 20 m",
}
TERMINAL = {(TRAJ_A, 45), (TRAJ_B, 25)}
SPLIT = {TRAJ_A: ("train", "easy", 180.0), TRAJ_B: ("test_seen", "hard", 310.5), TRAJ_C: ("train", "hard", None)}


def _ledger_rows() -> list[dict[str, Any]]:
    rows = []
    for traj, frames in ((TRAJ_A, _A), (TRAJ_B, _B)):
        for frame, status, bearing, hint, yaw_rate in frames:
            cand = CANDIDATES.get((traj, frame))
            quarantined = status == "quarantined"
            explanation = None if quarantined else EXPLANATIONS.get((traj, frame), "not a candidate")
            rows.append({
                "traj_id": traj, "frame": frame, "status": status,
                "stage": {"kept": "shards", "dropped": "geofilter", "quarantined": "mosaic"}[status],
                "reason": {"kept": None, "dropped": "lateral_clear", "quarantined": "decode_failed"}[status],
                "detail": "PNG cannot be decoded (truncated or corrupt)" if quarantined else (
                    explanation if status == "dropped" else None),
                "terminal": (traj, frame) in TERMINAL, "yaw_rate_step": yaw_rate, "yaw_rate_imu": yaw_rate,
                "bearing_deg": bearing, "hint": hint, "yaw_rate": yaw_rate, "explanation": explanation,
                "candidate": None if quarantined else cand is not None,
                "side": cand[0] if cand else None, "min_lateral_depth_m": cand[1] if cand else None,
                "evasion": None if quarantined else (cand is not None and status == "kept"),
                "split": SPLIT[traj][0],
                "shard": f"shards/parquet/{SPLIT[traj][0]}/shard-00000.parquet" if status == "kept" else None,
            })
    for frame in (0, 5):
        rows.append({"traj_id": TRAJ_C, "frame": frame, "status": "quarantined", "stage": "ingest",
                     "reason": "log_missing", "detail": "log/000000.json missing", "bearing_deg": None, "hint": None,
                     "terminal": None, "yaw_rate_step": None, "yaw_rate_imu": None, "explanation": None,
                     "yaw_rate": None, "candidate": None, "side": None, "min_lateral_depth_m": None,
                     "evasion": None, "split": "train", "shard": None})
    for r in rows:
        r["map"], _, r["uuid"] = r["traj_id"].partition("/")
    return rows


LEDGER_SCHEMA = {
    "traj_id": pl.String, "map": pl.String, "uuid": pl.String, "frame": pl.Int64, "status": pl.String,
    "stage": pl.String, "reason": pl.String, "detail": pl.String, "terminal": pl.Boolean, "yaw_rate_step": pl.Float64,
    "yaw_rate_imu": pl.Float64, "bearing_deg": pl.Float64, "hint": pl.String,
    "yaw_rate": pl.Float64, "candidate": pl.Boolean, "side": pl.String, "min_lateral_depth_m": pl.Float64,
    "evasion": pl.Boolean, "explanation": pl.String, "split": pl.String, "shard": pl.String,
}


def _jpeg(seed: int) -> bytes:
    """A small, distinct JPEG per frame (a flat colour compresses to a few hundred bytes)."""
    img = np.full((224, 224, 3), (seed * 37 % 256, seed * 11 % 256, 128), dtype=np.uint8)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 80])
    assert ok
    return buf.tobytes()


def _pose(traj: str, frame: int) -> dict[str, Any]:
    """Straight north at 30 m altitude, 4 m per image frame; the target east of the path."""
    k = frame // 5
    return {"px": 4.0 * k, "py": 0.0 if traj == TRAJ_A else -2.0 * k, "pz": -30.0, "qx": 0.0, "qy": 0.0,
            "qz": 0.0, "qw": 1.0, "yaw": 0.0, "target_x": 20.0, "target_y": 40.0 if traj == TRAJ_A else -40.0,
            "target_z": -30.0}


def _write_parquet(path: Path, df: pl.DataFrame) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    df.write_parquet(path)


def make_run(root: Path) -> Path:
    """Build RUN/ and its source folder under root; returns the RUN path."""
    run, source = root / "RUN", root / "source"
    ledger = pl.DataFrame(_ledger_rows(), schema=LEDGER_SCHEMA)
    _write_parquet(run / "ledger.parquet", ledger)

    trajectories = pl.DataFrame([
        {"traj_id": TRAJ_A, "map": "TestMap", "uuid": "aaaa-1111", "status": "kept", "reason": None, "n_frames": 10,
         "split": "train", "difficulty": "easy", "gt_path_length_m": 180.0},
        {"traj_id": TRAJ_B, "map": "TestMap", "uuid": "bbbb-2222", "status": "kept", "reason": None, "n_frames": 6,
         "split": "test_seen", "difficulty": "hard", "gt_path_length_m": 310.5},
        {"traj_id": TRAJ_C, "map": "OtherMap", "uuid": "cccc-3333", "status": "quarantined", "reason": "log_missing",
         "n_frames": 2, "split": "train", "difficulty": None, "gt_path_length_m": None},
    ], schema={"traj_id": pl.String, "map": pl.String, "uuid": pl.String, "status": pl.String, "reason": pl.String,
               "n_frames": pl.Int64, "split": pl.String, "difficulty": pl.String, "gt_path_length_m": pl.Float64})
    _write_parquet(run / "trajectories.parquet", trajectories)

    # stage parts, one task per trajectory
    ingest, mosaic, geo = [], [], []
    for r in ledger.iter_rows(named=True):
        traj, frame = r["traj_id"], r["frame"]
        split, difficulty, _ = SPLIT[traj]
        ok = r["stage"] != "ingest"
        pose = _pose(traj, frame) if ok else dict.fromkeys(_pose(traj, frame))
        ingest.append({"traj_id": traj, "map": r["map"], "uuid": r["uuid"], "frame": frame, "frame_index": frame // 5,
                       "timestamp_s": frame * 0.1, **pose, "yaw_rate": r["yaw_rate"],
                       "description": "a red car parked by the road", "split": split, "difficulty": difficulty,
                       "status": "kept" if ok else "quarantined", "reason": None if ok else r["reason"],
                       "detail": None if ok else r["detail"]})
        if ok and r["stage"] != "mosaic":
            mosaic.append({"traj_id": traj, "frame": frame, "mosaic": _jpeg(frame + len(traj))})
        if r["candidate"] is not None:
            geo.append({k: r[k] for k in ("traj_id", "frame", "candidate", "side", "min_lateral_depth_m", "evasion",
                                          "status", "reason", "detail")})
    for stage, rows in (("ingest", ingest), ("mosaic", mosaic), ("geofilter", geo)):
        df = pl.DataFrame(rows, infer_schema_length=None)
        for traj in sorted(df["traj_id"].unique()):
            path = part_path(run, stage, task_id(traj))
            path.parent.mkdir(parents=True, exist_ok=True)
            df.filter(pl.col("traj_id") == traj).write_ipc(path)

    # source depth PNGs of the candidates: 100 m everywhere except the min inside the region
    for (traj, frame), (side, depth) in CANDIDATES.items():
        d = np.full((16, 16), 100.0)
        d[8, 3] = depth  # row 8 of 16 is inside region rows 4..12
        d[0, 0] = 1.0  # outside the region: must not matter
        path = source / traj / f"{side}camera_depth" / f"{frame:06d}.png"
        path.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(path), encode_depth_uint8(d))

    shards = []
    kept = ledger.filter(pl.col("status") == "kept")
    for split in ("train", "test_seen"):
        part = kept.filter(pl.col("split") == split).sort("traj_id", "frame")
        pq_path = run / "shards" / "parquet" / split / "shard-00000.parquet"
        pq_path.parent.mkdir(parents=True, exist_ok=True)
        table = pa.table({"traj_id": part["traj_id"].to_list(), "frame": part["frame"].to_list(),
                          "image": [_jpeg(f + len(t)) for t, f in part.select("traj_id", "frame").iter_rows()]})
        buf = io.BytesIO()
        pq.write_table(table, buf)
        mcap_bytes = f"fake mcap {split}".encode()
        for fmt, data in (("parquet", buf.getvalue()), ("mcap", mcap_bytes)):
            rel = f"shards/{fmt}/{split}/shard-00000.{fmt}"
            (run / rel).parent.mkdir(parents=True, exist_ok=True)
            (run / rel).write_bytes(data)
            shards.append({"path": rel, "format": fmt, "split": split, "rows": part.height,
                           "sha256": hashlib.sha256(data).hexdigest(), "bytes": len(data)})

    config = resolve({"name": "TravelUAV-test", "dataset": {"license": "cc-by-4.0"}, "geofilter": {"region": REGION}})

    def stage(name: str, n_in: int, kept_n: int, dropped: dict[str, int] | None = None,
              quarantined: dict[str, int] | None = None) -> dict[str, Any]:
        return {"counts": {"in": n_in, "kept": kept_n, "dropped": dropped or {}, "quarantined": quarantined or {}},
                "config_hash": "c0ffee", "input_hash": "f00d", "code_fingerprint": STAGE_FINGERPRINTS[name]}

    bins = {ax: [0] * 99 for ax in ("dx", "dz", "dpsi")}
    bins["dx"][19], bins["dx"][0] = 10, 3
    bins["dz"][49], bins["dz"][50] = 12, 1
    bins["dpsi"][49], bins["dpsi"][52], bins["dpsi"][45] = 11, 1, 1
    manifest = {
        "manifest_version": 2,
        "toolkit": {"name": "aerialvla-data", "version": "0.1.0"}, "code_fingerprint": RUN_FINGERPRINT,
        "dataset": {"name": "TravelUAV-test", "source": "source", "license": "cc-by-4.0", "splits": None,
                    "spawn_areas": None},
        "stage_order": ["ingest", "mosaic", "hints", "geofilter", "binning", "shards"],
        "preset": "paper", "config": config, "config_hash": "9f86d081884c7d65",
        "stages": {
            "ingest": stage("ingest", 18, 16, quarantined={"log_missing": 2}),
            "mosaic": stage("mosaic", 16, 15, quarantined={"decode_failed": 1}),
            "hints": stage("hints", 15, 15),
            "geofilter": stage("geofilter", 15, 13, dropped={"lateral_clear": 2}),
            "binning": stage("binning", 13, 13),
            "shards": stage("shards", 13, 13),
        },
        "totals": {"in": 18, "kept": 13, "dropped": 2, "quarantined": 3, "trajectories": 3},
        "trajectories": {"found": 3, "kept": 2, "quarantined": 1},
        # frames leaving the hints stage (15), as the hints stage counts them; the kept ones are in the ledger
        "hints": {"straight ahead": 2, "forward-right": 3, "to your right": 3, "to your right rear": 2,
                  "forward-left": 1, "to your left": 3, "": 1},
        "bins": bins,
        "clips": {"dx": {"low": 0, "high": 1}, "dz": {"low": 0, "high": 0}, "dpsi": {"low": 0, "high": 0}},
        "geofilter": {"candidates": 3, "dropped": 2, "evasions": 1, "drop_percent_of_input": 100 * 2 / 18,
                      "yaw_rate_source": "step",
                      "yaw_rate_eps_rad_s": config["geofilter"]["yaw_rate_eps_rad_s"],
                      "yaw_rate_eps_source": config["geofilter"]["yaw_rate_eps_source"], "depth_threshold_m": 20.0,
                      "bearing_threshold_deg": 60.0, "region": REGION},
        "land_count": 2,
        "shards": shards,
        "splits": {"train": {"trajectories": 1, "frames": 8}, "test_seen": {"trajectories": 1, "frames": 5}},
    }
    (run / "manifest.json").write_text(json.dumps(manifest, indent=2))
    return run
