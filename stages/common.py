"""What every curation stage shares: the record key, the code it is fingerprinted by, the
per-trajectory plan, and small part helpers."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, TypeVar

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


R = TypeVar("R", bound=tuple)


def by_frame(ctx: RunContext, stage: str, task_id: str, record: type[R], **columns: str) -> dict[int, R]:
    """frame -> one stage's part row as a `record` (a NamedTuple): each field holds the part column
    of its name, or the one `columns` gives for it, so readers name what they read."""
    unknown = set(columns) - set(record._fields)
    if unknown:
        raise TypeError(f"{record.__name__} has no field {', '.join(sorted(unknown))}")
    names = [columns.get(f, f) for f in record._fields]
    c = ctx.read_columns(stage, task_id, ["frame", *names])
    return {f: record._make(values) for f, values in zip(c["frame"], zip(*(c[k] for k in names)))}


def part(rows: list[dict[str, Any]], schema: Mapping[str, pl.DataType]) -> pl.DataFrame:
    """A part table with a fixed schema (an empty part keeps its column types)."""
    full = {"traj_id": pl.String, "frame": pl.Int64, **schema, "status": pl.String, "reason": pl.String, "detail": pl.String}
    if not rows:
        return pl.DataFrame(schema=full)
    return pl.DataFrame([{k: r.get(k) for k in full} for r in rows], schema=full)


def frame_seed(seed: int, traj_id: str, frame: int) -> list[int]:
    """Seed material for per-frame randomness independent of worker, order and other frames."""
    return [seed, int(stable_hash([traj_id, frame])[:15], 16)]
