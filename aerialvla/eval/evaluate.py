"""`evaluate`: fly every policy on every selected episode, resumably, in parallel, and score it.

Workers are processes (`--workers`), each with its own embedded server per map (`servers.py`), or
one connection each to `--airsim HOST:PORT`; with one worker everything runs in this process.
An episode's files depend only on its source, the policy, the configuration and its seed
(`episode_seed`), never on which worker flew it or what that worker's server did before, so any
worker count writes the same bytes.

Faults: a server that dies or stops answering mid-episode (SimulatorLost), or refuses a request,
marks the attempt `error` with the reason; the episode is flown once more on a fresh server (a
new embedded process; a new connection to --airsim) and, if that fails too, recorded as an
`error` episode (no results folder, not scored, flown again by the next run). A policy that
raises is an `error` episode at once.
"""

from __future__ import annotations

import hashlib
import multiprocessing
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import polars as pl
from tqdm import tqdm

from aerialvla.eval import client as sim_client
from aerialvla.eval.episodes import SPLIT_LABELS, EpisodeSource, land_rate, select_episodes, with_description_seed
from aerialvla.eval.loop import Flight, LoopSettings, fly, loop_settings
from aerialvla.eval.metrics import navigation_error, policy_metrics, spl_score
from aerialvla.eval.registry import BASELINES, check_decode, check_spec, load_policy
from aerialvla.eval.results import PolicyOutput, folder_name
from aerialvla.eval.servers import EmbeddedServer
from aerialvla.formats.inputs import DEFAULT_PRESET, InputSettings
from aerialvla.formats.paths import CHECKPOINT, EVAL_DATA, EVAL_OUT, check_out_path
from aerialvla.kernel.actions import preset as action_space
from aerialvla.kernel.errors import ConfigError, PolicyFailure, SimulatorError
from aerialvla.kernel.trajectory import path_length
from aerialvla.policy import Policy, PolicySpecError
from pipeline.atomic import write_json_atomic, write_parquet_atomic
from pipeline.hashing import source_fingerprint, stable_hash

ATTEMPTS = 2
SERVERS_PER_WORKER = 3  # embedded servers a worker keeps running (least recently used stopped first)


@dataclass(frozen=True)
class EvalOptions:
    """An evaluation as the `eval` command (or a script) asks for it. `policies`: load_policy specs
    (Policy objects only with one worker); none: the baselines, plus make train's checkpoint when
    it exists."""

    policies: Sequence[str | Policy] = ()
    source: Path | None = None  # None: the embedded evaluation set, recorded on first use
    out: Path = EVAL_OUT
    splits: Sequence[str] | None = None
    per_split: int | None = None  # at most this many episodes per split
    control: str = "paper"
    preset: str | None = None
    workers: int = 1
    seed: int = 0
    airsim: str | None = None  # HOST:PORT of a running AirSim; None: embedded servers
    client: str = "cosysairsim"
    rrd: bool = False
    force: bool = False
    spawn_areas: Path | None = None
    progress: bool = True
    max_steps: int = 200
    connect_wait_s: float = 20.0
    decode: str | None = None  # replaces every checkpoint's own decoding rule


@dataclass(frozen=True)
class EvalSettings:
    loop: LoopSettings  # one policy's: its inputs' mosaic and preset
    seed: int = 0
    airsim: tuple[str, int] | None = None  # None: embedded servers
    client: str = "cosysairsim"
    rrd: bool = False
    connect_wait_s: float = 20.0


@dataclass(frozen=True)
class Task:
    spec: str  # as given to load_policy (workers load their own copy)
    options: tuple[tuple[str, Any], ...]
    eval_dir: Path
    policy_name: str
    episode: EpisodeSource
    settings: EvalSettings  # its policy's
    fingerprint: str
    seed: int


@dataclass(frozen=True)
class PolicyPlan:
    """One policy's part of an evaluation, decided (and its folder prepared) before anything flies."""

    spec: str | None  # None: a policy object
    policy: Policy
    describe: dict[str, Any]
    inputs: InputSettings
    episodes: list[EpisodeSource]  # naming the descriptions its inputs' seed chooses
    settings: EvalSettings  # with its inputs' loop
    output: PolicyOutput
    config_hash: str


