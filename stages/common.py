"""What every curation stage shares: the record key, the code it is fingerprinted by, the
per-trajectory plan, and small part helpers."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import polars as pl

from pipeline.hashing import stable_hash
from pipeline.stage import KEPT, RecordKey, RunContext, Stage, Task
from stages.sources import plan_sources

KEY = ("traj_id", "frame")
RECORD_KEY = RecordKey(columns=KEY, unit="traj_id", units="trajectories")


class CurationStage(Stage):
    """A stage of this toolkit: records are image frames of trajectories; its code fingerprint
    follows imports into the toolkit's own packages."""

    record_key = RECORD_KEY
    code_packages = ("stages", "aerialvla", "pipeline")


class TrajectoryStage(CurationStage):
    """A stage with one task per trajectory, the same ids the ingest used."""

    chainable = True

    def plan(self, ctx: RunContext) -> list[Task]:
        return [t for t in plan_sources(ctx) if not t.payload.get("error")]


def kept_frames(ctx: RunContext, stage: str, task_id: str) -> list[int]:
    """Frames the given stage kept for this task, in part order (what the next stage receives)."""
    c = ctx.read_columns(stage, task_id, ["frame", "status"])
    return [f for f, s in zip(c["frame"], c["status"]) if s == KEPT]


def by_frame(ctx: RunContext, stage: str, task_id: str, columns: Sequence[str]) -> dict[int, tuple[Any, ...]]:
    """frame -> the given columns' values in one stage's part."""
    c = ctx.read_columns(stage, task_id, ["frame", *columns])
    return dict(zip(c["frame"], zip(*(c[k] for k in columns))))


def part(rows: list[dict[str, Any]], schema: Mapping[str, pl.DataType]) -> pl.DataFrame:
    """A part table with a fixed schema (an empty part keeps its column types)."""
    full = {"traj_id": pl.String, "frame": pl.Int64, **schema, "status": pl.String, "reason": pl.String, "detail": pl.String}
    if not rows:
        return pl.DataFrame(schema=full)
    return pl.DataFrame([{k: r.get(k) for k in full} for r in rows], schema=full)


def frame_seed(seed: int, traj_id: str, frame: int) -> list[int]:
    """Seed material for per-frame randomness independent of worker, order and other frames."""
    return [seed, int(stable_hash([traj_id, frame])[:15], 16)]
