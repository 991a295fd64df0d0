"""The ledger: every input frame's fate, joined across the stages' parts.

A frame's fate is decided by the first stage that did not keep it; a frame every stage kept is
"kept" at the last stage. Each stage contributes its `audit_columns` (the measured values that
decided), so a dropped frame carries the numbers that dropped it.
"""

from __future__ import annotations

from collections.abc import Sequence

import polars as pl

from pipeline.stage import KEPT, RunContext, Stage, Task

KEY = ["traj_id", "frame"]


def build_ledger(ctx: RunContext, stages: Sequence[Stage], tasks_by_stage: dict[str, list[Task]]) -> pl.DataFrame:
    first, rest = stages[0], stages[1:]
    ledger = _concat(ctx, first, tasks_by_stage[first.name], ["map", "uuid", *first.audit_columns])
    ledger = ledger.with_columns(pl.when(pl.col("status") != KEPT).then(pl.lit(first.name)).alias("stage"))
    for stage in rest:
        part = _concat(ctx, stage, tasks_by_stage[stage.name], list(stage.audit_columns)).rename(
            {"status": "_s", "reason": "_r", "detail": "_d"})
        ledger = ledger.join(part, on=KEY, how="left")
        decided_here = pl.col("stage").is_null() & pl.col("_s").is_not_null() & (pl.col("_s") != KEPT)
        ledger = ledger.with_columns(
            pl.when(decided_here).then(pl.col("_s")).otherwise(pl.col("status")).alias("status"),
            pl.when(decided_here).then(pl.col("_r")).otherwise(pl.col("reason")).alias("reason"),
            pl.when(decided_here).then(pl.col("_d")).otherwise(pl.col("detail")).alias("detail"),
            pl.when(decided_here).then(pl.lit(stage.name)).otherwise(pl.col("stage")).alias("stage"),
        ).drop("_s", "_r", "_d")
    last = stages[-1].name
    ledger = ledger.with_columns(pl.col("stage").fill_null(pl.lit(last))).sort(KEY)
    first_cols = [*KEY, "map", "uuid", "status", "stage", "reason", "detail"]
    return ledger.select(*first_cols, *[c for c in ledger.columns if c not in first_cols])


def _concat(ctx: RunContext, stage: Stage, tasks: list[Task], columns: list[str]) -> pl.DataFrame:
    cols = list(dict.fromkeys([*KEY, "status", "reason", "detail", *columns]))
    frames = [ctx.read_part(stage.name, t.id, cols) for t in tasks]
    if frames:
        return pl.concat(frames, how="vertical")
    return pl.DataFrame(schema={c: pl.Int64 if c == "frame" else pl.String for c in cols})
