"""The `aerialvla-data` command line on a small dataset: exit codes and what it prints.

Expected failures exit 2 with one `error: ...` line and no traceback; `validate` exits 1 on a
mismatch and names the file.
"""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import pytest
from cli_errors import one_error_line
from factory import write_trajectory
from typer.testing import CliRunner

from aerialvla.cli import app

CONFIG = {"ingest": {"image_size": [64, 64]}, "mosaic": {"size": 56}, "shards": {"frames_per_shard": 8}}
WIDE = {"COLUMNS": "250", "TERM": "dumb", "NO_COLOR": "1"}  # help text unwrapped and uncoloured


def invoke(*args: str):
    return CliRunner().invoke(app, [str(a) for a in args], env=WIDE)


def dataset(root: Path) -> None:
    write_trajectory(root, "MapA", "ahead")  # kept
    write_trajectory(root, "MapA", "clear", target=(5.0, 80.0, 0.0))  # 5 dropped lateral_clear, its LAND frame kept
    write_trajectory(root, "MapA", "near", target=(5.0, -80.0, 0.0), left_depth_m=10.0)  # 5 evasions
    broken = write_trajectory(root, "MapB", "broken")
    (broken / "frontcamera" / "000010.png").write_bytes(b"")  # 1 quarantined (bad_image)


@pytest.fixture(scope="module")
def curated(tmp_path_factory) -> dict:
    base = tmp_path_factory.mktemp("cli")
    src, out, cards, cfg = base / "flights", base / "run", base / "cards", base / "cfg.json"
    dataset(src)
    cfg.write_text(json.dumps(CONFIG))
    result = invoke("curate", "--source", src, "--out", out, "--config", cfg, "--card-dir", cards, "--workers", "1", "--quiet")
    return {"base": base, "src": src, "out": out, "cards": cards, "cfg": cfg, "result": result}


def test_curate_exits_0_and_prints_the_totals(curated) -> None:
    r = curated["result"]
    assert r.exit_code == 0, r.output
    lines = r.stderr.splitlines()
    assert "frames in 24: kept 18, dropped 5 (geofilter 20.83% of input, 5 evasions kept), quarantined 1" in lines
    # the source as given (an absolute path here): only its name is recorded
    assert lines[0] == f"curating flights -> {curated['out']} (preset paper, 1 worker(s))"
    assert [ln.split()[0] for ln in lines[1:7]] == ["ingest", "mosaic", "hints", "geofilter", "binning", "shards"]
    assert "out: bad_image 1" in lines[1] and "out: lateral_clear 5" in lines[4]
    assert lines[-1].startswith(f"shards: 6 files in {curated['out'] / 'shards'}; ledger {curated['out'] / 'ledger.parquet'}; data card ")
    assert (curated["cards"] / "flights" / "README.md").is_file()
    manifest = json.loads((curated["out"] / "manifest.json").read_text())
    assert manifest["dataset"] == {"name": "flights", "source": "flights", "license": "unknown", "splits": None,
                                   "spawn_areas": None}
    t = manifest["totals"]
    assert (t["in"], t["kept"], t["dropped"], t["quarantined"]) == (24, 18, 5, 1)


def test_curate_again_skips_everything(curated) -> None:
    c = curated
    r = invoke("curate", "--source", c["src"], "--out", c["out"], "--config", c["cfg"], "--card-dir", c["cards"], "--workers", "1", "--quiet")
    assert r.exit_code == 0, r.output
    stage_lines = r.stderr.splitlines()[1:7]
    assert stage_lines[0].endswith("(up to date, skipped)")
    assert all(ln.endswith("(up to date, skipped)") for ln in stage_lines[1:]), stage_lines


