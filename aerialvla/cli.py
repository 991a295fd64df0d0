"""`aerialvla-data`: curate, inspect, validate, visualise; simulate and serve the embedded world; train.

Expected failures (bad input, bad config, an incomplete run) print one line and exit 2; they
never show a traceback.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Annotated, Any, Optional

import typer

from aerialvla import __version__
from aerialvla.errors import AerialVLAError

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
app.add_typer(stage_app, name="stage")
app.add_typer(sim_app, name="sim")

DEFAULT_EMBEDDED = Path("data/embedded")
DEFAULT_RUNS = Path("runs")
DEFAULT_CARDS = Path("data_cards")


def fail(message: str) -> None:
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(2)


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
QuietOpt = Annotated[bool, typer.Option("--quiet", help="No progress bars.")]


def _context(source: Path | None, out: Path | None, config: Path | None, preset: str | None,
             splits: Path | None, spawn_areas: Path | None, progress: bool) -> tuple[Any, dict[str, Any]]:
    from aerialvla.config import load_config_file, resolve
    from pipeline.hashing import code_version, stable_hash
    from pipeline.stage import RunContext
    from stages.shards import content_config
    from stages.sources import check_source

    if source is None:
        source = _embedded_source(progress)
    source = source.resolve()
    check_source(source)
    overrides: dict[str, Any] = load_config_file(config) if config else {}
    if preset:
        overrides["preset"] = preset
    cfg = resolve(overrides)
    cfg["name"] = cfg["name"] or source.name
    for label, path in (("splits folder", splits), ("spawn-area table", spawn_areas)):
        if path is not None and not path.exists():
            fail(f"{label} {path} does not exist")
    cfg["inputs"] = {"splits_dir": str(splits.resolve()) if splits else None,
                     "spawn_areas": str(spawn_areas.resolve()) if spawn_areas else None}
    out = (out or DEFAULT_RUNS / cfg["name"]).resolve()
    out.mkdir(parents=True, exist_ok=True)
    ctx = RunContext(out_dir=out, source_root=source, config=cfg, code_version=code_version())
    header = {
        "toolkit": {"name": "aerialvla-data", "version": __version__, "code_version": ctx.code_version},
        "dataset": {"name": cfg["name"], "source": str(source)},
        "preset": cfg["preset"],
        "config": cfg,
        "config_hash": stable_hash(content_config(cfg)),
    }
    return ctx, header


def _embedded_source(progress: bool) -> Path:
    """The embedded world's default recording, simulated once into data/embedded/."""
    from aerialvla.sim.simulate import default_recording

    return default_recording(DEFAULT_EMBEDDED, progress=progress)


def _print_stage(report: Any) -> None:
    c = report.manifest["counts"]
    drops = ", ".join(f"{k} {v}" for k, v in {**c["dropped"], **c["quarantined"]}.items()) or "none"
    state = "up to date, skipped" if report.skipped else f"{report.tasks_run}/{report.tasks} tasks run"
    typer.echo(f"  {report.name:<9} in {c['in']:>7}  kept {c['kept']:>7}  out: {drops}  ({state})", err=True)


