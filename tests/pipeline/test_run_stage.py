"""The engine on a toy stage: nothing here knows about drones."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, ClassVar

import polars as pl
import pytest

from pipeline.atomic import publish_folder, remove_stale_temps, write_atomic
from pipeline.executors import InlineExecutor
from pipeline.hashing import stable_hash, task_id
from pipeline.parts import StageOrderError
from pipeline.run_stage import run_stage
from pipeline.stage import DROPPED, KEPT, RecordKey, RunContext, Stage, Task, TaskResult

CALLS: list[str] = []
INLINE = InlineExecutor()


class Numbers(Stage):
    """Keeps even numbers, drops odd ones; one task per input file."""

    name: ClassVar[str] = "numbers"
    record_key: ClassVar[RecordKey] = RecordKey(columns=("file", "value"), unit="file", units="files")
    version: ClassVar[str | None] = "1"

    def plan(self, ctx: RunContext) -> list[Task]:
        return [Task(task_id(p.name), p.name, {"file": p.name}) for p in sorted(ctx.source_root.glob("*.txt"))]

    def input_fingerprint(self, task: Task, ctx: RunContext) -> str:
        return stable_hash((ctx.source_root / task.payload["file"]).read_text())

    def run(self, task: Task, ctx: RunContext) -> TaskResult:
        CALLS.append(task.key)
        values = [int(v) for v in (ctx.source_root / task.payload["file"]).read_text().split()]
        rows = [{"file": task.key, "value": v, "status": KEPT if v % 2 == 0 else DROPPED,
                 "reason": None if v % 2 == 0 else "odd", "detail": None} for v in values]
        return TaskResult(pl.DataFrame(rows, schema={"file": pl.String, "value": pl.Int64, "status": pl.String,
                                                     "reason": pl.String, "detail": pl.String}))


class Downstream(Numbers):
    name: ClassVar[str] = "downstream"
    upstream: ClassVar[tuple[str, ...]] = ("numbers",)

    def input_fingerprint(self, task: Task, ctx: RunContext) -> str:
        return Stage.input_fingerprint(self, task, ctx)


def _ctx(tmp_path: Path, **config: Any) -> RunContext:
    return RunContext(tmp_path / "out", tmp_path / "src", {"numbers": config})


@pytest.fixture()
def src(tmp_path: Path) -> Path:
    (tmp_path / "src").mkdir()
    (tmp_path / "src" / "a.txt").write_text("1 2 3 4")
    (tmp_path / "src" / "b.txt").write_text("6 7")
    CALLS.clear()
    return tmp_path


def test_counts_skip_and_rerun_only_what_changed(src: Path) -> None:
    ctx = _ctx(src)
    r = run_stage(Numbers(), ctx, executor=INLINE, progress=False)
    assert r.manifest["counts"] == {"in": 6, "kept": 3, "dropped": {"odd": 3}, "quarantined": {}}
    assert sorted(CALLS) == ["a.txt", "b.txt"]
    CALLS.clear()
    assert run_stage(Numbers(), ctx, executor=INLINE, progress=False).tasks_run == 0 and CALLS == []
    (src / "src" / "b.txt").write_text("6 8")
    r = run_stage(Numbers(), ctx, executor=INLINE, progress=False)
    assert CALLS == ["b.txt"] and r.manifest["counts"]["kept"] == 4
    CALLS.clear()
    run_stage(Numbers(), _ctx(src, threshold=3), executor=INLINE, progress=False)  # a config change re-runs everything
    assert sorted(CALLS) == ["a.txt", "b.txt"]


def test_removed_inputs_leave_no_parts_and_downstream_needs_upstream(src: Path) -> None:
    ctx = _ctx(src)
    with pytest.raises(StageOrderError, match="numbers"):
        run_stage(Downstream(), ctx, executor=INLINE, progress=False)
    run_stage(Numbers(), ctx, executor=INLINE, progress=False)
    assert run_stage(Downstream(), ctx, executor=INLINE, progress=False).tasks_run == 2
    assert run_stage(Downstream(), ctx, executor=INLINE, progress=False).skipped
    (src / "src" / "b.txt").unlink()
    run_stage(Numbers(), ctx, executor=INLINE, progress=False)
    assert sorted(p.name for p in (ctx.stage_dir("numbers") / "parts").iterdir()) == sorted(
        [f"{task_id('a.txt')}.arrow", f"{task_id('a.txt')}.json"])
    r = run_stage(Downstream(), ctx, executor=INLINE, progress=False)
    assert not r.skipped and r.manifest["counts"]["in"] == 4


def test_atomic_write_leaves_nothing_under_the_final_name_on_failure(tmp_path: Path) -> None:
    def boom(tmp: Path) -> None:
        tmp.write_bytes(b"half")
        raise RuntimeError("killed")

    with pytest.raises(RuntimeError):
        write_atomic(tmp_path / "x.bin", boom)
    assert list(tmp_path.iterdir()) == []


def test_stale_temps_go_files_and_folders_alike(tmp_path: Path) -> None:
    """A kill mid-save leaves temporary files and folders (a training state, a checkpoint being
    filled, itself holding a temporary file): all go, nothing else does."""
    (tmp_path / ".x.bin.host.123.tmp").write_bytes(b"half")
    state = tmp_path / "run" / ".state-0000040.tmp"
    (state / "sub").mkdir(parents=True)
    (state / "optim.pt").write_bytes(b"half")
    (state / ".progress.json.host.123.tmp").write_bytes(b"half")
    (tmp_path / ".checkpoint.tmp").mkdir()
    (tmp_path / "run" / "kept.tmp").write_bytes(b"not hidden: not a temporary")
    (tmp_path / "run" / ".kept.json").write_bytes(b"hidden, not .tmp")
    (tmp_path / "state-0000020").mkdir()
    assert remove_stale_temps(tmp_path) == 3
    assert sorted(str(p.relative_to(tmp_path)) for p in tmp_path.rglob("*")) == [
        "run", "run/.kept.json", "run/kept.tmp", "state-0000020"]
    assert remove_stale_temps(tmp_path) == 0
    assert remove_stale_temps(tmp_path / "absent") == 0


def test_publish_folder_replaces_the_earlier_folder_whole(tmp_path: Path) -> None:
    out, tmp = tmp_path / "out", tmp_path / ".out.tmp"
    tmp.mkdir()
    (tmp / "a").write_text("1")
    publish_folder(tmp, out)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"] and (out / "a").read_text() == "1"
    tmp.mkdir()
    (tmp / "b").write_text("2")
    old = tmp_path / f".out.{os.getpid()}.old.tmp"
    old.mkdir()  # a killed publish's leftover
    publish_folder(tmp, out)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"] and [p.name for p in out.iterdir()] == ["b"]
