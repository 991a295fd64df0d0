"""`aerialvla-data export lerobot` on the command line: what it prints, and one `error:` line with
exit 2 for a run that is incomplete or invalid, an unknown split, or an unusable output."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from cli_errors import one_error_line
from curated_run import curate
from typer.testing import CliRunner

from aerialvla.cli import app

WIDE = {"COLUMNS": "250", "TERM": "dumb", "NO_COLOR": "1"}


def invoke(*args: object):
    return CliRunner().invoke(app, [str(a) for a in args], env=WIDE)


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return curate(tmp_path_factory.mktemp("cli-export"))


def broken_copy(run: Path, tmp_path: Path) -> Path:
    copy = tmp_path / "run"
    shutil.copytree(run, copy, ignore=shutil.ignore_patterns("lerobot*"))
    return copy


def test_export_with_defaults_writes_run_lerobot(run: Path) -> None:
    r = invoke("export", "lerobot", run, "--quiet")
    assert r.exit_code == 0, r.output
    assert r.stdout.splitlines() == [
        f"wrote {run / 'lerobot'}: 3 episodes (train 0:2, test_seen 2:3), 15 frames, 3 tasks, 1 data file(s)",
        f"load with: LeRobotDataset('aerialvla/src', root='{run / 'lerobot'}')",
    ]
    assert json.loads((run / "lerobot" / "meta" / "info.json").read_text())["total_frames"] == 15
    assert invoke("validate", run).exit_code == 0  # an export inside the run leaves the run valid


def test_split_and_repo_id(run: Path, tmp_path: Path) -> None:
    r = invoke("export", "lerobot", run, "--split", "train", "--repo-id", "me/uav-train", "--out", tmp_path / "t", "--quiet")
    assert r.exit_code == 0, r.output
    assert r.stdout.splitlines()[0] == f"wrote {tmp_path / 't'}: 2 episodes (train 0:2), 10 frames, 2 tasks, 1 data file(s)"
    assert "LeRobotDataset('me/uav-train'" in r.stdout
    r = invoke("export", "lerobot", run, "--split", "test_seen", "--quiet")
    assert r.exit_code == 0 and (run / "lerobot-test_seen" / "meta" / "info.json").is_file()


def test_progress_bar_on_stderr(run: Path, tmp_path: Path) -> None:
    r = invoke("export", "lerobot", run, "--out", tmp_path / "p")
    assert r.exit_code == 0, r.output
    assert "export lerobot" in r.stderr and "frame" in r.stderr


def test_help_names_every_option() -> None:
    r = invoke("export", "lerobot", "--help")
    assert r.exit_code == 0
    for option in ("--out", "--repo-id", "--split", "--file-mb", "--quiet"):
        assert option in r.stdout


def test_unknown_split(run: Path, tmp_path: Path) -> None:
    one_error_line(invoke("export", "lerobot", run, "--split", "test_unseen_map", "--out", tmp_path / "x"),
                   "unknown split 'test_unseen_map'", "train, test_seen")


def test_missing_run_folder(tmp_path: Path) -> None:
    one_error_line(invoke("export", "lerobot", tmp_path / "nowhere"), "does not exist")


def test_missing_manifest(run: Path, tmp_path: Path) -> None:
    bad = broken_copy(run, tmp_path)
    (bad / "manifest.json").unlink()
    one_error_line(invoke("export", "lerobot", bad), "not a completed run", "manifest.json is missing")
    assert not (bad / "lerobot").exists()


def test_manifest_without_the_curate_header(run: Path, tmp_path: Path) -> None:
    bad = broken_copy(run, tmp_path)
    m = json.loads((bad / "manifest.json").read_text())
    del m["dataset"]
    (bad / "manifest.json").write_text(json.dumps(m))
    one_error_line(invoke("export", "lerobot", bad), "manifest.json is incomplete or malformed", "dataset")


def test_tampered_shard_fails_validation(run: Path, tmp_path: Path) -> None:
    bad = broken_copy(run, tmp_path)
    with open(bad / "shards" / "parquet" / "train" / "shard-00001.parquet", "ab") as f:
        f.write(b"\0")
    one_error_line(invoke("export", "lerobot", bad), "does not validate", "shard-00001.parquet")
    assert not (bad / "lerobot").exists() and not list(bad.glob(".lerobot*"))


def test_truncated_ledger_fails_validation(run: Path, tmp_path: Path) -> None:
    bad = broken_copy(run, tmp_path)
    ledger = bad / "ledger.parquet"
    ledger.write_bytes(ledger.read_bytes()[:-8])
    one_error_line(invoke("export", "lerobot", bad), "does not validate", f"{ledger} cannot be read (")
    assert not (bad / "lerobot").exists() and not list(bad.glob(".lerobot*"))


def test_missing_shard(run: Path, tmp_path: Path) -> None:
    bad = broken_copy(run, tmp_path)
    (bad / "shards" / "parquet" / "test_seen" / "shard-00000.parquet").unlink()
    one_error_line(invoke("export", "lerobot", bad), "does not validate", "test_seen/shard-00000.parquet: missing")


def test_run_without_kept_frames(run: Path, tmp_path: Path) -> None:
    bad = broken_copy(run, tmp_path)
    # a manifest that lists no shards at all (every frame dropped): nothing to export
    m = json.loads((bad / "manifest.json").read_text())
    m["shards"] = []
    (bad / "manifest.json").write_text(json.dumps(m))
    shutil.rmtree(bad / "shards")
    one_error_line(invoke("export", "lerobot", bad), "has no kept frames to export")


def test_bad_repo_id_and_unusable_out(run: Path, tmp_path: Path) -> None:
    one_error_line(invoke("export", "lerobot", run, "--repo-id", "a/b/c", "--out", tmp_path / "x"), "NAMESPACE/NAME")
    (tmp_path / "file").write_text("x")
    one_error_line(invoke("export", "lerobot", run, "--out", tmp_path / "file"), "is a file")
    one_error_line(invoke("export", "lerobot", run, "--out", run), "would replace the run")
