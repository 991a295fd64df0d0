"""Executes stages: plan, skip what is complete, run the rest on an executor, record.

Resume rules (datatrove's): a task whose sidecar holds the same fingerprint, and whose part is on
disk at the size the sidecar recorded, is done; a stage whose `_SUCCESS` marker holds the same
fingerprint and input hash is skipped whole. A part is committed before its sidecar (see
`pipeline.parts`), so a SIGKILL at any point loses at most the tasks in flight.

A job first checks that its worker sees the run as planned (the same stage code and config, the run
folder and the source at their paths): on a cluster, a node with another version of the toolkit or
without the shared filesystem fails by name instead of writing other bytes or writing elsewhere.
"""

from __future__ import annotations

import json
import socket
import sys
from collections import Counter
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import polars as pl
from tqdm import tqdm

from pipeline import parts
from pipeline.atomic import remove_stale_temps, write_json_atomic
from pipeline.executors import Executor, JobError
from pipeline.hashing import stable_hash
from pipeline.parts import STAGE_MANIFEST, SUCCESS, StageOrderError
from pipeline.stage import DROPPED, KEPT, QUARANTINED, RunContext, Stage, Task


class TaskFailedError(RuntimeError):
    """Tasks failed on every attempt the executor made; the other tasks' parts are committed, so a
    rerun resumes from them."""


class WorkerMismatchError(RuntimeError):
    """A worker does not see the run as it was planned: other stage code or config, or no run
    folder or source at their paths."""


