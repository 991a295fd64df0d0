"""Part and sidecar storage: the one module that knows where a task's results live and how they
are written and read. The stage runner (`pipeline.run_stage`) writes through it, the stage contract
reads through it.

    RUN/stages/<stage>/parts/<task>.arrow     the part: the fate of every record the task received
                                              (Arrow IPC: written and read at memory speed; the
                                              run's user-facing tables are Parquet)
    RUN/stages/<stage>/parts/<task>.json      its sidecar: fingerprint, the part's size and sha256,
                                              fate counts, the task's summary
    RUN/stages/<stage>/manifest.json, _SUCCESS   written by the stage runner when the stage completes

A part is committed in this order: bytes to a temporary file, fsync, rename, then the sidecar
(temporary + rename, no fsync). A sidecar therefore always names a complete part, and a lost
sidecar only re-runs its task; a resumed run checks the part's size against its sidecar. The
fsync, rename and sidecar run on a background thread, so the wait for the disk overlaps the next
stage's work: `wait_for_commits()` returns once everything written so far is committed.

Inside `chain_memory()`, parts and sidecars are also kept in memory, so the next stage of the same
task reads them without a file round trip (and before their commit has finished).
"""

from __future__ import annotations

import hashlib
import io
import os
from collections.abc import Iterator, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import orjson
import polars as pl

from pipeline.atomic import write_bytes_atomic, write_json_atomic

SUCCESS = "_SUCCESS"
PART_SUFFIX = ".arrow"
STAGE_MANIFEST = "manifest.json"


class StageOrderError(RuntimeError):
    """A stage was asked to run before the stages it reads from completed."""


def stage_dir(out_dir: Path, stage: str) -> Path:
    return out_dir / "stages" / stage


def part_path(out_dir: Path, stage: str, task_id: str) -> Path:
    return stage_dir(out_dir, stage) / "parts" / f"{task_id}{PART_SUFFIX}"


def sidecar_path(out_dir: Path, stage: str, task_id: str) -> Path:
    return stage_dir(out_dir, stage) / "parts" / f"{task_id}.json"


def part_bytes(df: pl.DataFrame) -> bytes:
    """A part's bytes: an uncompressed Arrow IPC file (a Parquet part cost about a millisecond per
    stage and trajectory to encode; the mosaics it holds are JPEG and do not compress anyway)."""
    buf = io.BytesIO()
    df.write_ipc(buf, compression="uncompressed")
    return buf.getvalue()


def _read(path: Path, columns: Sequence[str] | None) -> pl.DataFrame:
    # an open handle, not the path: a part replaced by a rerun must never be read through an old
    # mapping (a path-keyed one), and the handle lets polars read only the columns asked for. polars
    # 2.x has no `memory_map` switch: it maps the handle's file for the read and copies out of it, so
    # the frame keeps no mapping (checked with polars 2.2: no mapping of the part survives the read,
    # and a frame read before a part was replaced keeps its values)
    with open(path, "rb") as f:
        return pl.read_ipc(f, columns=None if columns is None else list(columns))


# ---------------------------------------------------------------- in-memory hand-over within a chain

_memory: dict[tuple[str, str], tuple[pl.DataFrame, dict[str, Any]]] | None = None


@contextmanager
def chain_memory() -> Iterator[None]:
    """Keep the parts written inside this block in memory for the stages that follow."""
    global _memory
    _memory = {}
    try:
        yield
    finally:
        _memory = None


# ---------------------------------------------------------------- committing (background thread)

class _Committer:
    """One background thread per process that makes parts durable in submission order."""

    def __init__(self) -> None:
        self._pid: int | None = None
        self._pool: ThreadPoolExecutor | None = None
        self._pending: list[Future] = []

    def submit(self, part: Path, data: bytes, sidecar: Path, side: dict[str, Any]) -> None:
        if self._pid != os.getpid():  # a forked worker must not reuse its parent's (absent) thread
            self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="part-commit")
            self._pid, self._pending = os.getpid(), []
        assert self._pool is not None
        self._pending.append(self._pool.submit(_commit, part, data, sidecar, side))

    def wait(self) -> None:
        pending, self._pending = self._pending, []
        for f in pending:
            f.result()  # re-raises a failed write (disk full ...) in the task that wrote it


