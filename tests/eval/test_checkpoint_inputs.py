"""A checkpoint records the input settings of the runs it was trained on and the closed loop flies
it with them: the mosaic (size, mode, JPEG quality), the description seed, the action preset.
Runs that disagree on one are refused at training; a --preset contradicting a checkpoint is refused
at evaluation; a checkpoint from before the settings were recorded flies as every checkpoint did."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from cli_errors import one_error_line
from typer.testing import CliRunner
from vla_factory import RUN_CONFIG, TINY, make_run, tiny_config

from aerialvla.cli import app
from aerialvla.eval import dagger
from aerialvla.eval.evaluate import EvalOptions, evaluate
from aerialvla.eval.registry import load_policy
from aerialvla.eval.results import safe_name
from aerialvla.formats.inputs import InputSettings
from aerialvla.formats.traveluav.png import decode_png
from aerialvla.kernel.mosaic import mosaic_jpeg
from aerialvla.kernel.prompt import build_prompt
from aerialvla.kernel.trajectory import choose_description
from aerialvla.policy import Observation, Policy
from aerialvla.sim import simulate as sim
from evalkit import SEED, tree
from evalkit import TINY as TINY_EPISODES

WIDE = {"COLUMNS": "250", "TERM": "dumb", "NO_COLOR": "1"}
# Every input setting away from the default config: another preset (and so its mosaic mode), another
# JPEG quality, another description seed.
CURATED = {**RUN_CONFIG, "preset": "aerovla", "mosaic": {"size": 224, "quality": 80}, "ingest": {"description_seed": 3}}
RECORDED = {"preset": "aerovla", "mosaic.size": 224, "mosaic.mode": "aerovla", "mosaic.quality": 80,
            "ingest.description_seed": 3}


def invoke(*args):
    return CliRunner().invoke(app, [str(a) for a in args], env=WIDE)


@pytest.fixture(scope="module")
def aerovla_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The training tests' tiny source curated with CURATED."""
    return make_run(tmp_path_factory.mktemp("aerovla-run"), CURATED)


