"""The Ray executor behind the executor contract, on a local Ray of 2 CPUs: the same bytes as the
local executor with 1 and 2 workers; a worker killed mid-task (re-run by Ray, or named when no
retry is left, then resumed by a rerun); a task that raises (retried, or named after its last
attempt) without losing the other tasks' committed work.

Every run here uses the curation stages with `gated_stages.GatedMosaic` (the mosaic stage, held or
failed on demand through files; the reference local run uses it too, so fingerprints match)."""

from __future__ import annotations

import os
import shutil
import signal
import threading
import time
from pathlib import Path

import pytest
from factory import run_header, test_config as small_views_config
from gated_stages import control_dir, gated_stages
from test_determinism import CONFIG, dataset

from aerialvla.formats.curation_config import resolve
from pipeline import parts
from pipeline.executors import InlineExecutor
from pipeline.hashing import task_id
from pipeline.run_pipeline import RunReport, run_pipeline
from pipeline.run_stage import TaskFailedError
from pipeline.stage import RunContext

pytest.importorskip("ray")
from pipeline.executors.ray import RayExecutor  # noqa: E402 - only with Ray installed

pytestmark = [pytest.mark.ray, pytest.mark.usefixtures("ray_cluster")]

VICTIM = "MapB/traj-0003"  # the task the tests hold, kill or fail
VICTIM_ID = task_id(VICTIM)
CHAIN = "ingest..binning"


def curate(src: Path, out: Path, executor) -> RunReport:
    """Every stage on `src` into `out`, with the manifest header the CLI writes (the source named by its folder)."""
    cfg = resolve(small_views_config(**CONFIG)) | {"name": "test"}
    ctx = RunContext(out, src, cfg)
    control_dir(out).mkdir(parents=True, exist_ok=True)
    return run_pipeline(gated_stages(), ctx, executor=executor, progress=False, header=run_header(src, cfg))


