"""A whole run of toy stages: the record key, the wording of the totals, the executors' contract
(the same bytes inline and on worker processes) and resume after a damaged part."""

from __future__ import annotations

import json
from pathlib import Path

import polars as pl
import pytest
from toy_stages import Halves, Numbers

from pipeline import parts
from pipeline.executors import InlineExecutor, ProcessExecutor
from pipeline.hashing import task_id
from pipeline.run_pipeline import run_pipeline
from pipeline.stage import RunContext


@pytest.fixture()
def source(tmp_path: Path) -> Path:
    src = tmp_path / "src"
    src.mkdir()
    (src / "a.txt").write_text("1 2 3 4 12")
    (src / "b.txt").write_text("6 7 14")
    (src / "c.txt").write_text("9")
    return src


def _run(src: Path, out: Path, executor) -> dict:
    run_pipeline([Numbers(), Halves()], RunContext(out, src, {}), executor=executor, progress=False)
    return {p.relative_to(out).as_posix(): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}


def test_the_ledger_and_totals_speak_the_stages_words(source: Path, tmp_path: Path) -> None:
    _run(source, tmp_path / "out", InlineExecutor())
    ledger = pl.read_parquet(tmp_path / "out" / "ledger.parquet")
    assert ledger.columns == ["file", "value", "parity", "status", "stage", "reason", "detail", "half"]
    assert ledger.select("file", "value", "status", "stage", "reason").rows() == [
        ("a.txt", 1, "dropped", "numbers", "odd"), ("a.txt", 2, "kept", "halves", None),
        ("a.txt", 3, "dropped", "numbers", "odd"), ("a.txt", 4, "kept", "halves", None),
        ("a.txt", 12, "quarantined", "halves", "too_big"), ("b.txt", 6, "kept", "halves", None),
        ("b.txt", 7, "dropped", "numbers", "odd"), ("b.txt", 14, "quarantined", "halves", "too_big"),
        ("c.txt", 9, "dropped", "numbers", "odd")]
    manifest = json.loads((tmp_path / "out" / "manifest.json").read_text())
    assert manifest["totals"] == {"in": 9, "kept": 3, "dropped": 4, "quarantined": 2, "files": 3}
    assert manifest["stage_order"] == ["numbers", "halves"]
    assert manifest["stages"]["halves"]["counts"] == {"in": 5, "kept": 3, "dropped": {}, "quarantined": {"too_big": 2}}


def test_worker_processes_write_the_same_bytes_as_inline(source: Path, tmp_path: Path) -> None:
    inline = _run(source, tmp_path / "inline", InlineExecutor())
    with ProcessExecutor(2, preload=["toy_stages"]) as ex:
        pooled = _run(source, tmp_path / "pooled", ex)
    assert pooled == inline
    assert "stages/numbers/parts/" + task_id("a.txt") + parts.PART_SUFFIX in inline


def test_a_damaged_part_is_rebuilt(source: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    first = _run(source, out, InlineExecutor())
    part = parts.part_path(out, "halves", task_id("b.txt"))
    part.write_bytes(part.read_bytes()[:-10])  # a part cut short (a lost write): its size no longer matches
    again = _run(source, out, InlineExecutor())
    assert again == first


def test_stages_of_one_run_share_one_record_key(source: Path, tmp_path: Path) -> None:
    from pipeline.stage import RecordKey

    class Other(Halves):
        record_key = RecordKey(columns=("traj_id", "frame"), unit="traj_id", units="trajectories")

    with pytest.raises(ValueError, match="one record key"):
        run_pipeline([Numbers(), Other()], RunContext(tmp_path / "o", source, {}), executor=InlineExecutor(), progress=False)