@pytest.fixture(scope="module")
def aerovla_checkpoint(aerovla_run: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    from aerialvla.vla.training import train

    out = tmp_path_factory.mktemp("aerovla-train") / "aerovla-train"
    train(tiny_config(), [aerovla_run], out, progress=False)
    return out / "checkpoint"


def recording(policy: Policy) -> list[Observation]:
    """The observations `policy` is given from now on, kept in order."""
    seen: list[Observation] = []
    act = policy.act

    def act_and_keep(observation: Observation) -> str:
        seen.append(observation)
        return act(observation)

    policy.act = act_and_keep  # type: ignore[method-assign]
    return seen


def first_views(out: Path, result) -> tuple[bytes, bytes]:
    """The front and down PNGs the policy saw at its first step, as the evaluation saved them."""
    episode = out / safe_name(result.name) / "results" / result.rows[0]["folder"]
    return (episode / "frontcamera" / "000000.png").read_bytes(), (episode / "downcamera" / "000000.png").read_bytes()


def test_the_checkpoint_records_its_runs_input_settings(aerovla_checkpoint: Path):
    meta = json.loads((aerovla_checkpoint / "aerialvla.json").read_text())
    assert (meta["format_version"], meta["preset"], meta["inputs"]) == (2, "aerovla", RECORDED)
    policy = load_policy(str(aerovla_checkpoint))
    assert policy.inputs == InputSettings("aerovla", 224, "aerovla", 80, 3)
    assert policy.describe()["inputs"] == "recorded by training (its runs' curation config)"
    card = (aerovla_checkpoint.parent / "README.md").read_text()
    assert ("`preset` aerovla, `mosaic.size` 224, `mosaic.mode` aerovla, `mosaic.quality` 80, "
            "`ingest.description_seed` 3.") in card


def test_the_checkpoint_flies_with_its_own_inputs_and_the_baseline_with_the_defaults(aerovla_checkpoint: Path,
                                                                                     tiny_source: Path, tmp_path: Path):
    policy = load_policy(str(aerovla_checkpoint))  # no preset given: the checkpoint's own
    seen = recording(policy)
    out = tmp_path / "eval"
    results = {r.name: r for r in evaluate(EvalOptions(policies=[policy, "hint"], source=tiny_source, out=out,
                                                       splits=["test_seen"], max_steps=3, progress=False))}
    mine = results["checkpoint:aerovla-train"]
    front, down = first_views(out, mine)
    assert seen[0].image_jpeg == mosaic_jpeg(decode_png(front), decode_png(down), size=224, mode="aerovla", quality=80)
    assert seen[0].image_jpeg != mosaic_jpeg(decode_png(front), decode_png(down), size=224, mode="direct", quality=95)
    episode = json.loads((tiny_source / mine.rows[0]["episode_id"] / "object_description.json").read_text())
    chosen, default = choose_description(episode, 3, mine.rows[0]["episode_id"]), choose_description(
        episode, 0, mine.rows[0]["episode_id"])
    assert chosen != default
    assert seen[0].prompt == build_prompt(seen[0].hint, episode[chosen])
    assert mine.rows[0]["description"] == episode[chosen] and results["hint"].rows[0]["description"] == episode[default]
    configs = {name: json.loads((out / safe_name(name) / "eval.json").read_text())["config"] for name in results}
    assert {name: (c["preset"], c["mosaic"], c["description_seed"]) for name, c in configs.items()} == {
        "checkpoint:aerovla-train": ("aerovla", {"size": 224, "mode": "aerovla", "quality": 80}, 3),
        "hint": ("paper", {"size": 224, "mode": "direct", "quality": 95}, 0)}
    report = (out / "report.md").read_text()
    assert ("| Method | `preset` | `mosaic.size` | `mosaic.mode` | `mosaic.quality` | `ingest.description_seed` |\n"
            "|---|---|---|---|---|---|\n"
            "| checkpoint:aerovla-train | aerovla | 224 | aerovla | 80 | 3 |\n"
            "| hint | paper | 224 | direct | 95 | 0 |\n") in report
    assert "inputs recorded by training (its runs' curation config)" in report


def test_a_preset_contradicting_the_checkpoint_is_refused_before_anything_is_written(aerovla_checkpoint: Path,
                                                                                      tiny_source: Path, tmp_path: Path,
                                                                                      monkeypatch):
    out = tmp_path / "out"
    one_error_line(invoke("eval", "--policy", aerovla_checkpoint, "--policy", "hint", "--preset", "paper", "--source",
                          tiny_source, "--out", out, "--quiet"),
                   f"{aerovla_checkpoint} was trained on action preset 'aerovla', the evaluation uses 'paper'")
    assert not out.exists()
    monkeypatch.chdir(tmp_path)  # without --source: refused before the default set is recorded
    one_error_line(invoke("eval", "--policy", aerovla_checkpoint, "--preset", "paper", "--quiet"),
                   "was trained on action preset 'aerovla', the evaluation uses 'paper'")
    assert not (tmp_path / "data").exists() and not (tmp_path / "runs").exists()


def test_training_on_runs_of_different_input_settings_is_refused(aerovla_run: Path, tmp_path: Path):
    other = make_run(tmp_path, {**CURATED, "mosaic": {"size": 224, "quality": 70}})
    config = tmp_path / "tiny.json"
    config.write_text(json.dumps(TINY))
    out = tmp_path / "train"
    one_error_line(invoke("train", "--run", aerovla_run, "--run", other, "--out", out, "--config", config, "--quiet"),
                   f"the runs were curated with different input settings: mosaic.quality is 80 in {aerovla_run}, 70 in "
                   f"{other}; curate them with one value (the checkpoint records it for the closed loop)")
    assert not out.exists()


def test_a_checkpoint_from_before_the_settings_were_recorded_flies_as_before(trained: Path, tiny_source: Path,
                                                                             tmp_path: Path):
    old = tmp_path / "old" / "checkpoint"
    shutil.copytree(trained / "checkpoint", old)
    meta = json.loads((old / "aerialvla.json").read_text())
    assert meta["inputs"] == InputSettings.defaults("paper").record()  # a default run's: the defaults
    meta["format_version"] = 1
    del meta["inputs"]
    (old / "aerialvla.json").write_text(json.dumps(meta))
    policies = [load_policy(str(trained / "checkpoint")), load_policy(str(old))]
    assert [p.inputs for p in policies] == [InputSettings.defaults("paper")] * 2
    assert policies[1].describe()["inputs"] == ("the default curation config of preset paper (checkpoint format 1, "
                                                "written before the input settings were recorded)")
    seen = [recording(p) for p in policies]
    out = tmp_path / "eval"
    results = evaluate(EvalOptions(policies=policies, source=tiny_source, out=out, splits=["test_seen"], max_steps=3,
                                   progress=False))
    assert [r.name for r in results] == ["checkpoint:out", "checkpoint:old"]
    front, down = first_views(out, results[0])
    assert seen[0][0].image_jpeg == mosaic_jpeg(decode_png(front), decode_png(down), size=224, mode="direct", quality=95)
    assert [(o.image_jpeg, o.prompt) for o in seen[0]] == [(o.image_jpeg, o.prompt) for o in seen[1]]
    flown = {name: {k.split("/", 1)[1]: v for k, v in tree(out).items()
                    if k.startswith(f"{name}/") and not k.endswith("ori_info.json")}  # it names the policy's folder
             for name in ("checkpoint_out", "checkpoint_old")}
    assert len(flown["checkpoint_out"]) > 10 and flown["checkpoint_out"] == flown["checkpoint_old"]


def test_a_dagger_round_flies_the_checkpoint_on_its_own_inputs(aerovla_checkpoint: Path, tmp_path: Path,
                                                                monkeypatch):
    source = tmp_path / "source"
    assert len(sim.simulate(source, ["LowTown"], 1, SEED, 1, progress=False, profile=TINY_EPISODES, splits=("train",),
                            images=False).written) == 1
    seen: list[Observation] = []
    load = dagger.load_policy

    def land_after_one_look(spec, **options):  # the policy's first observation kept, then it lands
        policy = load(spec, **options)
        policy.act = lambda observation: seen.append(observation) or "LAND"  # type: ignore[method-assign]
        return policy

    monkeypatch.setattr(dagger, "load_policy", land_after_one_look)
    out = tmp_path / "round"
    dagger.collect(dagger.DaggerOptions(str(aerovla_checkpoint), out, source, round=1, beta=0.0, seed=0, workers=1,
                                        progress=False))
    loop = json.loads((out / dagger.DAGGER_FILE).read_text())["identity"]["loop"]
    assert (loop["preset"], loop["mosaic_size"], loop["mosaic_mode"], loop["mosaic_quality"]) == (
        "aerovla", 224, "aerovla", 80)
    [flight] = [p for p in (out / "LowTown").iterdir() if p.is_dir()]
    front, down = ((flight / camera / "000000.png").read_bytes() for camera in ("frontcamera", "downcamera"))
    assert len(seen) == 1
    assert seen[0].image_jpeg == mosaic_jpeg(decode_png(front), decode_png(down), size=224, mode="aerovla", quality=80)
    [episode_id] = [f"LowTown/{p.name}" for p in (source / "LowTown").iterdir() if p.is_dir()]
    descriptions = json.loads((source / episode_id / "object_description.json").read_text())
    assert seen[0].prompt == build_prompt(seen[0].hint, descriptions[choose_description(descriptions, 3, episode_id)])
