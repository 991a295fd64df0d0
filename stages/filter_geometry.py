"""geofilter: drop lateral-hint + straight-flight frames whose side is clear; tag evasions."""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any, NamedTuple

import polars as pl

from aerialvla.formats.traveluav.reader import read_depth_counts, scan_depth_folder
from aerialvla.kernel.errors import FrameInputError
from aerialvla.kernel.geofilter import FilterParams, decide
from pipeline.parts import STAGE_MANIFEST
from pipeline.stage import DROPPED, KEPT, QUARANTINED, RunContext, Task, TaskResult
from stages.common import TrajectoryStage, by_frame, part

SCHEMA = {"yaw_rate": pl.Float64, "candidate": pl.Boolean, "side": pl.String, "min_lateral_depth_m": pl.Float64,
          "evasion": pl.Boolean, "explanation": pl.String}
# the rate each source decides on (both are in the ledger, from the ingest)
RATE_COLUMN = {"step": "yaw_rate_step", "imu": "yaw_rate_imu"}


class Turning(NamedTuple):
    """What the filter reads of an ingest row: the yaw rate it decides on, whether the frame is terminal."""

    yaw_rate: float
    terminal: bool


class GeofilterStage(TrajectoryStage):
    name = "geofilter"
    upstream = ("ingest", "hints")
    audit_columns = ("yaw_rate", "candidate", "side", "min_lateral_depth_m", "evasion", "explanation")

    def run(self, task: Task, ctx: RunContext) -> TaskResult:
        p = FilterParams.from_config(ctx.config["geofilter"])
        traj_dir = Path(os.path.join(ctx.source_root, task.payload["rel"]))
        turning = by_frame(ctx, "ingest", task.id, Turning, yaw_rate=RATE_COLUMN[p.yaw_rate_source])
        hints = ctx.read_columns("hints", task.id, ["frame", "status", "bearing_deg"])
        listings: dict[str, dict[int, list]] = {}  # each side's depth folder, scanned once per trajectory

        def side_depth(side: str, tick: int):
            camera = f"{side}camera"
            if camera not in listings:
                listings[camera] = scan_depth_folder(traj_dir, camera)
            return read_depth_counts(traj_dir, ctx.source_root, camera, tick, listing=listings[camera])

        rows: list[dict[str, Any]] = []
        for frame, status, bearing in zip(hints["frame"], hints["status"], hints["bearing_deg"]):
            if status != KEPT:
                continue
            t = turning[frame]
            row: dict[str, Any] = {"traj_id": task.key, "frame": frame, "yaw_rate": t.yaw_rate}
            try:
                d = decide(bearing, t.yaw_rate, lambda side, tick=frame: side_depth(side, tick), p,
                           terminal=bool(t.terminal))
            except FrameInputError as e:
                rows.append(row | {"candidate": True, "status": QUARANTINED, "reason": e.reason, "detail": e.detail,
                                   "explanation": f"QUARANTINE {e.reason}: {e.detail}"})
                continue
            row |= {"candidate": d.candidate, "side": d.side, "min_lateral_depth_m": d.min_lateral_depth_m,
                    "evasion": d.evasion, "explanation": d.explanation}
            row |= {"status": DROPPED, "reason": d.reason, "detail": d.explanation} if d.drop else {"status": KEPT}
            rows.append(row)
        return TaskResult(part(rows, SCHEMA), {
            "candidates": sum(bool(r["candidate"]) for r in rows),
            "dropped": sum(r["status"] == DROPPED for r in rows),
            "evasions": sum(bool(r.get("evasion")) for r in rows),
        })

    def finalize(self, ctx: RunContext, tasks: list[Task], summaries: list[dict[str, Any]]) -> dict[str, Any]:
        cand, drop, evasion = (sum(s[k] for s in summaries) for k in ("candidates", "dropped", "evasions"))
        # the share is of every input frame (the ingest's input), not of what reached the filter
        frames_in = json.loads((ctx.stage_dir("ingest") / STAGE_MANIFEST).read_text())["counts"]["in"]
        g: Mapping[str, Any] = ctx.config["geofilter"]
        return {"geofilter": {"candidates": cand, "dropped": drop, "evasions": evasion,
                              "drop_percent_of_input": 100.0 * drop / frames_in if frames_in else 0.0,
                              "yaw_rate_source": g["yaw_rate_source"],
                              "yaw_rate_eps_rad_s": g["yaw_rate_eps_rad_s"], "yaw_rate_eps_source": g["yaw_rate_eps_source"],
                              "depth_threshold_m": g["depth_threshold_m"], "bearing_threshold_deg": g["bearing_threshold_deg"],
                              "region": list(g["region"])}}
