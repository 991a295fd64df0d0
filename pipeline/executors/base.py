"""The executor contract: where the stage runner's jobs run. Stages never know which executor runs them.

The contract every executor keeps (a distributed one included):
- `imap_unordered(fn, jobs)` runs `fn(*job)` for each job and yields `(index, result)` as jobs
  finish, in any order; the stage runner puts results back in task order, so output bytes never
  depend on the executor or its worker count. An exception raised by a job propagates from the
  iterator.
- `fn` and every job are picklable; a job reads the source and writes only under the run folder
  (both paths every worker must see) and returns a small JSON-able result (the task sidecars).
- A job commits its own parts before returning (`pipeline.parts.wait_for_commits`), so when the
  stage runner holds a result, the files it names are on disk.
- `preload` names modules the workers import once, up front (the stage modules).
- `close()` releases the workers; executors are context managers.
- A job that fails is retried where the executor can (Ray: worker crash or exception); the other
  jobs still run to completion, then `JobError` names the jobs that failed every attempt (the local
  executors let a job's exception propagate as it is).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable, Iterator, Mapping
from typing import Any

# A distributed executor's defaults, here rather than beside it so that the CLI can show them
# without importing its optional package.
DEFAULT_RETRIES = 3  # attempts after the first (Ray's own default for tasks)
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
