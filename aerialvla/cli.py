"""`aerialvla-data`: curate, inspect, validate, visualise, export; simulate and serve the embedded
world; train a compact VLA; evaluate policies in closed loop.

Expected failures (bad input, bad config, an incomplete run) print one line and exit 2; they
never show a traceback.
"""

from __future__ import annotations

import os
import shutil
import sys
from pathlib import Path
from typing import Annotated, Any, Optional

import typer

from aerialvla import __version__
from aerialvla.kernel.errors import AerialVLAError
from pipeline.executors import DEFAULT_CONNECT_TIMEOUT_S, DEFAULT_RETRIES  # constants: Ray is imported only when used
from stages import STAGE_ORDER  # names only: the stage modules are imported when a command runs

app = typer.Typer(
    help="Turn drone flight recordings (TravelUAV layout) into auditable VLA training data.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
    rich_markup_mode="markdown",  # reflows docstring paragraphs in --help
)
stage_app = typer.Typer(help="Run one curation stage alone (its upstream stages must have completed in --out).",
                        no_args_is_help=True)
sim_app = typer.Typer(help="The embedded AirSim-protocol world.", no_args_is_help=True)
export_app = typer.Typer(help="Write a curated run in another tool's dataset format.", no_args_is_help=True)
app.add_typer(stage_app, name="stage")
app.add_typer(sim_app, name="sim")
app.add_typer(export_app, name="export")

DEFAULT_EMBEDDED = Path("data/embedded")
DEFAULT_RUNS = Path("runs")
DEFAULT_CARDS = Path("data_cards")


def fail(message: str) -> None:
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(2)


def _check_out_path(path: Path, option: str, *, folder: bool = True) -> None:
    """Before any work: `path` can be written as a folder (`folder`) or a file, so a run is not
    left half-made by an existing file where a folder goes, a folder where a file goes, or a path
    under a file."""
    if path.exists() and path.is_dir() != folder:
        fail(f"{option} {path} is {'a file, not a folder' if folder else 'a folder, not a file'}")
    parent = next((p for p in path.parents if p.exists()), None)
    if parent is not None and not parent.is_dir():
        fail(f"{option} {path} cannot be made: {parent} is not a folder")


def _default_workers() -> int:
    return max(1, min(os.cpu_count() or 1, 8))


SourceOpt = Annotated[Optional[Path], typer.Option("--source", help="Folder holding the MAP/UUID/ trajectory folders. "
                                                   "Default: the embedded world's seeded recording (simulated on first use).")]
OutOpt = Annotated[Optional[Path], typer.Option("--out", help="Run folder (shards, ledger, manifest). Default: runs/NAME (NAME: the source folder name).")]
ConfigOpt = Annotated[Optional[Path], typer.Option("--config", help="TOML or JSON file overriding the defaults (see README).")]
PresetOpt = Annotated[Optional[str], typer.Option("--preset", help="paper (default) or aerovla (released-code conventions).")]
WorkersOpt = Annotated[int, typer.Option("--workers", min=1, help="Worker processes (output bytes do not depend on it).")]
SplitsOpt = Annotated[Optional[Path], typer.Option("--splits", help="Folder with trainset.json / seen_valset.json / "
                                                   "unseen_valset.json. Default: the source folder.")]
SpawnOpt = Annotated[Optional[Path], typer.Option("--spawn-areas", help="map_spawnarea_info.json: snap targets to the "
                                                  "official evaluation's object positions.")]
LicenseOpt = Annotated[Optional[str], typer.Option("--license", help="Licence id for the data card's front matter "
                                                   "(e.g. cc-by-4.0; config key dataset.license). Default: unknown.")]
QuietOpt = Annotated[bool, typer.Option("--quiet", help="No progress bars.")]
CurateWorkersOpt = Annotated[Optional[int], typer.Option("--workers", min=1, help="Worker processes (output bytes do not "
                             "depend on it). Default: the CPU count, at most 8. With --executor ray: the CPUs of the Ray "
                             "started here (default: all), or with a cluster the tasks run at once (default: all its CPUs).")]
ExecutorOpt = Annotated[str, typer.Option("--executor", help="Where the tasks run: local (processes on this machine) or "
                        "ray (Ray tasks, on this machine or a cluster; `pip install 'aerialvla-data[ray]'`). Output bytes "
                        "do not depend on it.")]
RayAddressOpt = Annotated[Optional[str], typer.Option("--ray-address", help="With --executor ray: HOST:PORT of a running "
                          "Ray cluster's head, or auto. Default: $RAY_ADDRESS (set by `ray job submit`), else a Ray "
                          "started on this machine for the run.")]
RayRetriesOpt = Annotated[int, typer.Option("--ray-retries", min=0, help="With --executor ray: re-runs of a task whose "
                          "worker died or that raised; a task failing every attempt is named, the others' work is kept.")]
RayTimeoutOpt = Annotated[float, typer.Option("--ray-timeout", min=0.1, help="With --executor ray: seconds to wait for "
                          "--ray-address to answer.")]
RayRootOpt = Annotated[Optional[Path], typer.Option("--ray-root", help="With --executor ray, when the workers' nodes mount "
                       "the shared filesystem elsewhere: its mount point here. The source and the run folder must lie "
                       "under it; a worker finds them under the folder its node exports as AERIALVLA_RAY_ROOT. "
                       "Default: the workers see them at the same paths.")]


def recorded_path(path: Path) -> str:
    """How a run records an input location: as given when it is a plain relative path, else the
    folder's name, so no manifest, card or shard holds a path of this machine."""
    if not path.is_absolute() and ".." not in path.parts and path.parts:
        return path.as_posix()
    return path.resolve().name


