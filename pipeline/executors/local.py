"""The executors of this machine: inline in this process, or local worker processes."""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any

from pipeline.executors.base import Executor


class InlineExecutor(Executor):
    """Jobs run one after another in this process: simpler tracebacks, no start-up cost."""

    def imap_unordered(self, fn: Callable[..., Any], jobs: Iterable[tuple[Any, ...]]) -> Iterator[tuple[int, Any]]:
        for i, job in enumerate(jobs):
            yield i, fn(*job)

    def describe(self) -> str:
        return "1 worker(s)"


class ProcessExecutor(Executor):
    """Local worker processes forked from a fresh forkserver that imported `preload` once: a plain
    fork of the caller could inherit locks held by its threads (polars, arrow), and spawn would
    import the heavy modules again in every worker (about a second each)."""

    def __init__(self, workers: int, preload: Sequence[str] = ()) -> None:
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(list(preload))
        self._pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx)
        self._workers = workers

    def imap_unordered(self, fn: Callable[..., Any], jobs: Iterable[tuple[Any, ...]]) -> Iterator[tuple[int, Any]]:
        futures = {self._pool.submit(fn, *job): i for i, job in enumerate(jobs)}
        for fut in as_completed(futures):
            yield futures[fut], fut.result()

    def close(self) -> None:
        self._pool.shutdown()

    def describe(self) -> str:
        return f"{self._workers} worker(s)"


def local_executor(workers: int, preload: Sequence[str] = ()) -> Executor:
    """The default executor: inline for one worker, local processes otherwise."""
    return InlineExecutor() if workers <= 1 else ProcessExecutor(workers, preload)


def default_workers() -> int:
    """Local worker processes when none are asked for: the CPU count, at most 8."""
    return max(1, min(os.cpu_count() or 1, 8))
