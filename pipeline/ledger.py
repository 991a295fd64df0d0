"""The ledger: every input record's fate, joined across the stages' parts.

A record's fate is decided by the first stage that did not keep it; a record every stage kept is
"kept" at the last stage. Each stage contributes its `audit_columns` (the measured values that
decided), so a dropped record carries the numbers that dropped it. The key columns come from the
stages' `RecordKey`.
"""

from __future__ import annotations

from collections.abc import Sequence

import polars as pl

from pipeline import parts
from pipeline.stage import FATE_COLUMNS, KEPT, RunContext, Stage, Task


def build_ledger(ctx: RunContext, stages: Sequence[Stage], tasks_by_stage: dict[str, list[Task]]) -> pl.DataFrame:
    key = list(stages[0].record_key.columns)
    first, rest = stages[0], stages[1:]
    ledger = _concat(ctx, first, tasks_by_stage[first.name], key, {})
    key_types = {k: ledger.schema[k] for k in key}
    ledger = ledger.with_columns(pl.when(pl.col("status") != KEPT).then(pl.lit(first.name)).alias("stage"))
    for stage in rest:
        part = _concat(ctx, stage, tasks_by_stage[stage.name], key, key_types).rename(
            {"status": "_s", "reason": "_r", "detail": "_d"})
        ledger = ledger.join(part, on=key, how="left")
        decided_here = pl.col("stage").is_null() & pl.col("_s").is_not_null() & (pl.col("_s") != KEPT)
        ledger = ledger.with_columns(
            pl.when(decided_here).then(pl.col("_s")).otherwise(pl.col("status")).alias("status"),
            pl.when(decided_here).then(pl.col("_r")).otherwise(pl.col("reason")).alias("reason"),
            pl.when(decided_here).then(pl.col("_d")).otherwise(pl.col("detail")).alias("detail"),
            pl.when(decided_here).then(pl.lit(stage.name)).otherwise(pl.col("stage")).alias("stage"),
        ).drop("_s", "_r", "_d")
    last = stages[-1].name
    ledger = ledger.with_columns(pl.col("stage").fill_null(pl.lit(last))).sort(key)
    first_cols = [*key, *first.audit_columns, "status", "stage", "reason", "detail"]
    first_cols = list(dict.fromkeys(first_cols))
    return ledger.select(*first_cols, *[c for c in ledger.columns if c not in first_cols])


def _concat(ctx: RunContext, stage: Stage, tasks: list[Task], key: list[str],
            key_types: dict[str, pl.DataType]) -> pl.DataFrame:
    cols = list(dict.fromkeys([*key, *FATE_COLUMNS, *stage.audit_columns]))
    frame = parts.read_parts(ctx.out_dir, stage.name, [t.id for t in tasks], cols)
    if frame is not None:
        return frame
    # no task at all (every unit stopped earlier): an empty part whose keys still join
    return pl.DataFrame(schema={c: key_types.get(c, pl.String) for c in cols})