def _context(source: Path | None, out: Path | None, config: Path | None, preset: str | None,
             splits: Path | None, spawn_areas: Path | None, license: str | None, progress: bool,
             card_dir: Path | None = None) -> tuple[Any, dict[str, Any]]:
    """The run's context and manifest header, every input checked before --out is made;
    `card_dir`: the folder the data card's folder (CARD_DIR/NAME) goes in, checked too."""
    from aerialvla.formats.curation_config import load_config_file, resolve
    from aerialvla.formats.run_manifest import header
    from pipeline.stage import RunContext
    from stages.sources import check_source

    overrides: dict[str, Any] = load_config_file(config) if config else {}
    if preset:
        overrides["preset"] = preset
    if license:
        overrides["dataset"] = {**overrides.get("dataset", {}), "license": license}
    cfg = resolve(overrides)  # a bad preset or config fails here, before any source is prepared
    for label, path, kind in (("splits folder", splits, "folder"), ("spawn-area table", spawn_areas, "file")):
        if path is not None and not path.exists():
            fail(f"{label} {path} does not exist")
        if path is not None and path.is_dir() != (kind == "folder"):
            fail(f"{label} {path} is not a {kind}")
    if source is None:
        source = _embedded_source(progress)
    check_source(source)
    cfg["name"] = cfg["name"] or source.resolve().name
    out = out or DEFAULT_RUNS / cfg["name"]
    _check_out_path(out, "--out")
    if card_dir is not None:
        from aerialvla.tools.datacard import card_folder

        _check_out_path(card_folder(card_dir, cfg["name"]), "--card-dir")
    out = out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    inputs = {"splits_dir": str(splits.resolve()) if splits else None,
              "spawn_areas": str(spawn_areas.resolve()) if spawn_areas else None}
    ctx = RunContext(out_dir=out, source_root=source.resolve(), config=cfg, inputs=inputs)
    hdr = header(name=cfg["name"], source=recorded_path(source), license=cfg["dataset"]["license"],
                 splits=recorded_path(splits) if splits else None,
                 spawn_areas=recorded_path(spawn_areas) if spawn_areas else None, config=cfg)
    return ctx, hdr


def _embedded_source(progress: bool) -> Path:
    """The embedded world's default recording, simulated once into data/embedded/."""
    from aerialvla.sim.simulate import default_recording

    return default_recording(DEFAULT_EMBEDDED, progress=progress)


def _check_executor(executor: str, ray_address: str | None, ray_root: Path | None) -> None:
    """Before any work (the default source may take a minute to simulate): a known executor, installed."""
    from pipeline.executors import check_executor

    for option, value in (("--ray-address", ray_address), ("--ray-root", ray_root)):
        if value is not None and executor != "ray":
            fail(f"{option} needs --executor ray")
    if ray_root is not None and not ray_root.is_dir():
        fail(f"--ray-root {ray_root} is not a folder")
    check_executor(executor, ray_address)


def _open_executor(executor: str, workers: int | None, ray_address: str | None, ray_retries: int, ray_timeout: float,
                   ray_root: Path | None, ctx: Any, stages: Any) -> Any:
    from pipeline.executors import open_executor
    from pipeline.run_pipeline import stage_modules

    root = ray_root.resolve() if ray_root is not None else None
    if root is not None:
        named = [("run folder", ctx.out_dir), ("source", ctx.source_root), *((k, v) for k, v in ctx.inputs.items() if v)]
        for what, path in named:
            if not Path(path).is_relative_to(root):
                fail(f"the {what.replace('_', ' ')} {path} is not under --ray-root {ray_root}")
    return open_executor(executor, workers=workers if executor == "ray" else workers or _default_workers(),
                         preload=stage_modules(stages), address=ray_address, retries=ray_retries,
                         connect_timeout_s=ray_timeout, root=None if root is None else str(root))


def _run_errors() -> tuple[type[Exception], ...]:
    """The failures a run reports in one line: bad input, an executor that cannot run, tasks that failed."""
    from pipeline.executors import ExecutorError
    from pipeline.parts import StageOrderError
    from pipeline.run_pipeline import ReconciliationError
    from pipeline.run_stage import TaskFailedError, WorkerMismatchError

    return AerialVLAError, ExecutorError, ReconciliationError, StageOrderError, TaskFailedError, WorkerMismatchError


def _print_stage(report: Any) -> None:
    c = report.manifest["counts"]
    drops = ", ".join(f"{k} {v}" for k, v in {**c["dropped"], **c["quarantined"]}.items()) or "none"
    state = "up to date, skipped" if report.skipped else f"{report.tasks_run}/{report.tasks} tasks run"
    typer.echo(f"  {report.name:<9} in {c['in']:>7}  kept {c['kept']:>7}  out: {drops}  ({state})", err=True)