def stage_fingerprint(stage: Stage, ctx: RunContext) -> dict[str, str]:
    return {
        "stage": stage.name,
        "code_fingerprint": stage.code_fingerprint(),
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
        "kept": statuses.count(KEPT),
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


def _outputs_exist(stage: Stage, task: Task, ctx: RunContext) -> bool:
    return all(p.exists() for p in stage.outputs(task, ctx))


def _execute(stage: Stage, task: Task, ctx: RunContext, stage_fp: str) -> dict[str, Any]:
    """Run one task unless its sidecar says it is done; returns the sidecar (its part commits in
    the background: the caller waits with `parts.wait_for_commits`)."""
    fingerprint = stable_hash([stage_fp, task.key, stage.input_fingerprint(task, ctx)])
    side = _complete_sidecar(stage, task, ctx, fingerprint)
    if side is not None:
        return side | {"skipped": True}
    result = stage.run(task, ctx)
    side = parts.commit_part(ctx.out_dir, stage.name, task.id, result.part, {
        "task_id": task.id,
        "key": task.key,
        "fingerprint": fingerprint,
        "counts": fate_counts(result.part),
        "summary": result.summary,
    })
    return side | {"skipped": False}


_confirmed: set[str] = set()  # stage fingerprints this process computed itself


def _check_worker(steps: Sequence[tuple[Stage, str]], ctx: RunContext) -> None:
    for folder, what in ((ctx.out_dir, "run folder"), (ctx.source_root, "source")):
        if not folder.is_dir():
            raise WorkerMismatchError(f"the {what} {folder} is not visible on {socket.gethostname()}: every worker "
                                      "must see the run folder and the source at the paths the run was started with")
    for stage, stage_fp in steps:
        if stage_fp not in _confirmed:
            if stable_hash(stage_fingerprint(stage, ctx)) != stage_fp:
                raise WorkerMismatchError(f"stage {stage.name!r} has other code or config on {socket.gethostname()} "
                                          "than where the run was planned: install the same toolkit version on every worker")
            _confirmed.add(stage_fp)


def execute_task(stage: Stage, task: Task, ctx: RunContext, stage_fp: str) -> dict[str, Any]:
    """One task of a stage that runs alone; returns once its part is committed."""
    _check_worker([(stage, stage_fp)], ctx)
    side = _execute(stage, task, ctx, stage_fp)
    parts.wait_for_commits()
    return side


def execute_chain(steps: list[tuple[Stage, str]], task: Task, ctx: RunContext) -> list[dict[str, Any]]:
    """One task through several stages in a row (in one worker), parts handed on in memory;
    returns their sidecars once every part is committed."""
    _check_worker(steps, ctx)
    with parts.chain_memory():
        out = [_execute(stage, task, ctx, fp_hash) for stage, fp_hash in steps]
        parts.wait_for_commits()
    return out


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
    ctx.stage_dir(stage.name).mkdir(parents=True, exist_ok=True)  # the run folder exists before any job looks
    fp = stage_fingerprint(stage, ctx)
    tasks = sorted(stage.plan(ctx), key=lambda t: t.key)
    return _Plan(stage, tasks, fp, stable_hash(fp))


def _results(executor: Executor, fn: Callable[..., Any], jobs: list[tuple[Any, ...]],
             names: list[str]) -> Iterator[tuple[int, Any]]:
    """The executor's results; jobs that failed every attempt become one TaskFailedError naming them."""
    try:
        yield from executor.imap_unordered(fn, jobs)
    except JobError as e:
        failed = [(names[i], cause) for i, cause in e.failures.items()]
        if len(failed) == 1:
            what = f"task {failed[0][0]} failed on all {e.attempts} attempt(s): {failed[0][1]}"
        else:
            listed = "; ".join(f"{name}: {cause}" for name, cause in failed[:3])
            more = f"; and {len(failed) - 3} more" if len(failed) > 3 else ""
            what = f"{len(failed)} tasks failed on all {e.attempts} attempt(s): {listed}{more}"
        raise TaskFailedError(f"{what}; the other tasks' work is kept, rerun to resume") from None


def _bar(total: int, desc: str, progress: bool) -> tqdm:
    return tqdm(total=total, desc=desc, unit="task", disable=not progress, file=sys.stderr, leave=True)


def run_stage(stage: Stage, ctx: RunContext, *, executor: Executor, progress: bool = True) -> StageReport:
    """Plan, execute (skipping completed tasks), finalize and write the stage manifest + marker."""
    plan = _plan(stage, ctx)
    tasks = plan.tasks
    # A stage reading only upstream parts is skipped whole when nothing it reads changed; a
    # source-reading stage (no upstream) re-checks each task's own fingerprint instead.
    marker = ctx.stage_dir(stage.name) / SUCCESS
    if marker.exists():
        done = _read_json_or_empty(marker)
        manifest = _read_json_or_empty(ctx.stage_dir(stage.name) / STAGE_MANIFEST)
        if (
            stage.upstream
            and done.get("fingerprint") == plan.fp_hash
            and done.get("input_hash") == _input_hash(stage, ctx, tasks)
            and manifest.get("task_ids") == [t.id for t in tasks]
            and all(_complete_sidecar(stage, t, ctx) is not None for t in tasks)
        ):
            return StageReport(stage.name, True, len(tasks), 0, manifest)
        marker.unlink()

    sidecars: dict[str, dict[str, Any]] = {}
    with _bar(len(tasks), f"{stage.name:>9}", progress) as bar:
        jobs = [(stage, t, ctx, plan.fp_hash) for t in tasks]
        for i, side in _results(executor, execute_task, jobs, [f"{stage.name} {t.key} ({t.id})" for t in tasks]):
            sidecars[tasks[i].id] = side
            bar.update(1)
    return _finish(plan, ctx, sidecars)


def run_chain(stages: list[Stage], ctx: RunContext, *, executor: Executor, progress: bool = True) -> list[StageReport]:
    """Run consecutive per-task stages as one chain per task, then record each stage as
    `run_stage` would (manifest, marker). Skips are per task: a chain never waits at a barrier."""
    names = tuple(s.name for s in stages)
    plans = [_plan(s, ctx, produced_here=names[:i]) for i, s in enumerate(stages)]
    for s in stages:  # markers come back at the end; a kill in between leaves none stale
        (ctx.stage_dir(s.name) / SUCCESS).unlink(missing_ok=True)
    first = plans[0].tasks
    members = [{t.id for t in p.tasks} for p in plans]
    sidecars: list[dict[str, dict[str, Any]]] = [{} for _ in stages]
    chained = [[i for i, ids in enumerate(members) if t.id in ids] for t in first]
    jobs = [([(plans[i].stage, plans[i].fp_hash) for i in idx], t, ctx) for t, idx in zip(first, chained)]
    desc = f"{names[0]}..{names[-1]}" if len(names) > 1 else names[0]
    with _bar(len(first), desc, progress) as bar:
        for n, sides in _results(executor, execute_chain, jobs, [f"{desc} {t.key} ({t.id})" for t in first]):
            for i, side in zip(chained[n], sides):
                sidecars[i][first[n].id] = side
            bar.update(1)
    return [_finish(p, ctx, sides) for p, sides in zip(plans, sidecars)]


def _complete_sidecar(stage: Stage, task: Task, ctx: RunContext, fingerprint: str | None = None) -> dict[str, Any] | None:
    """The task's sidecar when it names a complete part (with `fingerprint`, when given) and the
    task's outputs exist; None otherwise."""
    side = parts.read_sidecar(ctx.out_dir, stage.name, task.id)
    if side is None or (fingerprint is not None and side.get("fingerprint") != fingerprint):
        return None
    if not (parts.part_complete(ctx.out_dir, stage.name, task.id, side) and _outputs_exist(stage, task, ctx)):
        return None
    return side


def _input_hash(stage: Stage, ctx: RunContext, tasks: list[Task]) -> str:
    return stable_hash([(t.key, stage.input_fingerprint(t, ctx)) for t in tasks])


def _finish(plan: _Plan, ctx: RunContext, sidecars: dict[str, dict[str, Any]]) -> StageReport:
    stage, tasks = plan.stage, plan.tasks
    parts.remove_orphans(ctx.out_dir, stage.name, {t.id for t in tasks})
    ordered = [sidecars[t.id] for t in tasks]
    extra = stage.finalize(ctx, tasks, [s["summary"] for s in ordered])
    if stage.upstream:
        input_hash = _input_hash(stage, ctx, tasks)
    else:
        input_hash = stable_hash([(s["key"], s["fingerprint"]) for s in ordered])
    manifest = {
        "stage": stage.name,
        "code_fingerprint": plan.fingerprint["code_fingerprint"],
        "config": stage.config(ctx.config),
        "config_hash": plan.fingerprint["config_hash"],
        "input_hash": input_hash,
        "task_ids": [t.id for t in tasks],
        "counts": merge_counts([s["counts"] for s in ordered]),
        **extra,
    }
    stage_dir = ctx.stage_dir(stage.name)
    unchanged = _read_json_or_empty(stage_dir / STAGE_MANIFEST) == json.loads(json.dumps(manifest))
    write_json_atomic(stage_dir / STAGE_MANIFEST, manifest)
    write_json_atomic(stage_dir / SUCCESS, {"fingerprint": plan.fp_hash, "input_hash": input_hash})
    run = sum(not s["skipped"] for s in ordered)
    return StageReport(stage.name, run == 0 and unchanged, len(tasks), run, manifest)


def _read_json_or_empty(path: Path) -> dict[str, Any]:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return {}