def test_manifest_follows_the_run_contract(curated) -> None:
    """The keys and shapes tmp/briefs/run_contract.md promises the audit and format helpers."""
    import pyarrow.parquet as pq

    out = curated["out"]
    m = json.loads((out / "manifest.json").read_text())
    assert m["manifest_version"] == 2 and len(m["code_fingerprint"]) == 16
    assert set(m["toolkit"]) == {"name", "version"} and m["toolkit"]["name"] == "aerialvla-data"
    assert m["preset"] == "paper" and isinstance(m["config_hash"], str) and m["config"]["preset"] == "paper"
    assert list(m["stages"]) == sorted(["ingest", "mosaic", "hints", "geofilter", "binning", "shards"])
    assert m["stage_order"] == ["ingest", "mosaic", "hints", "geofilter", "binning", "shards"]
    for stage in m["stages"].values():
        assert set(stage) == {"counts", "config_hash", "input_hash", "code_fingerprint"}
        assert set(stage["counts"]) == {"in", "kept", "dropped", "quarantined"}
    assert set(m["bins"]) == {"dx", "dz", "dpsi"} and all(len(v) == 99 for v in m["bins"].values())
    assert sum(m["bins"]["dx"]) == 18
    assert set(m["clips"]) == {"dx", "dz", "dpsi"} and all(set(v) == {"low", "high"} for v in m["clips"].values())
    assert {"candidates", "dropped", "evasions", "drop_percent_of_input", "yaw_rate_source", "yaw_rate_eps_rad_s",
            "depth_threshold_m", "region"} <= set(m["geofilter"])
    assert m["land_count"] == 4  # every trajectory with kept frames keeps its LAND frame
    assert sum(m["hints"].values()) == 23
    for rec in m["shards"]:
        assert set(rec) == {"path", "format", "split", "rows", "sha256", "bytes"}
    assert [r["rows"] for r in m["shards"]] == [8, 8, 8, 8, 2, 2]
    assert sum(pq.ParquetFile(out / r["path"]).metadata.num_rows for r in m["shards"] if r["format"] == "parquet") == 18


def test_manifest_totals_count_trajectories(curated) -> None:
    m = json.loads((curated["out"] / "manifest.json").read_text())
    assert m["totals"] == {"in": 24, "kept": 18, "dropped": 5, "quarantined": 1, "trajectories": 4}


def test_manifest_splits_count_trajectories_and_frames(curated) -> None:
    import pyarrow.parquet as pq

    out = curated["out"]
    m = json.loads((out / "manifest.json").read_text())
    in_shards = {t for r in m["shards"] if r["format"] == "parquet"
                 for t in pq.read_table(out / r["path"], columns=["traj_id"]).column("traj_id").to_pylist()}
    assert len(in_shards) == 4  # MapA/clear keeps only its LAND frame
    assert m["splits"] == {"train": {"trajectories": 4, "frames": 18}}


def test_ledger_and_trajectories_follow_the_run_contract(curated) -> None:
    import polars as pl

    ledger = pl.read_parquet(curated["out"] / "ledger.parquet")
    assert list(ledger.schema.items()) == [
        ("traj_id", pl.String), ("frame", pl.Int64), ("map", pl.String), ("uuid", pl.String), ("split", pl.String),
        ("terminal", pl.Boolean), ("yaw_rate_step", pl.Float64), ("yaw_rate_imu", pl.Float64), ("status", pl.String),
        ("stage", pl.String), ("reason", pl.String), ("detail", pl.String), ("bearing_deg", pl.Float64),
        ("hint", pl.String), ("yaw_rate", pl.Float64), ("candidate", pl.Boolean), ("side", pl.String),
        ("min_lateral_depth_m", pl.Float64), ("evasion", pl.Boolean), ("explanation", pl.String), ("shard", pl.String)]
    assert ledger.height == 24
    trajectories = pl.read_parquet(curated["out"] / "trajectories.parquet")
    assert {"status", "reason", "n_frames", "split", "difficulty", "gt_path_length_m", "map", "uuid", "traj_id"} <= set(trajectories.columns)
    assert trajectories.get_column("traj_id").to_list() == ["MapA/ahead", "MapA/clear", "MapA/near", "MapB/broken"]


def test_validate_ok(curated) -> None:
    r = invoke("validate", curated["out"])
    assert r.exit_code == 0, r.output
    assert r.stdout == f"ok: 6 shard(s) re-hashed, 18 kept frames reconciled in {curated['out']}\n"


