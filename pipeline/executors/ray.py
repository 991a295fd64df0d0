"""The Ray executor: the stage runner's jobs as Ray Core tasks, on a Ray started here or on a cluster.

Ray Core rather than Ray Data: a job is already a coarse task (one trajectory through the chained
stages, or one shard) that reads the source, commits its own parts on the shared filesystem and
returns a small sidecar, so `imap_unordered` maps onto Ray tasks one to one (submit, `ray.wait`,
per-task retries). Ray Data would carry the records themselves through its object store in blocks
and write them with its own sinks: around the parts, fingerprints and atomic commits that make a run
resumable and its bytes independent of the executor.

Where the tasks run: `address` (or $RAY_ADDRESS, as `ray job submit` sets it) names a running
cluster, reached within `connect_timeout_s` or not at all; without one, a Ray is started on this
machine with `workers` CPUs and shut down on `close()`. A Ray this process already joined is used
as it is (and left running).

Paths: a job's RunContext names the source and the run folder as this machine sees them. Workers
must see them too: at the same paths, or, given `root` (the shared filesystem's mount point here),
under the folder their node names in $AERIALVLA_RAY_ROOT (exported where `ray start` runs), to
which each job's paths are rebased on the worker.

Failures: Ray re-runs a task whose worker died (killed, out of memory, node lost) or raised, up to
`retries` times; a re-run finds the parts its earlier attempt committed and skips them. A task that
fails every attempt is set aside, the others run to completion (their parts are committed), and
`JobError` then names the failed ones: a rerun of the run resumes from everything committed.
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

import ray  # the Ray package, not this module: imports are absolute

from pipeline.executors.base import DEFAULT_CONNECT_TIMEOUT_S, DEFAULT_RETRIES, Executor, ExecutorError, JobError
from pipeline.stage import RunContext

# The name Ray gives the tasks (the dashboard's, and the worker's process title while it runs one:
# "ray::aerialvla-job").
TASK_NAME = "aerialvla-job"
ROOT_ENV = "AERIALVLA_RAY_ROOT"  # on a worker's node: where it mounts the driver's `root`


def _run_job(root: str | None, fn: Callable[..., Any], *job: Any) -> Any:
    here = os.environ.get(ROOT_ENV)
    if root is not None and here and here != root:
        job = tuple(a.rebased(Path(root), Path(here)) if isinstance(a, RunContext) else a for a in job)
    return fn(*job)


class RayExecutor(Executor):
    """Each job is one task of one CPU. A Ray started here gets `workers` CPUs (default: all) and
    twice as many jobs in flight, so a worker never waits for the driver to hand it the next one; on
    a cluster (or a Ray this process joined) at most `workers` jobs are in flight (default: twice
    the CPUs it had when it was joined)."""

    def __init__(self, *, address: str | None = None, workers: int | None = None, retries: int = DEFAULT_RETRIES,
                 connect_timeout_s: float = DEFAULT_CONNECT_TIMEOUT_S, root: str | None = None,
                 temp_dir: str | None = None) -> None:
        if retries < 0:
            raise ExecutorError(f"retries must be >= 0, not {retries}")
        address = address or os.environ.get("RAY_ADDRESS") or None
        self._owned = not ray.is_initialized()
        if not self._owned:
            self._where = "the Ray this process joined"
        elif address is None:
            self._where = "Ray on this machine"
            try:
                ray.init(address="local", num_cpus=workers or os.cpu_count() or 1, include_dashboard=False,
                         logging_level=logging.WARNING, log_to_driver=False, _temp_dir=temp_dir)
            except Exception as e:  # noqa: BLE001 - any start-up failure becomes one line
                raise ExecutorError(f"cannot start Ray on this machine: {_first_line(e)}") from None
        else:
            self._where = f"the Ray cluster at {address}"
            _join(address, connect_timeout_s)
        self.cpus = int(ray.cluster_resources().get("CPU", 0))
        # `workers` sized the Ray started here (its CPUs bound the tasks running); elsewhere it caps them
        started_here = self._owned and address is None
        self.window = workers if workers and not started_here else max(2 * self.cpus, 1)
        self.attempts = retries + 1
        self.root = root
        self._task = ray.remote(_run_job).options(name=TASK_NAME, num_cpus=1, max_retries=retries,
                                                  retry_exceptions=True)

    def imap_unordered(self, fn: Callable[..., Any], jobs: Iterable[tuple[Any, ...]]) -> Iterator[tuple[int, Any]]:
        queue = enumerate(jobs)
        pending: dict[ray.ObjectRef, int] = {}
        failures: dict[int, str] = {}

        def refill() -> None:
            while len(pending) < self.window:
                nxt = next(queue, None)
                if nxt is None:
                    return
                pending[self._task.remote(self.root, fn, *nxt[1])] = nxt[0]

        refill()
        try:
            while pending:
                ready, _ = ray.wait(list(pending), num_returns=1)
                i = pending.pop(ready[0])
                refill()  # before the result is handled: the freed CPU gets its next job at once
                try:
                    result = ray.get(ready[0])
                except ray.exceptions.RayError as e:  # raised on every attempt, or its worker kept dying
                    failures[i] = failure_text(e)
                    continue
                yield i, result
        finally:
            for ref in pending:  # the consumer stopped early (an interrupt): leave no task behind
                ray.cancel(ref)
        if failures:
            raise JobError(failures, self.attempts)

    def describe(self) -> str:
        return f"{self._where}: {self.cpus} CPUs, at most {self.window} tasks in flight"

    def close(self) -> None:
        if self._owned and ray.is_initialized():
            ray.shutdown()  # stops a Ray started here; only disconnects from a cluster
            self._owned = False


def failure_text(e: ray.exceptions.RayError) -> str:
    """One line: the job's own exception (`RayTaskError.cause`) or what happened to its worker."""
    cause = getattr(e, "cause", None) if isinstance(e, ray.exceptions.RayTaskError) else None
    return _first_line(cause if isinstance(cause, BaseException) else e)


