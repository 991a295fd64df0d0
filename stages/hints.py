"""hints: the target's bearing in the body frame, the fuzzy hint, and the prompt."""

from __future__ import annotations

from collections import Counter
from typing import Any

import numpy as np
import polars as pl

from aerialvla.hints import hint_at
from aerialvla.prompt import build_prompt
from pipeline.stage import KEPT, RunContext, Task, TaskResult
from stages.common import TrajectoryStage, frame_seed, kept, part

POSE = ["px", "py", "pz", "qx", "qy", "qz", "qw", "target_x", "target_y", "target_z", "description"]
SCHEMA = {"bearing_true_deg": pl.Float64, "bearing_deg": pl.Float64, "hint": pl.String, "prompt": pl.String}


class HintsStage(TrajectoryStage):
    name = "hints"
    upstream = ("ingest", "mosaic")
    audit_columns = ("bearing_deg", "hint")

    def run(self, task: Task, ctx: RunContext) -> TaskResult:
        cfg = ctx.config["hints"]
        noise, seed = cfg["bearing_noise_deg"], cfg["noise_seed"]
        received = kept(ctx, "mosaic", task.id, []).select("traj_id", "frame")
        poses = ctx.read_part("ingest", task.id, ["traj_id", "frame", *POSE])
        rows: list[dict[str, Any]] = []
        for r in received.join(poses, on=["traj_id", "frame"], how="left").iter_rows(named=True):
            rng = np.random.default_rng(frame_seed(seed, r["traj_id"], r["frame"])) if noise > 0 else None
            true, theta, hint = hint_at((r["px"], r["py"], r["pz"]), (r["qx"], r["qy"], r["qz"], r["qw"]),
                                        (r["target_x"], r["target_y"], r["target_z"]), noise_deg=noise, rng=rng)
            rows.append({"traj_id": r["traj_id"], "frame": r["frame"], "bearing_true_deg": true, "bearing_deg": theta,
                         "hint": hint, "prompt": build_prompt(hint, r["description"]), "status": KEPT})
        return TaskResult(part(rows, SCHEMA), {"hints": dict(Counter(r["hint"] for r in rows))})

    def finalize(self, ctx: RunContext, tasks: list[Task], summaries: list[dict[str, Any]]) -> dict[str, Any]:
        total: Counter[str] = Counter()
        for s in summaries:
            total.update(s["hints"])
        return {"hints": dict(sorted(total.items()))}