@dataclass
class PolicyResult:
    name: str
    describe: dict[str, Any]
    rows: list[dict[str, Any]]
    metrics: dict[str, Any]
    output: PolicyOutput
    inputs: InputSettings  # what it was flown with
    reused: int = 0
    flown: int = 0


def eval_code_version() -> str:
    """sha256 over the code an episode's flight depends on: this module and every toolkit module it
    imports, lazily or not (the baselines, the checkpoint loader, the embedded server), as the
    curation fingerprints its stages."""
    return source_fingerprint(__name__, ("aerialvla", "pipeline"))


def episode_seed(seed: int, episode_id: str) -> int:
    return int.from_bytes(hashlib.sha256(f"aerialvla-eval/{seed}/{episode_id}".encode()).digest()[:8], "big")


# ---------------------------------------------------------------------- worker side

@dataclass
class _WorkerState:
    policies: dict[tuple, Policy] = field(default_factory=dict)
    links: dict[str, tuple[EmbeddedServer | None, sim_client.AirSimLink]] = field(default_factory=dict)


_WORKER = _WorkerState()


def _policy(task: Task) -> Policy:
    key = (task.spec, task.settings.loop.preset, task.options)
    if key not in _WORKER.policies:
        _WORKER.policies[key] = load_policy(task.spec, preset=task.settings.loop.preset, **dict(task.options))
    return _WORKER.policies[key]


def _link_key(task: Task) -> str:
    return "airsim" if task.settings.airsim else task.episode.map_name


def _link(task: Task, *, fresh: bool) -> sim_client.AirSimLink:
    s = task.settings
    key = _link_key(task)
    if fresh or (key in _WORKER.links and _WORKER.links[key][0] is not None and not _WORKER.links[key][0].alive):
        _drop_link(key)
    if key in _WORKER.links:
        _WORKER.links[key] = _WORKER.links.pop(key)  # most recently used last
    else:
        while len(_WORKER.links) >= SERVERS_PER_WORKER:
            _drop_link(next(iter(_WORKER.links)))
        server = None
        if s.airsim:
            host, port = s.airsim
        else:
            server = EmbeddedServer.start(task.episode.map_name)
            host, port = server.host, server.port
        try:
            link = sim_client.connect(host, port, client=s.client, wait_s=s.connect_wait_s)
        except SimulatorError:
            if server is not None:
                server.stop()
            raise
        _WORKER.links[key] = (server, link)
    return _WORKER.links[key][1]


def _drop_link(key: str) -> None:
    server, link = _WORKER.links.pop(key, (None, None))
    if link is not None:
        link.close()
    if server is not None:
        server.stop()


def shutdown_worker() -> None:
    """Close every connection and stop every server this process started."""
    for key in list(_WORKER.links):
        _drop_link(key)
    _WORKER.policies.clear()


def run_task(task: Task, policy: Policy | None = None) -> dict[str, Any]:
    """Fly one episode (retrying once on a fresh server), write its folder and record; its row."""
    policy = policy or _policy(task)
    out = PolicyOutput(task.eval_dir, task.policy_name)
    errors: list[str] = []
    t0 = time.perf_counter()
    for attempt in range(1, ATTEMPTS + 1):
        try:
            link = _link(task, fresh=attempt > 1)
            flight = fly(link, policy, task.episode, task.settings.loop, task.seed, keep_mosaics=task.settings.rrd)
        except PolicyFailure as e:
            errors.append(str(e))
            _drop_link(_link_key(task))  # its cleanup may have failed: the next episode gets a fresh server
            break
        except SimulatorError as e:
            errors.append(f"attempt {attempt}: {e}")
            _drop_link(_link_key(task))
            continue
        row = flight_row(task.episode, flight, wall_s=time.perf_counter() - t0, attempts=attempt, errors=errors)
        writer = out.episode_writer(task.episode)
        write_flight(writer, flight, out.source_dir(task.episode), task.episode)
        out.commit(task.episode, writer, row, task.fingerprint)
        if task.settings.rrd:
            from aerialvla.eval.rrd import write_episode_rrd

            write_episode_rrd(out.rrd / task.episode.map_name / f"{task.episode.uuid}.rrd", task.episode, flight,
                              policy.name)
        return row
    row = error_row(task.episode, wall_s=time.perf_counter() - t0, attempts=min(attempt, ATTEMPTS), errors=errors)
    out.commit(task.episode, None, row, task.fingerprint)
    return row


