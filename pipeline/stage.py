"""What a stage is: a discrete job over tasks, each task writing one part with the fate of every
record it received.

A part is a table keyed by the stages' `RecordKey` columns, with the fate columns `status`
("kept" | "dropped" | "quarantined"), `reason` and `detail`, plus the stage's own columns. A record
a stage does not keep never reaches the next stage; the ledger is the join of all parts. The engine
knows nothing else about the records: what they are called, and what groups them, comes from the
stages.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, ClassVar

import polars as pl

from pipeline import parts
from pipeline.hashing import source_fingerprint

KEPT, DROPPED, QUARANTINED = "kept", "dropped", "quarantined"
FATE_COLUMNS = ("status", "reason", "detail")


@dataclass(frozen=True)
class RecordKey:
    """How the stages of one pipeline identify a record: `columns` key every part and the ledger;
    `unit` is the column naming the unit a task covers, `units` how totals call those units."""

    columns: tuple[str, ...]
    unit: str
    units: str


@dataclass(frozen=True)
class Task:
    """One unit of work. `key` is the hashed input (a trajectory id, a shard name)."""

    id: str
    key: str
    payload: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class RunContext:
    """Everything a task needs, picklable so it crosses into worker processes. `inputs` names the
    run's input locations besides `source_root` (as resolved paths: never recorded in outputs)."""

    out_dir: Path
    source_root: Path
    config: Mapping[str, Any]
    inputs: Mapping[str, str | None] = field(default_factory=dict)

    def stage_dir(self, stage: str) -> Path:
        return parts.stage_dir(self.out_dir, stage)

    def read_part(self, stage: str, task_id: str, columns: Sequence[str] | None = None) -> pl.DataFrame:
        return parts.read_part(self.out_dir, stage, task_id, columns)

    def read_columns(self, stage: str, task_id: str, columns: Sequence[str]) -> dict[str, list[Any]]:
        return parts.read_columns(self.out_dir, stage, task_id, columns)

    def read_sidecar(self, stage: str, task_id: str) -> dict[str, Any] | None:
        return parts.read_sidecar(self.out_dir, stage, task_id)

    def rebased(self, old: Path, new: Path) -> RunContext:
        """The same run seen from a machine that mounts the folder `old` at `new`: every path
        under `old` moves under `new`, the others stay."""
        def move(path: str | Path) -> Path:
            try:
                return Path(new) / Path(path).relative_to(old)
            except ValueError:
                return Path(path)

        return replace(self, out_dir=move(self.out_dir), source_root=move(self.source_root),
                       inputs={k: None if v is None else str(move(v)) for k, v in self.inputs.items()})


@dataclass
class TaskResult:
    """What a task reports back: its part (committed by the stage runner) and a JSON-able summary."""

    part: pl.DataFrame
    summary: dict[str, Any] = field(default_factory=dict)


class Stage:
    """Subclasses set the class attributes and implement `plan` and `run`.

    `upstream`: stages whose parts this one reads (their completion is required, and their part
    hashes enter each task's fingerprint, so an upstream change re-runs exactly what it touched).
    `audit_columns`: columns of this stage's parts that the ledger keeps.
    `chainable`: consecutive chainable stages with per-unit tasks run as one chain per task in a
    worker (no barrier between them); each still writes its own parts, manifest and marker. A
    chainable stage's plan must give a subset of the first chained stage's task ids.
    `version`: an explicit code version; None fingerprints the source the stage runs instead (its
    module and every module of `code_packages` it imports, see `code_fingerprint`).
    """

    name: ClassVar[str]
    record_key: ClassVar[RecordKey]
    upstream: ClassVar[tuple[str, ...]] = ()
    audit_columns: ClassVar[tuple[str, ...]] = ()
    chainable: ClassVar[bool] = False
    version: ClassVar[str | None] = None
    code_packages: ClassVar[tuple[str, ...]] = ()

    def code_fingerprint(self) -> str:
        """What decides whether the stage's code changed: an edit anywhere else re-runs nothing."""
        if self.version is not None:
            return self.version
        module = type(self).__module__
        return source_fingerprint(module, self.code_packages or (module.split(".", 1)[0],))

    def config(self, config: Mapping[str, Any]) -> dict[str, Any]:
        """The slice of the run config that affects this stage (its hash decides skipping)."""
        return dict(config.get(self.name, {}))

    def plan(self, ctx: RunContext) -> list[Task]:
        raise NotImplementedError

    def input_fingerprint(self, task: Task, ctx: RunContext) -> str:
        """Hash of what this task reads. Default: the upstream part hashes for the same task id."""
        return "|".join(parts.part_sha256(ctx.out_dir, s, task.id) for s in self.upstream)

    def outputs(self, task: Task, ctx: RunContext) -> list[Path]:
        """Files the task writes besides its part; a task whose outputs are gone is re-run."""
        return []

    def run(self, task: Task, ctx: RunContext) -> TaskResult:
        raise NotImplementedError

    def finalize(self, ctx: RunContext, tasks: list[Task], summaries: list[dict[str, Any]]) -> dict[str, Any]:
        """Stage-wide outputs after every task is done; returns extra manifest fields."""
        return {}
