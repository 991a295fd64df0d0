"""binning: (dx, dz, dpsi) over one image step, 99 truncating bins, the action text.

The action runs from the frame's pose to the pose one image step later (the ingest resolved it:
the next image frame's log pose, or the log's own when that frame is missing), in the heading
frame of the earlier pose. Terminal frames carry the zero action and LAND.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import polars as pl

from aerialvla.actions import AXES, N_BINS, action_text, body_offsets, preset, quantize, zero_bins
from pipeline.stage import KEPT, RunContext, Task, TaskResult
from stages.common import TrajectoryStage, by_frame, kept_frames, part

SCHEMA = {
    "action_dx": pl.Float64, "action_dz": pl.Float64, "action_dpsi": pl.Float64,
    "bin_dx": pl.Int16, "bin_dz": pl.Int16, "bin_dpsi": pl.Int16, "action_text": pl.String, "land": pl.Boolean,
    "clip_low": pl.List(pl.String), "clip_high": pl.List(pl.String),
}
POSES = ["px", "py", "pz", "yaw", "terminal", "next_px", "next_py", "next_pz", "next_yaw"]


class BinningStage(TrajectoryStage):
    name = "binning"
    upstream = ("ingest", "geofilter")

    def config(self, config: dict[str, Any]) -> dict[str, Any]:
        return dict(config["binning"])

    def run(self, task: Task, ctx: RunContext) -> TaskResult:
        space = preset(ctx.config["binning"]["preset"])
        poses = by_frame(ctx, "ingest", task.id, POSES)
        rows: list[dict[str, Any]] = []
        hist = np.zeros((3, N_BINS), dtype=np.int64)
        clips = {a: {"low": 0, "high": 0} for a in AXES}
        zero = np.array(zero_bins(space))
        for frame in kept_frames(ctx, "geofilter", task.id):
            x0, y0, z0, yaw0, land, x1, y1, z1, yaw1 = poses[frame]
            if land:
                values, bins, low, high = (0.0, 0.0, 0.0), zero, np.zeros(3, bool), np.zeros(3, bool)
            else:
                values = body_offsets((x0, y0, z0), yaw0, (x1, y1, z1), yaw1)
                bins, low, high = quantize(values, space)
            hist[(0, 1, 2), bins] += 1
            for i, axis in enumerate(AXES):
                clips[axis]["low"] += int(low[i])
                clips[axis]["high"] += int(high[i])
            rows.append({
                "traj_id": task.key, "frame": frame,
                "action_dx": values[0], "action_dz": values[1], "action_dpsi": values[2],
                "bin_dx": int(bins[0]), "bin_dz": int(bins[1]), "bin_dpsi": int(bins[2]),
                "action_text": action_text(bins, bool(land)), "land": bool(land),
                "clip_low": [ax for ax, c in zip(AXES, low) if c], "clip_high": [ax for ax, c in zip(AXES, high) if c],
                "status": KEPT,
            })
        summary = {"bins": {ax: hist[i].tolist() for i, ax in enumerate(AXES)}, "clips": clips,
                   "land_count": sum(r["land"] for r in rows), "frames": [r["frame"] for r in rows]}
        return TaskResult(part(rows, SCHEMA), summary)

    def finalize(self, ctx: RunContext, tasks: list[Task], summaries: list[dict[str, Any]]) -> dict[str, Any]:
        bins = {ax: np.sum([s["bins"][ax] for s in summaries], axis=0).astype(int).tolist() if summaries else [0] * N_BINS
                for ax in AXES}
        clips = {ax: {k: sum(s["clips"][ax][k] for s in summaries) for k in ("low", "high")} for ax in AXES}
        return {"bins": bins, "clips": clips, "land_count": sum(s["land_count"] for s in summaries)}
