"""`aerialvla-data`: curate, inspect, validate, visualise, export; simulate and serve the embedded
world; train a compact VLA; evaluate policies in closed loop.

Expected failures (bad input, bad config, an incomplete run) print one line and exit 2; they
never show a traceback.
"""

from __future__ import annotations

import inspect as signatures  # `inspect` is a command here
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, NoReturn, Optional

import typer

from aerialvla import __version__
from aerialvla.formats.paths import CHECKPOINT, DATA_CARDS, EVAL_DATA, EVAL_OUT, TRAIN_DATA, TRAIN_OUT, check_out_path
from aerialvla.kernel.errors import AerialVLAError, OutPathError
from pipeline.executors import DEFAULT_CONNECT_TIMEOUT_S, DEFAULT_RETRIES, default_workers  # Ray: imported when used
from stages import STAGE_ORDER  # names only: the stage modules are imported when a command runs

if TYPE_CHECKING:
    from aerialvla.curate import CurateReport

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


def fail(message: str) -> NoReturn:
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(2)


def _say(message: str) -> None:
    """A line of a command's log: stderr, so that stdout holds only its result."""
    typer.echo(message, err=True)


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


def _run_errors() -> tuple[type[Exception], ...]:
    """The failures a run reports in one line: bad input, an executor that cannot run, tasks that failed."""
    from pipeline.executors import ExecutorError
    from pipeline.parts import StageOrderError
    from pipeline.run_pipeline import ReconciliationError
    from pipeline.run_stage import TaskFailedError, WorkerMismatchError

    return AerialVLAError, ExecutorError, ReconciliationError, StageOrderError, TaskFailedError, WorkerMismatchError


@app.command()
def curate(
    source: SourceOpt = None, out: OutOpt = None, config: ConfigOpt = None, preset: PresetOpt = None,
    workers: CurateWorkersOpt = None, splits: SplitsOpt = None, spawn_areas: SpawnOpt = None,
    license: LicenseOpt = None,
    card_dir: Annotated[Path, typer.Option("--card-dir", help="Where the data card goes (one folder per dataset).")] = DATA_CARDS,
    executor: ExecutorOpt = "local", ray_address: RayAddressOpt = None, ray_retries: RayRetriesOpt = DEFAULT_RETRIES,
    ray_timeout: RayTimeoutOpt = DEFAULT_CONNECT_TIMEOUT_S, ray_root: RayRootOpt = None, quiet: QuietOpt = False,
) -> None:
    """Curate a dataset: every stage, then the ledger, the manifest and the data card.

    Stages: ingest, mosaic, hints, geofilter, binning, shards. Completed work is skipped; an
    interrupted run resumes where it stopped, with byte-identical results. The source is recorded
    as given (a relative path) or by its folder name, never as an absolute path.

    With `--executor ray` the per-trajectory chains and the shard tasks run as Ray tasks, on a Ray
    started here or on the cluster at `--ray-address`; the bytes written are the same."""
    report = _curation(**locals())  # every parameter is an option of the curation
    m = report.manifest
    t, g = m.totals, m.geofilter
    _say(f"frames in {t.received}: kept {t.kept}, dropped {t.dropped} (geofilter {g.drop_percent_of_input:.2f}% "
         f"of input, {g.evasions} evasions kept), quarantined {t.quarantined}")
    _say(f"shards: {len(m.shards)} files in {report.out / 'shards'}; ledger {report.out / 'ledger.parquet'}; "
         f"data card {report.card}")


def _curation(only: str | None = None, *, quiet: bool, **options: Any) -> CurateReport:
    """The body `curate` and every `stage` command share: one curation of their options."""
    from aerialvla.curate import CurateOptions
    from aerialvla.curate import curate as run_curation

    try:
        return run_curation(CurateOptions(only=only, progress=not quiet, **options), log=_say)
    except _run_errors() as e:
        fail(str(e))


def _make_stage_command(name: str) -> None:
    """`stage NAME`: curate's options but --license and --card-dir (one stage writes no card)."""
    def command(**options: Any) -> None:
        _curation(name, **options)

    params = signatures.signature(curate, eval_str=True).parameters.values()  # what typer reads the options from
    command.__signature__ = signatures.Signature(  # type: ignore[attr-defined]
        [p for p in params if p.name not in ("license", "card_dir")])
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

    try:
        if out is not None:  # the default lies in RUN, which the manifest check covers
            check_out_path(out, "--out", folder=False)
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
    from aerialvla.curate import rewrite_card

    try:
        path = rewrite_card(run, card_dir)
    except OutPathError as e:
        fail(str(e))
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
    workers: WorkersOpt = default_workers(),
    quiet: QuietOpt = False,
) -> None:
    """Record expert demonstrations in the embedded world, in the TravelUAV layout.

    Episodes already on disk are kept (resume); a failed episode is retried with the next seed."""
    from aerialvla.sim.simulate import SimulateOptions, record

    options = SimulateOptions(out=out, maps=maps or (), episodes=episodes, seed=seed, profile=profile, splits=split,
                              images=images, workers=workers, progress=not quiet)
    try:
        report = record(options)
    except (AerialVLAError, KeyError, ValueError) as e:
        fail(str(e))
    typer.echo(report.summary())


