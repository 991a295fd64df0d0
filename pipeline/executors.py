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
- A job that fails is retried where the executor can (Ray: worker crash or exception); the other
  jobs still run to completion, then `JobError` names the jobs that failed every attempt (the local
  executors let a job's exception propagate as it is).

`open_executor(name, ...)` builds one by name: "local" (the default) or "ray" (`pipeline.ray_executor`,
an optional extra imported only here).
"""

from __future__ import annotations

import multiprocessing
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any

EXECUTORS = ("local", "ray")
RAY_INSTALL = "pip install 'aerialvla-data[ray]'"
DEFAULT_RETRIES = 3  # a distributed executor's attempts after the first (Ray's own default for tasks)
DEFAULT_CONNECT_TIMEOUT_S = 30.0  # joining a cluster by address


class ExecutorError(RuntimeError):
    """An executor cannot be used: an unknown name, its package missing, its cluster unreachable."""


class JobError(RuntimeError):
    """Jobs failed on every attempt the executor made; every other job ran to completion.
    `failures` maps each failed job's index to a one-line cause."""

    def __init__(self, failures: Mapping[int, str], attempts: int) -> None:
        self.failures, self.attempts = dict(sorted(failures.items())), attempts
        super().__init__(f"{len(self.failures)} job(s) failed after {attempts} attempt(s): "
                         + "; ".join(f"job {i}: {c}" for i, c in self.failures.items()))


class Executor(ABC):
    @abstractmethod
    def imap_unordered(self, fn: Callable[..., Any], jobs: Iterable[tuple[Any, ...]]) -> Iterator[tuple[int, Any]]:
        """(job index, fn(*job)) for every job, as they complete."""

    def close(self) -> None:  # noqa: B027 - nothing to release by default
        """Release the workers."""

    def describe(self) -> str:
        """Where the jobs run, in a few words (the CLI prints it)."""
        return type(self).__name__

    def __enter__(self) -> Executor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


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


def check_executor(name: str, address: str | None = None) -> None:
    """Fail early, before any work, on an unknown name, a missing optional package or a malformed
    cluster address."""
    if name not in EXECUTORS:
        raise ExecutorError(f"unknown executor {name!r}; choose one of {', '.join(EXECUTORS)}")
    if name == "ray":
        try:
            import ray  # noqa: F401 - only asks whether the extra is installed
        except ImportError as e:  # Ray itself, or a package Ray needs
            why = "" if e.name == "ray" else f" ({e})"
            raise ExecutorError(f"the ray executor needs Ray, an optional extra{why}: {RAY_INSTALL}") from None
        if address is not None:
            from pipeline.ray_executor import parse_address

            parse_address(address)


def open_executor(name: str, *, workers: int | None = None, preload: Sequence[str] = (), address: str | None = None,
                  retries: int = DEFAULT_RETRIES, connect_timeout_s: float = DEFAULT_CONNECT_TIMEOUT_S,
                  root: str | None = None) -> Executor:
    """The executor called `name`. local: `workers` processes (default 1: inline). ray: Ray tasks on
    the cluster at `address` (default $RAY_ADDRESS, else a Ray started here with `workers` CPUs),
    at most `workers` at once, each retried `retries` times, paths under `root` rebased on the
    workers; see `pipeline.ray_executor`."""
    check_executor(name, address)
    if name == "local":
        return local_executor(workers or 1, preload)
    from pipeline.ray_executor import RayExecutor

    return RayExecutor(address=address, workers=workers, retries=retries, connect_timeout_s=connect_timeout_s, root=root)
