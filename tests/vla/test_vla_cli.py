"""`aerialvla-data train`: bad input is one `error:` line and exit 2, nothing lost; a finished run
is reported, not retrained."""

import json
import shutil

import pytest
from cli_errors import one_error_line
from typer.testing import CliRunner
from vla_factory import TINY, rewrite_action_text

from aerialvla.cli import app

WIDE = {"COLUMNS": "250", "TERM": "dumb", "NO_COLOR": "1"}


def invoke(*args):
    return CliRunner().invoke(app, [str(a) for a in args], env=WIDE)


def _error_line(result):
    assert result.exit_code == 2, result.output
    lines = [x for x in result.output.splitlines() if x.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), result.output
    assert "Traceback" not in result.output
    return lines[0]


@pytest.fixture(scope="module")
def tiny_cfg(tmp_path_factory):
    path = tmp_path_factory.mktemp("cfg") / "tiny.json"
    path.write_text(json.dumps({**TINY, "epochs": 2.0}))
    return path


def test_a_finished_run_is_reported_with_its_figures(trained, tiny_run, tiny_cfg):
    r = invoke("train", "--run", tiny_run, "--out", trained, "--config", tiny_cfg, "--quiet", "--workers", 1)
    assert r.exit_code == 0, r.output
    assert "already holds this finished run" in r.output and "val: dx exact" in r.output
    assert "mirrored hint flips" in r.output


def test_bad_input(trained, tiny_run, tiny_cfg, tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    line = _error_line(invoke("train", "--run", empty, "--out", tmp_path / "o1", "--config", tiny_cfg, "--quiet"))
    assert "manifest.json is missing" in line and "is not a completed run" in line
    bad = tmp_path / "bad"
    shutil.copytree(tiny_run, bad)
    rewrite_action_text(bad, "shards/parquet/train/shard-00000.parquet", 2, "7 7 7")
    line = _error_line(invoke("train", "--run", bad, "--out", tmp_path / "o2", "--config", tiny_cfg, "--quiet"))
    assert "row 2 has action text '7 7 7', not of the form" in line
    line = _error_line(invoke("train", "--run", tiny_run, "--out", trained, "--config", tiny_cfg, "--epochs", 3, "--quiet"))
    assert "holds another training run (different config)" in line and "--force" in line
    line = _error_line(invoke("train", "--run", tiny_run, "--out", trained, "--config", tiny_cfg, "--seed", 5, "--resume",
                              "--quiet"))
    assert "--resume: the run in" in line and "different config" in line
    (tmp_path / "llama").mkdir()
    (tmp_path / "llama" / "config.json").write_text('{"model_type": "llama"}')
    line = _error_line(invoke("train", "--run", tiny_run, "--out", tmp_path / "o3", "--base", tmp_path / "llama", "--quiet"))
    assert "is not a Llava-family checkpoint" in line
    assert "both" in _error_line(invoke("train", "--run", tiny_run, "--epochs", 1, "--minutes", 2))
    assert "--model must be 'compact'" in _error_line(invoke("train", "--run", tiny_run, "--model", "big"))
    (tmp_path / "x.toml").write_text("epoch = 3\n")
    assert "unknown training config key" in _error_line(invoke("train", "--run", tiny_run, "--config", tmp_path / "x.toml"))
    assert json.loads((trained / "run.json").read_text())["complete"]  # nothing lost
    assert not (tmp_path / "o1").exists() and not (tmp_path / "o3").exists()


def test_help_names_every_option():
    r = invoke("train", "--help")
    assert r.exit_code == 0
    for opt in ("--run", "--out", "--model", "--base", "--config", "--epochs", "--minutes", "--batch-size", "--seed",
                "--resume", "--force", "--workers", "--quiet"):
        assert opt in r.output, opt


@pytest.mark.parametrize("toml, message", [
    ("lr = nan\n", "lr must be a finite number > 0, got nan"),
    ("lm_heads = 5\n", "lm_hidden (192) must be a multiple of lm_heads (5) with an even head size"),
])
def test_a_bad_training_config_is_refused_before_any_work(tiny_run, tmp_path, toml, message):
    (tmp_path / "bad.toml").write_text(toml)
    one_error_line(invoke("train", "--run", tiny_run, "--out", tmp_path / "o", "--config", tmp_path / "bad.toml",
                          "--quiet"), message)
    assert not (tmp_path / "o").exists()  # no features extracted, no half-made run to --resume


def test_a_run_given_twice_is_refused(tiny_run, tmp_path):
    one_error_line(invoke("train", "--run", tiny_run, "--run", tiny_run, "--out", tmp_path / "o", "--quiet"),
                   f"run {tiny_run} is given twice")
    assert not (tmp_path / "o").exists()


def test_a_truncated_ledger_is_one_line(tiny_run, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(tiny_run, run)
    ledger = run / "ledger.parquet"
    ledger.write_bytes(ledger.read_bytes()[:-8])
    one_error_line(invoke("train", "--run", run, "--out", tmp_path / "o", "--quiet"),
                   f"{run} is not a usable curated run: {ledger} cannot be read (")
    assert not (tmp_path / "o").exists()