@pytest.mark.parametrize("shard", ["shards/parquet/train/shard-00001.parquet", "shards/mcap/train/shard-00002.mcap"])
def test_validate_names_a_corrupted_shard(curated, tmp_path: Path, shard: str) -> None:
    run = tmp_path / "run"
    shutil.copytree(curated["out"], run)
    path = run / shard
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    r = invoke("validate", run)
    assert r.exit_code == 1
    fails = [ln for ln in r.stderr.splitlines() if ln.startswith("FAIL ")]
    assert len(fails) == 1 and fails[0].startswith(f"FAIL {shard}: sha256 "), r.stderr
    assert r.stderr.splitlines()[-1] == f"1 problem(s) in {run}"


@pytest.mark.parametrize("what, needle", [("missing", "does not exist"), ("file", "is a file, not a run folder"),
                                           ("empty", "holds no manifest.json")])
def test_validate_of_no_run_folder_exits_2(tmp_path: Path, what: str, needle: str) -> None:
    """Bad input (exit 2), not a run that fails validation (exit 1)."""
    run = tmp_path / "run"
    if what == "file":
        run.write_text("x")
    elif what == "empty":
        run.mkdir()
    one_error_line(invoke("validate", run), str(run), needle)


def truncated_ledger_copy(curated, tmp_path: Path) -> Path:
    run = tmp_path / "run"
    shutil.copytree(curated["out"], run)
    ledger = run / "ledger.parquet"
    ledger.write_bytes(ledger.read_bytes()[:-8])  # the footer is gone
    return run


def test_validate_names_a_truncated_ledger(curated, tmp_path: Path) -> None:
    run = truncated_ledger_copy(curated, tmp_path)
    r = invoke("validate", run)
    assert r.exit_code == 1 and "Traceback" not in r.output
    assert r.stderr.splitlines() == [f"FAIL {run / 'ledger.parquet'} cannot be read (parquet: File out of specification: "
                                     "The file must end with PAR1 or PARE): curate the run again", f"1 problem(s) in {run}"]


def test_viz_and_card_of_a_truncated_ledger_exit_2_writing_nothing(curated, tmp_path: Path) -> None:
    run = truncated_ledger_copy(curated, tmp_path)
    before = sorted(p.relative_to(run) for p in run.rglob("*"))
    one_error_line(invoke("viz", run, "--source", curated["src"]), f"{run / 'ledger.parquet'} cannot be read")
    one_error_line(invoke("card", run, "--card-dir", tmp_path / "cards"), f"{run / 'ledger.parquet'} cannot be read")
    assert sorted(p.relative_to(run) for p in run.rglob("*")) == before and not (tmp_path / "cards").exists()


def test_viz_of_a_source_without_the_runs_trajectories_exits_2(curated, tmp_path: Path) -> None:
    (tmp_path / "empty").mkdir()
    one_error_line(invoke("viz", curated["out"], "--source", tmp_path / "empty", "--out", tmp_path / "g.rrd"),
                   f"the source {tmp_path / 'empty'} holds none of the run's trajectories")
    assert not (tmp_path / "g.rrd").exists()


# Each command given an output path of the wrong kind (FILE where a folder goes, DIR where a
# file goes); upper-case words stand for paths.
WRONG_OUTPUTS = {
    "curate --out FILE": ("curate --source SRC --out FILE --config CFG --card-dir CARDS --quiet",
                          "--out FILE is a file, not a folder"),
    "curate --out FILE/run": ("curate --source SRC --out FILE/run --config CFG --card-dir CARDS --quiet",
                              "--out FILE/run cannot be made: FILE is not a folder"),
    "curate --card-dir FILE": ("curate --source SRC --out RUN --config CFG --card-dir FILE --quiet",
                               "--card-dir FILE/flights cannot be made: FILE is not a folder"),
    "stage ingest --out FILE": ("stage ingest --source SRC --out FILE --config CFG --quiet",
                                "--out FILE is a file, not a folder"),
    "card --card-dir FILE": ("card DONE --card-dir FILE", "--card-dir FILE is a file, not a folder"),
    "simulate --out FILE": ("simulate --out FILE --episodes 1 --quiet", "--out FILE is a file, not a folder"),
    "eval --out FILE": ("eval --policy fixed --source SRC --out FILE --quiet", "--out FILE is a file, not a folder"),
    "viz --out DIR": ("viz DONE --source SRC --out DIR", "--out DIR is a folder, not a file"),
}