def write_flight(writer: Any, flight: Flight, source_dir: Path, episode: EpisodeSource) -> None:
    t0 = flight.samples[0].time_ns
    for i, s in enumerate(flight.samples):
        writer.write_log(i, s.record(i, t0))
    for i, (front, down) in sorted(flight.images.items()):
        writer.write_png(sim_client.CAMERA_FOLDERS[sim_client.FRONT_CAMERA], i, front)
        writer.write_png(sim_client.CAMERA_FOLDERS[sim_client.DOWN_CAMERA], i, down)
    writer.write_ori_info(source_dir)
    writer.write_descriptions(episode.descriptions)


def _base_row(e: EpisodeSource) -> dict[str, Any]:
    return {"episode_id": e.episode_id, "map": e.map_name, "uuid": e.uuid, "split": e.split,
            "difficulty": e.difficulty, "gt_path_length_m": e.gt_path_length, "description": e.description,
            "scene_origin": e.scene_origin}


def flight_row(e: EpisodeSource, f: Flight, *, wall_s: float, attempts: int, errors: list[str]) -> dict[str, Any]:
    flown = [s.position for s in f.samples]
    d = f.distances()
    return {
        **_base_row(e), "folder": folder_name(e.uuid, f.success, f.oracle), "success": f.success, "oracle": f.oracle,
        "ne_m": navigation_error(flown[-1], e.gt_positions), "spl": spl_score(f.success, e.gt_positions, flown),
        "path_length_m": path_length(flown), "steps": len(f.steps), "landing": f.landed, "termination": f.termination,
        "detail": f.detail, "unparsable": f.unparsable, "final_distance_m": float(d[-1]), "min_distance_m": float(d.min()),
        "log_samples": len(f.samples), "wall_s": wall_s, "attempts": attempts, "errors": "; ".join(errors),
    }


def error_row(e: EpisodeSource, *, wall_s: float, attempts: int, errors: list[str]) -> dict[str, Any]:
    return {
        **_base_row(e), "folder": None, "success": False, "oracle": False, "ne_m": None, "spl": None,
        "path_length_m": None, "steps": 0, "landing": False, "termination": "error", "detail": errors[-1] if errors else "",
        "unparsable": 0, "final_distance_m": None, "min_distance_m": None, "log_samples": 0, "wall_s": wall_s,
        "attempts": attempts, "errors": "; ".join(errors),
    }


# ---------------------------------------------------------------------- main side

ROW_SCHEMA = {
    "episode_id": pl.String, "map": pl.String, "uuid": pl.String, "split": pl.String, "difficulty": pl.String,
    "folder": pl.String, "success": pl.Boolean, "oracle": pl.Boolean, "ne_m": pl.Float64, "spl": pl.Float64,
    "path_length_m": pl.Float64, "gt_path_length_m": pl.Float64, "steps": pl.Int64, "landing": pl.Boolean,
    "termination": pl.String, "detail": pl.String, "unparsable": pl.Int64, "final_distance_m": pl.Float64,
    "min_distance_m": pl.Float64, "log_samples": pl.Int64, "wall_s": pl.Float64, "attempts": pl.Int64,
    "errors": pl.String, "reused": pl.Boolean, "description": pl.String, "scene_origin": pl.String,
}


def write_episodes_parquet(path: Path, rows: list[dict[str, Any]]) -> None:
    frame = pl.DataFrame([{k: r.get(k) for k in ROW_SCHEMA} for r in rows], schema=ROW_SCHEMA, orient="row")
    write_parquet_atomic(path, frame)


