"""`curate` and `stage NAME` from their options: every input checked before the run folder is made,
the stages over the chosen executor, then the ledger, the manifest and the data card; and `make
train`'s data, the benchmark's training set and DAgger rounds curated with the default config.

It stands beside the CLI, above the stages, the data card and the embedded world it joins (no
stage imports a tool or the simulator). Bad input raises the toolkit's named errors (the CLI
prints them as one line)."""

from __future__ import annotations

import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from aerialvla.formats.curation_config import load_config_file, resolve
from aerialvla.formats.paths import DATA_CARDS, EMBEDDED, RUNS, TRAIN_DATA, TRAIN_RUN, check_out_path
from aerialvla.formats.run_manifest import RunManifest, header
from aerialvla.kernel.errors import AerialVLAError, ConfigError
from pipeline.executors import DEFAULT_CONNECT_TIMEOUT_S, DEFAULT_RETRIES, Executor, check_executor, default_workers
from pipeline.executors import open_executor as open_named_executor
from pipeline.run_pipeline import run_pipeline, stage_modules
from pipeline.run_stage import StageReport
from pipeline.stage import RunContext, Stage
from stages import all_stages
from stages.sources import check_source

Log = Callable[[str], None]


@dataclass(frozen=True)
class CurateOptions:
    """One curation (`curate`) or one stage of it (`stage NAME`: `only`), as the command line gives it."""

    source: Path | None = None  # None: the embedded world's seeded recording, simulated on first use
    out: Path | None = None  # None: runs/NAME
    config: Path | None = None
    preset: str | None = None
    splits: Path | None = None
    spawn_areas: Path | None = None
    license: str | None = None
    card_dir: Path | None = None  # the card is copied to CARD_DIR/NAME; None: it stays beside the shards
    only: str | None = None  # one stage alone, its upstream complete in `out`: no ledger, manifest or card
    executor: str = "local"
    workers: int | None = None  # None: local, the CPU count (at most 8); ray, see `open_executor`
    ray_address: str | None = None
    ray_retries: int = DEFAULT_RETRIES
    ray_timeout: float = DEFAULT_CONNECT_TIMEOUT_S
    ray_root: Path | None = None
    progress: bool = True


@dataclass(frozen=True)
class CurateReport:
    """What a curation wrote, for the command's summary."""

    out: Path  # the run folder, resolved
    manifest: RunManifest | None  # None after one stage alone
    card: Path | None  # the card's copy in CARD_DIR/NAME (or beside the shards); None after one stage alone


def curate(options: CurateOptions, *, log: Log) -> CurateReport:
    """Run the curation `options` ask for; `log` gets the run's header line and one line per stage."""
    _check_executor(options)
    ctx, hdr = run_context(options)
    stages = all_stages()
    with open_executor(options, ctx, stages) as ex:
        if options.only is None:
            log(f"curating {hdr['dataset']['source']} -> {ctx.out_dir} (preset {ctx.config['preset']}, "
                f"{ex.describe()})")
        report = run_pipeline(stages, ctx, executor=ex, progress=options.progress, header=hdr, only=options.only,
                              on_stage=lambda r: log(stage_line(r)))
    if options.only is not None:
        return CurateReport(ctx.out_dir, None, None)
    copy = None if options.card_dir is None else _card_folder(options.card_dir, ctx.config["name"])
    card = write_cards(ctx.out_dir, copy)
    return CurateReport(ctx.out_dir, RunManifest.from_json(report.manifest), card)


def recorded_path(path: Path) -> str:
    """How a run records an input location: as given when it is a plain relative path, else the
    folder's name, so no manifest, card or shard holds a path of this machine."""
    if not path.is_absolute() and ".." not in path.parts and path.parts:
        return path.as_posix()
    return path.resolve().name


def run_context(options: CurateOptions) -> tuple[RunContext, dict[str, Any]]:
    """The run's context and manifest header, every input checked before the run folder is made
    (the card's folder, CARD_DIR/NAME, too)."""
    overrides: dict[str, Any] = load_config_file(options.config) if options.config else {}
    if options.preset:
        overrides["preset"] = options.preset
    if options.license:
        overrides["dataset"] = {**overrides.get("dataset", {}), "license": options.license}
    cfg = resolve(overrides)  # a bad preset or config fails here, before any source is prepared
    splits, spawn_areas = options.splits, options.spawn_areas
    for label, path, kind in (("splits folder", splits, "folder"), ("spawn-area table", spawn_areas, "file")):
        if path is not None and not path.exists():
            raise ConfigError(f"{label} {path} does not exist")
        if path is not None and path.is_dir() != (kind == "folder"):
            raise ConfigError(f"{label} {path} is not a {kind}")
    if options.source is not None:
        source = options.source
    else:
        from aerialvla.sim.simulate import default_recording

        source = default_recording(EMBEDDED, progress=options.progress)
    check_source(source)
    cfg["name"] = cfg["name"] or source.resolve().name
    out = options.out or RUNS / cfg["name"]
    check_out_path(out, "--out")
    if options.card_dir is not None:
        check_out_path(_card_folder(options.card_dir, cfg["name"]), "--card-dir")
    out = out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    inputs = {"splits_dir": str(splits.resolve()) if splits else None,
              "spawn_areas": str(spawn_areas.resolve()) if spawn_areas else None}
    ctx = RunContext(out_dir=out, source_root=source.resolve(), config=cfg, inputs=inputs)
    hdr = header(name=cfg["name"], source=recorded_path(source), license=cfg["dataset"]["license"],
                 splits=recorded_path(splits) if splits else None,
                 spawn_areas=recorded_path(spawn_areas) if spawn_areas else None, config=cfg)
    return ctx, hdr


