"""make train's recipe: which policy flies each round, which runs each training sees, with which weights."""

from pathlib import Path

from aerialvla.vla.config import resolve
from aerialvla.vla.flywheel import FINAL_OUT, Recipe, round_paths, run_recipe


def _trace(recipe: Recipe, final: Path = FINAL_OUT) -> tuple[list, list, Path]:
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
    assert last == FINAL_OUT


def test_each_round_is_flown_by_the_previous_rounds_checkpoint_and_trains_on_everything_so_far():
    flown, trained, last = _trace(Recipe(rounds=2, beta=0.4, seed=7), final=Path("out"))
    assert [f[0] for f in flown] == ["expert", "runs/train-round0/checkpoint", "runs/train-round1/checkpoint"]
    assert [f[2:] for f in flown] == [(0, 1.0, 7), (1, 0.4, 7), (2, 0.4, 7)]
    assert [t[0] for t in trained] == [["runs/demos", "runs/dagger-round0"],
                                       ["runs/demos", "runs/dagger-round0", "runs/dagger-round1"],
                                       ["runs/demos", "runs/dagger-round0", "runs/dagger-round1", "runs/dagger-round2"]]
    assert [t[2] for t in trained] == ["runs/train-round0", "runs/train-round1", "out"] and last == Path("out")
    assert round_paths(2) == (Path("data/dagger/round2"), Path("runs/dagger-round2"))
