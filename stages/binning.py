"""binning: (dx, dz, dpsi) to the next image frame, 99 truncating bins, the action text."""

from __future__ import annotations

from typing import Any

import numpy as np
import polars as pl

from aerialvla.actions import AXES, N_BINS, action_text, body_offsets, preset, quantize, zero_bins
from pipeline.stage import KEPT, RunContext, Task, TaskResult
from stages.common import TrajectoryStage, kept, part

SCHEMA = {
    "action_dx": pl.Float64, "action_dz": pl.Float64, "action_dpsi": pl.Float64,
    "bin_dx": pl.Int16, "bin_dz": pl.Int16, "bin_dpsi": pl.Int16, "action_text": pl.String, "land": pl.Boolean,
    "clip_low": pl.List(pl.String), "clip_high": pl.List(pl.String),
}


class BinningStage(TrajectoryStage):
    name = "binning"
    upstream = ("ingest", "geofilter")

    def config(self, config: dict[str, Any]) -> dict[str, Any]:
        return dict(config["binning"])

    def run(self, task: Task, ctx: RunContext) -> TaskResult:
        space = preset(ctx.config["binning"]["preset"])
        poses = ctx.read_part("ingest", task.id, ["traj_id", "frame", "pose_ok", "px", "py", "pz", "yaw", "next_frame", "anchors_after"])
        pose_at = {r["frame"]: r for r in poses.filter(pl.col("pose_ok")).iter_rows(named=True)}
        frames = kept(ctx, "geofilter", task.id, [])
        rows: list[dict[str, Any]] = []
        hist = np.zeros((3, N_BINS), dtype=np.int64)
        clips = {a: {"low": 0, "high": 0} for a in AXES}
        for r in frames.iter_rows(named=True):
            a = pose_at[r["frame"]]
            land = a["anchors_after"] < space.land_frames
            if land:
                values, bins, low, high = (0.0, 0.0, 0.0), np.array(zero_bins(space)), np.zeros(3, bool), np.zeros(3, bool)
            else:
                b = pose_at[a["next_frame"]]
                values = body_offsets((a["px"], a["py"], a["pz"]), a["yaw"], (b["px"], b["py"], b["pz"]), b["yaw"])
                bins, low, high = quantize(values, space)
            for i, axis in enumerate(AXES):
                hist[i, int(bins[i])] += 1
                clips[axis]["low"] += int(low[i])
                clips[axis]["high"] += int(high[i])
            rows.append({
                "traj_id": r["traj_id"], "frame": r["frame"],
                "action_dx": values[0], "action_dz": values[1], "action_dpsi": values[2],
                "bin_dx": int(bins[0]), "bin_dz": int(bins[1]), "bin_dpsi": int(bins[2]),
                "action_text": action_text(bins, land), "land": land,
                "clip_low": [ax for ax, c in zip(AXES, low) if c], "clip_high": [ax for ax, c in zip(AXES, high) if c],
                "status": KEPT,
            })
        summary = {"bins": {ax: hist[i].tolist() for i, ax in enumerate(AXES)}, "clips": clips,
                   "land_frames": sum(r["land"] for r in rows)}
        return TaskResult(part(rows, SCHEMA), summary)

    def finalize(self, ctx: RunContext, tasks: list[Task], summaries: list[dict[str, Any]]) -> dict[str, Any]:
        bins = {ax: np.sum([s["bins"][ax] for s in summaries], axis=0).astype(int).tolist() if summaries else [0] * N_BINS
                for ax in AXES}
        clips = {ax: {k: sum(s["clips"][ax][k] for s in summaries) for k in ("low", "high")} for ax in AXES}
        return {"bins": bins, "clips": clips, "land_frames": sum(s["land_frames"] for s in summaries)}
