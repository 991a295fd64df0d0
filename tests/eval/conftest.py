"""Fixtures for the closed-loop tests: small recordings of the embedded world and a one-building
world served in-process (helpers in evalkit.py)."""

from __future__ import annotations

from pathlib import Path

import pytest
from evalkit import COUNTS, SEED, TEST_SPLITS, TINY, one_building_world

from aerialvla.eval.client import connect
from aerialvla.sim import simulate as sim
from aerialvla.sim.server import SimServer


@pytest.fixture(scope="session")
def tiny_source(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One episode per test split, recorded without images (as `make eval`'s set)."""
    out = tmp_path_factory.mktemp("tiny_source")
    report = sim.simulate(out, list(COUNTS), COUNTS, SEED, 1, progress=False, profile=TINY, splits=TEST_SPLITS,
                          images=False)
    assert report.missing == [] and len(report.written) == 3
    return out


@pytest.fixture(scope="session")
def recorded_with_images(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("with_images")
    report = sim.simulate(out, ["ForestPark"], 1, SEED, 1, progress=False, profile=TINY)
    assert len(report.written) == 1
    return out


@pytest.fixture()
def link():
    with SimServer(one_building_world(), port=0) as server:
        server.start()
        c = connect(*server.address)
        yield c
        c.close()
