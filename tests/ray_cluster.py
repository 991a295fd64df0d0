"""One local Ray for the whole test session (starting one costs seconds): 2 CPUs on loopback, its
temporary and log folders in a short folder of its own under /tmp (Ray's socket paths must fit in
107 bytes), removed with the cluster at the end. Its workers find the test helper modules (the
stages the tests run) through PYTHONPATH, as a cluster's workers find the installed toolkit. Test
modules import the fixture by name."""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def ray_cluster() -> Iterator[None]:
    pytest.importorskip("ray")
    from pipeline.ray_executor import RayExecutor

    tests = Path(__file__).resolve().parent
    helpers = [str(tests), str(tests / "pipeline")]
    before = os.environ.get("PYTHONPATH")
    os.environ["PYTHONPATH"] = os.pathsep.join(helpers + ([before] if before else []))
    temp = tempfile.mkdtemp(prefix="avray-", dir="/tmp")
    try:
        owner = RayExecutor(workers=2, temp_dir=temp)  # starts it (workers inherit the environment); later executors join it
    finally:
        if before is None:
            del os.environ["PYTHONPATH"]
        else:
            os.environ["PYTHONPATH"] = before
    try:
        yield
    finally:
        owner.close()
        shutil.rmtree(temp, ignore_errors=True)