@app.command()
def train(
    run: Annotated[Optional[list[Path]], typer.Option("--run", help="A curated run folder (repeat the option for "
                   "several). Default: the embedded benchmark's training set, recorded and curated on first use.")] = None,
    out: Annotated[Path, typer.Option("--out", help="Where the run goes: checkpoint/, training card, metrics, "
                                      "resumable state.")] = TRAIN_OUT,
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
    from aerialvla.train import train as run_training
    from aerialvla.vla.distributed import (
        LOST_PEERS_EXIT,
        DistributedError,
        die_with_parent,
        report_failure,
        world_from_env,
    )
    from aerialvla.vla.training import TrainOptions

    try:
        world = world_from_env(collective_timeout)
    except DistributedError as e:
        fail(str(e))

    launched = world.parallel or bool(os.environ.get("TORCHELASTIC_ERROR_FILE"))  # by torchrun's agent

    def error(message: str, code: int = 2) -> NoReturn:
        if not launched:
            fail(message)
        report_failure(world, message)  # a rank's line goes to the launcher, which prints one for the job
        raise typer.Exit(code)

    if launched:
        die_with_parent()
    options = TrainOptions(runs=tuple(run or ()), out=out, model=model, base=base, config=config, epochs=epochs,
                           minutes=minutes, batch_size=batch_size, seed=seed, resume=resume, force=force, rounds=rounds,
                           beta=beta, workers=workers, progress=not quiet)
    try:
        report = run_training(options, world=world, log=_say)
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
                                         "set, recorded on first use.")] = TRAIN_DATA,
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
    workers: WorkersOpt = min(2, default_workers()),
    quiet: QuietOpt = False,
) -> None:
    """Fly a policy on training episodes with the expert labelling every state it reaches (DAgger).

    Each step the expert flies with probability --beta, and for a few steps after a collision
    (put back two steps), stuck or no progress. Every flight is recorded in the TravelUAV layout
    with the expert's labels (expert_labels.json), so `curate --source OUT` makes shards of it
    and `train --run DEMOS --run ROUND` trains on the aggregate. Never flies a test episode or an
    unseen-map map. A killed round resumes: finished trajectories are kept."""
    from aerialvla.eval.dagger import DaggerOptions, record_round

    options = DaggerOptions(policy=policy, out=out, source=source, maps=maps, episodes=episodes, beta=beta, seed=seed,
                            round=round_, control=control, decode=decode, workers=workers, progress=not quiet)
    try:
        report = record_round(options)
    except _run_errors() as e:
        fail(str(e))
    typer.echo(report.summary())


def _opt(v: float | None) -> str:
    return "n/a" if v is None else f"{v:.2f}"


@app.command("eval")
def eval_command(
    policy: Annotated[Optional[list[str]], typer.Option("--policy", help="random[:SEED], fixed, hint, expert, or a "
                                                        "checkpoint folder (repeat the option). Default: the four "
                                                        f"baselines, plus {CHECKPOINT}/ when `make train` wrote it.")] = None,
    source: Annotated[Optional[Path], typer.Option("--source", help="Episodes to fly: MAP/UUID/ trajectory folders "
                                                   "with their split files. Default: the embedded evaluation set "
                                                   f"{EVAL_DATA}/ (recorded on first use).")] = None,
    splits: Annotated[Optional[list[str]], typer.Option("--splits", help="Splits to fly (repeat the option): test_seen, "
                                                        "test_unseen_object, test_unseen_map, train, unassigned, all. "
                                                        "Default: the three test splits (every trajectory when the "
                                                        "source has no split files).")] = None,
    episodes: Annotated[Optional[int], typer.Option("--episodes", min=1, help="At most N episodes per split "
                                                    "(in MAP/UUID order). Default: all.")] = None,
    out: Annotated[Path, typer.Option("--out", help="Evaluation folder: OUT/POLICY/results in the benchmark's "
                                      "layout, episodes.parquet, metrics.json; OUT/report.md.")] = EVAL_OUT,
    control: Annotated[str, typer.Option("--control", help="paper (velocity along the offset at 1 m/s, free yaw) "
                                         "or release (turn first, then move or climb, brake 0.5 s).")] = "paper",
    preset: Annotated[Optional[str], typer.Option("--preset", help="The baselines' action space and curation defaults: "
                                                  "paper (default) or aerovla. A checkpoint flies with the preset and "
                                                  "inputs it was trained on; a --preset contradicting it is refused.")] = None,
    workers: WorkersOpt = min(2, default_workers()),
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
    from aerialvla.eval.evaluate import EvalOptions, evaluate

    options = EvalOptions(policies=tuple(policy or ()), source=source, out=out, splits=splits, per_split=episodes,
                          control=control, preset=preset, workers=workers, seed=seed, airsim=airsim, client=client,
                          rrd=rrd, force=force, spawn_areas=spawn_areas, progress=not quiet, max_steps=max_steps,
                          connect_wait_s=connect_timeout, decode=decode)
    try:
        results = evaluate(options)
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
