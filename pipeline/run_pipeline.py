"""A whole run: the stages in the order given over one executor, then the ledger and the manifest."""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import polars as pl

from pipeline.atomic import remove_stale_temps, write_json_atomic, write_parquet_atomic
from pipeline.executors import Executor, local_executor
from pipeline.hashing import stable_hash
from pipeline.ledger import build_ledger
from pipeline.parts import STAGE_MANIFEST
from pipeline.run_stage import StageReport, run_chain, run_stage
from pipeline.stage import DROPPED, KEPT, QUARANTINED, RunContext, Stage, Task

LEDGER_FILE = "ledger.parquet"
MANIFEST_FILE = "manifest.json"
# Keys of a stage manifest the run manifest files under stages.<name>; every other key a stage
# adds (its summary: hints, bins, shards ...) goes to the run manifest's top level.
_STAGE_RECORD = ("counts", "config_hash", "input_hash", "code_fingerprint")
_STAGE_PRIVATE = ("stage", "config", "task_ids")


class ReconciliationError(RuntimeError):
    """Counts do not add up: records in != kept + dropped + quarantined somewhere."""


@dataclass
class RunReport:
    stages: list[StageReport]
    manifest: dict[str, Any]


def run_pipeline(stages: Sequence[Stage], ctx: RunContext, *, workers: int = 1, executor: Executor | None = None,
                 progress: bool = True, header: Mapping[str, Any] | None = None, only: str | None = None,
                 on_stage: Callable[[StageReport], None] | None = None) -> RunReport:
    """Run every stage in the order given (or just `only`, whose upstream must be complete),
    then, for a full run, write the ledger and the run manifest (`header` plus the engine's
    record) under ctx.out_dir. `executor` defaults to local processes (`workers`)."""
    names = [s.name for s in stages]
    if only is not None and only not in names:
        raise KeyError(f"unknown stage {only!r}; stages are {', '.join(names)}")
    if len({s.record_key for s in stages}) != 1:
        raise ValueError("the stages of one pipeline must share one record key")
    reports: list[StageReport] = []
    remove_stale_temps(ctx.out_dir)  # a killed run's half-written files, wherever they were headed
    groups = [[s] for s in stages if s.name == only] if only is not None else _chains(stages)
    own = executor is None
    ex = local_executor(workers, preload=stage_modules(stages)) if own else executor
    try:
        for group in groups:
            done = (run_chain(group, ctx, executor=ex, progress=progress) if len(group) > 1
                    else [run_stage(group[0], ctx, executor=ex, progress=progress)])
            for report in done:
                reports.append(report)
                if on_stage:
                    on_stage(report)
    finally:
        if own:
            ex.close()
    # a worker killed mid-write (and re-run elsewhere) leaves its temporary behind: none outlives a run
    remove_stale_temps(ctx.out_dir)
    if only is not None:
        return RunReport(reports, {})

    tasks = {s.name: _tasks_of(ctx, s) for s in stages}
    ledger = build_ledger(ctx, stages, tasks)
    write_parquet_atomic(ctx.out_dir / LEDGER_FILE, ledger)
    manifest = dict(header or {}) | run_summary(reports, ledger, stages[0].record_key.unit, stages[0].record_key.units)
    reconcile(manifest)
    write_json_atomic(ctx.out_dir / MANIFEST_FILE, manifest)
    return RunReport(reports, manifest)


def stage_modules(stages: Sequence[Stage]) -> list[str]:
    """The modules defining the stages: what an executor's workers import up front."""
    return sorted({type(s).__module__ for s in stages})


def _chains(stages: Sequence[Stage]) -> list[list[Stage]]:
    """Consecutive chainable stages form one group; every other stage stands alone."""
    groups: list[list[Stage]] = []
    for s in stages:
        if s.chainable and groups and groups[-1][-1].chainable:
            groups[-1].append(s)
        else:
            groups.append([s])
    return groups


def _tasks_of(ctx: RunContext, stage: Stage) -> list[Task]:
    ids = json.loads((ctx.stage_dir(stage.name) / STAGE_MANIFEST).read_text())["task_ids"]
    return [Task(i, i) for i in ids]


def run_summary(reports: Sequence[StageReport], ledger: pl.DataFrame, unit: str, units: str) -> dict[str, Any]:
    """The engine's part of the run manifest: per-stage records, the stage order, the code
    fingerprint of the whole run, totals (with `units` counting the distinct `unit` values)."""
    # JSON objects carry no order a reader may rely on (ours are written with sorted keys).
    manifest: dict[str, Any] = {"stages": {}, "stage_order": [r.name for r in reports]}
    for r in reports:
        m = r.manifest
        manifest["stages"][r.name] = {k: m[k] for k in _STAGE_RECORD}
        manifest |= {k: v for k, v in m.items() if k not in _STAGE_RECORD and k not in _STAGE_PRIVATE}
    manifest["code_fingerprint"] = stable_hash({r.name: r.manifest["code_fingerprint"] for r in reports})[:16]
    status = ledger.get_column("status").to_list()
    manifest["totals"] = {
        "in": len(status),
        "kept": status.count(KEPT),
        "dropped": status.count(DROPPED),
        "quarantined": status.count(QUARANTINED),
        units: ledger.get_column(unit).n_unique(),  # those with at least one input record
    }
    return manifest


def reconcile(manifest: Mapping[str, Any]) -> None:
    """records in = kept + dropped + quarantined, per stage and overall; each stage receives
    exactly what the previous one kept."""
    problems = []
    prev_kept = None
    for name in manifest["stage_order"]:
        c = manifest["stages"][name]["counts"]
        out = c["kept"] + sum(c["dropped"].values()) + sum(c["quarantined"].values())
        if c["in"] != out:
            problems.append(f"{name}: in {c['in']} != kept {c['kept']} + dropped + quarantined ({out})")
        if prev_kept is not None and c["in"] != prev_kept:
            problems.append(f"{name}: received {c['in']} records but the previous stage kept {prev_kept}")
        prev_kept = c["kept"]
    t = manifest["totals"]
    if t["in"] != t["kept"] + t["dropped"] + t["quarantined"]:
        problems.append(f"totals: in {t['in']} != kept {t['kept']} + dropped {t['dropped']} + quarantined {t['quarantined']}")
    if manifest["stages"] and t["kept"] != prev_kept:
        problems.append(f"ledger kept {t['kept']} != last stage kept {prev_kept}")
    if problems:
        raise ReconciliationError("; ".join(problems))
