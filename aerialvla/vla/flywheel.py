"""`make train`'s recipe: demonstrations, the expert's own flights, DAgger rounds, a training each.

The embedded benchmark can make data a real download cannot: an expert that labels any state
(`eval.expert.ExpertPolicy.label`). The recipe, each step resumable and skipped when done:
1. the demonstrations (`data/benchmark/train`, curated into `runs/benchmark-train`);
2. round 0: the expert alone (`dagger --beta 1`) flies the same training episodes through the
   closed loop's own control, labelling every state (`data/dagger/round0` -> `runs/dagger-round0`);
3. a training on the runs so far (`runs/train-round0`, or `runs/train` when it is the last);
4. per DAgger round r >= 1: the checkpoint of round r-1 flies the training episodes with the expert
   taking the controls with probability `beta`, the states it reached are labelled and curated
   (`runs/dagger-round<r>`), and a training on every run so far follows.
The last training writes `runs/train/checkpoint`, which `make eval` flies. Which rounds, weights and
epochs are the default is decided by closed-loop measurement (README, Training).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

from aerialvla.formats.paths import RUNS, TRAIN_OUT
from aerialvla.vla.training_config import TrainConfig

DAGGER_DATA = Path("data/dagger")
RECIPE_FEATURES = RUNS / "features"  # one cache per run, shared by every round's training


@dataclass(frozen=True)
class Recipe:
    rounds: int = 0  # DAgger rounds after round 0 (the expert alone)
    beta: float = 0.4  # the expert's share of the steps in rounds >= 1 (TravelUAV's dagger_p)
    demo_weight: float = 1.0  # the demonstrations' weight beside the rounds (1 each)
    seed: int = 0


def round_paths(r: int) -> tuple[Path, Path]:
    """(the round's TravelUAV-layout recording, its curated run)."""
    return DAGGER_DATA / f"round{r}", RUNS / f"dagger-round{r}"


def training_out(r: int, recipe: Recipe, final: Path = TRAIN_OUT) -> Path:
    return final if r == recipe.rounds else RUNS / f"train-round{r}"


def run_recipe(recipe: Recipe, cfg: TrainConfig, *, demos: Path, source: Path, final: Path,
               curate: Callable[[Path, Path], Path], collect: Callable[..., object],
               train: Callable[[TrainConfig, list[Path], Path], object], log: Callable[[str], None]) -> Path:
    """Every step of the recipe not done yet; the last training's folder. `curate(source, run)`,
    `collect(policy, out, round=, beta=, seed=)` and `train(cfg, runs, out)` do the work."""
    runs = [demos]
    policy = "expert"
    for r in range(recipe.rounds + 1):
        data, run = round_paths(r)
        beta = 1.0 if r == 0 else recipe.beta
        log(f"round {r}: {policy} flies the training episodes of {source}, the expert labels every state (beta {beta})")
        collect(policy, data, round=r, beta=beta, seed=recipe.seed)
        runs.append(curate(data, run))
        weights = (recipe.demo_weight,) + (1.0,) * (len(runs) - 1)
        out = training_out(r, recipe, final)
        log(f"round {r}: training on {', '.join(map(str, runs))} (weights {list(weights)}) -> {out}")
        train(replace(cfg, run_weights=weights), list(runs), out)
        policy = str(out / "checkpoint")
    return training_out(recipe.rounds, recipe, final)
