"""Executes stages: plan, skip what is complete, run the rest on local processes, record.

Resume rules (datatrove's): a task whose sidecar (`parts/<id>.json`) exists with the same
fingerprint is done; a stage whose `_SUCCESS` marker holds the same fingerprint is skipped
whole. Parts and sidecars are written atomically, the sidecar last, so a SIGKILL at any point
loses at most the tasks in flight.
"""

from __future__ import annotations

import hashlib
import io
import json
import multiprocessing
import sys
from collections import Counter
from collections.abc import Mapping, Sequence
from concurrent.futures import Executor, Future, ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import polars as pl
from tqdm import tqdm

from pipeline.atomic import remove_stale_temps, write_atomic, write_bytes_atomic, write_json_atomic
from pipeline.hashing import sha256_file, stable_hash
from pipeline.stage import _CHAIN_PARTS, DROPPED, KEPT, QUARANTINED, RunContext, Stage, Task, TaskResult

SUCCESS = "_SUCCESS"


class StageOrderError(RuntimeError):
    """A stage was asked to run before the stages it reads from completed."""


def sidecar_path(ctx: RunContext, stage: str, task_id: str) -> Path:
    return ctx.stage_dir(stage) / "parts" / f"{task_id}.json"


def read_sidecar(ctx: RunContext, stage: str, task_id: str) -> dict[str, Any] | None:
    try:
        return json.loads(sidecar_path(ctx, stage, task_id).read_text())
    except (OSError, json.JSONDecodeError):
        return None


def part_sha256(ctx: RunContext, stage: str, task_id: str) -> str:
    side = read_sidecar(ctx, stage, task_id)
    if side is None:
        raise StageOrderError(f"stage {stage!r} has no completed part for task {task_id}; run it first")
    return side["part_sha256"]


def stage_fingerprint(stage: Stage, ctx: RunContext) -> dict[str, str]:
    return {
        "stage": stage.name,
        "code_version": ctx.code_version,
        "config_hash": stable_hash(stage.config(ctx.config)),
    }


def fate_counts(part: pl.DataFrame) -> dict[str, Any]:
    """in / kept / dropped by reason / quarantined by reason, from a part's fate columns."""
    statuses = part.get_column("status").to_list()
    reasons = part.get_column("reason").to_list()
    dropped = Counter(r for s, r in zip(statuses, reasons) if s == DROPPED)
    quarantined = Counter(r for s, r in zip(statuses, reasons) if s == QUARANTINED)
    return {
        "in": len(statuses),
        "kept": sum(1 for s in statuses if s == KEPT),
        "dropped": dict(sorted(dropped.items())),
        "quarantined": dict(sorted(quarantined.items())),
    }