@app.command()
def curate(
    source: SourceOpt = None, out: OutOpt = None, config: ConfigOpt = None, preset: PresetOpt = None,
    workers: WorkersOpt = _default_workers(), splits: SplitsOpt = None, spawn_areas: SpawnOpt = None,
    card_dir: Annotated[Path, typer.Option("--card-dir", help="Where the data card goes (one folder per dataset).")] = DEFAULT_CARDS,
    quiet: QuietOpt = False,
) -> None:
    """Curate a dataset: every stage, then the ledger, the manifest and the data card.

    Stages: ingest, mosaic, hints, geofilter, binning, shards. Completed work is skipped; an
    interrupted run resumes where it stopped, with byte-identical results."""
    from pipeline.run import ReconciliationError, run_pipeline
    from stages import STAGES

    try:
        ctx, header = _context(source, out, config, preset, splits, spawn_areas, not quiet)
        typer.echo(f"curating {ctx.source_root} -> {ctx.out_dir} (preset {ctx.config['preset']}, {workers} worker(s))", err=True)
        report = run_pipeline(STAGES, ctx, workers=workers, progress=not quiet, header=header, on_stage=_print_stage)
        card = _write_cards(ctx.out_dir, card_dir / ctx.config["name"])
    except (AerialVLAError, ReconciliationError) as e:
        fail(str(e))
    t = report.manifest["totals"]
    g = report.manifest["geofilter"]
    typer.echo(f"frames in {t['frames_in']}: kept {t['kept']}, dropped {t['dropped']} (geofilter {g['drop_percent_of_input']:.2f}% "
               f"of input, {g['evasions']} evasions kept), quarantined {t['quarantined']}", err=True)
    typer.echo(f"shards: {len(report.manifest['shards'])} files in {ctx.out_dir / 'shards'}; ledger {ctx.out_dir / 'ledger.parquet'}; "
               f"data card {card}", err=True)


def _write_cards(run: Path, card_dir: Path) -> Path:
    """The card beside the shards (so RUN is a dataset folder whose data_files resolve), and a copy
    in the project's data_cards/ folder."""
    import shutil

    from aerialvla.datacard import write_data_card

    card = write_data_card(run, run)
    shutil.copytree(run / "plots", card_dir / "plots", dirs_exist_ok=True)
    shutil.copyfile(card, card_dir / "README.md")
    return card_dir / "README.md"


def _make_stage_command(name: str) -> None:
    def command(
        source: SourceOpt = None, out: OutOpt = None, config: ConfigOpt = None, preset: PresetOpt = None,
        workers: WorkersOpt = _default_workers(), splits: SplitsOpt = None, spawn_areas: SpawnOpt = None,
        quiet: QuietOpt = False,
    ) -> None:
        from pipeline.runner import StageOrderError
        from pipeline.run import run_pipeline
        from stages import STAGES

        try:
            ctx, _ = _context(source, out, config, preset, splits, spawn_areas, not quiet)
            run_pipeline(STAGES, ctx, workers=workers, progress=not quiet, only=name, on_stage=_print_stage)
        except (AerialVLAError, StageOrderError) as e:
            fail(str(e))

    command.__doc__ = f"Run the {name} stage alone (skipped when its inputs and config are unchanged)."
    stage_app.command(name)(command)


for _name in ("ingest", "mosaic", "hints", "geofilter", "binning", "shards"):
    _make_stage_command(_name)


@app.command()
def inspect(
    file: Annotated[Path, typer.Argument(help="A .mcap or .parquet shard.")],
    frame: Annotated[Optional[int], typer.Option("--frame", help="Show one frame (row order in the file).")] = None,
    export: Annotated[Optional[Path], typer.Option("--export", help="With --frame: write the mosaic with its labels drawn (PNG).")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Machine-readable output.")] = False,
) -> None:
    """What is in a shard, at a glance: container facts, channels or schema, then the content."""
    from aerialvla.inspect import inspect_file

    if export is not None and frame is None:
        fail("--export needs --frame N")
    raise typer.Exit(inspect_file(file, frame=frame, export=export, as_json=as_json))


@app.command()
def validate(run: Annotated[Path, typer.Argument(help="A run folder written by `curate`.")]) -> None:
    """Check a run: shard hashes, schemas and count reconciliation (exit 1 on any mismatch)."""
    from aerialvla.validate import validate_run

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
) -> None:
    """Write a Rerun recording (.rrd, no viewer needed) of the geometry filter's decisions."""
    from aerialvla.viz import write_recording

    try:
        path = write_recording(run, out or run / "geofilter.rrd", max_frames=max_frames)
    except (AerialVLAError, FileNotFoundError) as e:
        fail(str(e))
    typer.echo(f"wrote {path}  (open with: rerun {path})")