def _first_line(err: BaseException) -> str:
    lines = [ln.strip() for ln in str(err).splitlines() if ln.strip()]
    return (f"{type(err).__name__}: {lines[0]}" if lines else type(err).__name__)[:300]


def parse_address(address: str) -> tuple[str, int] | None:
    """HOST and PORT of a cluster's HOST:PORT (its head's GCS); None for "auto" (the cluster
    `ray start` last started on this machine)."""
    if address == "auto":
        return None
    host, _, port = address.rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ExecutorError(f"--ray-address {address!r} is not HOST:PORT or auto")
    return host.strip("[]"), int(port)


def _join(address: str, timeout_s: float) -> None:
    """Connect to the cluster at `address` within `timeout_s` (Ray's own connect retries for
    minutes): a TCP probe first (nothing listening, no route), then `ray.init` on a helper thread
    that is abandoned when it does not return in time (something that is no Ray answered)."""
    start = time.monotonic()
    if (hostport := parse_address(address)) is not None:
        try:
            socket.create_connection(hostport, timeout=max(timeout_s, 0.1)).close()
        except OSError as e:
            why = f"no answer within {timeout_s:g} s" if isinstance(e, TimeoutError) else e.strerror or str(e)
            raise ExecutorError(f"no Ray cluster at {address}: {why}") from None
    outcome: list[BaseException | None] = []

    def connect() -> None:
        try:
            ray.init(address=address, logging_level=logging.WARNING, log_to_driver=False)
            outcome.append(None)
        except BaseException as e:  # noqa: BLE001 - handed to the caller's thread
            outcome.append(e)

    quiet = _DropMessage("SIGTERM handler is not set")  # Ray's note that it sets it only from the main thread
    worker_log = logging.getLogger("ray._private.worker")
    worker_log.addFilter(quiet)
    thread = threading.Thread(target=connect, name="ray-connect", daemon=True)
    thread.start()
    thread.join(max(timeout_s - (time.monotonic() - start), 0.1))
    worker_log.removeFilter(quiet)
    if not outcome:
        raise ExecutorError(f"no Ray cluster answered at {address} within {timeout_s:g} s")
    if outcome[0] is not None:
        raise ExecutorError(f"cannot join the Ray cluster at {address}: {_first_line(outcome[0])}")
    # what ray.init does from the main thread: exit cleanly on SIGTERM (the cluster then frees our tasks)
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(signum))


class _DropMessage(logging.Filter):
    def __init__(self, text: str) -> None:
        super().__init__()
        self.text = text

    def filter(self, record: logging.LogRecord) -> bool:
        return self.text not in record.getMessage()
