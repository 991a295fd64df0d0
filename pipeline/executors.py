"""Executors: where the runner's jobs run. Stages never know which one runs them.

The contract every executor keeps (a distributed one included):
- `imap_unordered(fn, jobs)` runs `fn(*job)` for each job and yields `(index, result)` as jobs
  finish, in any order; the runner puts results back in task order, so output bytes never depend
  on the executor or its worker count. An exception raised by a job propagates from the iterator.
- `fn` and every job are picklable; a job reads the source and writes only under the run folder
  (both paths every worker must see) and returns a small JSON-able result (the task sidecars).
- A job commits its own parts before returning (`pipeline.parts.wait_for_commits`), so when the
  runner holds a result, the files it names are on disk.
- `preload` names modules the workers import once, up front (the stage modules).
- `close()` releases the workers; executors are context managers.
"""

from __future__ import annotations

import multiprocessing
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any


class Executor(ABC):
    @abstractmethod
    def imap_unordered(self, fn: Callable[..., Any], jobs: Iterable[tuple[Any, ...]]) -> Iterator[tuple[int, Any]]:
        """(job index, fn(*job)) for every job, as they complete."""

    def close(self) -> None:  # noqa: B027 - nothing to release by default
        """Release the workers."""

    def __enter__(self) -> Executor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class InlineExecutor(Executor):
    """Jobs run one after another in this process: simpler tracebacks, no start-up cost."""

    def imap_unordered(self, fn: Callable[..., Any], jobs: Iterable[tuple[Any, ...]]) -> Iterator[tuple[int, Any]]:
        for i, job in enumerate(jobs):
            yield i, fn(*job)


class ProcessExecutor(Executor):
    """Local worker processes forked from a fresh forkserver that imported `preload` once: a plain
    fork of the caller could inherit locks held by its threads (polars, arrow), and spawn would
    import the heavy modules again in every worker (about a second each)."""

    def __init__(self, workers: int, preload: Sequence[str] = ()) -> None:
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(list(preload))
        self._pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx)

    def imap_unordered(self, fn: Callable[..., Any], jobs: Iterable[tuple[Any, ...]]) -> Iterator[tuple[int, Any]]:
        futures = {self._pool.submit(fn, *job): i for i, job in enumerate(jobs)}
        for fut in as_completed(futures):
            yield futures[fut], fut.result()

    def close(self) -> None:
        self._pool.shutdown()


def local_executor(workers: int, preload: Sequence[str] = ()) -> Executor:
    """The default executor: inline for one worker, local processes otherwise."""
    return InlineExecutor() if workers <= 1 else ProcessExecutor(workers, preload)
