"""binning: (dx, dz, dpsi) over one image step, 99 truncating bins, the action text.

The action runs from the frame's pose to the pose one image step later (the ingest resolved it:
the next image frame's log pose, or the log's own when that frame is missing), in the heading
frame of the earlier pose. Terminal frames carry the zero action and LAND.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import polars as pl

from aerialvla.kernel.actions import AXES, N_BINS, action_text, body_offsets, preset, quantize
from pipeline.stage import KEPT, RunContext, Task, TaskResult
from stages.common import TrajectoryStage, by_frame, kept_frames, part

SCHEMA = {
    "action_dx": pl.Float64, "action_dz": pl.Float64, "action_dpsi": pl.Float64,
    "bin_dx": pl.Int16, "bin_dz": pl.Int16, "bin_dpsi": pl.Int16, "action_text": pl.String, "land": pl.Boolean,
    "clip_low": pl.List(pl.String), "clip_high": pl.List(pl.String),
}


class StepPoses(NamedTuple):
    """What the binning reads of an ingest row: the pose, the pose one image step later, and the
    label addition's action (None where the source has none)."""

    px: float
    py: float
    pz: float
    yaw: float
    terminal: bool
    next_px: float
    next_py: float
    next_pz: float
    next_yaw: float
    label_dx: float | None
    label_dz: float | None
    label_dpsi: float | None


class BinningStage(TrajectoryStage):
    name = "binning"
    upstream = ("ingest", "geofilter")

    def config(self, config: dict[str, Any]) -> dict[str, Any]:
        return dict(config["binning"])

    def run(self, task: Task, ctx: RunContext) -> TaskResult:
        space = preset(ctx.config["binning"]["preset"])
        poses = by_frame(ctx, "ingest", task.id, StepPoses)
        frames = kept_frames(ctx, "geofilter", task.id)
        lands = [bool(poses[f].terminal) for f in frames]
        # the zero action of a LAND frame quantizes to the zero bins ("00 49 49"), never clipped
        values = [(0.0, 0.0, 0.0) if land else _action(poses[f]) for f, land in zip(frames, lands)]
        bins, low, high = quantize(np.array(values, dtype=np.float64).reshape(-1, 3), space)  # one call per trajectory
        hist = np.zeros((3, N_BINS), dtype=np.int64)
        for i in range(3):
            hist[i] = np.bincount(bins[:, i], minlength=N_BINS)
        clips = {ax: {"low": int(low[:, i].sum()), "high": int(high[:, i].sum())} for i, ax in enumerate(AXES)}
        rows: list[dict[str, Any]] = []
        for f, land, v, b, lo, hi in zip(frames, lands, values, bins.tolist(), low.tolist(), high.tolist()):
            rows.append({
                "traj_id": task.key, "frame": f,
                "action_dx": v[0], "action_dz": v[1], "action_dpsi": v[2],
                "bin_dx": b[0], "bin_dz": b[1], "bin_dpsi": b[2],
                "action_text": action_text(b, land), "land": land,
                "clip_low": [ax for ax, c in zip(AXES, lo) if c], "clip_high": [ax for ax, c in zip(AXES, hi) if c],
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


def _action(p: StepPoses) -> tuple[float, float, float]:
    """The label addition's action where the source has one (DAgger), else the motion to the pose
    one image step later."""
    if p.label_dx is not None:
        return p.label_dx, p.label_dz, p.label_dpsi
    return body_offsets((p.px, p.py, p.pz), p.yaw, (p.next_px, p.next_py, p.next_pz), p.next_yaw)