def merge_counts(counts: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    total: dict[str, Any] = {"in": 0, "kept": 0, "dropped": Counter(), "quarantined": Counter()}
    for c in counts:
        total["in"] += c["in"]
        total["kept"] += c["kept"]
        total["dropped"].update(c["dropped"])
        total["quarantined"].update(c["quarantined"])
    total["dropped"] = dict(sorted(total["dropped"].items()))
    total["quarantined"] = dict(sorted(total["quarantined"].items()))
    return total


def _parquet_bytes(df: pl.DataFrame) -> bytes:
    buf = io.BytesIO()
    df.write_parquet(buf, compression="zstd", statistics=False)
    return buf.getvalue()


def _task_files_exist(stage: Stage, task: Task, ctx: RunContext) -> bool:
    return ctx.part_path(stage.name, task.id).exists() and all(p.exists() for p in stage.outputs(task, ctx))


def execute_task(stage: Stage, task: Task, ctx: RunContext, stage_fp: str) -> dict[str, Any]:
    """Run one task unless its sidecar says it is done; returns the sidecar."""
    return _execute(stage, task, ctx, stage_fp)[0]


def _execute(stage: Stage, task: Task, ctx: RunContext, stage_fp: str) -> tuple[dict[str, Any], pl.DataFrame | None]:
    """(sidecar, the part written, or None when the task was already done)."""
    fingerprint = stable_hash([stage_fp, task.key, stage.input_fingerprint(task, ctx)])
    side = read_sidecar(ctx, stage.name, task.id)
    if side is not None and side.get("fingerprint") == fingerprint and _task_files_exist(stage, task, ctx):
        return side | {"skipped": True}, None
    result: TaskResult = stage.run(task, ctx)
    data = _parquet_bytes(result.part)
    write_bytes_atomic(ctx.part_path(stage.name, task.id), data)
    side = {
        "task_id": task.id,
        "key": task.key,
        "fingerprint": fingerprint,
        "part_sha256": hashlib.sha256(data).hexdigest(),
        "counts": fate_counts(result.part),
        "summary": result.summary,
    }
    write_json_atomic(sidecar_path(ctx, stage.name, task.id), side)
    return side | {"skipped": False}, result.part


@dataclass
class StageReport:
    name: str
    skipped: bool
    tasks: int
    tasks_run: int
    manifest: dict[str, Any]


@dataclass
class _Plan:
    stage: Stage
    tasks: list[Task]
    fingerprint: dict[str, str]
    fp_hash: str


def _plan(stage: Stage, ctx: RunContext, *, produced_here: tuple[str, ...] = ()) -> _Plan:
    for up in stage.upstream:
        if up not in produced_here and not (ctx.stage_dir(up) / SUCCESS).exists():
            raise StageOrderError(f"stage {stage.name!r} reads {up!r}, which has not completed in {ctx.out_dir}; run it first")
    remove_stale_temps(ctx.stage_dir(stage.name))
    fp = stage_fingerprint(stage, ctx)
    tasks = sorted(stage.plan(ctx), key=lambda t: t.key)
    return _Plan(stage, tasks, fp, stable_hash(fp))


def run_stage(stage: Stage, ctx: RunContext, *, executor: Executor | None = None, progress: bool = True) -> StageReport:
    """Plan, execute (skipping completed tasks), finalize and write the stage manifest + marker."""
    plan = _plan(stage, ctx)
    tasks = plan.tasks
    # A stage reading only upstream parts is skipped whole when nothing it reads changed; a
    # source-reading stage (no upstream) re-checks each task's own fingerprint instead.
    marker = ctx.stage_dir(stage.name) / SUCCESS
    if marker.exists():
        done = _read_json_or_empty(marker)
        manifest = _read_json_or_empty(ctx.stage_dir(stage.name) / "manifest.json")
        if (
            stage.upstream
            and done.get("fingerprint") == plan.fp_hash
            and done.get("input_hash") == _input_hash(stage, ctx, tasks)
            and manifest.get("task_ids") == [t.id for t in tasks]
            and all(_task_files_exist(stage, t, ctx) for t in tasks)
        ):
            return StageReport(stage.name, True, len(tasks), 0, manifest)
        marker.unlink()

    sidecars: dict[str, dict[str, Any]] = {}
    bar = tqdm(total=len(tasks), desc=f"{stage.name:>9}", unit="task", disable=not progress, file=sys.stderr, leave=True)
    if executor is None:
        for t in tasks:
            sidecars[t.id] = execute_task(stage, t, ctx, plan.fp_hash)
            bar.update(1)
    else:
        futures: dict[Future, Task] = {executor.submit(execute_task, stage, t, ctx, plan.fp_hash): t for t in tasks}
        for fut in as_completed(futures):
            sidecars[futures[fut].id] = fut.result()
            bar.update(1)
    bar.close()
    return _finish(plan, ctx, sidecars)


def execute_chain(steps: list[tuple[Stage, str]], task: Task, ctx: RunContext) -> list[dict[str, Any]]:
    """One trajectory through several stages in a row (in one worker); returns their sidecars."""
    _CHAIN_PARTS.clear()
    try:
        out = []
        for stage, fp_hash in steps:
            side, part = _execute(stage, task, ctx, fp_hash)
            if part is not None:
                _CHAIN_PARTS[ctx.part_path(stage.name, task.id)] = part
            out.append(side)
        return out
    finally:
        _CHAIN_PARTS.clear()


def run_chain(stages: list[Stage], ctx: RunContext, *, executor: Executor | None = None,
              progress: bool = True) -> list[StageReport]:
    """Run consecutive per-trajectory stages as one chain per task, then record each stage as
    `run_stage` would (manifest, marker). Skips are per task: a chain never waits at a barrier."""
    names = tuple(s.name for s in stages)
    plans = [_plan(s, ctx, produced_here=names[:i]) for i, s in enumerate(stages)]
    for s in stages:  # markers come back at the end; a kill in between leaves none stale
        (ctx.stage_dir(s.name) / SUCCESS).unlink(missing_ok=True)
    first = plans[0].tasks
    members = [{t.id for t in p.tasks} for p in plans]
    sidecars: list[dict[str, dict[str, Any]]] = [{} for _ in stages]
    desc = f"{names[0]}..{names[-1]}" if len(names) > 1 else names[0]
    bar = tqdm(total=len(first), desc=desc, unit="traj", disable=not progress, file=sys.stderr, leave=True)

    def steps(t: Task) -> list[tuple[Stage, str]]:
        return [(p.stage, p.fp_hash) for p, ids in zip(plans, members) if t.id in ids]

    def collect(t: Task, sides: list[dict[str, Any]]) -> None:
        chained = [i for i, ids in enumerate(members) if t.id in ids]
        for i, side in zip(chained, sides):
            sidecars[i][t.id] = side
        bar.update(1)

    if executor is None:
        for t in first:
            collect(t, execute_chain(steps(t), t, ctx))
    else:
        futures = {executor.submit(execute_chain, steps(t), t, ctx): t for t in first}
        for fut in as_completed(futures):
            collect(futures[fut], fut.result())
    bar.close()
    return [_finish(p, ctx, sides) for p, sides in zip(plans, sidecars)]


def _input_hash(stage: Stage, ctx: RunContext, tasks: list[Task]) -> str:
    return stable_hash([(t.key, stage.input_fingerprint(t, ctx)) for t in tasks])


def _finish(plan: _Plan, ctx: RunContext, sidecars: dict[str, dict[str, Any]]) -> StageReport:
    stage, tasks = plan.stage, plan.tasks
    _remove_orphan_parts(ctx, stage.name, {t.id for t in tasks})
    ordered = [sidecars[t.id] for t in tasks]
    extra = stage.finalize(ctx, tasks, [s["summary"] for s in ordered])
    if stage.upstream:
        input_hash = _input_hash(stage, ctx, tasks)
    else:
        input_hash = stable_hash([(s["key"], s["fingerprint"]) for s in ordered])
    manifest = {
        "stage": stage.name,
        "code_version": ctx.code_version,
        "config": stage.config(ctx.config),
        "config_hash": plan.fingerprint["config_hash"],
        "input_hash": input_hash,
        "task_ids": [t.id for t in tasks],
        "counts": merge_counts([s["counts"] for s in ordered]),
        **extra,
    }
    stage_dir = ctx.stage_dir(stage.name)
    unchanged = _read_json_or_empty(stage_dir / "manifest.json") == json.loads(json.dumps(manifest))
    write_json_atomic(stage_dir / "manifest.json", manifest)
    write_json_atomic(stage_dir / SUCCESS, {"fingerprint": plan.fp_hash, "input_hash": input_hash})
    run = sum(not s["skipped"] for s in ordered)
    return StageReport(stage.name, run == 0 and unchanged, len(tasks), run, manifest)


def _read_json_or_empty(path: Path) -> dict[str, Any]:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return {}


def _remove_orphan_parts(ctx: RunContext, stage: str, keep: set[str]) -> None:
    """Parts of trajectories no longer in the source would otherwise leak into the ledger."""
    parts = ctx.stage_dir(stage) / "parts"
    if parts.is_dir():
        for p in parts.iterdir():
            if p.suffix in (".parquet", ".json") and p.stem not in keep:
                p.unlink()


def make_executor(workers: int, preload: Sequence[str] = ()) -> ProcessPoolExecutor | None:
    """None for one worker (tasks run inline: simpler tracebacks, no start-up cost).

    Workers fork from a fresh forkserver that imported `preload` once: a plain fork of the caller
    could inherit locks held by its threads (polars, arrow), and spawn would import the heavy
    modules again in every worker (about a second each)."""
    if workers <= 1:
        return None
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(list(preload))
    return ProcessPoolExecutor(max_workers=workers, mp_context=ctx)


def write_parquet_atomic(path: Path, df: pl.DataFrame) -> None:
    write_atomic(path, lambda tmp: df.write_parquet(tmp, compression="zstd", statistics=True))


def file_record(path: Path, root: Path) -> dict[str, Any]:
    return {"path": str(path.relative_to(root)), "sha256": sha256_file(path), "bytes": path.stat().st_size}