@app.command()
def curate(
    source: SourceOpt = None, out: OutOpt = None, config: ConfigOpt = None, preset: PresetOpt = None,
    workers: CurateWorkersOpt = None, splits: SplitsOpt = None, spawn_areas: SpawnOpt = None,
    license: LicenseOpt = None,
    card_dir: Annotated[Path, typer.Option("--card-dir", help="Where the data card goes (one folder per dataset).")] = DEFAULT_CARDS,
    executor: ExecutorOpt = "local", ray_address: RayAddressOpt = None, ray_retries: RayRetriesOpt = DEFAULT_RETRIES,
    ray_timeout: RayTimeoutOpt = DEFAULT_CONNECT_TIMEOUT_S, ray_root: RayRootOpt = None, quiet: QuietOpt = False,
) -> None:
    """Curate a dataset: every stage, then the ledger, the manifest and the data card.

    Stages: ingest, mosaic, hints, geofilter, binning, shards. Completed work is skipped; an
    interrupted run resumes where it stopped, with byte-identical results. The source is recorded
    as given (a relative path) or by its folder name, never as an absolute path.

    With `--executor ray` the per-trajectory chains and the shard tasks run as Ray tasks, on a Ray
    started here or on the cluster at `--ray-address`; the bytes written are the same."""
    from aerialvla.formats.run_manifest import RunManifest
    from aerialvla.tools.datacard import card_folder
    from pipeline.run_pipeline import run_pipeline
    from stages import all_stages

    try:
        _check_executor(executor, ray_address, ray_root)
        ctx, header = _context(source, out, config, preset, splits, spawn_areas, license, not quiet, card_dir)
        stages = all_stages()
        with _open_executor(executor, workers, ray_address, ray_retries, ray_timeout, ray_root, ctx, stages) as ex:
            typer.echo(f"curating {header['dataset']['source']} -> {ctx.out_dir} (preset {ctx.config['preset']}, "
                       f"{ex.describe()})", err=True)
            report = run_pipeline(stages, ctx, executor=ex, progress=not quiet, header=header, on_stage=_print_stage)
        card = _write_cards(ctx.out_dir, card_folder(card_dir, ctx.config["name"]))
        m = RunManifest.from_json(report.manifest)
    except _run_errors() as e:
        fail(str(e))
    t, g = m.totals, m.geofilter
    typer.echo(f"frames in {t.received}: kept {t.kept}, dropped {t.dropped} (geofilter {g.drop_percent_of_input:.2f}% "
               f"of input, {g.evasions} evasions kept), quarantined {t.quarantined}", err=True)
    typer.echo(f"shards: {len(m.shards)} files in {ctx.out_dir / 'shards'}; ledger {ctx.out_dir / 'ledger.parquet'}; "
               f"data card {card}", err=True)


def _write_cards(run: Path, card_dir: Path) -> Path:
    """The card beside the shards (so RUN is a dataset folder whose data_files resolve), and a copy
    in the project's data_cards/ folder."""
    import shutil

    from aerialvla.tools.datacard import write_data_card

    card = write_data_card(run, run)
    shutil.copytree(run / "plots", card_dir / "plots", dirs_exist_ok=True)
    shutil.copyfile(card, card_dir / "README.md")
    return card_dir / "README.md"


def _make_stage_command(name: str) -> None:
    def command(
        source: SourceOpt = None, out: OutOpt = None, config: ConfigOpt = None, preset: PresetOpt = None,
        workers: CurateWorkersOpt = None, splits: SplitsOpt = None, spawn_areas: SpawnOpt = None,
        executor: ExecutorOpt = "local", ray_address: RayAddressOpt = None, ray_retries: RayRetriesOpt = DEFAULT_RETRIES,
        ray_timeout: RayTimeoutOpt = DEFAULT_CONNECT_TIMEOUT_S, ray_root: RayRootOpt = None, quiet: QuietOpt = False,
    ) -> None:
        from pipeline.run_pipeline import run_pipeline
        from stages import all_stages

        try:
            _check_executor(executor, ray_address, ray_root)
            ctx, _ = _context(source, out, config, preset, splits, spawn_areas, None, not quiet)
            stages = all_stages()
            with _open_executor(executor, workers, ray_address, ray_retries, ray_timeout, ray_root, ctx, stages) as ex:
                run_pipeline(stages, ctx, executor=ex, progress=not quiet, only=name, on_stage=_print_stage)
        except _run_errors() as e:
            fail(str(e))

    command.__doc__ = f"Run the {name} stage alone (skipped when its inputs and config are unchanged)."
    stage_app.command(name)(command)


for _name in STAGE_ORDER:
    _make_stage_command(_name)


