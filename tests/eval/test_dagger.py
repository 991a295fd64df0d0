"""DAgger rounds: who flies, what is labelled, what is recorded, what the curation makes of it,
and that nothing the evaluation scores is ever flown."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import pytest
from evalkit import SEED, TINY

from aerialvla.eval.dagger import (
    DAGGER_FILE,
    DaggerOptions,
    RoundMismatch,
    RoundSettings,
    check_episodes,
    collect,
    dagger_uuid,
)
from aerialvla.eval.episodes import select_episodes
from aerialvla.formats.traveluav.layout import CAMERAS, EXPERT_LABELS_FILE, LOG_DIR, depth_dir
from aerialvla.formats.traveluav.reader import read_expert_labels
from aerialvla.kernel.actions import action_text, preset, quantize
from aerialvla.kernel.errors import ConfigError, LayoutError
from aerialvla.sim import simulate as sim

ARGS = dict(round=1, beta=0.5, seed=3)


def hint_round(out: Path, source: Path, **args: Any) -> DaggerOptions:
    """A round the hint baseline flies (ARGS, overridden by `args`), in this process, without bars."""
    return DaggerOptions("hint", out, source, **{**ARGS, **args}, workers=1, progress=False)


@pytest.fixture(scope="module")
def train_source(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two training episodes of LowTown (indices 0 and 1), no images: what a round flies."""
    out = tmp_path_factory.mktemp("dagger_source")
    report = sim.simulate(out, ["LowTown"], 2, SEED, 1, progress=False, profile=TINY, splits=("train",), images=False)
    assert len(report.written) == 2
    return out


