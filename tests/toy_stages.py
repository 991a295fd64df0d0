"""Two toy stages that know nothing about drones, for the engine's tests (importable by worker
processes, hence a module of its own beside conftest.py)."""

from __future__ import annotations

from typing import ClassVar

import polars as pl

from pipeline.hashing import stable_hash, task_id
from pipeline.stage import DROPPED, KEPT, RecordKey, RunContext, Stage, Task, TaskResult

KEY = RecordKey(columns=("file", "value"), unit="file", units="files")
SCHEMA = {"file": pl.String, "value": pl.Int64, "status": pl.String, "reason": pl.String, "detail": pl.String}


class Numbers(Stage):
    """One task per `*.txt` of the source; keeps even numbers, drops odd ones."""

    name: ClassVar[str] = "numbers"
    record_key: ClassVar[RecordKey] = KEY
    version: ClassVar[str | None] = "1"
    chainable: ClassVar[bool] = True
    audit_columns: ClassVar[tuple[str, ...]] = ("parity",)

    def plan(self, ctx: RunContext) -> list[Task]:
        return [Task(task_id(p.name), p.name, {"file": p.name}) for p in sorted(ctx.source_root.glob("*.txt"))]

    def input_fingerprint(self, task: Task, ctx: RunContext) -> str:
        return stable_hash((ctx.source_root / task.payload["file"]).read_text())

    def run(self, task: Task, ctx: RunContext) -> TaskResult:
        values = [int(v) for v in (ctx.source_root / task.payload["file"]).read_text().split()]
        rows = [{"file": task.key, "value": v, "parity": "even" if v % 2 == 0 else "odd",
                 "status": KEPT if v % 2 == 0 else DROPPED, "reason": None if v % 2 == 0 else "odd", "detail": None}
                for v in values]
        return TaskResult(pl.DataFrame(rows, schema={**SCHEMA, "parity": pl.String}))


class Halves(Stage):
    """Reads what Numbers kept; quarantines values above 10 ("too_big"), keeps the rest."""

    name: ClassVar[str] = "halves"
    record_key: ClassVar[RecordKey] = KEY
    version: ClassVar[str | None] = "1"
    chainable: ClassVar[bool] = True
    upstream: ClassVar[tuple[str, ...]] = ("numbers",)
    audit_columns: ClassVar[tuple[str, ...]] = ("half",)

    def plan(self, ctx: RunContext) -> list[Task]:
        return Numbers().plan(ctx)

    def run(self, task: Task, ctx: RunContext) -> TaskResult:
        c = ctx.read_columns("numbers", task.id, ["value", "status"])
        rows = [{"file": task.key, "value": v, "half": v // 2, "status": KEPT if v <= 10 else "quarantined",
                 "reason": None if v <= 10 else "too_big", "detail": None if v <= 10 else f"{v} > 10"}
                for v, s in zip(c["value"], c["status"]) if s == KEPT]
        return TaskResult(pl.DataFrame(rows, schema={**SCHEMA, "half": pl.Int64}))