@app.command()
def card(
    run: Annotated[Path, typer.Argument(help="A run folder written by `curate`.")],
    card_dir: Annotated[Optional[Path], typer.Option("--card-dir", help="Default: data_cards/NAME.")] = None,
) -> None:
    """Regenerate the data card of a run from its manifest and ledger."""
    import json

    try:
        name = json.loads((run / "manifest.json").read_text())["dataset"]["name"]
        path = _write_cards(run, card_dir or DEFAULT_CARDS / name)
    except (AerialVLAError, FileNotFoundError, KeyError) as e:
        fail(f"{run} is not a completed run: {e}")
    typer.echo(f"wrote {path}")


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
    try:
        report = run_simulation(out, maps or list(DEFAULT_MAPS), episodes, seed, workers, not quiet,
                                profile=PROFILES[profile], splits=split)
    except (AerialVLAError, KeyError, ValueError) as e:
        fail(str(e))
    typer.echo(report.summary())


DEFAULT_TRAIN_DATA = Path("data/benchmark/train")
DEFAULT_TRAIN_RUN = Path("runs/benchmark-train")
DEFAULT_TRAIN_OUT = Path("runs/train")
# The seen map styles (the park is the unseen-map test split); indices per map, of which the
# train split is 6 in every 8 (the others are the test indices the evaluation set records).
TRAIN_MAPS = ("CityBlocks", "LowTown")
TRAIN_EPISODES_PER_MAP = 96


def _benchmark_training_run(workers: int, progress: bool) -> Path:
    """`make train`'s data: the benchmark profile's training episodes, recorded once into
    data/benchmark/train/ (TRAIN_SEED, train split only), curated with the default preset into
    runs/benchmark-train/ (completed stages are skipped), its data card in that folder."""
    from aerialvla.sim.simulate import BENCHMARK_PROFILE, TRAIN_SEED
    from aerialvla.sim.simulate import simulate as run_simulation
    from pipeline.run import run_pipeline
    from stages import STAGES

    report = run_simulation(DEFAULT_TRAIN_DATA, TRAIN_MAPS, TRAIN_EPISODES_PER_MAP, TRAIN_SEED, workers, progress,
                            profile=BENCHMARK_PROFILE, splits=("train",))
    if report.missing:
        raise AerialVLAError(f"the training recording lacks {len(report.missing)} episode(s): {report.summary()}")
    ctx, header = _context(DEFAULT_TRAIN_DATA, DEFAULT_TRAIN_RUN, None, None, None, None, progress)
    typer.echo(f"curating {DEFAULT_TRAIN_DATA} -> {DEFAULT_TRAIN_RUN} (preset {ctx.config['preset']})", err=True)
    run_pipeline(STAGES, ctx, workers=workers, progress=progress, header=header, on_stage=_print_stage)
    # The card beside the run only: a machine-made recording, not one of the project's data cards.
    from aerialvla.datacard import write_data_card

    write_data_card(ctx.out_dir, ctx.out_dir)
    return DEFAULT_TRAIN_RUN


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
    workers: WorkersOpt = 2,
    quiet: QuietOpt = False,
) -> None:
    """Train a vision-language-action model on curated shards; write its checkpoint and training card.

    The loss covers the action text, LAND and end-of-sequence; validation holds out whole
    trajectories. A finished run in --out is reported, not retrained; an interrupted one continues
    with --resume and ends with the same weights as an uninterrupted one."""
    from aerialvla.actions import AXES
    from aerialvla.vla.config import load_config_file, resolve
    from aerialvla.vla.training import train as run_training

    if model != "compact":
        fail(f"--model must be 'compact' (give --base DIR for a LoRA run), got {model!r}")
    if epochs is not None and minutes is not None:
        fail("give --epochs or --minutes, not both")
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
        runs = run or [_benchmark_training_run(workers, not quiet)]
        report = run_training(cfg, runs, out, resume=resume, force=force, progress=not quiet,
                              log=lambda m: typer.echo(m, err=True))
    except AerialVLAError as e:
        fail(str(e))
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


def _opt(v: float | None) -> str:
    return "n/a" if v is None else f"{v:.2f}"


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