@pytest.mark.parametrize("case", list(WRONG_OUTPUTS))
def test_an_output_of_the_wrong_kind_exits_2_before_any_work(curated, tmp_path: Path, case: str) -> None:
    (tmp_path / "FILE").write_text("x")
    (tmp_path / "DIR").mkdir()
    paths = {"SRC": str(curated["src"]), "CFG": str(curated["cfg"]), "DONE": str(curated["out"]),
             "CARDS": str(tmp_path / "cards"), "RUN": str(tmp_path / "run"), "FILE": str(tmp_path / "FILE"),
             "DIR": str(tmp_path / "DIR")}

    def fill(text: str) -> str:
        return " ".join("/".join(paths.get(part, part) for part in word.split("/")) for word in text.split(" "))

    command, message = WRONG_OUTPUTS[case]
    one_error_line(invoke(*fill(command).split(" ")), fill(message))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["DIR", "FILE"] and not any((tmp_path / "DIR").iterdir())
    assert (tmp_path / "FILE").read_text() == "x"


def test_eval_with_a_file_where_a_policy_folder_goes_exits_2_writing_nothing(curated, tmp_path: Path) -> None:
    out = tmp_path / "eval"
    out.mkdir()
    (out / "hint").write_text("x")  # once: NotADirectoryError after `fixed`'s folder was written
    r = invoke("eval", "--policy", "fixed", "--policy", "hint", "--source", curated["src"], "--out", out, "--quiet")
    one_error_line(r, f"{out / 'hint'} is a file, not a folder")
    assert [p.name for p in out.iterdir()] == ["hint"] and (out / "hint").read_text() == "x"


def test_stage_before_its_upstream_exits_2_naming_it(curated, tmp_path: Path) -> None:
    r = invoke("stage", "mosaic", "--source", curated["src"], "--out", tmp_path / "fresh", "--config", curated["cfg"], "--quiet")
    one_error_line(r, "'mosaic'", "'ingest'")


def test_stage_ingest_alone_then_mosaic(curated, tmp_path: Path) -> None:
    out = tmp_path / "staged"
    common = ["--source", curated["src"], "--out", out, "--config", curated["cfg"], "--workers", "1", "--quiet"]
    assert invoke("stage", "ingest", *common).exit_code == 0
    assert (out / "stages" / "ingest" / "_SUCCESS").is_file()
    r = invoke("stage", "mosaic", *common)
    assert r.exit_code == 0, r.output
    assert (out / "stages" / "mosaic" / "_SUCCESS").is_file() and not (out / "manifest.json").exists()


def test_curate_missing_source_exits_2_with_one_line(tmp_path: Path) -> None:
    r = invoke("curate", "--source", "/nonexistent", "--out", tmp_path / "o", "--card-dir", tmp_path / "c", "--quiet")
    one_error_line(r, "/nonexistent", "does not exist")
    assert not (tmp_path / "o").exists()


def test_curate_missing_splits_folder_exits_2(curated, tmp_path: Path) -> None:
    r = invoke("curate", "--source", curated["src"], "--out", tmp_path / "o", "--splits", tmp_path / "nosplits",
               "--card-dir", tmp_path / "c", "--quiet")
    one_error_line(r, "splits folder", "does not exist")


def test_curate_splits_that_is_a_file_exits_2(curated, tmp_path: Path) -> None:
    (tmp_path / "splits.txt").write_text("x")
    r = invoke("curate", "--source", curated["src"], "--out", tmp_path / "o", "--splits", tmp_path / "splits.txt",
               "--card-dir", tmp_path / "c", "--quiet")
    one_error_line(r, f"splits folder {tmp_path / 'splits.txt'} is not a folder")
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("command", ["card", "viz"])
def test_commands_reading_a_run_exit_2_on_a_folder_that_is_no_run(tmp_path: Path, command: str) -> None:
    one_error_line(invoke(command, tmp_path), "manifest.json")