@pytest.fixture(scope="module")
def round_dir(train_source: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("round") / "r1"
    collect(hint_round(out, train_source))
    return out


def _tree(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def test_round_records_every_state_with_the_expert_label(round_dir: Path, train_source: Path) -> None:
    trajs = sorted((round_dir / "LowTown").iterdir())
    sources = sorted(e.uuid for e in select_episodes(train_source, splits=["train"]))
    assert [t.name for t in trajs] == sorted(dagger_uuid(u, 1) for u in sources)
    for traj in trajs:
        provenance, labels = read_expert_labels(traj)
        assert provenance["round"] == 1 and provenance["beta"] == 0.5 and provenance["seed"] == 3
        assert provenance["parent"] == "hint" and provenance["source_trajectory"].startswith("LowTown/")
        ticks = sorted(labels)
        assert ticks == list(range(0, 5 * len(ticks), 5))  # one labelled state per step
        for cam in CAMERAS:  # every view and its depth at every labelled state
            assert sorted(int(p.stem) for p in (traj / cam).glob("*.png")) == ticks
            assert sorted(int(p.stem) for p in (traj / depth_dir(cam)).glob("*.png")) == ticks
        logs = sorted(int(p.stem) for p in (traj / LOG_DIR).glob("*.json"))
        assert set(ticks) <= set(logs)
        stamps = [json.loads((traj / LOG_DIR / f"{t:06d}.json").read_text())["sensors"]["state"]["timestamp"]
                  for t in logs]
        assert stamps == sorted(set(stamps))  # strictly increasing: the ingest keeps every tick
        actors = {l.actor for l in labels.values()}
        assert actors <= {"expert", "policy"}


def test_a_killed_round_resumes_and_keeps_what_it_recorded(round_dir: Path, train_source: Path) -> None:
    before = _tree(round_dir / "LowTown")
    report = collect(hint_round(round_dir, train_source))
    assert all(o.reused for o in report.outcomes)
    assert _tree(round_dir / "LowTown") == before


def test_another_configuration_is_refused_and_nothing_is_written(round_dir: Path, train_source: Path) -> None:
    held = (round_dir / DAGGER_FILE).read_bytes()
    with pytest.raises(ConfigError, match="another DAgger configuration"):
        collect(hint_round(round_dir, train_source, beta=0.4))
    assert (round_dir / DAGGER_FILE).read_bytes() == held


def test_another_expert_or_recording_is_another_round(round_dir: Path, train_source: Path, tmp_path: Path,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    """The labels come from the expert and the states from the recording: a round made by another
    of either is never resumed into (the make train recipe then records its own cache again)."""
    import aerialvla.eval.expert as expert

    before = _tree(round_dir)
    labeller = json.loads((round_dir / DAGGER_FILE).read_text())["identity"]["labeller"]
    assert labeller["step_m"] == expert.STEP_M
    monkeypatch.setattr(expert, "STEP_M", expert.STEP_M + 1.0)
    with pytest.raises(RoundMismatch, match="another DAgger configuration"):
        collect(hint_round(round_dir, train_source))
    monkeypatch.undo()
    other = tmp_path / "source"  # the same episodes, from a recording.json that says otherwise
    shutil.copytree(train_source, other)
    recording = other / sim.RECORDING_FILE
    recording.write_text(recording.read_text().replace('"seed"', '"seed_"'))
    with pytest.raises(RoundMismatch, match="another DAgger configuration"):
        collect(hint_round(round_dir, other))
    assert _tree(round_dir) == before  # nothing written


@pytest.mark.parametrize("beta", [-0.1, 1.5, float("nan")])
def test_beta_outside_unit_interval_is_refused(beta: float) -> None:
    with pytest.raises(ConfigError, match="beta must be in"):
        RoundSettings(round=1, beta=beta, seed=0, parent="hint", policy="hint", source=".")


def test_beta_one_is_the_expert_alone(train_source: Path, tmp_path: Path) -> None:
    report = collect(hint_round(tmp_path / "r0", train_source, beta=1.0, round=0))
    assert all(o.expert_steps == o.steps for o in report.outcomes)
    assert {o.termination for o in report.outcomes} == {"landed_expert"}


def test_never_a_test_episode_or_an_unseen_map(tiny_source: Path, train_source: Path) -> None:
    """Nothing the evaluation scores is flown: the test splits and the unseen-map style are refused."""
    tests = select_episodes(tiny_source)
    with pytest.raises(ConfigError, match="training episodes only"):
        check_episodes(tests)
    park = [e for e in tests if e.map_name == "ForestPark"]
    from dataclasses import replace

    with pytest.raises(ConfigError, match="unseen-map"):
        check_episodes([replace(park[0], split="train")])
    check_episodes(select_episodes(train_source, splits=["train"]))


def test_curation_takes_the_expert_labels(round_dir: Path, tmp_path: Path) -> None:
    """Shards of a round carry the expert's label for each state (not the motion flown after it)."""
    from typer.testing import CliRunner

    from aerialvla.cli import app

    run = tmp_path / "run"
    result = CliRunner().invoke(app, ["curate", "--source", str(round_dir), "--out", str(run), "--card-dir",
                                      str(tmp_path / "cards"), "--quiet", "--workers", "1"])
    assert result.exit_code == 0, result.output
    shards = pl.read_parquet(sorted((run / "shards" / "parquet").rglob("*.parquet")))
    space = preset("paper")
    for traj in sorted((round_dir / "LowTown").iterdir()):
        _, labels = read_expert_labels(traj)
        rows = shards.filter(pl.col("uuid") == traj.name)
        assert rows.height > 0
        for frame, text in zip(rows.get_column("frame").to_list(), rows.get_column("action_text").to_list()):
            label = labels[frame]
            bins = quantize(np.zeros(3) if label.land else np.array(label.action), space)[0]
            assert text == action_text(bins, label.land)


def test_bad_label_file_quarantines_the_trajectory(round_dir: Path, tmp_path: Path) -> None:
    traj = sorted((round_dir / "LowTown").iterdir())[0]
    bad = tmp_path / "bad"
    import shutil

    shutil.copytree(traj, bad / "LowTown" / traj.name)
    doc = json.loads((bad / "LowTown" / traj.name / EXPERT_LABELS_FILE).read_text())
    doc["frames"][0]["action"] = [0.0, "x", 0.0]
    (bad / "LowTown" / traj.name / EXPERT_LABELS_FILE).write_text(json.dumps(doc))
    with pytest.raises(LayoutError, match="frame 0"):
        read_expert_labels(bad / "LowTown" / traj.name)


@pytest.mark.parametrize("args, needles", [
    (["--beta", "1.5"], ["--beta must be in [0, 1]"]),
    (["--policy", "walk"], ["unknown policy 'walk'"]),
    (["--policy", "expert", "--beta", "0.5"], ["privileged"]),
    (["--control", "wobble"], ["unknown --control"]),
    (["--decode", "sideways"], ["unknown decode rule"]),
    (["--maps", "Atlantis"], ["no training episode on map(s) ['Atlantis']"]),
])
def test_bad_input_is_one_line_and_writes_nothing(train_source: Path, tmp_path: Path, args, needles) -> None:
    from cli_errors import one_error_line
    from typer.testing import CliRunner

    from aerialvla.cli import app

    base = {"--policy": "hint", "--beta": "0.5", "--control": "paper"}
    for flag, value in zip(args[::2], args[1::2]):
        base[flag] = value
    argv = ["dagger", "--out", str(tmp_path / "r"), "--source", str(train_source), "--quiet", "--workers", "1"]
    for flag, value in base.items():
        argv += [flag, value]
    one_error_line(CliRunner().invoke(app, argv), *needles)
    assert not (tmp_path / "r").exists()


def test_a_test_split_source_is_refused_before_anything_flies(tiny_source: Path, tmp_path: Path) -> None:
    from cli_errors import one_error_line
    from typer.testing import CliRunner

    from aerialvla.cli import app

    result = CliRunner().invoke(app, ["dagger", "--policy", "hint", "--out", str(tmp_path / "r"), "--source",
                                      str(tiny_source), "--quiet", "--workers", "1"])
    one_error_line(result, "no episode of split(s) train")
    assert not (tmp_path / "r").exists()
