"""`curate` and `stage` with --executor: the same bytes on Ray as on the local executor, and every
executor failure in one `error:` line with exit 2: an unknown executor, Ray not installed, a
malformed address, a cluster that does not answer (nothing listening, or something that is no Ray),
a --ray-root that does not hold the run, tasks failing every attempt.

In-process runs join the session's Ray (tests/ray_cluster.py); runs that must start or join a Ray of
their own go through the installed command in a subprocess."""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from cli_errors import one_error_line
from test_cli import CONFIG, dataset, invoke

CLI = Path(sys.executable).with_name("aerialvla-data")
RAY = Path(sys.executable).with_name("ray")


@pytest.fixture(scope="module")
def source(tmp_path_factory) -> dict[str, Path]:
    base = tmp_path_factory.mktemp("executor")
    dataset(base / "flights")
    (base / "cfg.json").write_text(json.dumps(CONFIG))
    return {"base": base, "src": base / "flights", "cfg": base / "cfg.json"}


def outputs(out: Path) -> dict[str, bytes]:
    """What a user takes away: shards, ledger, trajectory table, manifest, data card."""
    files = {p.relative_to(out).as_posix(): p.read_bytes() for p in sorted((out / "shards").rglob("*")) if p.is_file()}
    for name in ("ledger.parquet", "trajectories.parquet", "manifest.json", "README.md"):
        files[name] = (out / name).read_bytes()
    return files


def curate_args(source: dict[str, Path], out: Path, *extra: str) -> list[str]:
    return ["curate", "--source", str(source["src"]), "--out", str(out), "--config", str(source["cfg"]),
            "--card-dir", str(out.parent / f"{out.name}-cards"), "--quiet", *extra]


@pytest.fixture(scope="module")
def local_run(source) -> dict[str, bytes]:
    out = source["base"] / "local"
    r = invoke(*curate_args(source, out, "--workers", "1"))
    assert r.exit_code == 0, r.output
    return outputs(out)


# ---------------------------------------------------------------- failures before any work

@pytest.mark.parametrize("command", [["curate"], ["stage", "ingest"]], ids=" ".join)
def test_an_unknown_executor_fails_first(tmp_path: Path, command: list[str]) -> None:
    r = invoke(*command, "--executor", "spark", "--source", tmp_path / "nope", "--out", tmp_path / "out")
    assert one_error_line(r) == "error: unknown executor 'spark'; choose one of local, ray"