def test_curate_source_without_trajectories_exits_2(tmp_path: Path) -> None:
    (tmp_path / "empty" / "MapA").mkdir(parents=True)
    r = invoke("curate", "--source", tmp_path / "empty", "--out", tmp_path / "o", "--card-dir", tmp_path / "c", "--quiet")
    one_error_line(r, "no <Map>/<uuid>/ trajectory folders")


@pytest.mark.parametrize("config, needles", [
    ({"bogus": 1}, ["unknown config key 'bogus'"]),
    ({"shards": {"frames_per_shard": 8, "bogus": True}}, ["unknown config key 'shards.bogus'"]),
    ({"shards": {"frames_per_shard": 0}}, ["shards.frames_per_shard must be a positive integer"]),
    ({"preset": "nope"}, ["unknown preset 'nope'"]),
    ({"geofilter": {"region": [0.5, 0.5, 0.0, 1.0]}}, ["geofilter.region"]),
    ({"geofilter": {"bearing_threshold_deg": math.nan}}, ["geofilter.bearing_threshold_deg must be a finite number in [0, 180], got nan"]),
    ({"geofilter": {"depth_threshold_m": math.nan}}, ["geofilter.depth_threshold_m must be a finite number in [0, 100], got nan"]),
])
def test_bad_config_exits_2_with_one_line(curated, tmp_path: Path, config: dict, needles: list[str]) -> None:
    cfg = tmp_path / "bad.json"
    cfg.write_text(json.dumps(config))
    r = invoke("curate", "--source", curated["src"], "--out", tmp_path / "o", "--config", cfg, "--card-dir", tmp_path / "c", "--quiet")
    one_error_line(r, *needles)
    assert not (tmp_path / "o").exists()