def _commit(part: Path, data: bytes, sidecar: Path, side: dict[str, Any]) -> None:
    write_bytes_atomic(part, data, durable=True)
    write_json_atomic(sidecar, side, durable=False)


_committer = _Committer()


def commit_part(out_dir: Path, stage: str, task_id: str, part: pl.DataFrame, sidecar: dict[str, Any]) -> dict[str, Any]:
    """Write a task's part and then its sidecar (`sidecar` plus the part's size and sha256);
    returns the full sidecar. The write completes in the background (see `wait_for_commits`)."""
    data = part_bytes(part)
    side = sidecar | {"part_bytes": len(data), "part_sha256": hashlib.sha256(data).hexdigest()}
    if _memory is not None:
        _memory[(stage, task_id)] = (part, side)
    _committer.submit(part_path(out_dir, stage, task_id), data, sidecar_path(out_dir, stage, task_id), side)
    return side


def wait_for_commits() -> None:
    _committer.wait()


# ---------------------------------------------------------------- reading

def read_part(out_dir: Path, stage: str, task_id: str, columns: Sequence[str] | None = None) -> pl.DataFrame:
    held = _memory.get((stage, task_id)) if _memory is not None else None
    if held is not None:
        return held[0] if columns is None else held[0].select(columns)
    return _read(part_path(out_dir, stage, task_id), columns)


def read_columns(out_dir: Path, stage: str, task_id: str, columns: Sequence[str]) -> dict[str, list[Any]]:
    """Columns of one part as Python lists: what a stage's row loop wants, without a table
    operation per step (each costs a fraction of a millisecond: per task and stage, that adds up)."""
    held = _memory.get((stage, task_id)) if _memory is not None else None
    df = held[0] if held is not None else _read(part_path(out_dir, stage, task_id), columns)
    return {c: df.get_column(c).to_list() for c in columns}


def read_parts(out_dir: Path, stage: str, task_ids: Sequence[str], columns: Sequence[str]) -> pl.DataFrame | None:
    """Several tasks' parts as one table, in task order (one read call: fast for many small files);
    None when there are no tasks."""
    if not task_ids:
        return None
    return pl.concat([_read(part_path(out_dir, stage, t), columns) for t in task_ids], how="vertical")


def read_sidecar(out_dir: Path, stage: str, task_id: str) -> dict[str, Any] | None:
    held = _memory.get((stage, task_id)) if _memory is not None else None
    if held is not None:
        return held[1]
    try:
        with open(sidecar_path(out_dir, stage, task_id), "rb") as f:
            return orjson.loads(f.read())
    except (OSError, orjson.JSONDecodeError):
        return None


def part_sha256(out_dir: Path, stage: str, task_id: str) -> str:
    side = read_sidecar(out_dir, stage, task_id)
    if side is None:
        raise StageOrderError(f"stage {stage!r} has no completed part for task {task_id}; run it first")
    return side["part_sha256"]


def part_complete(out_dir: Path, stage: str, task_id: str, side: dict[str, Any]) -> bool:
    """The part its sidecar names is on disk with the size the sidecar recorded."""
    try:
        return os.stat(part_path(out_dir, stage, task_id)).st_size == side.get("part_bytes")
    except OSError:
        return False


def remove_orphans(out_dir: Path, stage: str, keep: set[str]) -> None:
    """Parts of tasks no longer planned would otherwise leak into the ledger."""
    parts = stage_dir(out_dir, stage) / "parts"
    if parts.is_dir():
        for p in parts.iterdir():
            if p.suffix in (PART_SUFFIX, ".json") and p.stem not in keep:
                p.unlink()