@app.command()
def inspect(
    file: Annotated[Path, typer.Argument(help="A .mcap or .parquet shard.")],
    frame: Annotated[Optional[int], typer.Option("--frame", help="Show one frame (row order in the file).")] = None,
    export: Annotated[Optional[Path], typer.Option("--export", help="With --frame: write the mosaic with its labels drawn (PNG).")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Machine-readable output.")] = False,
) -> None:
    """What is in a shard, at a glance: container facts, channels or schema, then the content."""
    from aerialvla.tools.inspect import inspect_file

    if export is not None and frame is None:
        fail("--export needs --frame N")
    raise typer.Exit(inspect_file(file, frame=frame, export=export, as_json=as_json))


@app.command()
def validate(run: Annotated[Path, typer.Argument(help="A run folder written by `curate`.")]) -> None:
    """Check a run: shard hashes, schemas and count reconciliation (exit 1 on any mismatch, 2 when
    RUN is no run folder at all)."""
    from aerialvla.formats.run_manifest import MANIFEST_FILE
    from aerialvla.tools.validate import validate_run

    # bad input (exit 2), not a run that fails the checks (exit 1)
    if not run.exists():
        fail(f"run folder {run} does not exist")
    if not run.is_dir():
        fail(f"{run} is a file, not a run folder")
    if not (run / MANIFEST_FILE).exists():
        fail(f"{run} holds no {MANIFEST_FILE}: not a run folder written by `curate`")
    problems, checked = validate_run(run)
    for p in problems:
        typer.echo(f"FAIL {p}", err=True)
    if problems:
        typer.echo(f"{len(problems)} problem(s) in {run}", err=True)
        raise typer.Exit(1)
    typer.echo(f"ok: {checked}")


@app.command()
def viz(
    run: Annotated[Path, typer.Argument(help="A run folder written by `curate`.")],
    out: Annotated[Optional[Path], typer.Option("--out", help="The .rrd to write. Default: RUN/geofilter.rrd")] = None,
    max_frames: Annotated[int, typer.Option("--max-frames", min=1, help="Log at most this many filter decisions "
                                            "(each brings its whole trajectory; keeps the file small on big runs).")] = 500,
    source: Annotated[Optional[Path], typer.Option("--source", help="The run's source folder (for the depth images). "
                                                   "Default: the source as the manifest records it, from here.")] = None,
) -> None:
    """Write a Rerun recording (.rrd, no viewer needed) of the geometry filter's decisions."""
    from aerialvla.tools.viz import write_recording

    if out is not None:  # the default lies in RUN, which the manifest check covers
        _check_out_path(out, "--out", folder=False)
    try:
        path = write_recording(run, out or run / "geofilter.rrd", source_root=source, max_frames=max_frames)
    except (AerialVLAError, FileNotFoundError) as e:
        fail(str(e))
    typer.echo(f"wrote {path}  (open with: rerun {path})")


@app.command()
def card(
    run: Annotated[Path, typer.Argument(help="A run folder written by `curate`.")],
    card_dir: Annotated[Optional[Path], typer.Option("--card-dir", help="Default: data_cards/NAME.")] = None,
) -> None:
    """Regenerate the data card of a run from its manifest and ledger."""
    from aerialvla.formats.run_manifest import RunManifest
    from aerialvla.tools.datacard import card_folder

    try:
        folder = card_dir or card_folder(DEFAULT_CARDS, RunManifest.load(run).dataset.name)
        _check_out_path(folder, "--card-dir")
        path = _write_cards(run, folder)
    except (AerialVLAError, FileNotFoundError) as e:
        fail(f"{run} is not a completed run: {e}")
    typer.echo(f"wrote {path}")


@export_app.command("lerobot")
def export_lerobot(
    run: Annotated[Path, typer.Argument(help="A run folder written by `curate` (it must pass `validate`).")],
    out: Annotated[Optional[Path], typer.Option("--out", help="The dataset folder to write (an earlier export there is "
                                                "replaced). Default: RUN/lerobot, or RUN/lerobot-SPLIT with --split.")] = None,
    repo_id: Annotated[Optional[str], typer.Option("--repo-id", help="NAMESPACE/NAME to load it by, "
                                                   "`LeRobotDataset(NAME, root=DIR)`. Default: aerialvla/DATASET (the run's dataset name).")] = None,
    split: Annotated[Optional[list[str]], typer.Option("--split", help="Export only this split (repeat the option). "
                                                       "Default: every split, recorded as episode ranges in info.json.")] = None,
    file_mb: Annotated[float, typer.Option("--file-mb", min=0.001, help="Start a new data file when the next episode "
                                           "would pass this many MiB (LeRobot's default 100).")] = 100.0,
    quiet: QuietOpt = False,
) -> None:
    """Export a run as a LeRobot v3.0 dataset: one episode per trajectory, at one frame per image
    step (fps from the run's config: 2 with the layout's 0.1 s log period).

    Features: the mosaic (an image), `observation.state` (x, y, z, yaw), `action` (dx, dz, dpsi),
    `label.bins`, `label.text`, `label.land`, `label.evasion`, `source.frame` (the log tick); the task
    is the prompt's instruction and description. `frame_index` counts exported frames, so frames the
    curation dropped leave no gap; `timestamp` = frame_index / fps."""
    from aerialvla.export.lerobot import export_lerobot as write_export

    target = out or run / ("lerobot" if not split else "lerobot-" + "-".join(split))
    try:
        report = write_export(run, target, repo_id=repo_id, splits=split, data_file_mb=file_mb, progress=not quiet)
    except (AerialVLAError, OSError) as e:
        fail(str(e))
    ranges = ", ".join(f"{s} {r}" for s, r in report.splits.items())
    typer.echo(f"wrote {target}: {report.episodes} episodes ({ranges}), {report.frames} frames, {report.tasks} tasks, "
               f"{report.data_files} data file(s)")
    typer.echo(f"load with: LeRobotDataset({report.repo_id!r}, root={str(target)!r})")


@app.command()
def simulate(
    out: Annotated[Path, typer.Option("--out", help="Where to write the recording (TravelUAV layout + split files).")],
    maps: Annotated[Optional[list[str]], typer.Option("--maps", help="Map names (repeat the option); default: one map per style.")] = None,
    episodes: Annotated[int, typer.Option("--episodes", min=1, help="Episodes per map.")] = 8,
    seed: Annotated[int, typer.Option("--seed", help="Seeds the maps' episodes: the same seed gives the same files.")] = 0,
    profile: Annotated[str, typer.Option("--profile", help="Episode profile: default (starts 60-300 m from the target), "
                                         "quick (50-100 m, the `make curate` recording) or benchmark (50-270 m, the "
                                         "`make train` / `make eval` sets).")] = "default",
    split: Annotated[Optional[list[str]], typer.Option("--split", help="Record only the episodes of this split (repeat "
                                                       "the option): train, test_seen, test_unseen_object, test_unseen_map.")] = None,
    images: Annotated[bool, typer.Option("--images/--no-images", help="Write the camera images (curation needs them; "
                                         "a closed-loop evaluation set does not).")] = True,
    workers: WorkersOpt = _default_workers(),
    quiet: QuietOpt = False,
) -> None:
    """Record expert demonstrations in the embedded world, in the TravelUAV layout.

    Episodes already on disk are kept (resume); a failed episode is retried with the next seed."""
    from aerialvla.sim.maps import DEFAULT_MAPS
    from aerialvla.sim.simulate import PROFILES
    from aerialvla.sim.simulate import simulate as run_simulation

    if profile not in PROFILES:
        fail(f"unknown profile {profile!r}; choose one of {', '.join(PROFILES)}")
    _check_out_path(out, "--out")
    try:
        report = run_simulation(out, maps or list(DEFAULT_MAPS), episodes, seed, workers, not quiet,
                                profile=PROFILES[profile], splits=split, images=images)
    except (AerialVLAError, KeyError, ValueError) as e:
        fail(str(e))
    typer.echo(report.summary())


DEFAULT_TRAIN_DATA = Path("data/benchmark/train")
DEFAULT_TRAIN_RUN = Path("runs/benchmark-train")
DEFAULT_TRAIN_OUT = Path("runs/train")


def _benchmark_training_run(workers: int, progress: bool) -> Path:
    """`make train`'s data: the benchmark's training set, recorded once into data/benchmark/train/
    (`sim.simulate.training_recording`), curated with the default preset into runs/benchmark-train/
    (completed stages are skipped), its data card in data_cards/benchmark-train/."""
    from aerialvla.sim.simulate import training_recording

    report = training_recording(DEFAULT_TRAIN_DATA, progress=progress, workers=workers)
    if report.missing:
        raise AerialVLAError(f"the training recording lacks {len(report.missing)} episode(s): {report.summary()}")
    return _curate_default(DEFAULT_TRAIN_DATA, DEFAULT_TRAIN_RUN, workers, progress,
                           card_dir=DEFAULT_CARDS / DEFAULT_TRAIN_RUN.name)


def _curate_default(source: Path, run: Path, workers: int, progress: bool, *, card_dir: Path | None = None) -> Path:
    """Curate `source` into `run` with the default config (completed stages are skipped); its card
    beside it, and copied into `card_dir` when given."""
    from aerialvla.tools.datacard import write_data_card
    from pipeline.run_pipeline import run_pipeline
    from stages import all_stages

    ctx, header = _context(source, run, None, None, None, None, None, progress)
    typer.echo(f"curating {source} -> {run} (preset {ctx.config['preset']})", err=True)
    run_pipeline(all_stages(), ctx, workers=workers, progress=progress, header=header, on_stage=_print_stage)
    if card_dir is not None:
        _write_cards(ctx.out_dir, card_dir)
    else:
        write_data_card(ctx.out_dir, ctx.out_dir)
    return run


def _benchmark_recipe(cfg: Any, recipe: Any, out: Path, *, resume: bool, force: bool, workers: int,
                      progress: bool) -> Any:
    """`make train` without --run: the demonstrations, the expert's flights, DAgger rounds
    (`vla.flywheel`); the last training's report."""
    from dataclasses import replace

    from aerialvla.eval.dagger import RoundMismatch, collect
    from aerialvla.vla.flywheel import RECIPE_FEATURES, run_recipe
    from aerialvla.vla.training import train as run_training

    demos = _benchmark_training_run(workers, progress)
    reports: list[Any] = []

    def say(m: str) -> None:
        typer.echo(m, err=True)

    def fly(policy: str, data: Path, *, round: int, beta: float, seed: int) -> None:
        def record() -> Any:
            return collect(policy, data, source=DEFAULT_TRAIN_DATA, workers=workers, progress=progress,
                           settings_args=dict(round=round, beta=beta, seed=seed))

        try:
            report = record()
        except RoundMismatch as e:  # data/dagger/round<r> is the recipe's own cache, never a user's folder
            say(f"{e}: it is the toolkit's own cache, so it is recorded again")
            shutil.rmtree(data)
            report = record()
        say(report.summary())

    def train_on(c: Any, runs: list[Path], to: Path) -> None:
        reports.append(run_training(c, runs, to, resume=resume, force=force, progress=progress, log=say))

    if cfg.feature_cache is None:  # every round's training reuses the features of the runs before it
        cfg = replace(cfg, feature_cache=str(RECIPE_FEATURES))
    run_recipe(recipe, cfg, demos=demos, source=DEFAULT_TRAIN_DATA, final=out,
               curate=lambda s, r: _curate_default(s, r, workers, progress), collect=fly, train=train_on, log=say)
    return reports[-1]


@app.command()
def train(
    run: Annotated[Optional[list[Path]], typer.Option("--run", help="A curated run folder (repeat the option for "
                   "several). Default: the embedded benchmark's training set, recorded and curated on first use.")] = None,
    out: Annotated[Path, typer.Option("--out", help="Where the run goes: checkpoint/, training card, metrics, "
                                      "resumable state.")] = DEFAULT_TRAIN_OUT,
    model: Annotated[str, typer.Option("--model", help="compact: the small Llava trained from the shards "
                                       "(give --base DIR instead for LoRA on a local Llava checkpoint).")] = "compact",
    base: Annotated[Optional[Path], typer.Option("--base", help="A local Llava-family checkpoint folder: LoRA r 64 on its "
                                                 "language model, the projector trained, the paper's recipe.")] = None,
    config: Annotated[Optional[Path], typer.Option("--config", help="TOML or JSON overriding the training config "
                                                   "(see README).")] = None,
    epochs: Annotated[Optional[float], typer.Option("--epochs", min=0.0, help="Epochs (fractions allowed).")] = None,
    minutes: Annotated[Optional[float], typer.Option("--minutes", min=0.0, help="Instead of --epochs: a training-loop "
                                                     "time budget, turned into a step count once (recorded, so a "
                                                     "resume runs the same steps).")] = None,
    batch_size: Annotated[Optional[int], typer.Option("--batch-size", min=1, help="Samples per optimizer step.")] = None,
    seed: Annotated[Optional[int], typer.Option("--seed", help="Seeds the initialisation, the split and the order.")] = None,
    resume: Annotated[bool, typer.Option("--resume", help="Continue the unfinished run in --out (same config and "
                                         "data), or start one if there is none.")] = False,
    force: Annotated[bool, typer.Option("--force", help="Discard whatever --out holds and start over.")] = False,
    rounds: Annotated[Optional[int], typer.Option("--rounds", min=0, help="Without --run: DAgger rounds after the "
                                                  "expert's own flights (round 0), each flown by the previous "
                                                  "round's checkpoint. Default: the measured recipe's.")] = None,
    beta: Annotated[Optional[float], typer.Option("--beta", min=0.0, max=1.0, help="Without --run: the expert's "
                                                  "share of the steps in DAgger rounds >= 1.")] = None,
    collective_timeout: Annotated[Optional[float], typer.Option("--collective-timeout", min=0.001, help="Under "
                                  "torchrun: seconds a rank waits for the others at a collective before the job fails "
                                  "(default 1800: rank 0 extracts the features while the others wait).")] = None,
    workers: WorkersOpt = 2,
    quiet: QuietOpt = False,
) -> None:
    """Train a vision-language-action model on curated shards; write its checkpoint and training card.

    The loss covers the action text, LAND and end-of-sequence; validation holds out whole
    trajectories. A finished run in --out is reported, not retrained; an interrupted one continues
    with --resume and ends with the same weights as an uninterrupted one. Started by torchrun
    (`aerialvla-data torchrun ... train ...`), each process is one rank of a data-parallel run
    (docs/distributed-training.md)."""
    from aerialvla.kernel.actions import AXES
    from aerialvla.vla.distributed import (
        LOST_PEERS_EXIT,
        DistributedError,
        die_with_parent,
        report_failure,
        world_from_env,
    )
    from aerialvla.vla.training import train as run_training
    from aerialvla.vla.training_config import load_config_file, resolve

    try:
        world = world_from_env(collective_timeout)
    except DistributedError as e:
        fail(str(e))

    launched = world.parallel or bool(os.environ.get("TORCHELASTIC_ERROR_FILE"))  # by torchrun's agent

    def error(message: str, code: int = 2) -> None:
        if not launched:
            fail(message)
        report_failure(world, message)  # a rank's line goes to the launcher, which prints one for the job
        raise typer.Exit(code)

    if launched:
        die_with_parent()
    if world.parallel and not run:
        error("under torchrun, give --run: make train's recipe records, curates and flies in one process")
    if model != "compact":
        error(f"--model must be 'compact' (give --base DIR for a LoRA run), got {model!r}")
    if epochs is not None and minutes is not None:
        error("give --epochs or --minutes, not both")
    if run and (rounds is not None or beta is not None):
        error("--rounds and --beta choose make train's recipe; with --run, train on the runs given")
    try:
        overrides = load_config_file(config) if config else {}
        if base is not None:
            overrides["base"] = str(base)
        for key, value in (("epochs", epochs), ("minutes", minutes), ("seed", seed)):
            if value is not None:
                overrides[key] = value
        if epochs is not None:
            overrides["minutes"] = None
        if batch_size is not None:
            overrides["batch_size"] = batch_size
            if "micro_batch_size" not in overrides:
                micro = resolve({}, base=bool(overrides.get("base"))).micro_batch_size
                overrides["micro_batch_size"] = micro if batch_size % micro == 0 else batch_size
        overrides["workers"] = workers
        cfg = resolve(overrides, base=bool(overrides.get("base")))
        if run:
            report = run_training(cfg, run, out, resume=resume, force=force, progress=not quiet,
                                  log=lambda m: typer.echo(m, err=True), world=world)
        else:
            from aerialvla.vla.flywheel import Recipe

            recipe = Recipe(**{k: v for k, v in (("rounds", rounds), ("beta", beta)) if v is not None})
            report = _benchmark_recipe(cfg, recipe, out, resume=resume, force=force, workers=workers,
                                       progress=not quiet)
    except DistributedError as e:  # only a parallel run has peers to lose
        error(str(e), LOST_PEERS_EXIT)
    except _run_errors() as e:  # without --run the benchmark training set is curated first
        error(str(e))
    if not world.main:  # rank 0 reports
        return
    if report.up_to_date:
        typer.echo(f"{out} already holds this finished run ({report.steps} steps): checkpoint {out / 'checkpoint'} "
                   "(--force retrains)", err=True)
    else:
        rate = f", {report.samples_per_s:.1f} samples/s" if report.samples_per_s else ""
        typer.echo(f"trained {report.steps} steps in {report.wall_s:.0f} s{rate}; checkpoint {out / 'checkpoint'}, "
                   f"card {out / 'README.md'}", err=True)
    for name, group in report.validation.items():
        a = group["axes"]
        h = group["hint"]["lateral_expert_turning"]
        typer.echo(f"{name}: " + ", ".join(f"{k} exact {a[k]['exact']:.3f} (majority {a[k]['majority_exact']:.3f})" for k in AXES)
                   + f"; LAND P/R {_opt(group['land']['precision'])}/{_opt(group['land']['recall'])}; mirrored hint flips "
                   f"{_opt(h['mirror_flips'])} of {h['frames']} expert-turning lateral frames")


@app.command(context_settings={"allow_extra_args": True, "ignore_unknown_options": True})
def torchrun(ctx: typer.Context) -> None:
    """Train on several processes or machines: `aerialvla-data torchrun [TORCHRUN OPTIONS] train [TRAIN OPTIONS]`.

    torchrun's own options (--nproc-per-node N, --nnodes, --node-rank, --rdzv-backend, --rdzv-endpoint,
    --rdzv-id, ...) and launcher; each rank runs `aerialvla-data train` with the options after `train`.
    Rank 0 writes OUT; a resume needs the same number of processes. A failed rank stops the job with
    one line naming it (exit 2 when it stopped on bad input, 1 otherwise). See
    docs/distributed-training.md."""
    from aerialvla.vla.launch import LaunchError, launch

    try:
        launch(ctx.args)
    except LaunchError as e:
        typer.echo(f"error: {e}", err=True)
        raise typer.Exit(e.code) from None


@app.command()
def dagger(
    policy: Annotated[str, typer.Option("--policy", help="The policy that flies: a checkpoint folder written by "
                                        "`train` (or a non-privileged baseline, e.g. hint).")],
    out: Annotated[Path, typer.Option("--out", help="Where the round goes: <map>/<uuid>/ trajectories in the "
                                      "TravelUAV layout with expert_labels.json, dagger.json, round.json.")],
    source: Annotated[Path, typer.Option("--source", help="The training episodes to fly (their starts, targets, "
                                         "scenes and demonstrations). Default: the embedded benchmark's training "
                                         "set, recorded on first use.")] = DEFAULT_TRAIN_DATA,
    maps: Annotated[Optional[list[str]], typer.Option("--maps", help="Only these maps (repeat the option).")] = None,
    episodes: Annotated[Optional[int], typer.Option("--episodes", min=1, help="At most N episodes per map "
                                                    "(in MAP/UUID order). Default: all.")] = None,
    beta: Annotated[float, typer.Option("--beta", help="Probability per step that the expert takes the controls "
                                        "(TravelUAV's dagger_p is 0.4).")] = 0.4,
    seed: Annotated[int, typer.Option("--seed", help="Seeds who flies each step.")] = 0,
    round_: Annotated[int, typer.Option("--round", min=0, help="The round's number (names its trajectories).")] = 1,
    control: Annotated[str, typer.Option("--control", help="paper or release, as `eval`.")] = "paper",
    decode: Annotated[Optional[str], typer.Option("--decode", help="Override the checkpoint's decoding rule: "
                                                  "greedy, mode, median or mean.")] = None,
    workers: WorkersOpt = min(2, _default_workers()),
    quiet: QuietOpt = False,
) -> None:
    """Fly a policy on training episodes with the expert labelling every state it reaches (DAgger).

    Each step the expert flies with probability --beta, and for a few steps after a collision
    (put back two steps), stuck or no progress. Every flight is recorded in the TravelUAV layout
    with the expert's labels (expert_labels.json), so `curate --source OUT` makes shards of it
    and `train --run DEMOS --run ROUND` trains on the aggregate. Never flies a test episode or an
    unseen-map map. A killed round resumes: finished trajectories are kept."""
    from aerialvla.eval.control import CONTROL_MODES
    from aerialvla.eval.dagger import collect
    from aerialvla.eval.loop import LoopSettings

    if not 0.0 <= beta <= 1.0:
        fail(f"--beta must be in [0, 1], got {beta}")
    if control not in CONTROL_MODES:
        fail(f"unknown --control {control!r}; choose one of {', '.join(CONTROL_MODES)}")
    try:
        from aerialvla.sim.maps import check_map_name

        for m in maps or []:  # before the default set is recorded
            check_map_name(m)
        if source == DEFAULT_TRAIN_DATA:
            from aerialvla.sim.simulate import training_recording

            training_recording(DEFAULT_TRAIN_DATA, progress=not quiet, workers=workers)
        report = collect(policy, out, source=source, maps=maps, episodes=episodes, workers=workers,
                         progress=not quiet, decode=decode,
                         settings_args=dict(round=round_, beta=float(beta), seed=seed, loop=LoopSettings(control=control)))
    except _run_errors() as e:
        fail(str(e))
    typer.echo(report.summary())


def _opt(v: float | None) -> str:
    return "n/a" if v is None else f"{v:.2f}"


DEFAULT_EVAL_SOURCE = Path("data/benchmark/eval")
DEFAULT_EVAL_OUT = Path("runs/eval")
DEFAULT_CHECKPOINT = Path("runs/train/checkpoint")


@app.command("eval")
def eval_command(
    policy: Annotated[Optional[list[str]], typer.Option("--policy", help="random[:SEED], fixed, hint, expert, or a "
                                                        "checkpoint folder (repeat the option). Default: the four "
                                                        f"baselines, plus {DEFAULT_CHECKPOINT}/ when `make train` wrote it.")] = None,
    source: Annotated[Optional[Path], typer.Option("--source", help="Episodes to fly: MAP/UUID/ trajectory folders "
                                                   "with their split files. Default: the embedded evaluation set "
                                                   f"{DEFAULT_EVAL_SOURCE}/ (recorded on first use).")] = None,
    splits: Annotated[Optional[list[str]], typer.Option("--splits", help="Splits to fly (repeat the option): test_seen, "
                                                        "test_unseen_object, test_unseen_map, train, unassigned, all. "
                                                        "Default: the three test splits (every trajectory when the "
                                                        "source has no split files).")] = None,
    episodes: Annotated[Optional[int], typer.Option("--episodes", min=1, help="At most N episodes per split "
                                                    "(in MAP/UUID order). Default: all.")] = None,
    out: Annotated[Path, typer.Option("--out", help="Evaluation folder: OUT/POLICY/results in the benchmark's "
                                      "layout, episodes.parquet, metrics.json; OUT/report.md.")] = DEFAULT_EVAL_OUT,
    control: Annotated[str, typer.Option("--control", help="paper (velocity along the offset at 1 m/s, free yaw) "
                                         "or release (turn first, then move or climb, brake 0.5 s).")] = "paper",
    preset: Annotated[Optional[str], typer.Option("--preset", help="The baselines' action space and curation defaults: "
                                                  "paper (default) or aerovla. A checkpoint flies with the preset and "
                                                  "inputs it was trained on; a --preset contradicting it is refused.")] = None,
    workers: WorkersOpt = min(2, _default_workers()),
    seed: Annotated[int, typer.Option("--seed", help="Seeds the baselines (per episode); the same seed gives the same files.")] = 0,
    airsim: Annotated[Optional[str], typer.Option("--airsim", help="HOST:PORT of a running AirSim (real or `sim serve`) "
                                                  "instead of the embedded servers started per worker.")] = None,
    client: Annotated[str, typer.Option("--client", help="AirSim client package: cosysairsim (installed) or airsim "
                                        "(1.8.1, installed by hand, see the README).")] = "cosysairsim",
    spawn_areas: SpawnOpt = None,
    rrd: Annotated[bool, typer.Option("--rrd", help="Also write a Rerun recording per episode (OUT/POLICY/rrd/).")] = False,
    force: Annotated[bool, typer.Option("--force", help="Replace a policy folder holding results of another configuration.")] = False,
    max_steps: Annotated[int, typer.Option("--max-steps", min=1, help="Policy steps before an episode ends (the benchmark's 200).")] = 200,
    decode: Annotated[Optional[str], typer.Option("--decode", help="Override every checkpoint's decoding rule: greedy "
                                                  "(digit by digit), or from each axis's distribution over its 99 "
                                                  "bins: mode (most probable), median or mean (expected bin).")] = None,
    connect_timeout: Annotated[float, typer.Option("--connect-timeout", min=0.0, help="Seconds to wait for --airsim to answer.")] = 20.0,
    quiet: QuietOpt = False,
) -> None:
    """Fly policies in closed loop through the AirSim client and score them as the TravelUAV benchmark does.

    Each step the policy sees the curation's mosaic and prompt and answers with action text; NE, SR,
    OSR and SPL are computed as the benchmark's metric script does, which prints the same numbers on
    OUT/POLICY/results. Finished episodes are reused when nothing changed; an interrupted
    evaluation resumes. Exit 1 when an episode ended in error (simulator lost twice, policy raised)."""
    from aerialvla.eval.client import client_package, parse_address
    from aerialvla.eval.evaluate import evaluate
    from aerialvla.eval.registry import BASELINES, check_spec
    from aerialvla.kernel.actions import preset as action_space

    specs = list(policy) if policy else list(BASELINES) + (
        [str(DEFAULT_CHECKPOINT)] if DEFAULT_CHECKPOINT.is_dir() else [])
    try:
        if preset is not None:  # an unknown name first, before a checkpoint's preset is compared with it
            action_space(preset)
        for spec in specs:  # before the default source is recorded
            check_spec(spec, preset)
        client_package(client)
        _check_out_path(out, "--out")
        address = parse_address(airsim) if airsim else None
        if source is None:
            from aerialvla.sim.simulate import evaluation_recording

            evaluation_recording(DEFAULT_EVAL_SOURCE, progress=not quiet, workers=workers)
            source = DEFAULT_EVAL_SOURCE
        results = evaluate(specs, source=source, out=out, splits=splits, per_split=episodes, control=control,
                           preset=preset, workers=workers, seed=seed, airsim=address, client=client, rrd=rrd,
                           force=force, spawn_areas=spawn_areas, progress=not quiet, max_steps=max_steps,
                           connect_wait_s=connect_timeout, decode=decode)
    except (AerialVLAError, ValueError) as e:
        fail(str(e))
    errors = 0
    for r in results:
        m = r.metrics["overall"]["full"]
        errors += r.metrics["errors"]
        ne = "-" if m["ne"] is None else f"{m['ne']:.2f}"
        spl = "-" if m["spl"] is None else f"{m['spl']:.2f}"
        typer.echo(f"{r.name:>12}: SR {m['sr']:6.2f}  OSR {m['osr']:6.2f}  SPL {spl:>6}  NE {ne:>7} m  "
                   f"({m['n']} scored, {r.flown} flown, {r.reused} reused, {r.metrics['errors']} error)")
    typer.echo(f"report: {out / 'report.md'}")
    if errors:
        typer.echo(f"error: {errors} episode(s) ended in error (see {out / 'report.md'}); rerun to fly them again", err=True)
        raise typer.Exit(1)


@sim_app.command("serve")
def sim_serve(
    map_name: Annotated[str, typer.Option("--map", help="Map name, e.g. CityBlocks, LowTown, ForestPark.")],
    port: Annotated[int, typer.Option("--port", min=1, max=65535, help="TCP port (AirSim's default 41451).")] = 41451,
    host: Annotated[str, typer.Option("--host", help="Bind address; loopback unless you ask for another.")] = "127.0.0.1",
    settings: Annotated[Optional[Path], typer.Option("--settings", help="AirSim settings.json for the camera table.")] = None,
) -> None:
    """Serve the embedded world over the AirSim msgpack-rpc protocol until interrupted."""
    from aerialvla.sim.server import main_serve

    try:
        main_serve(map_name, port, host, settings)
    except (AerialVLAError, KeyError, ValueError, OSError) as e:
        fail(str(e))


@app.command()
def version() -> None:
    """Print the toolkit version."""
    typer.echo(__version__)


def main() -> None:
    try:
        app()
    except KeyboardInterrupt:
        typer.echo("interrupted; rerun the same command to resume", err=True)
        sys.exit(130)


if __name__ == "__main__":
    main()