def tree(out: Path) -> dict[str, bytes]:
    """Every file of a run folder (parts, sidecars, stage manifests, markers, shards, ledger, manifest)."""
    return {p.relative_to(out).as_posix(): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> tuple[Path, dict[str, bytes]]:
    """The source, and what the local executor writes from it."""
    base = tmp_path_factory.mktemp("ray-ref")
    dataset(base / "src")
    curate(base / "src", base / "run" / "out", InlineExecutor())
    return base / "src", tree(base / "run" / "out")


def attempts(out: Path) -> list[int]:
    """The pids of the workers that attempted the victim's mosaic, in order."""
    return [pid for pid, _ in attempt_lines(out)]


def attempt_lines(out: Path) -> list[tuple[int, str]]:
    path = control_dir(out) / f"{VICTIM_ID}.attempts"
    lines = path.read_text().splitlines() if path.exists() else []
    return [(int(pid), seen) for pid, seen in (ln.split("\t") for ln in lines)]


def kill_when_held(out: Path) -> threading.Thread:
    """Hold the victim's mosaic; once it waits, SIGKILL its worker, then release the hold."""
    hold = control_dir(out) / f"{VICTIM_ID}.hold"
    hold.parent.mkdir(parents=True, exist_ok=True)
    hold.touch()

    def killer() -> None:
        pid_file = control_dir(out) / f"{VICTIM_ID}.pid"
        deadline = time.monotonic() + 60
        while not pid_file.exists() and time.monotonic() < deadline:
            time.sleep(0.01)
        os.kill(int(pid_file.read_text()), signal.SIGKILL)
        hold.unlink()

    thread = threading.Thread(target=killer, daemon=True)
    thread.start()
    return thread


@pytest.mark.parametrize("workers", [1, 2])
def test_ray_writes_the_bytes_the_local_executor_writes(reference, tmp_path: Path, workers: int) -> None:
    src, expected = reference
    out = tmp_path / "run" / "out"
    with RayExecutor(workers=workers) as ex:
        assert ex.window == workers
        report = curate(src, out, ex)
    assert [r.tasks_run for r in report.stages] == [6, 6, 6, 6, 6, 5]
    assert tree(out) == expected
    assert len(expected) >= 6 * 5 * 2 + 10 + 3  # parts and sidecars, 10 shards, ledger, trajectories, manifest
    workers_seen = attempts(out)
    assert len(workers_seen) == 1 and workers_seen[0] != os.getpid()  # the job ran in a Ray worker


def test_a_worker_killed_mid_task_is_rerun_and_the_bytes_do_not_change(reference, tmp_path: Path) -> None:
    src, expected = reference
    out = tmp_path / "run" / "out"
    killer = kill_when_held(out)
    with RayExecutor(workers=2, retries=1) as ex:
        report = curate(src, out, ex)
    killer.join()
    first, second = attempts(out)
    assert first != second  # re-run by another worker process
    with pytest.raises(ProcessLookupError):
        os.kill(first, 0)
    # the re-run skipped the victim's ingest: its killed attempt had committed that part
    assert [r.tasks_run for r in report.stages] == [5, 6, 6, 6, 6, 5]
    assert tree(out) == expected  # no temporary of the killed worker left either


def test_a_worker_killed_with_no_retry_left_is_named_and_a_rerun_resumes(reference, tmp_path: Path) -> None:
    src, expected = reference
    out = tmp_path / "run" / "out"
    killer = kill_when_held(out)
    with RayExecutor(workers=2, retries=0) as ex, pytest.raises(TaskFailedError) as failed:
        curate(src, out, ex)
    killer.join()
    message = str(failed.value)
    assert message.startswith(f"task {CHAIN} {VICTIM} ({VICTIM_ID}) failed on all 1 attempt(s): WorkerCrashedError: "), message
    assert message.endswith("; the other tasks' work is kept, rerun to resume") and "\n" not in message
    others = [task_id(f"{m}/traj-{i:04d}") for i, m in enumerate(["MapA", "MapB"] * 3) if i != 3]
    for stage in ("ingest", "mosaic", "hints", "geofilter", "binning"):
        for tid in others:
            assert parts.read_sidecar(out, stage, tid) is not None, (stage, tid)
    assert parts.read_sidecar(out, "ingest", VICTIM_ID) is not None  # committed before the kill
    assert parts.read_sidecar(out, "mosaic", VICTIM_ID) is None
    assert not (out / "manifest.json").exists()

    with RayExecutor(workers=2, retries=0) as ex:
        report = curate(src, out, ex)
    assert [r.tasks_run for r in report.stages] == [0, 1, 1, 1, 1, 5]  # only the victim's chain, then the shards
    assert tree(out) == expected


def test_a_task_that_raises_is_retried(reference, tmp_path: Path) -> None:
    src, expected = reference
    out = tmp_path / "run" / "out"
    control_dir(out).mkdir(parents=True)
    (control_dir(out) / f"{VICTIM_ID}.fail").write_text("2")
    with RayExecutor(workers=2, retries=2) as ex:
        curate(src, out, ex)
    assert len(attempts(out)) == 3
    assert tree(out) == expected


def test_a_task_failing_every_attempt_is_named_and_the_others_work_is_kept(reference, tmp_path: Path) -> None:
    src, expected = reference
    out = tmp_path / "run" / "out"
    control_dir(out).mkdir(parents=True)
    (control_dir(out) / f"{VICTIM_ID}.fail").write_text("99")
    with RayExecutor(workers=2, retries=2) as ex, pytest.raises(TaskFailedError) as failed:
        curate(src, out, ex)
    assert str(failed.value) == (f"task {CHAIN} {VICTIM} ({VICTIM_ID}) failed on all 3 attempt(s): OSError: simulated "
                                 "I/O error (96 more to come); the other tasks' work is kept, rerun to resume")
    assert len(attempts(out)) == 3
    sidecars = sorted(p.name for p in (out / "stages" / "binning" / "parts").glob("*.json"))
    assert len(sidecars) == 5 and f"{VICTIM_ID}.json" not in sidecars

    (control_dir(out) / f"{VICTIM_ID}.fail").unlink()
    with RayExecutor(workers=2) as ex:
        report = curate(src, out, ex)
    assert [r.tasks_run for r in report.stages] == [0, 1, 1, 1, 1, 5]
    assert tree(out) == expected


def test_workers_mounting_the_shared_folder_elsewhere_find_the_run_under_their_root(reference, ray_cluster) -> None:
    """The driver's paths lie under its mount point (`root`); the workers' node exports another one."""
    src, expected = reference
    base = ray_cluster.here / "rooted"
    shutil.copytree(src, base / "src")  # the same source elsewhere: the same bytes (test_determinism)
    out = base / "run" / "out"
    with RayExecutor(workers=2, root=str(ray_cluster.here)) as ex:
        curate(base / "src", out, ex)
    assert tree(out) == expected
    assert [seen for _, seen in attempt_lines(out)] == [str(ray_cluster.workers / "rooted" / "run" / "out")]

