"""Per-stage code fingerprints: a stage's fingerprint follows the source it imports, and only that."""

from __future__ import annotations

import importlib
import importlib.util
import sys
from pathlib import Path

import pytest

from pipeline.hashing import source_closure, source_fingerprint
from stages import STAGE_ORDER, get_stage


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


def _module(stage: str) -> str:
    """The module defining a stage (named for what the stage does: `stages.filter_geometry` for `geofilter`)."""
    return type(get_stage(stage)).__module__


def test_the_curation_stages_do_not_depend_on_the_simulator_the_card_or_the_executors() -> None:
    roots = ("stages", "aerialvla", "pipeline")
    for stage in ("ingest", "mosaic", "hints", "geofilter", "binning", "shards"):
        closure = source_closure(_module(stage), roots)
        assert _module(stage) in closure and "pipeline.parts" in closure
        assert not [m for m in closure if m.startswith("aerialvla.sim")], stage
        for outside in ("aerialvla.tools.datacard", "aerialvla.tools.viz", "aerialvla.cli", "pipeline.run_stage", "pipeline.run_pipeline",
                        "pipeline.executors"):
            assert outside not in closure, (stage, outside)
    assert "aerialvla.formats.traveluav.reader" in source_closure("stages.ingest", roots)
    assert "aerialvla.formats.mcap_io" in source_closure("stages.write_shards", roots)  # imported lazily in a function
    assert "aerialvla.formats.mcap_io" not in source_closure("stages.ingest", roots)


# The layout's writers: no stage writes a recording or an evaluation's results.
WRITERS = ("aerialvla.formats.traveluav.recording", "aerialvla.formats.traveluav.benchmark_results", "aerialvla.formats.traveluav.writing")


def test_no_stage_imports_the_layouts_writers() -> None:
    for stage in STAGE_ORDER:
        closure = source_closure(_module(stage), ("stages", "aerialvla", "pipeline"))
        assert not [m for m in closure if m in WRITERS], stage


def _stage_fingerprints() -> dict[str, str]:
    return {name: get_stage(name).code_fingerprint() for name in STAGE_ORDER}


def _edit(monkeypatch, module: str) -> None:
    """The source the hasher reads, as if a comment were appended to `module`'s file."""
    target = Path(importlib.util.find_spec(module).origin)
    read = Path.read_bytes
    monkeypatch.setattr(Path, "read_bytes", lambda p: read(p) + (b"# edited\n" if p == target else b""))


@pytest.mark.parametrize("writer", WRITERS)
def test_editing_a_layout_writer_changes_no_stage_fingerprint(monkeypatch, writer: str) -> None:
    before, own = _stage_fingerprints(), source_fingerprint(writer, ("aerialvla", "pipeline"))
    _edit(monkeypatch, writer)
    assert source_fingerprint(writer, ("aerialvla", "pipeline")) != own  # the edit is seen
    assert _stage_fingerprints() == before


def test_editing_the_layout_reader_changes_the_ingests_fingerprint(monkeypatch) -> None:
    before = _stage_fingerprints()
    _edit(monkeypatch, "aerialvla.formats.traveluav.reader")
    assert _stage_fingerprints()["ingest"] != before["ingest"]