def test_unparsable_config_exits_2(curated, tmp_path: Path) -> None:
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[shards\nframes_per_shard = 8\n")
    r = invoke("curate", "--source", curated["src"], "--out", tmp_path / "o", "--config", cfg, "--card-dir", tmp_path / "c", "--quiet")
    one_error_line(r, "does not parse")
    r = invoke("curate", "--source", curated["src"], "--out", tmp_path / "o", "--config", tmp_path / "missing.toml",
               "--card-dir", tmp_path / "c", "--quiet")
    one_error_line(r, "cannot read config")


def test_inspect_produced_shards(curated) -> None:
    out = curated["out"]
    for shard, needle in (("shards/mcap/train/shard-00000.mcap", "/camera/mosaic"), ("shards/parquet/train/shard-00000.parquet", "action_text")):
        r = invoke("inspect", out / shard)
        assert r.exit_code == 0, r.output
        assert needle in r.stdout
        r = invoke("inspect", out / shard, "--frame", "0", "--json")
        assert r.exit_code == 0, r.output
        frame = json.loads(r.stdout)
        assert (frame["frame"], frame["frames"], frame["labels"]["traj_id"]) == (0, 8, "MapA/ahead")


def test_a_bad_preset_fails_before_the_default_source_is_simulated(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)  # the default source would be simulated into ./data/embedded
    one_error_line(invoke("curate", "--preset", "fast", "--quiet"), "unknown preset 'fast'")
    cfg = tmp_path / "bad.json"
    cfg.write_text(json.dumps({"geofilter": {"yaw_rate_source": "gyro"}}))
    one_error_line(invoke("curate", "--config", cfg, "--quiet"), "geofilter.yaw_rate_source")
    assert not (tmp_path / "data").exists() and not (tmp_path / "runs").exists()


def test_license_and_relative_source_reach_manifest_and_card(curated, tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(curated["base"])
    r = invoke("curate", "--source", "flights", "--out", tmp_path / "run", "--config", curated["cfg"],
               "--card-dir", tmp_path / "cards", "--license", "cc-by-4.0", "--workers", "1", "--quiet")
    assert r.exit_code == 0, r.output
    m = json.loads((tmp_path / "run" / "manifest.json").read_text())
    assert m["dataset"]["license"] == "cc-by-4.0" and m["dataset"]["source"] == "flights"
    card = (tmp_path / "cards" / "flights" / "README.md").read_text()
    assert card.startswith('---\nlicense: "cc-by-4.0"\n')
    # no path of this machine anywhere in what a user would share
    base = str(curated["base"].resolve())
    assert base not in card and base not in (tmp_path / "run" / "manifest.json").read_text()
    one_error_line(invoke("curate", "--source", "flights", "--out", tmp_path / "x", "--license", "CC BY", "--quiet"),
                   "dataset.license")


def test_inspect_missing_file_exits_2(tmp_path: Path) -> None:
    one_error_line(invoke("inspect", tmp_path / "nope.mcap"), "no such file")


HELP = {
    ("curate",): ["--source", "--out", "--config", "--preset", "--workers", "--splits", "--spawn-areas", "--license",
                  "--card-dir", "--executor", "--ray-address", "--ray-retries", "--ray-timeout", "--ray-root", "--quiet"],
    ("validate",): ["RUN"],
    ("inspect",): ["FILE", "--frame", "--export", "--json"],
    ("viz",): ["RUN", "--out", "--max-frames", "--source"],
    ("card",): ["RUN", "--card-dir"],
    ("version",): [],
    ("stage",): ["ingest", "mosaic", "hints", "geofilter", "binning", "shards"],
    **{("stage", s): ["--source", "--out", "--config", "--preset", "--workers", "--splits", "--spawn-areas", "--executor",
                      "--ray-address", "--ray-retries", "--ray-timeout", "--ray-root", "--quiet"]
       for s in ("ingest", "mosaic", "hints", "geofilter", "binning", "shards")},
}


@pytest.mark.parametrize("command", list(HELP), ids=" ".join)
def test_help(command: tuple[str, ...]) -> None:
    r = invoke(*command, "--help")
    assert r.exit_code == 0, r.output
    usage = next(ln for ln in r.stdout.splitlines() if "Usage:" in ln)
    for option in HELP[command]:
        if option.isupper():  # an argument: named in the usage line (typer's casing varies)
            assert option.lower() in usage.lower(), (command, usage)
        else:
            assert option in r.stdout, (command, option)


def test_top_level_help_lists_every_command() -> None:
    r = invoke("--help")
    assert r.exit_code == 0
    for command in ("curate", "inspect", "validate", "viz", "card", "version", "stage"):
        assert command in r.stdout


def test_spawn_areas_snap_the_target_as_the_benchmark_does(tmp_path) -> None:
    # The table's box min + (1, 1, 0.5) nearest mark.json's target (100, 50, 0) is entry 1's
    # (99, 49, 0.5); its object at (104, 52, -0.5) becomes the target; MapB has no table.
    src = tmp_path / "src"
    write_trajectory(src, "MapA", "snapped")
    write_trajectory(src, "MapB", "plain")
    far = [0, 0, 0, 1, 1, 1, 0, 0, 0, 101.0, 51.0, 0.0, 1, 0, 0, 0, "SM_A", 1.0]
    near = [98, 48, 0, 100, 50, 1, 0, 0, 0, 104.0, 52.0, -0.5, 1, 0, 0, 0, "SM_B", 1.0]
    table = tmp_path / "map_spawnarea_info.json"
    table.write_text(json.dumps({"MapA": [far, near]}))
    cfg = tmp_path / "cfg.json"
    cfg.write_text(json.dumps(CONFIG))
    out = tmp_path / "run"
    r = invoke("curate", "--source", src, "--out", out, "--config", cfg, "--spawn-areas", table,
               "--card-dir", tmp_path / "cards", "--workers", "1", "--quiet")
    assert r.exit_code == 0, r.output
    import polars as pl

    rows = pl.read_parquet(out / "shards" / "parquet" / "train" / "shard-00000.parquet", columns=["traj_id", "target"])
    targets = {t: tuple(v) for t, v in zip(rows["traj_id"].to_list(), rows["target"].to_list())}
    assert targets == {"MapA/snapped": (104.0, 52.0, -0.5), "MapB/plain": (100.0, 50.0, 0.0)}
