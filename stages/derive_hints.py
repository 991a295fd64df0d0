"""hints: the target's bearing in the body frame, the fuzzy hint, and the prompt."""

from __future__ import annotations

from collections import Counter
from typing import Any, NamedTuple

import numpy as np
import polars as pl

from aerialvla.kernel.hints import hint_at
from aerialvla.kernel.prompt import build_prompt
from pipeline.stage import KEPT, RunContext, Task, TaskResult
from stages.common import TrajectoryStage, by_frame, frame_seed, kept_frames, part

SCHEMA = {"bearing_true_deg": pl.Float64, "bearing_deg": pl.Float64, "hint": pl.String, "prompt": pl.String}


class Sighting(NamedTuple):
    """What the hints read of an ingest row: the drone's pose, the target, its description."""

    px: float
    py: float
    pz: float
    qx: float
    qy: float
    qz: float
    qw: float
    target_x: float
    target_y: float
    target_z: float
    description: str


class HintsStage(TrajectoryStage):
    name = "hints"
    upstream = ("ingest", "mosaic")
    audit_columns = ("bearing_deg", "hint")

    def run(self, task: Task, ctx: RunContext) -> TaskResult:
        cfg = ctx.config["hints"]
        noise, seed = cfg["bearing_noise_deg"], cfg["noise_seed"]
        sightings = by_frame(ctx, "ingest", task.id, Sighting)
        rows: list[dict[str, Any]] = []
        for frame in kept_frames(ctx, "mosaic", task.id):
            s = sightings[frame]
            rng = np.random.default_rng(frame_seed(seed, task.key, frame)) if noise > 0 else None
            target = (s.target_x, s.target_y, s.target_z)
            true, theta, hint = hint_at((s.px, s.py, s.pz), (s.qx, s.qy, s.qz, s.qw), target, noise_deg=noise, rng=rng)
            rows.append({"traj_id": task.key, "frame": frame, "bearing_true_deg": true, "bearing_deg": theta,
                         "hint": hint, "prompt": build_prompt(hint, s.description), "status": KEPT})
        return TaskResult(part(rows, SCHEMA), {"hints": dict(Counter(r["hint"] for r in rows))})

    def finalize(self, ctx: RunContext, tasks: list[Task], summaries: list[dict[str, Any]]) -> dict[str, Any]:
        total: Counter[str] = Counter()
        for s in summaries:
            total.update(s["hints"])
        return {"hints": dict(sorted(total.items()))}
