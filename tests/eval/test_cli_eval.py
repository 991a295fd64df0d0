"""`aerialvla-data eval`: every bad input is one `error:` line and exit 2, nothing flown; an
episode in error exits 1; a small evaluation prints its figures; --rrd writes verified recordings."""

from __future__ import annotations

import json
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from cli_errors import one_error_line
from factory import write_trajectory
from rerun.chunk import RrdReader
from typer.testing import CliRunner

from aerialvla.cli import app
from aerialvla.eval import evaluate as evaluation
from aerialvla.kernel.errors import SimulatorLost

WIDE = {"COLUMNS": "250", "TERM": "dumb", "NO_COLOR": "1"}


def invoke(*args):
    return CliRunner().invoke(app, ["eval", *[str(a) for a in args]], env=WIDE)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("args, needles", [
    (["--policy", "walk"], ["unknown policy 'walk'"]),
    (["--policy", "random:x"], ["random:SEED wants an integer seed"]),
    (["--policy", "runs/no-such-checkpoint/"], ["checkpoint folder runs/no-such-checkpoint/ does not exist"]),
    (["--splits", "val"], ["unknown split(s) ['val']"]),
    (["--control", "fly"], ["unknown control mode 'fly'"]),
    (["--preset", "big"], ["unknown preset 'big'"]),
    (["--airsim", "localhost"], ["--airsim wants HOST:PORT"]),
    (["--policy", "expert", "--airsim", "127.0.0.1:1"], ["the expert plans on the embedded world's maps"]),
])
def test_bad_arguments(tiny_source: Path, tmp_path: Path, args, needles):
    one_error_line(invoke("--source", tiny_source, "--out", tmp_path / "out", "--quiet", *args), *needles)
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").rglob("results/*"))


def test_a_bad_policy_is_refused_before_the_default_set_is_recorded(tmp_path: Path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    one_error_line(invoke("--policy", "walk", "--quiet"), "unknown policy 'walk'")
    assert not (tmp_path / "data").exists() and not (tmp_path / "runs").exists()


@pytest.mark.parametrize("client, message", [
    ("nope", "unknown AirSim client package 'nope'; choose one of cosysairsim, airsim"),
    ("airsim", "the airsim client package is not installed"),
])
def test_a_client_that_cannot_be_imported_is_refused_before_anything_is_written(tiny_source: Path, tmp_path: Path,
                                                                              monkeypatch, client, message):
    monkeypatch.setitem(sys.modules, "airsim", None)  # not installed, whatever this machine has
    one_error_line(invoke("--source", tiny_source, "--out", tmp_path / "out", "--policy", "hint", "--client", client,
                          "--quiet"), message)
    assert not (tmp_path / "out").exists()  # an eval.json there would refuse the next valid run


def test_a_folder_that_is_not_a_checkpoint(tiny_source: Path, tmp_path: Path):
    (tmp_path / "ckpt").mkdir()
    one_error_line(invoke("--source", tiny_source, "--out", tmp_path / "out", "--policy", tmp_path / "ckpt", "--quiet"),
                   str(tmp_path / "ckpt"))


def test_no_reachable_server_within_the_bounded_wait(tiny_source: Path, tmp_path: Path):
    port = free_port()
    one_error_line(invoke("--source", tiny_source, "--out", tmp_path / "out", "--policy", "hint", "--airsim",
                          f"127.0.0.1:{port}", "--connect-timeout", "0.5", "--quiet"),
                   f"no AirSim server answers at 127.0.0.1:{port} within 0.5 s")


def test_a_broken_log_or_a_missing_mark(tmp_path: Path):
    traj = write_trajectory(tmp_path / "src", "MapA", "u1", n_frames=3)
    (traj / "log" / "000004.json").write_text("{")
    one_error_line(invoke("--source", tmp_path / "src", "--out", tmp_path / "out", "--quiet"),
                   "episode source MapA/u1: log record log/000004.json cannot be read as JSON")
    traj = write_trajectory(tmp_path / "src", "MapA", "u1", n_frames=3)
    (traj / "mark.json").unlink()
    one_error_line(invoke("--source", tmp_path / "src", "--out", tmp_path / "out", "--quiet"),
                   "episode source MapA/u1: mark.json is missing")


def test_results_of_another_configuration_are_refused_then_replaced_with_force(tiny_source: Path, tmp_path: Path):
    out = tmp_path / "out"
    ok = invoke("--source", tiny_source, "--out", out, "--policy", "fixed", "--splits", "test_seen", "--workers", "1",
                "--quiet")
    assert ok.exit_code == 0, ok.output
    assert "fixed: SR   0.00  OSR   0.00  SPL   0.00" in ok.stdout and "(1 scored, 1 flown, 0 reused, 0 error)" in ok.stdout
    one_error_line(invoke("--source", tiny_source, "--out", out, "--policy", "fixed", "--splits", "test_seen",
                          "--control", "release", "--quiet"), f"{out / 'fixed'} holds results of another configuration")
    forced = invoke("--source", tiny_source, "--out", out, "--policy", "fixed", "--splits", "test_seen", "--control",
                    "release", "--force", "--workers", "1", "--quiet")
    assert forced.exit_code == 0 and "(1 scored, 1 flown, 0 reused, 0 error)" in forced.stdout
    assert json.loads((out / "fixed" / "eval.json").read_text())["config"]["control"] == "release"


def test_an_episode_in_error_exits_1(tiny_source: Path, tmp_path: Path, monkeypatch):
    def lost(*args, **kwargs):
        raise SimulatorLost("the AirSim server at 127.0.0.1:9 stopped answering (test)")

    monkeypatch.setattr(evaluation, "fly", lost)
    r = invoke("--source", tiny_source, "--out", tmp_path / "out", "--policy", "hint", "--splits", "test_seen",
               "--workers", "1", "--quiet")  # in this process, where the patch applies
    assert r.exit_code == 1 and "Traceback" not in r.output
    assert r.stderr.splitlines() == [f"error: 1 episode(s) ended in error (see {tmp_path / 'out' / 'report.md'}); "
                                     "rerun to fly them again"]
    assert "(0 scored, 1 flown, 0 reused, 1 error)" in r.stdout


def test_rrd_recordings_verify(tiny_source: Path, tmp_path: Path):
    r = invoke("--source", tiny_source, "--out", tmp_path / "out", "--policy", "expert", "--splits", "test_unseen_map",
               "--rrd", "--workers", "1", "--quiet")
    assert r.exit_code == 0, r.output
    [rrd] = list((tmp_path / "out" / "expert" / "rrd").rglob("*.rrd"))
    row = json.loads(next((tmp_path / "out" / "expert" / "episodes").rglob("*.json")).read_text())["row"]
    assert rrd == tmp_path / "out" / "expert" / "rrd" / row["map"] / f"{row['uuid']}.rrd"
    entities: dict[str, int] = {}
    for chunk in RrdReader(rrd).stream():
        entities[str(chunk.entity_path)] = entities.get(str(chunk.entity_path), 0) + chunk.num_rows
    assert {"/episode/mosaic", "/episode/prompt", "/episode/action", "/episode/path", "/episode/target"} <= set(entities)
    assert entities["/episode/action"] == entities["/episode/mosaic"] == row["steps"]
    exe = shutil.which("rerun", path=str(Path(sys.executable).parent)) or shutil.which("rerun")
    if exe is None:
        pytest.skip("the rerun command is not installed")
    res = subprocess.run([exe, "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
