"""What a stage is: a discrete job over tasks, each task writing one part file with the fate of
every frame it received.

A part is a table keyed by (traj_id, frame) with the columns `status` ("kept" | "dropped" |
"quarantined"), `reason` and `detail`, plus the stage's own columns. A frame a stage does not
keep never reaches the next stage; the ledger is the join of all parts.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import polars as pl

KEPT, DROPPED, QUARANTINED = "kept", "dropped", "quarantined"
FATE_COLUMNS = ("status", "reason", "detail")

# Parts written during the current task chain, so the next stage of the same trajectory reads
# them from memory instead of decoding the file just written (see runner.execute_chain).
_CHAIN_PARTS: dict[Path, pl.DataFrame] = {}


@dataclass(frozen=True)
class Task:
    """One unit of work. `key` is the hashed input (a trajectory id, a shard name)."""

    id: str
    key: str
    payload: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class RunContext:
    """Everything a task needs, picklable so it crosses into worker processes."""

    out_dir: Path
    source_root: Path
    config: Mapping[str, Any]
    code_version: str

    def stage_dir(self, stage: str) -> Path:
        return self.out_dir / "stages" / stage

    def part_path(self, stage: str, task_id: str) -> Path:
        return self.stage_dir(stage) / "parts" / f"{task_id}.parquet"

    def read_part(self, stage: str, task_id: str, columns: list[str] | None = None) -> pl.DataFrame:
        path = self.part_path(stage, task_id)
        cached = _CHAIN_PARTS.get(path)
        if cached is not None:
            return cached if columns is None else cached.select(columns)
        return pl.read_parquet(path, columns=columns)


@dataclass
class TaskResult:
    """What a task reports back: its part (written by the runner) and a JSON-able summary."""

    part: pl.DataFrame
    summary: dict[str, Any] = field(default_factory=dict)


class Stage:
    """Subclasses set the class attributes and implement `plan` and `run`.

    `upstream`: stages whose parts this one reads (their completion is required, and their part
    hashes enter each task's fingerprint, so an upstream change re-runs exactly what it touched).
    `audit_columns`: columns of this stage's parts that the ledger keeps.
    A chainable stage's plan must give a subset of the first chained stage's task ids.
    """

    name: ClassVar[str]
    upstream: ClassVar[tuple[str, ...]] = ()
    audit_columns: ClassVar[tuple[str, ...]] = ()
    # Consecutive chainable stages with per-trajectory tasks run as one chain per trajectory in a
    # worker (no barrier between them); each still writes its own parts, manifest and marker.
    chainable: ClassVar[bool] = False

    def config(self, config: Mapping[str, Any]) -> dict[str, Any]:
        """The slice of the run config that affects this stage (its hash decides skipping)."""
        return dict(config.get(self.name, {}))

    def plan(self, ctx: RunContext) -> list[Task]:
        raise NotImplementedError

    def input_fingerprint(self, task: Task, ctx: RunContext) -> str:
        """Hash of what this task reads. Default: the upstream part hashes for the same task id."""
        from pipeline.runner import part_sha256

        return "|".join(part_sha256(ctx, s, task.id) for s in self.upstream)

    def outputs(self, task: Task, ctx: RunContext) -> list[Path]:
        """Files the task writes besides its part; a task whose outputs are gone is re-run."""
        return []

    def run(self, task: Task, ctx: RunContext) -> TaskResult:
        raise NotImplementedError

    def finalize(self, ctx: RunContext, tasks: list[Task], summaries: list[dict[str, Any]]) -> dict[str, Any]:
        """Stage-wide outputs after every task is done; returns extra manifest fields."""
        return {}
