"""`train` from its options: a training on the runs given, or `make train`'s recipe on the embedded
benchmark (`vla.flywheel.run_recipe`), its steps done by the curation (`aerialvla.curate`), DAgger
rounds (`eval.dagger`) and the training loop (`vla.training`). It stands beside the CLI, above
those modules: the recipe needs all three, and `vla/` imports neither the curation nor `eval/`.

Bad input raises the toolkit's named errors before any work (the CLI prints them as one line)."""

from __future__ import annotations

import shutil
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

from aerialvla.formats.paths import TRAIN_DATA
from aerialvla.kernel.errors import ConfigError
from aerialvla.vla.distributed import World
from aerialvla.vla.flywheel import RECIPE_FEATURES, Recipe, run_recipe
from aerialvla.vla.training import TrainOptions, TrainReport, training_config
from aerialvla.vla.training import train as run_training
from aerialvla.vla.training_config import TrainConfig

Log = Callable[[str], None]


def train(options: TrainOptions, *, world: World, log: Log) -> TrainReport:
    """The `train` command: its options checked, then a training on `options.runs` (as rank
    `world.rank` when parallel), or make train's recipe when none are given."""
    if world.parallel and not options.runs:
        raise ConfigError("under torchrun, give --run: make train's recipe records, curates and flies in one process")
    if options.model != "compact":
        raise ConfigError(f"--model must be 'compact' (give --base DIR for a LoRA run), got {options.model!r}")
    if options.epochs is not None and options.minutes is not None:
        raise ConfigError("give --epochs or --minutes, not both")
    if options.runs and (options.rounds is not None or options.beta is not None):
        raise ConfigError("--rounds and --beta choose make train's recipe; with --run, train on the runs given")
    cfg = training_config(options)
    if options.runs:
        return run_training(cfg, list(options.runs), options.out, resume=options.resume, force=options.force,
                            progress=options.progress, log=log, world=world)
    recipe = Recipe(**{k: v for k, v in (("rounds", options.rounds), ("beta", options.beta)) if v is not None})
    return benchmark_recipe(cfg, recipe, options.out, resume=options.resume, force=options.force,
                            workers=options.workers, progress=options.progress, log=log)


def benchmark_recipe(cfg: TrainConfig, recipe: Recipe, out: Path, *, resume: bool, force: bool, workers: int,
                     progress: bool, log: Log) -> TrainReport:
    """`make train` (`train` without --run): the demonstrations, the expert's flights, DAgger rounds
    (`run_recipe`), the last training into `out`; that training's report."""
    from aerialvla.curate import benchmark_training_run, curate_default
    from aerialvla.eval.dagger import DaggerOptions, RoundMismatch, collect

    demos = benchmark_training_run(workers=workers, progress=progress, log=log)
    reports: list[TrainReport] = []

    def fly(policy: str, data: Path, *, round: int, beta: float, seed: int) -> None:
        options = DaggerOptions(policy=policy, out=data, source=TRAIN_DATA, beta=beta, seed=seed, round=round,
                                workers=workers, progress=progress)
        try:
            report = collect(options)
        except RoundMismatch as e:  # data/dagger/round<r> is the recipe's own cache, never a user's folder
            log(f"{e}: it is the toolkit's own cache, so it is recorded again")
            shutil.rmtree(data)
            report = collect(options)
        log(report.summary())

    def train_on(c: TrainConfig, runs: list[Path], to: Path) -> None:
        reports.append(run_training(c, runs, to, resume=resume, force=force, progress=progress, log=log))

    if cfg.feature_cache is None:  # every round's training reuses the features of the runs before it
        cfg = replace(cfg, feature_cache=str(RECIPE_FEATURES))
    run_recipe(recipe, cfg, demos=demos, source=TRAIN_DATA, final=out,
               curate=lambda s, r: curate_default(s, r, workers=workers, progress=progress, log=log), collect=fly,
               train=train_on, log=log)
    return reports[-1]
