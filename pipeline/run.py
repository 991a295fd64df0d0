"""A whole run: the stages in order over one pool of workers, then the ledger and the manifest."""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import polars as pl

from pipeline.atomic import remove_stale_temps, write_json_atomic
from pipeline.ledger import build_ledger
from pipeline.runner import StageReport, make_executor, run_chain, run_stage, write_parquet_atomic
from pipeline.stage import DROPPED, KEPT, QUARANTINED, RunContext, Stage, Task


class ReconciliationError(RuntimeError):
    """Counts do not add up: frames in != kept + dropped + quarantined somewhere."""


@dataclass
class RunReport:
    stages: list[StageReport]
    manifest: dict[str, Any]


def run_pipeline(stages: Sequence[Stage], ctx: RunContext, *, workers: int = 1, progress: bool = True,
                 header: dict[str, Any] | None = None, only: str | None = None,
                 on_stage: Callable[[StageReport], None] | None = None) -> RunReport:
    """Run every stage (or just `only`, whose upstream must be complete), then, for a full run,
    write ledger.parquet and manifest.json under ctx.out_dir."""
    reports: list[StageReport] = []
    remove_stale_temps(ctx.out_dir)  # a killed run's half-written files, wherever they were headed
    executor = make_executor(workers, preload=sorted({type(s).__module__ for s in stages}))
    try:
        if only is not None:
            groups = [[s] for s in stages if s.name == only]
        else:
            groups = _chains(stages)
        for group in groups:
            if len(group) > 1:
                done = run_chain(group, ctx, executor=executor, progress=progress)
            else:
                done = [run_stage(group[0], ctx, executor=executor, progress=progress)]
            for report in done:
                reports.append(report)
                if on_stage:
                    on_stage(report)
    finally:
        if executor is not None:
            executor.shutdown()
    if only is not None:
        return RunReport(reports, {})

    tasks = {s.name: _tasks_of(ctx, s) for s in stages}
    ledger = build_ledger(ctx, stages, tasks)
    write_parquet_atomic(ctx.out_dir / "ledger.parquet", ledger)
    manifest = (header or {}) | run_summary(reports, ledger)
    reconcile(manifest)
    write_json_atomic(ctx.out_dir / "manifest.json", manifest)
    return RunReport(reports, manifest)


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
    ids = json.loads((ctx.stage_dir(stage.name) / "manifest.json").read_text())["task_ids"]
    return [Task(i, i) for i in ids]


def run_summary(reports: Sequence[StageReport], ledger: pl.DataFrame) -> dict[str, Any]:
    # JSON objects carry no order a reader may rely on (ours are written with sorted keys).
    manifest: dict[str, Any] = {"stages": {}, "stage_order": [r.name for r in reports]}
    for r in reports:
        m = r.manifest
        manifest["stages"][r.name] = {k: m[k] for k in ("counts", "config_hash", "input_hash", "code_version")}
        for k, v in m.items():  # stage-specific results (hints, bins, geofilter, shards ...) go to the top level
            if k not in ("stage", "counts", "config_hash", "input_hash", "code_version", "config", "task_ids"):
                manifest[k] = v
    status = ledger.get_column("status").to_list()
    manifest["totals"] = {
        "frames_in": len(status),
        "kept": status.count(KEPT),
        "dropped": status.count(DROPPED),
        "quarantined": status.count(QUARANTINED),
        "trajectories": ledger.get_column("traj_id").n_unique(),  # those with at least one input frame
    }
    return manifest


def reconcile(manifest: dict[str, Any]) -> None:
    """frames in = kept + dropped + quarantined, per stage and overall; each stage receives
    exactly what the previous one kept."""
    problems = []
    prev_kept = None
    for name in manifest["stage_order"]:
        c = manifest["stages"][name]["counts"]
        out = c["kept"] + sum(c["dropped"].values()) + sum(c["quarantined"].values())
        if c["in"] != out:
            problems.append(f"{name}: in {c['in']} != kept {c['kept']} + dropped + quarantined ({out})")
        if prev_kept is not None and c["in"] != prev_kept:
            problems.append(f"{name}: received {c['in']} frames but the previous stage kept {prev_kept}")
        prev_kept = c["kept"]
    t = manifest["totals"]
    if t["frames_in"] != t["kept"] + t["dropped"] + t["quarantined"]:
        problems.append(f"totals: {t}")
    if manifest["stages"] and t["kept"] != prev_kept:
        problems.append(f"ledger kept {t['kept']} != last stage kept {prev_kept}")
    if problems:
        raise ReconciliationError("; ".join(problems))
