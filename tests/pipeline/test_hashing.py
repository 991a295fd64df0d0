"""Per-stage code fingerprints: a stage's fingerprint follows the source it imports, and only that."""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

import pytest

from pipeline.hashing import source_closure, source_fingerprint


@pytest.fixture
def toy(tmp_path: Path, monkeypatch) -> Path:
    """A package `toypkg`: stage imports helper (lazily, inside a function) and a relative sibling;
    `unrelated` is imported by nobody."""
    pkg = tmp_path / "toypkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "stage.py").write_text(
        "import os\nfrom . import sibling\n\ndef run():\n    from toypkg.sub.helper import value\n    return value\n")
    (pkg / "sibling.py").write_text("X = 1\n")
    (pkg / "sub" / "helper.py").write_text("value = 1\n")
    (pkg / "unrelated.py").write_text("Y = 2\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    importlib.invalidate_caches()
    yield pkg
    for name in [m for m in sys.modules if m == "toypkg" or m.startswith("toypkg.")]:
        del sys.modules[name]


def test_closure_follows_imports_lazy_and_relative_ones_too(toy: Path) -> None:
    assert list(source_closure("toypkg.stage", ("toypkg",))) == [
        "toypkg", "toypkg.sibling", "toypkg.stage", "toypkg.sub", "toypkg.sub.helper"]
    assert "toypkg.stage" not in sys.modules  # found from the source: nothing was imported


def test_fingerprint_changes_with_what_the_stage_imports_only(toy: Path) -> None:
    before = source_fingerprint("toypkg.stage", ("toypkg",))
    (toy / "unrelated.py").write_text("Y = 3\n")
    assert source_fingerprint("toypkg.stage", ("toypkg",)) == before
    (toy / "sub" / "helper.py").write_text("value = 2\n")
    after = source_fingerprint("toypkg.stage", ("toypkg",))
    assert after != before and len(after) == 16


def test_the_curation_stages_do_not_depend_on_the_simulator_the_card_or_the_executors() -> None:
    roots = ("stages", "aerialvla", "pipeline")
    for stage in ("ingest", "mosaic", "hints", "geofilter", "binning", "shards"):
        closure = source_closure(f"stages.{stage}", roots)
        assert f"stages.{stage}" in closure and "pipeline.parts" in closure
        assert not [m for m in closure if m.startswith("aerialvla.sim")], stage
        for outside in ("aerialvla.datacard", "aerialvla.viz", "aerialvla.cli", "pipeline.runner", "pipeline.run",
                        "pipeline.executors"):
            assert outside not in closure, (stage, outside)
    assert "aerialvla.traveluav" in source_closure("stages.ingest", roots)
    assert "aerialvla.mcap_io" in source_closure("stages.shards", roots)  # imported lazily in a function
    assert "aerialvla.mcap_io" not in source_closure("stages.ingest", roots)
