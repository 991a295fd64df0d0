"""hints: the target's bearing in the body frame, the fuzzy hint, and the prompt."""

from __future__ import annotations

from collections import Counter
from typing import Any

import numpy as np
import polars as pl

from aerialvla.hints import hint_at
from aerialvla.prompt import build_prompt
from pipeline.stage import KEPT, RunContext, Task, TaskResult
from stages.common import TrajectoryStage, by_frame, frame_seed, kept_frames, part

POSE = ["px", "py", "pz", "qx", "qy", "qz", "qw", "target_x", "target_y", "target_z", "description"]
SCHEMA = {"bearing_true_deg": pl.Float64, "bearing_deg": pl.Float64, "hint": pl.String, "prompt": pl.String}


class HintsStage(TrajectoryStage):
    name = "hints"
    upstream = ("ingest", "mosaic")
    audit_columns = ("bearing_deg", "hint")

    def run(self, task: Task, ctx: RunContext) -> TaskResult:
        cfg = ctx.config["hints"]
        noise, seed = cfg["bearing_noise_deg"], cfg["noise_seed"]
        poses = by_frame(ctx, "ingest", task.id, POSE)
        rows: list[dict[str, Any]] = []
        for frame in kept_frames(ctx, "mosaic", task.id):
            px, py, pz, qx, qy, qz, qw, tx, ty, tz, description = poses[frame]
            rng = np.random.default_rng(frame_seed(seed, task.key, frame)) if noise > 0 else None
            true, theta, hint = hint_at((px, py, pz), (qx, qy, qz, qw), (tx, ty, tz), noise_deg=noise, rng=rng)
            rows.append({"traj_id": task.key, "frame": frame, "bearing_true_deg": true, "bearing_deg": theta,
                         "hint": hint, "prompt": build_prompt(hint, description), "status": KEPT})
        return TaskResult(part(rows, SCHEMA), {"hints": dict(Counter(r["hint"] for r in rows))})

    def finalize(self, ctx: RunContext, tasks: list[Task], summaries: list[dict[str, Any]]) -> dict[str, Any]:
        total: Counter[str] = Counter()
        for s in summaries:
            total.update(s["hints"])
        return {"hints": dict(sorted(total.items()))}