def spec_options(spec: str, options: dict[str, Any]) -> dict[str, Any]:
    """The evaluation's options a spec is given: `land_rate` to the random baseline, `decode` (when
    the evaluation was asked for one) to checkpoints; none to the other baselines, so every spec
    still refuses an option it does not take."""
    name = spec.partition(":")[0]
    keys = ("land_rate",) if name == "random" else () if name in BASELINES else ("decode",)
    return {k: options[k] for k in keys if k in options}


def resolve_policies(specs: list[str | Policy], preset: str | None, options: dict[str, Any],
                     airsim: tuple[str, int] | None) -> list[tuple[str | None, Policy]]:
    """(spec or None for a policy object, loaded policy): checked here, before anything flies (a
    checkpoint trained on another preset than `preset`, when given, among them)."""
    out: list[tuple[str | None, Policy]] = []
    for spec in specs:
        policy = spec if isinstance(spec, Policy) else load_policy(spec, preset=preset, **spec_options(spec, options))
        if policy.name == "expert" and airsim is not None:
            raise PolicySpecError("the expert plans on the embedded world's maps: it cannot fly a real AirSim (--airsim)")
        out.append((None if isinstance(spec, Policy) else spec, policy))
    names = [p.name for _, p in out]
    if len(set(names)) != len(names):
        raise PolicySpecError(f"two policies share a name ({', '.join(names)}): their folders would collide")
    return out


def evaluate(options: EvalOptions) -> list[PolicyResult]:
    """Evaluate the policies on the episodes of the source and write EVAL=`out` (see results.py and
    report.py). A checkpoint flies with the input settings it was trained on (`Policy.inputs`: its
    mosaic, description seed and action preset), the baselines with the default curation config of
    `preset` (default: the curation's), which a checkpoint must match when given. `decode` replaces
    every checkpoint policy's own decode rule (baselines ignore it). Raises the toolkit's named
    errors for bad input before anything flies; for the policies, the client and `out` before the
    default source is recorded."""
    from aerialvla.eval.control import CONTROL_MODES
    from aerialvla.eval.report import write_report

    specs = list(options.policies) or list(BASELINES) + ([str(CHECKPOINT)] if CHECKPOINT.is_dir() else [])
    preset, control, max_steps, out = options.preset, options.control, options.max_steps, Path(options.out)
    if preset is not None:  # an unknown name first, before a checkpoint's preset is compared with it
        action_space(preset)
    for spec in specs:
        if isinstance(spec, str):
            check_spec(spec, preset)
    sim_client.client_package(options.client)  # the workers import it only once they fly
    check_out_path(out, "--out")
    airsim = sim_client.parse_address(options.airsim) if options.airsim else None
    source = options.source
    if source is None:
        from aerialvla.sim.simulate import evaluation_recording

        evaluation_recording(EVAL_DATA, progress=options.progress, workers=options.workers)
        source = EVAL_DATA
    if control not in CONTROL_MODES:
        raise ConfigError(f"unknown control mode {control!r}; choose one of {', '.join(CONTROL_MODES)}")
    check_decode(options.decode)
    defaults = InputSettings.defaults(preset or DEFAULT_PRESET)
    episodes = select_episodes(source, splits=options.splits, per_split=options.per_split,
                               description_seed=defaults.description_seed, spawn_areas=options.spawn_areas)
    policy_options: dict[str, Any] = {"land_rate": land_rate(episodes, action_space(defaults.preset).land_frames)}
    if options.decode is not None:
        policy_options["decode"] = options.decode
    policies = resolve_policies(specs, preset, policy_options, airsim)
    if options.workers > 1 and any(spec is None for spec, _ in policies):
        raise PolicySpecError("a policy object (not a spec) can only be evaluated with one worker")
    if airsim is not None:
        sim_client.connect(*airsim, client=options.client, wait_s=options.connect_wait_s).close()
    settings = EvalSettings(loop=loop_settings(defaults, control=control, max_steps=max_steps), seed=options.seed,
                            airsim=airsim, client=options.client, rrd=options.rrd,
                            connect_wait_s=options.connect_wait_s)
    selection = [e.episode_id for e in episodes]
    code = eval_code_version()
    for _, policy in policies:  # before any policy's folder is written
        PolicyOutput(out, policy.name).check_folder()
    plans: list[PolicyPlan] = []  # every policy's folder checked (and its config recorded) before anything flies
    for spec, policy in policies:
        describe = policy.describe()
        inputs = policy.inputs or defaults
        flown = with_description_seed(episodes, inputs.description_seed)
        own = replace(settings, loop=loop_settings(inputs, control=control, max_steps=max_steps))
        config = {
            "policy": describe, "control": control, "preset": inputs.preset, "seed": options.seed,
            "max_steps": max_steps,
            "mosaic": {"size": inputs.mosaic_size, "mode": inputs.mosaic_mode, "quality": inputs.mosaic_quality},
            "description_seed": inputs.description_seed,
            "simulator": f"airsim {airsim[0]}:{airsim[1]}" if airsim else "embedded", "client": options.client,
            "source": str(source), "source_id": stable_hash(str(Path(source).resolve())),
            "selection": {"splits": sorted({e.split for e in episodes}), "per_split": options.per_split,
                          "episodes": len(selection), "ids": stable_hash(selection)},
        }
        output = PolicyOutput(out, policy.name)
        plans.append(PolicyPlan(spec, policy, describe, inputs, flown, own, output,
                                output.prepare(config, flown, force=options.force)))
    results: list[PolicyResult] = []
    pool = None
    try:
        if options.workers > 1:
            pool = ProcessPoolExecutor(max_workers=options.workers, mp_context=multiprocessing.get_context("spawn"))
        for plan in plans:
            results.append(_evaluate_policy(plan, code=code, policy_options=policy_options, out=out, pool=pool,
                                            progress=options.progress))
    finally:
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)
        shutdown_worker()
    write_report(out, results, episodes, settings)
    return results


