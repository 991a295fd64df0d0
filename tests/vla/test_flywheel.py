"""make train's recipe: which policy flies each round, which runs each training sees, with which weights."""

from pathlib import Path

from aerialvla.formats.paths import TRAIN_OUT
from aerialvla.vla.flywheel import Recipe, round_paths, run_recipe
from aerialvla.vla.training_config import resolve


def _trace(recipe: Recipe, final: Path = TRAIN_OUT) -> tuple[list, list, Path]:
    flown, trained = [], []
    last = run_recipe(
        recipe, resolve({}), demos=Path("runs/demos"), source=Path("data/src"), final=final,
        curate=lambda src, run: run,
        collect=lambda policy, data, *, round, beta, seed: flown.append((policy, str(data), round, beta, seed)),
        train=lambda cfg, runs, out: trained.append(([str(r) for r in runs], cfg.run_weights, str(out))),
        log=lambda m: None)
    return flown, trained, last


def test_round_zero_is_the_expert_alone_and_the_last_training_is_make_trains():
    flown, trained, last = _trace(Recipe(rounds=0, demo_weight=0.5))
    assert flown == [("expert", "data/dagger/round0", 0, 1.0, 0)]
    assert trained == [(["runs/demos", "runs/dagger-round0"], (0.5, 1.0), "runs/train")]
    assert last == TRAIN_OUT


def test_each_round_is_flown_by_the_previous_rounds_checkpoint_and_trains_on_everything_so_far():
    flown, trained, last = _trace(Recipe(rounds=2, beta=0.4, seed=7), final=Path("out"))
    assert [f[0] for f in flown] == ["expert", "runs/train-round0/checkpoint", "runs/train-round1/checkpoint"]
    assert [f[2:] for f in flown] == [(0, 1.0, 7), (1, 0.4, 7), (2, 0.4, 7)]
    assert [t[0] for t in trained] == [["runs/demos", "runs/dagger-round0"],
                                       ["runs/demos", "runs/dagger-round0", "runs/dagger-round1"],
                                       ["runs/demos", "runs/dagger-round0", "runs/dagger-round1", "runs/dagger-round2"]]
    assert [t[2] for t in trained] == ["runs/train-round0", "runs/train-round1", "out"] and last == Path("out")
    assert round_paths(2) == (Path("data/dagger/round2"), Path("runs/dagger-round2"))


def test_a_round_folder_of_another_configuration_is_recorded_again_by_the_recipe(tmp_path, monkeypatch, capsys):
    """data/dagger/round<r> is make train's own cache: a round of another configuration there (an
    older expert, another recording) is deleted and recorded again, with a line saying so."""
    import sys
    from types import SimpleNamespace

    import aerialvla.curate as curate
    import aerialvla.eval.dagger as dagger
    import aerialvla.train as train_command

    data = tmp_path / "round0"
    data.mkdir()
    (data / "dagger.json").write_text("{}")
    seen: list[bool] = []

    def collect(options):
        seen.append((options.out / "dagger.json").exists())
        if len(seen) == 1:
            raise dagger.RoundMismatch(f"{options.out} holds another DAgger configuration; give another --out")
        return SimpleNamespace(summary=lambda: "round 0: recorded")

    def recipe(_recipe, cfg, *, collect, train, **_):
        collect("expert", data, round=0, beta=1.0, seed=0)
        train(cfg, [], tmp_path / "out")
        return tmp_path / "out"

    monkeypatch.setattr(dagger, "collect", collect)
    monkeypatch.setattr(train_command, "run_recipe", recipe)
    monkeypatch.setattr(train_command, "run_training", lambda *a, **k: "trained")
    monkeypatch.setattr(curate, "benchmark_training_run", lambda **_: tmp_path / "demos")
    report = train_command.benchmark_recipe(resolve({}), Recipe(), tmp_path / "out", resume=True, force=False,
                                            workers=1, progress=False, log=lambda m: print(m, file=sys.stderr))
    assert report == "trained"
    assert seen == [True, False]  # the second try found the folder gone
    err = capsys.readouterr().err
    assert "holds another DAgger configuration" in err and "it is the toolkit's own cache, so it is recorded again" in err
    assert "round 0: recorded" in err
