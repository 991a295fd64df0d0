"""Small helpers every per-trajectory stage shares."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import polars as pl

from pipeline.hashing import stable_hash
from pipeline.stage import KEPT, RunContext, Stage, Task
from stages.sources import plan_sources

KEY = ("traj_id", "frame")


class TrajectoryStage(Stage):
    """A stage with one task per trajectory, the same ids the ingest used."""

    chainable = True

    def plan(self, ctx: RunContext) -> list[Task]:
        return [t for t in plan_sources(ctx) if not t.payload.get("error")]


def kept(ctx: RunContext, stage: str, task_id: str, columns: Sequence[str] | None = None) -> pl.DataFrame:
    """Rows the given stage kept for this task (what the next stage receives)."""
    cols = None if columns is None else list(dict.fromkeys([*KEY, "status", *columns]))
    df = ctx.read_part(stage, task_id, cols)
    return df.filter(pl.col("status") == KEPT)


def part(rows: list[dict[str, Any]], schema: Mapping[str, pl.DataType]) -> pl.DataFrame:
    """A part table with a fixed schema (an empty part keeps its column types)."""
    full = {"traj_id": pl.String, "frame": pl.Int64, **schema, "status": pl.String, "reason": pl.String, "detail": pl.String}
    if not rows:
        return pl.DataFrame(schema=full)
    return pl.DataFrame([{k: r.get(k) for k in full} for r in rows], schema=full)


def frame_seed(seed: int, traj_id: str, frame: int) -> list[int]:
    """Seed material for per-frame randomness independent of worker, order and other frames."""
    return [seed, int(stable_hash([traj_id, frame])[:15], 16)]
