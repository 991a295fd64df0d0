"""One local Ray for the whole test session (starting one costs seconds): 2 CPUs on loopback, its
temporary and log folders in a short folder of its own under /tmp (Ray's socket paths must fit in
107 bytes), removed with the cluster at the end. Its workers find the test helper modules (the
stages the tests run) through PYTHONPATH, as a cluster's workers find the installed toolkit, and
mount the "shared filesystem" `SharedRoot.here` (a folder) at `SharedRoot.workers` (a symbolic link
to it), as a node exporting AERIALVLA_RAY_ROOT would. tests/conftest.py imports the fixture, so
there is one for the session (imported into each test module, it would be one per module)."""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest


@dataclass(frozen=True)
class SharedRoot:
    here: Path  # where this process (the driver) sees the shared folder
    workers: Path  # where the session's Ray workers are told to find it


@pytest.fixture(scope="session")
def ray_cluster() -> Iterator[SharedRoot]:
    pytest.importorskip("ray")
    from pipeline.executors.ray import ROOT_ENV, RayExecutor

    tests = Path(__file__).resolve().parent
    temp = tempfile.mkdtemp(prefix="avray-", dir="/tmp")
    shared = SharedRoot(Path(temp) / "shared", Path(temp) / "mount")
    shared.here.mkdir()
    shared.workers.symlink_to(shared.here)
    env = {"PYTHONPATH": os.pathsep.join([str(tests), str(tests / "pipeline"), *filter(None, [os.environ.get("PYTHONPATH")])]),
           ROOT_ENV: str(shared.workers)}
    before = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        owner = RayExecutor(workers=2, temp_dir=str(Path(temp) / "ray"))  # workers inherit this environment
    finally:
        for k, v in before.items():
            if v is None:
                del os.environ[k]
            else:
                os.environ[k] = v
    try:
        yield shared  # executors made meanwhile join this Ray
    finally:
        owner.close()
        shutil.rmtree(temp, ignore_errors=True)
