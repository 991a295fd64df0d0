"""Resume: a rerun does only what changed, and a run killed at any point finishes byte-identical.

Three trajectories of 6 kept frames, 8 frames per shard: shard-00000 = t0 + t1 frames 0, 5;
shard-00001 = t1 frames 10..25 + t2 frames 0..15; shard-00002 = t2 frames 20, 25.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from factory import write_trajectory

from aerialvla.formats.mcap_io import read_mcap_summary
from aerialvla.formats.traveluav.recording import write_split_files
from aerialvla.tools.validate import validate_run
from pipeline.hashing import sha256_file, task_id
from stages import STAGE_ORDER

TRAJS = ("MapA/t0", "MapA/t1", "MapA/t2")
PER_TRAJECTORY = STAGE_ORDER[:-1]
CLI = Path(sys.executable).with_name("aerialvla-data")


def three(root: Path) -> None:
    for t in TRAJS:
        write_trajectory(root, *t.split("/"))


def sidecar_mtimes(out: Path) -> dict[tuple[str, str], int]:
    return {(p.parent.parent.name, p.stem): p.stat().st_mtime_ns for p in (out / "stages").glob("*/parts/*.json")}


def shard_files(out: Path) -> dict[str, tuple[str, int]]:
    return {str(p.relative_to(out)): (sha256_file(p), p.stat().st_mtime_ns)
            for p in sorted((out / "shards").rglob("*")) if p.is_file()}


def ran(before: dict, after: dict, stage: str) -> set[str]:
    """Task ids of `stage` whose sidecar was rewritten (executed) between the two snapshots."""
    return {tid for (s, tid), m in after.items() if s == stage and before.get((s, tid)) != m}


def test_rerun_does_nothing(make_run) -> None:
    first = make_run(three)
    shards, sides = shard_files(first.out), sidecar_mtimes(first.out)
    ledger, manifest = (first.out / "ledger.parquet").read_bytes(), (first.out / "manifest.json").read_bytes()
    assert [r.tasks_run for r in first.report.stages] == [3, 3, 3, 3, 3, 3]

    second = make_run()
    for r in second.report.stages:
        assert r.tasks_run == 0, r.name
        assert r.skipped, r.name  # ingest re-checks each task's source fingerprint, then finds nothing to do
    assert shard_files(second.out) == shards  # same bytes, not even rewritten
    assert sidecar_mtimes(second.out) == sides
    assert (second.out / "ledger.parquet").read_bytes() == ledger
    assert (second.out / "manifest.json").read_bytes() == manifest


def test_touching_a_log_rechecks_only_that_trajectory(make_run) -> None:
    first = make_run(three)
    sides, shards = sidecar_mtimes(first.out), shard_files(first.out)
    log = first.src / "MapA" / "t1" / "log" / "000010.json"
    st = log.stat()
    os.utime(log, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))

    second = make_run()
    after = sidecar_mtimes(second.out)
    assert ran(sides, after, "ingest") == {task_id("MapA/t1")}
    # the re-read part is byte-identical, so nothing downstream has anything new to do
    assert {r.name: (r.skipped, r.tasks_run) for r in second.report.stages} == {
        "ingest": (False, 1), **{s: (True, 0) for s in STAGE_ORDER[1:]}}
    assert shard_files(second.out) == shards


def test_editing_a_log_reruns_exactly_that_trajectorys_tasks(make_run) -> None:
    first = make_run(three)
    sides, shards = sidecar_mtimes(first.out), shard_files(first.out)
    log = first.src / "MapA" / "t1" / "log" / "000010.json"
    rec = json.loads(log.read_text())
    rec["sensors"]["state"]["position"][0] += 0.25  # frame 5 -> 10 now 1.25 m, 10 -> 15 0.75 m
    log.write_text(json.dumps(rec))

    second = make_run()
    after = sidecar_mtimes(second.out)
    for stage in PER_TRAJECTORY:
        assert ran(sides, after, stage) == {task_id("MapA/t1")}, stage
    assert ran(sides, after, "shards") == {task_id("train/shard-00000"), task_id("train/shard-00001")}
    assert [r.tasks_run for r in second.report.stages] == [1, 1, 1, 1, 1, 2]
    now = shard_files(second.out)
    for fmt, ext in (("parquet", "parquet"), ("mcap", "mcap")):
        assert now[f"shards/{fmt}/train/shard-00002.{ext}"] == shards[f"shards/{fmt}/train/shard-00002.{ext}"]
        for i in (0, 1):
            assert now[f"shards/{fmt}/train/shard-0000{i}.{ext}"][0] != shards[f"shards/{fmt}/train/shard-0000{i}.{ext}"][0]
    binning = {r["frame"]: r for r in second.part("binning", "MapA/t1").iter_rows(named=True)}
    assert binning[5]["action_dx"] == pytest.approx(1.25, abs=1e-12)
    assert binning[10]["action_dx"] == pytest.approx(0.75, abs=1e-12)
    second.assert_reconciled()

    # the edited source, curated from scratch, gives the same shards as the resumed run
    fresh = make_run(out="fresh")
    assert fresh.shard_hashes() == second.shard_hashes()


def test_changing_shard_size_reruns_only_the_shards_stage(make_run) -> None:
    first = make_run(three, config={"shards": {"frames_per_shard": 4}})
    names = sorted(shard_files(first.out))
    assert names == [f"shards/{fmt}/train/shard-0000{i}.{fmt}" for fmt in ("mcap", "parquet") for i in range(5)]
    sides, first_hashes = sidecar_mtimes(first.out), first.shard_hashes()

    second = make_run(config={"shards": {"frames_per_shard": 8}})
    assert {r.name: (r.skipped, r.tasks_run) for r in second.report.stages} == {
        "ingest": (True, 0), "mosaic": (True, 0), "hints": (True, 0), "geofilter": (True, 0), "binning": (True, 0),
        "shards": (False, 3)}
    after = sidecar_mtimes(second.out)
    for stage in PER_TRAJECTORY:
        assert ran(sides, after, stage) == set(), stage
    assert sorted(shard_files(second.out)) == [f"shards/{fmt}/train/shard-0000{i}.{fmt}" for fmt in ("mcap", "parquet") for i in range(3)]
    parts = sorted(p.name for p in (second.out / "stages" / "shards" / "parts").iterdir())
    ids = sorted(task_id(f"train/shard-0000{i}") for i in range(3))
    assert parts == sorted([f"{i}.json" for i in ids] + [f"{i}.arrow" for i in ids])
    assert [pq.ParquetFile(second.out / f"shards/parquet/train/shard-0000{i}.parquet").metadata.num_rows for i in range(3)] == [8, 8, 2]
    assert set(second.ledger.get_column("shard").to_list()) == {f"shards/parquet/train/shard-0000{i}.parquet" for i in range(3)}
    assert [r["path"] for r in second.manifest["shards"]] == [
        f"shards/{fmt}/train/shard-0000{i}.{fmt}" for i in range(3) for fmt in ("parquet", "mcap")]
    second.assert_reconciled()

    # back to the first plan: byte-identical to the first run's shards
    third = make_run(config={"shards": {"frames_per_shard": 4}})
    assert third.shard_hashes() == first_hashes


def test_adding_and_removing_trajectories(make_run) -> None:
    first = make_run(three)
    sides = sidecar_mtimes(first.out)
    second = make_run(lambda root: write_trajectory(root, "MapB", "t3"))
    after = sidecar_mtimes(second.out)
    for stage in PER_TRAJECTORY:
        assert ran(sides, after, stage) == {task_id("MapB/t3")}, stage
    assert second.manifest["totals"]["in"] == 24
    second.assert_reconciled()

    shutil.rmtree(second.src / "MapA" / "t1")
    third = make_run()
    assert sorted(set(third.ledger.get_column("traj_id").to_list())) == ["MapA/t0", "MapA/t2", "MapB/t3"]
    assert third.trajectories.get_column("traj_id").to_list() == ["MapA/t0", "MapA/t2", "MapB/t3"]
    for stage in STAGE_ORDER[:-1]:  # the removed trajectory's parts are gone from every stage
        assert not (third.out / "stages" / stage / "parts" / f"{task_id('MapA/t1')}.arrow").exists(), stage
    third.assert_reconciled()
    assert third.shard_hashes() == make_run(out="fresh").shard_hashes()


def test_moving_a_trajectory_to_another_split(make_run) -> None:
    def with_splits(root: Path) -> None:
        three(root)
        write_split_files(root, {"train": [(t, 6) for t in TRAJS]})

    first = make_run(with_splits)
    assert sorted(first.manifest["splits"]) == ["train"]
    write_split_files(first.src, {"train": [("MapA/t0", 6), ("MapA/t2", 6)], "test_seen": [("MapA/t1", 6)]})
    second = make_run()
    assert sorted(shard_files(second.out)) == [
        "shards/mcap/test_seen/shard-00000.mcap", "shards/mcap/train/shard-00000.mcap", "shards/mcap/train/shard-00001.mcap",
        "shards/parquet/test_seen/shard-00000.parquet", "shards/parquet/train/shard-00000.parquet",
        "shards/parquet/train/shard-00001.parquet"]
    assert second.trajectory("MapA/t1")["split"] == "test_seen"
    assert set(second.ledger.filter(second.ledger["traj_id"] == "MapA/t1").get_column("shard").to_list()) == {
        "shards/parquet/test_seen/shard-00000.parquet"}
    second.assert_reconciled()
    assert second.shard_hashes() == make_run(out="fresh").shard_hashes()


def test_changing_mosaic_quality_reruns_what_reads_the_mosaic(make_run) -> None:
    before = make_run(three).shard_hashes()
    second = make_run(config={"mosaic": {"quality": 80}})
    # hints reads the mosaic's kept frames, so it re-checks and writes identical parts: the
    # geofilter and binning see nothing new; the shards hold the new JPEGs
    assert {r.name: (r.skipped, r.tasks_run) for r in second.report.stages} == {
        "ingest": (True, 0), "mosaic": (False, 3), "hints": (False, 3), "geofilter": (True, 0), "binning": (True, 0),
        "shards": (False, 3)}
    now = second.shard_hashes()
    assert sorted(now) == sorted(before) and all(now[k] != h for k, h in before.items())
    second.assert_reconciled()


def test_a_code_change_in_one_stage_reruns_that_stage_to_the_same_bytes(make_run, monkeypatch) -> None:
    from stages.compose_mosaic import MosaicStage

    first = make_run(three)
    hashes = first.shard_hashes()
    monkeypatch.setattr(MosaicStage, "version", "edited")  # as if its code had changed
    second = make_run()
    # the mosaic re-runs and writes identical parts, so nothing downstream has anything new to read
    assert {r.name: r.tasks_run for r in second.report.stages} == {
        "ingest": 0, "mosaic": 3, "hints": 0, "geofilter": 0, "binning": 0, "shards": 0}
    assert second.manifest["stages"]["mosaic"]["code_fingerprint"] == "edited"
    assert second.shard_hashes() == hashes


def test_rerun_restores_a_deleted_shard(make_run) -> None:
    """A finished stage is skipped only while its outputs exist: a shard deleted after the run
    (or lost with a disk) is written again by the next run, byte-identical."""
    first = make_run(three)
    hashes = first.shard_hashes()
    (first.out / "shards" / "parquet" / "train" / "shard-00001.parquet").unlink()
    (first.out / "shards" / "mcap" / "train" / "shard-00002.mcap").unlink()
    second = make_run()
    assert second.shard_hashes() == hashes
    assert validate_run(second.out)[0] == []


def test_rerun_removes_temporaries_of_a_killed_run(make_run) -> None:
    """What a SIGKILL leaves behind (write_atomic's '.<name>.<pid>.tmp') must not outlive the
    next run anywhere in the run folder: shards/ is what users upload."""
    first = make_run(three)
    stale = [first.out / "stages" / "mosaic" / "parts" / ".0123456789abcdef.arrow.999999.tmp",
             first.out / "shards" / "parquet" / "train" / ".shard-00000.parquet.999999.tmp",
             first.out / "shards" / "mcap" / "train" / ".shard-00001.mcap.999999.tmp",
             first.out / ".ledger.parquet.999999.tmp"]
    for p in stale:
        p.write_bytes(b"partial")
    make_run()
    assert [p for p in stale if p.exists()] == []


# ------------------------------------------------------------------ SIGKILL at several points

def _many(root: Path) -> None:
    for i in range(20):
        traj = f"traj-{i:04d}"
        if i % 3 == 0:
            write_trajectory(root, "MapA", traj, n_frames=10, target=(5.0, 80.0, 0.0))  # geofilter drops
        elif i % 3 == 1:
            write_trajectory(root, "MapB", traj, n_frames=10, target=(5.0, -80.0, 0.0), left_depth_m=10.0)  # evasions
        else:
            write_trajectory(root, "MapA", traj, n_frames=10)
    (root / "MapA" / "traj-0002" / "frontcamera" / "000010.png").write_bytes(b"")
    write_split_files(root, {"train": [(f"MapA/traj-{i:04d}", 10) for i in range(0, 20, 3)] +
                                         [(f"MapB/traj-{i:04d}", 10) for i in range(1, 20, 3)],
                                "test_seen": [(f"MapA/traj-{i:04d}", 10) for i in range(2, 20, 3)]})


def _curate(src: Path, out: Path, cfg: Path, cards: Path) -> subprocess.Popen:
    return subprocess.Popen([str(CLI), "curate", "--source", str(src), "--out", str(out), "--config", str(cfg),
                             "--card-dir", str(cards), "--workers", "2", "--quiet"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True,
                            env={**os.environ, "HF_HUB_OFFLINE": "1"})


def _assert_no_partial_shards(out: Path) -> int:
    """Every file under its final name in shards/ is complete; returns how many there are."""
    n = 0
    for p in sorted((out / "shards").rglob("shard-*")) if (out / "shards").is_dir() else []:
        n += 1
        if p.suffix == ".parquet":
            pq.read_table(p)
        else:
            summary = read_mcap_summary(p)
            assert summary["message_count"] > 0, p
    return n


def _kill_when(proc: subprocess.Popen, ready, timeout: float = 60.0) -> bool:
    """SIGKILL the curate process group once `ready()` holds; False if the run finished first."""
    deadline = time.monotonic() + timeout
    while not ready():
        if proc.poll() is not None:
            return False
        assert time.monotonic() < deadline, "the run never reached the kill point"
        time.sleep(0.005)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    return True


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_sigkill_at_any_point_then_resume_is_byte_identical(tmp_path: Path) -> None:
    src = tmp_path / "src"
    _many(src)
    cfg = tmp_path / "cfg.json"
    cfg.write_text(json.dumps({"ingest": {"image_size": [64, 64]}, "mosaic": {"size": 56}, "shards": {"frames_per_shard": 16}}))
    cards = tmp_path / "cards"

    ref = tmp_path / "ref"
    proc = _curate(src, ref, cfg, cards)
    assert proc.wait(timeout=240) == 0, proc.stderr.read().decode()
    ref_hashes = {str(p.relative_to(ref)): sha256_file(p) for p in sorted((ref / "shards").rglob("*")) if p.is_file()}
    assert all(Path(k).name.startswith("shard-") for k in ref_hashes)
    assert len(ref_hashes) >= 6

    out = tmp_path / "out"
    start = time.monotonic()
    points = [
        ("0.5 s", lambda: time.monotonic() - start > 0.5),
        ("first mosaic part", lambda: any((out / "stages" / "mosaic" / "parts").glob("*.arrow"))),
        ("first geofilter part", lambda: any((out / "stages" / "geofilter" / "parts").glob("*.arrow"))),
        ("first shard temp or shard", lambda: any((out / "shards").rglob("*")) if (out / "shards").exists() else False),
        ("first final shard", lambda: any((out / "shards").rglob("shard-*")) if (out / "shards").exists() else False),
        ("3.0 s", lambda: time.monotonic() - start > 3.0),
    ]
    killed = []
    for name, ready in points:
        start = time.monotonic()
        proc = _curate(src, out, cfg, cards)
        if _kill_when(proc, ready):
            killed.append(name)
        else:
            assert proc.returncode == 0, proc.stderr.read().decode()
        _assert_no_partial_shards(out)
        for f in ("manifest.json", "ledger.parquet"):
            if (out / f).exists():  # written atomically: complete if present
                json.loads((out / f).read_text()) if f.endswith(".json") else pq.read_table(out / f)
    assert len(killed) >= 4, killed

    proc = _curate(src, out, cfg, cards)
    assert proc.wait(timeout=240) == 0, proc.stderr.read().decode()
    assert _assert_no_partial_shards(out) == len(ref_hashes)
    hashes = {str(p.relative_to(out)): sha256_file(p) for p in sorted((out / "shards").rglob("shard-*"))}
    assert hashes == ref_hashes  # byte-identical
    manifest, ref_manifest = (json.loads((d / "manifest.json").read_text()) for d in (out, ref))
    assert manifest["shards"] == ref_manifest["shards"]
    assert manifest["totals"] == ref_manifest["totals"]
    assert (out / "ledger.parquet").read_bytes() == (ref / "ledger.parquet").read_bytes()
    assert validate_run(out)[0] == []
    assert list(out.rglob(".*.tmp")) == []  # no stray temporary of the killed runs is left behind