@pytest.mark.parametrize("command", [["curate"], ["stage", "ingest"]], ids=" ".join)
def test_ray_not_installed_says_how_to_install_it(tmp_path: Path, monkeypatch, command: list[str]) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` fails as it does without the extra
    r = invoke(*command, "--executor", "ray", "--source", tmp_path / "nope", "--out", tmp_path / "out")
    assert one_error_line(r) == "error: the ray executor needs Ray, an optional extra: pip install 'aerialvla-data[ray]'"


@pytest.mark.parametrize("option", [["--ray-address", "127.0.0.1:6379"], ["--ray-root", "."]], ids=lambda o: o[0])
def test_ray_options_need_the_ray_executor(tmp_path: Path, option: list[str]) -> None:
    r = invoke("curate", *option, "--source", tmp_path / "nope")
    assert one_error_line(r) == f"error: {option[0]} needs --executor ray"


@pytest.mark.ray
def test_a_ray_root_must_be_a_folder_holding_the_run(source, tmp_path: Path) -> None:
    pytest.importorskip("ray")
    r = invoke("curate", "--executor", "ray", "--ray-root", tmp_path / "nope", "--source", source["src"])
    assert one_error_line(r) == f"error: --ray-root {tmp_path / 'nope'} is not a folder"
    (tmp_path / "root").mkdir()
    r = invoke(*curate_args(source, tmp_path / "root" / "out", "--executor", "ray", "--ray-root", str(tmp_path / "root")))
    assert one_error_line(r) == f"error: the source {source['src']} is not under --ray-root {tmp_path / 'root'}"


@pytest.mark.ray
@pytest.mark.parametrize("address", ["nonsense", "head:", "head:99999", ":6379"])
def test_a_malformed_ray_address_fails_in_one_line(tmp_path: Path, address: str) -> None:
    pytest.importorskip("ray")
    r = invoke("curate", "--executor", "ray", "--ray-address", address, "--source", tmp_path / "nope")
    assert one_error_line(r) == f"error: --ray-address {address!r} is not HOST:PORT or auto"


# ---------------------------------------------------------------- clusters that do not answer

def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _curate_subprocess(source: dict[str, Path], out: Path, *extra: str, env: dict[str, str] | None = None,
                       timeout: float = 120) -> tuple[subprocess.CompletedProcess, float]:
    start = time.monotonic()
    done = subprocess.run([str(CLI), *curate_args(source, out, *extra)], capture_output=True, text=True,
                          timeout=timeout, env={**os.environ, **(env or {})})
    return done, time.monotonic() - start


@pytest.mark.ray
def test_nothing_listening_at_the_ray_address_fails_at_once(source, tmp_path: Path) -> None:
    pytest.importorskip("ray")
    port = _free_port()
    done, took = _curate_subprocess(source, tmp_path / "out", "--executor", "ray", "--ray-address", f"127.0.0.1:{port}")
    assert one_error_line(done) == f"error: no Ray cluster at 127.0.0.1:{port}: Connection refused"
    assert took < 20  # interpreter start-up and imports; the refusal itself is immediate


@pytest.fixture()
def silent_listener() -> Iterator[int]:
    """A port that accepts TCP connections and never answers (something that is no Ray)."""
    server = socket.create_server(("0.0.0.0", 0))
    held: list[socket.socket] = []
    stop = threading.Event()

    def accept() -> None:
        server.settimeout(0.1)
        while not stop.is_set():
            try:
                held.append(server.accept()[0])
            except OSError:
                continue

    thread = threading.Thread(target=accept, daemon=True)
    thread.start()
    try:
        yield server.getsockname()[1]
    finally:
        stop.set()
        thread.join()
        for conn in held:
            conn.close()
        server.close()


@pytest.mark.ray
def test_a_ray_address_that_never_answers_fails_after_the_timeout(source, tmp_path: Path, silent_listener: int) -> None:
    pytest.importorskip("ray")
    done, took = _curate_subprocess(source, tmp_path / "out", "--executor", "ray", "--ray-address",
                                    f"127.0.0.1:{silent_listener}", "--ray-timeout", "2")
    assert one_error_line(done) == f"error: no Ray cluster answered at 127.0.0.1:{silent_listener} within 2 s"
    assert 2 <= took < 30
    assert not (tmp_path / "out" / "stages").exists()  # nothing ran


# ---------------------------------------------------------------- the same bytes

@pytest.mark.ray
def test_curate_on_ray_writes_what_the_local_executor_writes(source, local_run, tmp_path: Path, ray_cluster) -> None:
    out = tmp_path / "ray"
    r = invoke(*curate_args(source, out, "--executor", "ray", "--workers", "2"))
    assert r.exit_code == 0, r.output
    assert r.stderr.splitlines()[0].endswith("(preset paper, the Ray this process joined: 2 CPUs, at most 2 tasks in flight)")
    assert outputs(out) == local_run


@pytest.mark.ray
def test_curate_with_a_ray_root_writes_what_the_local_executor_writes(source, local_run, ray_cluster) -> None:
    base = ray_cluster.here / "cli"
    shutil.copytree(source["src"], base / "flights")
    moved = {**source, "src": base / "flights"}
    r = invoke(*curate_args(moved, base / "out", "--executor", "ray", "--ray-root", str(ray_cluster.here)))
    assert r.exit_code == 0, r.output
    assert outputs(base / "out") == local_run


@pytest.mark.ray
def test_tasks_failing_every_attempt_exit_2_in_one_line(source, tmp_path: Path, ray_cluster) -> None:
    """Workers told to find the run under their node's root, where it is not: every chain fails."""
    root = tmp_path / "root"
    shutil.copytree(source["src"], root / "flights")
    moved = {**source, "src": root / "flights"}
    r = invoke(*curate_args(moved, root / "unseen", "--executor", "ray", "--ray-root", str(root), "--ray-retries", "0"))
    assert r.exit_code == 2 and "Traceback" not in r.output, r.output
    header, line = r.stderr.splitlines()  # the run's first line, then the failure in one
    assert header.startswith("curating flights -> "), header
    unseen = ray_cluster.workers / "unseen"
    assert line.startswith("error: 4 tasks failed on all 1 attempt(s): ingest..binning MapA/ahead ("), line
    assert f"WorkerMismatchError: the run folder {unseen} is not visible on {socket.gethostname()}: " in line
    assert line.endswith("; and 1 more; the other tasks' work is kept, rerun to resume"), line
    assert not (root / "unseen" / "manifest.json").exists()


@pytest.mark.ray
def test_stage_on_ray_writes_what_the_local_executor_writes(source, tmp_path: Path, ray_cluster) -> None:
    written = {}
    for name, extra in (("local", ["--workers", "1"]), ("ray", ["--executor", "ray"])):
        out = tmp_path / name
        r = invoke("stage", "ingest", "--source", source["src"], "--out", out, "--config", source["cfg"], "--quiet", *extra)
        assert r.exit_code == 0, r.output
        written[name] = {p.relative_to(out).as_posix(): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}
    assert written["ray"] == written["local"]
    assert len([k for k in written["local"] if k.endswith(".arrow")]) == 4


def _ray_processes(marker: str) -> list[int]:
    """Pids of live processes whose command line names `marker` (a Ray temporary folder)."""
    pids = []
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            cmdline = Path(f"/proc/{pid}/cmdline").read_bytes()
        except OSError:
            continue
        if marker.encode() in cmdline:
            pids.append(int(pid))
    return pids


@pytest.fixture()
def ray_tmpdir() -> Iterator[str]:
    """A short RAY_TMPDIR of the test's own, so the Ray a command starts can be found (and is gone)."""
    folder = tempfile.mkdtemp(prefix="avray-", dir="/tmp")
    try:
        yield folder
    finally:
        shutil.rmtree(folder, ignore_errors=True)


@pytest.mark.ray
@pytest.mark.slow
def test_curate_starts_its_own_ray_and_stops_it(source, local_run, tmp_path: Path, ray_tmpdir: str) -> None:
    pytest.importorskip("ray")
    done, _ = _curate_subprocess(source, tmp_path / "ray", "--executor", "ray", "--workers", "2",
                                 env={"RAY_TMPDIR": ray_tmpdir, "RAY_ADDRESS": ""})
    assert done.returncode == 0, done.stderr
    assert "(preset paper, Ray on this machine: 2 CPUs, at most 4 tasks in flight)" in done.stderr
    assert outputs(tmp_path / "ray") == local_run
    deadline = time.monotonic() + 30
    while _ray_processes(ray_tmpdir) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert _ray_processes(ray_tmpdir) == []


@pytest.mark.ray
@pytest.mark.slow
def test_curate_on_a_ray_cluster_at_an_address(source, local_run, tmp_path: Path, ray_tmpdir: str) -> None:
    """A head started with `ray start` (what a cluster runs), joined with --ray-address."""
    pytest.importorskip("ray")
    port = _free_port()
    # no graceful drain on SIGTERM (30 s by default): the test stops the head as soon as it is done
    env = {**os.environ, "RAY_TMPDIR": ray_tmpdir, "RAY_GRACEFUL_SHUTDOWN_DRAIN_TIMEOUT_S": "0"}
    head = subprocess.Popen([str(RAY), "start", "--head", "--block", f"--port={port}", "--num-cpus=2",
                             "--include-dashboard=false", "--disable-usage-stats"],
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                break
            except OSError:
                time.sleep(0.2)
        done, _ = _curate_subprocess(source, tmp_path / "ray", "--executor", "ray", "--ray-address",
                                     f"127.0.0.1:{port}", env={"RAY_TMPDIR": ray_tmpdir})
        assert done.returncode == 0, done.stderr
        assert f"the Ray cluster at 127.0.0.1:{port}: 2 CPUs, at most 4 tasks in flight" in done.stderr
        assert outputs(tmp_path / "ray") == local_run
    finally:
        head.terminate()  # `ray start --block` stops the head's processes as it exits
        head.wait(timeout=60)
        deadline = time.monotonic() + 30
        while _ray_processes(ray_tmpdir) and time.monotonic() < deadline:
            time.sleep(0.2)
        for pid in _ray_processes(ray_tmpdir):
            os.kill(pid, signal.SIGKILL)