def _card_folder(card_dir: Path, name: object) -> Path:
    from aerialvla.tools.datacard import card_folder  # with matplotlib: imported only where a card goes

    return card_folder(card_dir, name)


def _check_executor(options: CurateOptions) -> None:
    """Before any work (the default source may take a minute to simulate): a known executor, installed."""
    for option, value in (("--ray-address", options.ray_address), ("--ray-root", options.ray_root)):
        if value is not None and options.executor != "ray":
            raise ConfigError(f"{option} needs --executor ray")
    if options.ray_root is not None and not options.ray_root.is_dir():
        raise ConfigError(f"--ray-root {options.ray_root} is not a folder")
    check_executor(options.executor, options.ray_address)


def open_executor(options: CurateOptions, ctx: RunContext, stages: tuple[Stage, ...]) -> Executor:
    """The executor `options` name, for the run `ctx` (whose paths must lie under --ray-root when given)."""
    root = options.ray_root.resolve() if options.ray_root is not None else None
    if root is not None:
        named = [("run folder", ctx.out_dir), ("source", ctx.source_root), *((k, v) for k, v in ctx.inputs.items() if v)]
        for what, path in named:
            if not Path(path).is_relative_to(root):
                raise ConfigError(f"the {what.replace('_', ' ')} {path} is not under --ray-root {options.ray_root}")
    workers = options.workers if options.executor == "ray" else options.workers or default_workers()
    return open_named_executor(options.executor, workers=workers, preload=stage_modules(stages),
                               address=options.ray_address, retries=options.ray_retries,
                               connect_timeout_s=options.ray_timeout, root=None if root is None else str(root))


def stage_line(report: StageReport) -> str:
    """A stage's line in a run's log: records in, kept, out by reason, and whether it ran."""
    c = report.manifest["counts"]
    drops = ", ".join(f"{k} {v}" for k, v in {**c["dropped"], **c["quarantined"]}.items()) or "none"
    state = "up to date, skipped" if report.skipped else f"{report.tasks_run}/{report.tasks} tasks run"
    return f"  {report.name:<9} in {c['in']:>7}  kept {c['kept']:>7}  out: {drops}  ({state})"


def write_cards(run: Path, card_dir: Path | None) -> Path:
    """The card beside the shards (so RUN is a dataset folder whose data_files resolve) and, when
    `card_dir` is given, a copy there (the project's data_cards/NAME); the copy's path, else the card's."""
    from aerialvla.tools.datacard import write_data_card

    card = write_data_card(run, run)
    if card_dir is None:
        return card
    shutil.copytree(run / "plots", card_dir / "plots", dirs_exist_ok=True)
    shutil.copyfile(card, card_dir / "README.md")
    return card_dir / "README.md"


def rewrite_card(run: Path, card_dir: Path | None) -> Path:
    """The `card` command: RUN's card written again from its manifest and ledger, and copied to
    `card_dir` (default: data_cards/NAME)."""
    folder = card_dir or _card_folder(DATA_CARDS, RunManifest.load(run).dataset.name)
    check_out_path(folder, "--card-dir")
    return write_cards(run, folder)


def curate_default(source: Path, run: Path, *, workers: int, progress: bool, log: Log,
                   card_dir: Path | None = None) -> Path:
    """Curate `source` into `run` with the default config (completed stages are skipped); its card
    beside it, and copied into `card_dir` when given."""
    ctx, hdr = run_context(CurateOptions(source=source, out=run, progress=progress))
    log(f"curating {source} -> {run} (preset {ctx.config['preset']})")
    run_pipeline(all_stages(), ctx, workers=workers, progress=progress, header=hdr,
                 on_stage=lambda r: log(stage_line(r)))
    write_cards(ctx.out_dir, card_dir)
    return run


def benchmark_training_run(*, workers: int, progress: bool, log: Log) -> Path:
    """`make train`'s data: the benchmark's training set, recorded once into data/benchmark/train/
    (`sim.simulate.training_recording`), curated with the default preset into runs/benchmark-train/
    (completed stages are skipped), its data card in data_cards/benchmark-train/."""
    from aerialvla.sim.simulate import training_recording

    report = training_recording(TRAIN_DATA, progress=progress, workers=workers)
    if report.missing:
        raise AerialVLAError(f"the training recording lacks {len(report.missing)} episode(s): {report.summary()}")
    return curate_default(TRAIN_DATA, TRAIN_RUN, workers=workers, progress=progress, log=log,
                          card_dir=DATA_CARDS / TRAIN_RUN.name)
