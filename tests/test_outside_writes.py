"""Nothing is written, or read, outside the folder a command was given: map names and dataset names
are names (one path component), and every shard path a manifest names stays inside its run."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest
from cli_errors import one_error_line
from curated_run import curate, write_source
from factory import test_config as small_config
from typer.testing import CliRunner

from aerialvla.cli import app
from aerialvla.formats.run_manifest import run_file
from aerialvla.kernel.errors import ManifestError
from aerialvla.sim.maps import MapNameError, build_world, check_map_name
from aerialvla.tools.validate import validate_run

WIDE = {"COLUMNS": "250", "TERM": "dumb", "NO_COLOR": "1"}


def invoke(*args):
    return CliRunner().invoke(app, [str(a) for a in args], env=WIDE)


def files_under(root: Path) -> list[str]:
    return sorted(p.relative_to(root).as_posix() for p in root.rglob("*"))


@pytest.fixture(scope="module")
def curated(tmp_path_factory) -> Path:
    """A curated run (tests copy it before changing it)."""
    return curate(tmp_path_factory.mktemp("curated"))


# Each has a style word, so only the name rule stands between it and a world built and written.
BAD_MAP_NAMES = ["../../EscapedCity", "ABSOLUTE/AbsoluteTown", "..\\SlashTown", ".HiddenPark", "Old City", "",
                 "..", "City/../Blocks"]


@pytest.mark.parametrize("name", BAD_MAP_NAMES)
def test_simulate_refuses_a_map_name_that_is_a_path_writing_nothing(name, tmp_path):
    work = tmp_path / "a" / "b"
    work.mkdir(parents=True)
    name = name.replace("ABSOLUTE", str(tmp_path / "abs"))
    one_error_line(invoke("simulate", "--out", work / "out", "--maps", name, "--episodes", 1, "--workers", 1, "--quiet"),
                   f"map name {name!r} is not a name")
    assert files_under(tmp_path) == ["a", "a/b"]


def test_dagger_refuses_a_map_name_that_is_a_path(tmp_path):
    one_error_line(invoke("dagger", "--policy", "expert", "--beta", 1, "--out", tmp_path / "out", "--source",
                          tmp_path / "src", "--maps", "../../EscapedCity", "--quiet"),
                   "map name '../../EscapedCity' is not a name")
    assert files_under(tmp_path) == []


def test_one_rule_for_map_names_wherever_they_enter():
    for good in ("CityBlocks", "Carla_Town03", "NewYorkCity", "Map-2.v1", "ModularPark"):
        assert check_map_name(good) == good
    for bad in [*BAD_MAP_NAMES, "/abs/City", None, 3, "City\n"]:
        with pytest.raises(MapNameError, match=r"is not a name"):
            check_map_name(bad)
    with pytest.raises(MapNameError):  # `sim serve --map` and the evaluation's servers build worlds by name
        build_world("../CityBlocks")


def test_curate_refuses_a_dataset_name_that_is_a_path_writing_nothing(tmp_path):
    write_source(tmp_path / "src")
    (tmp_path / "cfg.json").write_text(json.dumps(small_config(name="../../escaped")))
    before = files_under(tmp_path)
    one_error_line(invoke("curate", "--source", tmp_path / "src", "--out", tmp_path / "out", "--config",
                          tmp_path / "cfg.json", "--card-dir", tmp_path / "x" / "cards", "--workers", 1, "--quiet"),
                   "dataset name '../../escaped' must be one folder name")
    assert files_under(tmp_path) == before


@pytest.mark.parametrize("name", ["../../escaped", "..", "a/b", ""])
def test_card_refuses_a_manifest_dataset_name_that_is_a_path(curated, tmp_path, monkeypatch, name):
    run = tmp_path / "run"
    shutil.copytree(curated, run)
    manifest = json.loads((run / "manifest.json").read_text())
    manifest["dataset"]["name"] = name
    (run / "manifest.json").write_text(json.dumps(manifest))
    work = tmp_path / "a" / "b"
    work.mkdir(parents=True)
    monkeypatch.chdir(work)  # the default card folder is ./data_cards/NAME
    before = files_under(tmp_path)
    one_error_line(invoke("card", run), f"dataset name {name!r} must be one folder name")
    assert files_under(tmp_path) == before


@pytest.fixture()
def escaping(curated, tmp_path) -> tuple[Path, list[str]]:
    """A copy of the run whose manifest names three files outside it (the shard records are kept,
    only their paths changed): `..`, an absolute path and a symlinked folder."""
    run = tmp_path / "run"
    shutil.copytree(curated, run)
    secret = tmp_path / "outside" / "secret.parquet"
    secret.parent.mkdir()
    secret.write_bytes(b"not the run's")
    os.symlink(secret.parent, run / "shards" / "elsewhere")
    paths = ["../outside/secret.parquet", str(secret), "shards/elsewhere/secret.parquet"]
    manifest = json.loads((run / "manifest.json").read_text())
    for rec, path in zip(manifest["shards"], paths):
        rec["path"] = path
    (run / "manifest.json").write_text(json.dumps(manifest))
    return run, paths


def test_validate_fails_on_manifest_paths_outside_the_run_without_reading_them(escaping):
    run, paths = escaping
    problems, _ = validate_run(run)
    for path in paths:
        assert f"{run / 'manifest.json'} names {path!r}, a path outside the run folder" in problems
        # the file is not opened: no size, hash or schema of it (the ledger check still counts its rows)
        assert not any(p.startswith(f"{path}:") and "ledger places" not in p for p in problems), problems
    result = invoke("validate", run)
    assert result.exit_code == 1 and "a path outside the run folder" in result.output


def test_every_reader_of_shard_paths_refuses_one_outside_the_run(escaping, tmp_path):
    run, paths = escaping
    for path in paths:
        with pytest.raises(ManifestError, match=r"a path outside the run folder"):
            run_file(run, path)
    assert run_file(run, "shards/parquet/train/shard-00000.parquet") == run / "shards/parquet/train/shard-00000.parquet"
    one_error_line(invoke("export", "lerobot", run, "--out", tmp_path / "export", "--quiet"),
                   "a path outside the run folder")
    assert not (tmp_path / "export").exists()
