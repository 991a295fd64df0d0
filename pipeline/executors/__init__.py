"""Executors: where the stage runner's jobs run (the contract: `base.py`).

`open_executor(name, ...)` builds one by name: "local" (the default, `local.py`) or "ray"
(`ray.py`, an optional extra imported only when asked for).
"""

from __future__ import annotations

from collections.abc import Sequence

from pipeline.executors.base import DEFAULT_CONNECT_TIMEOUT_S, DEFAULT_RETRIES, Executor, ExecutorError, JobError
from pipeline.executors.local import InlineExecutor, ProcessExecutor, default_workers, local_executor

# What callers import from the package: the contract, the local executors and the factory.
__all__ = ["DEFAULT_CONNECT_TIMEOUT_S", "DEFAULT_RETRIES", "Executor", "ExecutorError", "InlineExecutor", "JobError",
           "ProcessExecutor", "check_executor", "default_workers", "local_executor", "open_executor"]

EXECUTORS = ("local", "ray")
RAY_INSTALL = "pip install 'aerialvla-data[ray]'"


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
            from pipeline.executors.ray import parse_address

            parse_address(address)


def open_executor(name: str, *, workers: int | None = None, preload: Sequence[str] = (), address: str | None = None,
                  retries: int = DEFAULT_RETRIES, connect_timeout_s: float = DEFAULT_CONNECT_TIMEOUT_S,
                  root: str | None = None) -> Executor:
    """The executor called `name`. local: `workers` processes (default 1: inline). ray: Ray tasks on
    the cluster at `address` (default $RAY_ADDRESS, else a Ray started here with `workers` CPUs),
    at most `workers` at once, each retried `retries` times, paths under `root` rebased on the
    workers; see `pipeline.executors.ray`."""
    check_executor(name, address)
    if name == "local":
        return local_executor(workers or 1, preload)
    from pipeline.executors.ray import RayExecutor

    return RayExecutor(address=address, workers=workers, retries=retries, connect_timeout_s=connect_timeout_s, root=root)