def _evaluate_policy(plan: PolicyPlan, *, code: str, policy_options: dict[str, Any], out: Path,
                     pool: ProcessPoolExecutor | None, progress: bool) -> PolicyResult:
    spec, policy, describe, episodes, settings, output = (plan.spec, plan.policy, plan.describe, plan.episodes,
                                                          plan.settings, plan.output)
    result = PolicyResult(policy.name, describe, [], {}, output, plan.inputs)
    rows: dict[str, dict[str, Any]] = {}
    todo: list[Task] = []
    for e in episodes:
        fingerprint = stable_hash({"config": plan.config_hash, "episode": e.content(), "code": code})
        row = output.reusable(e, fingerprint)
        if row is not None:
            rows[e.episode_id] = {**row, "reused": True}
            continue
        given = tuple(sorted(spec_options(spec or "", policy_options).items()))
        todo.append(Task(spec or "", given, out, policy.name, e, settings, fingerprint,
                         episode_seed(settings.seed, e.episode_id)))
    todo.sort(key=lambda t: (t.episode.map_name, t.episode.uuid))  # one map after another: fewer server starts
    result.reused, result.flown = len(rows), len(todo)
    bar = tqdm(total=len(episodes), initial=len(rows), desc=f"eval {policy.name}", unit="episode",
               disable=not progress, file=sys.stderr)
    bar.set_postfix_str(f"reused {len(rows)}")

    def collect(row: dict[str, Any]) -> None:
        rows[row["episode_id"]] = {**row, "reused": False}
        done = [r for r in rows.values() if r["termination"] != "error"]
        bar.set_postfix_str(f"SR {100 * sum(r['success'] for r in done) / max(1, len(done)):.0f}% reused {result.reused}")
        bar.update(1)

    if pool is None or not todo:
        for task in todo:  # one worker: the policy loaded for checking flies (a checkpoint loads once)
            collect(run_task(task, policy))
    else:
        futures = [pool.submit(run_task, t) for t in todo]
        for fut in as_completed(futures):
            collect(fut.result())
    bar.close()
    ordered = [rows[e.episode_id] for e in episodes]
    result.rows = ordered
    splits = [s for s in SPLIT_LABELS if any(e.split == s for e in episodes)]
    result.metrics = {"policy": describe, **policy_metrics(ordered, splits)}
    write_episodes_parquet(output.root / "episodes.parquet", ordered)
    write_json_atomic(output.root / "metrics.json", result.metrics)
    return result
