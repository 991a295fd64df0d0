"""DAgger rounds as data: a trained policy flies training episodes, the expert labels every state.

One round (`collect`): for every chosen training episode, the policy flies it in closed loop
through the embedded AirSim server, exactly as the evaluation flies (the same mosaic, hint, prompt,
codec and control); at every step the privileged expert (`eval.expert.ExpertPolicy`, which
re-plans from the pose it is asked about) gives its label for the state the drone is in, and the
expert takes the controls with probability `beta` (TravelUAV's `dagger_p`, 0.4 in its script). As
TravelUAV does, a collision steps the drone back STEP_BACK steps and the expert flies the next
TAKEOVER_STEPS steps; so do `stuck` and `no progress` (the evaluation's terminations). An episode
ends when either pilot lands, at the step limit, or after MAX_RECOVERIES recoveries.

Every flight is written in the TravelUAV layout (`<out>/<map>/<uuid>-r<round>/`: logs of every
state sample, the five RGB and depth views at each step's state: front and down as the server sent
them, the policy's own input, the others rendered by the same renderer from the same world and
scene; mark, scene, descriptions) plus the label addition `expert_labels.json`
(`traveluav.recording.write_expert_labels`), which the ingest reads: the same curation then makes
shards of it (docs/dagger.md). `<out>/dagger.json` records the round's configuration; a folder holding
another is refused, and a killed round resumes (finished trajectories are kept, byte-identical).
"""

from __future__ import annotations

import hashlib
import math
import multiprocessing
import os
import shutil
import sys
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from aerialvla.eval import client as sim_client
from aerialvla.eval.control import CONTROL_MODES, SAMPLES_PER_STEP, execute
from aerialvla.eval.episodes import EpisodeSource, select_episodes
from aerialvla.eval.expert import ExpertPolicy
from aerialvla.eval.loop import PROGRESS_SAMPLES, STUCK_M, STUCK_STEPS, LoopSettings, loop_settings, policy_episode
from aerialvla.eval.registry import check_decode, check_spec, load_policy
from aerialvla.eval.servers import EmbeddedServer
from aerialvla.formats.inputs import DEFAULT_PRESET, InputSettings
from aerialvla.formats.paths import TRAIN_DATA
from aerialvla.formats.traveluav.layout import EXPERT_LABELS_FILE, IMAGE_EVERY, ExpertLabel
from aerialvla.formats.traveluav.png import decode_png
from aerialvla.formats.traveluav.reader import read_expert_labels, read_json
from aerialvla.formats.traveluav.recording import TrajectoryWriter, write_expert_labels
from aerialvla.formats.traveluav.splits import SPLIT_FILES
from aerialvla.kernel.actions import dequantize, is_near_zero, parse_action_text, preset as action_space, quantize
from aerialvla.kernel.errors import ConfigError, SimulatorError
from aerialvla.kernel.hints import hint_at
from aerialvla.kernel.mosaic import mosaic_jpeg
from aerialvla.kernel.prompt import build_prompt
from aerialvla.policy import Observation, Policy
from pipeline.atomic import write_json_atomic

DAGGER_FILE = "dagger.json"
FORMAT = "aerialvla-dagger-round"
STEP_BACK = 2  # steps the drone is put back after a collision (TravelUAV's need_teacher)
TAKEOVER_STEPS = 5  # steps the expert flies after a collision, stuck or no progress
MAX_RECOVERIES = 3


class RoundMismatch(ConfigError):
    """The round's folder holds a round of another configuration (policy, expert, recording, loop)."""


@dataclass(frozen=True)
class RoundSettings:
    """What one round is: recorded in `dagger.json` and in every trajectory's label file."""

    round: int
    beta: float
    seed: int
    parent: str  # sha256 of the policy's weights (or the baseline's name)
    policy: str  # the policy as given, for the reader
    source: str  # the episodes' source folder, as given
    loop: LoopSettings = field(default_factory=LoopSettings)
    decode: str | None = None  # the checkpoint's decoding rule, when overridden
    # What makes the labels and the states: the expert's rule (its describe()) and the source's
    # recording.json (which simulator and profile recorded the episodes). A round recorded by
    # another expert or from another recording is another round, never resumed into this one.
    labeller: dict[str, Any] = field(default_factory=dict)
    recording: dict[str, Any] | None = None

    def __post_init__(self) -> None:
        if not (isinstance(self.beta, float) and 0.0 <= self.beta <= 1.0):
            raise ConfigError(f"beta must be in [0, 1], got {self.beta}")
        if self.round < 0:
            raise ConfigError(f"round must be >= 0, got {self.round}")

    def identity(self) -> dict[str, Any]:
        return {"format": FORMAT, "round": self.round, "beta": self.beta, "seed": self.seed, "parent": self.parent,
                "loop": asdict(self.loop), "decode": self.decode, "labeller": self.labeller,
                "recording": self.recording}

    def load_learner(self) -> Policy:
        options = {"decode": self.decode} if self.decode else {}
        return load_policy(self.policy, preset=self.loop.preset, **options)


@dataclass
class StepLabel:
    tick: int
    views: tuple[bytes, bytes]  # the front and down PNGs the server sent for this state (what the policy saw)
    actor: str  # "expert" | "policy"
    label: tuple[float, float, float]  # the expert's (dx, dz, dpsi) for this state
    land: bool  # the expert's landing decision for this state
    text: str  # the action text flown (or the landing decision taken)
    hint: str


@dataclass
class DaggerFlight:
    samples: dict[int, sim_client.Sample]  # tick -> state sample (ticks with a step's state are multiples of 5)
    steps: list[StepLabel]
    termination: str
    recoveries: int

    @property
    def expert_steps(self) -> int:
        return sum(1 for s in self.steps if s.actor == "expert")


def parent_hash(policy: str) -> str:
    """What the round's data came from: the checkpoint's weights (sha256 of its safetensors files)."""
    folder = Path(policy)
    if not folder.is_dir():
        return policy
    h = hashlib.sha256()
    files = sorted(folder.glob("*.safetensors"))
    if not files:
        raise ConfigError(f"{folder} holds no .safetensors weights to name the round's parent by")
    for f in files:
        h.update(f.name.encode() + b"\0" + hashlib.sha256(f.read_bytes()).digest())
    return h.hexdigest()


def dagger_uuid(source_uuid: str, round_: int) -> str:
    """A round's trajectory is named after the demonstration whose episode it flew, so training can
    keep a held-out demonstration's scene out of training whatever round shows it
    (`vla.data.demonstration_of`)."""
    return f"{source_uuid}-r{round_}"


def episode_rng(settings: RoundSettings, episode_id: str) -> np.random.Generator:
    digest = hashlib.sha256(f"aerialvla-dagger/{settings.seed}/{settings.round}/{episode_id}".encode()).digest()
    return np.random.default_rng(int.from_bytes(digest[:16], "little"))


# ---------------------------------------------------------------------- one flight

def fly_dagger(link: sim_client.AirSimLink, learner: Policy, teacher: ExpertPolicy, source: EpisodeSource,
               settings: RoundSettings, episode_seed: int) -> DaggerFlight:
    start = link.start_episode(source.start_position, source.start_orientation, source.scene)
    try:
        return _run(link, learner, teacher, source, settings, episode_seed, start)
    finally:
        try:
            link.end_episode()
        except SimulatorError:
            pass


def _run(link: sim_client.AirSimLink, learner: Policy, teacher: ExpertPolicy, source: EpisodeSource,
         settings: RoundSettings, episode_seed: int, start: sim_client.Sample) -> DaggerFlight:
    loop = settings.loop
    space = action_space(loop.preset)
    target = source.target.position
    rng = episode_rng(settings, source.episode_id)
    learner.reset(policy_episode(source, loop, episode_seed, learner.privileged))
    teacher.reset(policy_episode(source, loop, episode_seed, True))
    samples: dict[int, sim_client.Sample] = {0: start}
    states: list[sim_client.Sample] = [start]  # the state of every step so far
    steps: list[StepLabel] = []
    t0 = start.time_ns
    takeover, recoveries, termination = 0, 0, "step_limit"
    window: list[tuple[tuple[float, float, float], float]] = [(start.position, math.dist(start.position, target))]
    for step in range(loop.max_steps):
        tick = step * IMAGE_EVERY
        now = states[-1]
        front, down = link.images()
        _, _, hint = hint_at(now.position, now.orientation, target)
        label, expert_land = teacher.label(now.position, now.orientation)
        # the coin is drawn every step, whoever flies, so one step's choice never shifts the next's
        expert_flies = bool(rng.random() < settings.beta) or takeover > 0
        takeover = max(0, takeover - 1)
        if expert_flies:
            actor = "expert"
            bins, _, _ = quantize(list(label), space)
            bins, land = tuple(int(b) for b in bins), expert_land
        else:
            actor = "policy"
            jpeg = mosaic_jpeg(decode_png(front), decode_png(down), size=loop.mosaic_size, mode=loop.mosaic_mode,
                               quality=loop.mosaic_quality)  # type: ignore[arg-type]
            prompt = build_prompt(hint, source.description)
            text = learner.act(Observation(step=step, image_jpeg=jpeg, prompt=prompt, hint=hint))
            parsed, land = parse_action_text(text)
            bins = parsed if parsed is not None else None
            land = land or (bins is not None and is_near_zero(bins, space))
        flown = "LAND" if land else ("unparsable" if bins is None else " ".join(f"{b:02d}" for b in bins))
        steps.append(StepLabel(tick, (front, down), actor, label, expert_land, flown, hint))
        if land:
            termination = f"landed_{actor}"
            break
        if bins is None:
            taken = [link.sample()]
        else:
            dx, dz, dpsi = (float(v) for v in dequantize(bins, space))
            taken = execute(link, loop.control, (dx, dz, dpsi), now,
                            lambda s: s.collided and s.collision_time_ns > t0)
        last = taken[-1]
        collided = last.collided and last.collision_time_ns > t0
        # the step's samples between two states (a collision's own sample included); never a repeat
        between = taken if collided else taken[:-1]
        for i, s in enumerate(between[:SAMPLES_PER_STEP - 1]):
            samples[tick + 1 + i] = s
        if collided:
            recoveries += 1
            if recoveries > MAX_RECOVERIES:
                termination = "collision"
                break
            back = states[max(0, len(states) - STEP_BACK)]
            last = link.place(back.position, back.orientation)
            t0, takeover = last.time_ns, TAKEOVER_STEPS
            window = []
        states.append(last)
        samples[tick + IMAGE_EVERY] = last
        window.append((last.position, math.dist(last.position, target)))
        if takeover == 0 and _stalled(window):
            recoveries += 1
            if recoveries > MAX_RECOVERIES:
                termination = "stalled"
                break
            takeover, window = TAKEOVER_STEPS, []
    return DaggerFlight(samples=samples, steps=steps, termination=termination, recoveries=recoveries)


def _stalled(window: list[tuple[tuple[float, float, float], float]]) -> bool:
    """The evaluation's stuck and no-progress rules over the states since the last recovery."""
    if len(window) > STUCK_STEPS and math.dist(window[-1][0][:2], window[-1 - STUCK_STEPS][0][:2]) < STUCK_M:
        return True
    recent = [d for _, d in window[-PROGRESS_SAMPLES:]]
    return len(recent) == PROGRESS_SAMPLES and not any(b < a for a, b in zip(recent, recent[1:]))


# ---------------------------------------------------------------------- recording

def write_dagger_trajectory(out_root: Path, source: EpisodeSource, uuid: str, flight: DaggerFlight,
                            teacher: ExpertPolicy, provenance: dict[str, Any]) -> Path:
    """The flight in the TravelUAV layout plus its label addition, into a temporary folder renamed
    whole (a folder under `<map>/` is always complete)."""
    from aerialvla.sim.cameras import CAMERA_FOLDERS, load_camera_table
    from aerialvla.sim.render import DEPTH_PERSPECTIVE, SCENE, render

    final = out_root / source.map_name / uuid
    tmp_root = out_root / f".tmp-{uuid}"
    shutil.rmtree(tmp_root, ignore_errors=True)
    writer = TrajectoryWriter(tmp_root, source.map_name, uuid)
    t0 = flight.samples[0].time_ns
    for tick, s in sorted(flight.samples.items()):
        writer.write_log(tick, s.record(tick, t0))
    cameras = load_camera_table()
    world = teacher.world
    served = dict(zip((sim_client.CAMERA_FOLDERS[sim_client.FRONT_CAMERA],
                       sim_client.CAMERA_FOLDERS[sim_client.DOWN_CAMERA]), range(2)))
    for step in flight.steps:
        s = flight.samples[step.tick]
        p, q = np.asarray(s.position), np.asarray(s.orientation)
        for name, folder in CAMERA_FOLDERS.items():
            # the front and down views as the server sent them, so the curation's mosaic is the
            # policy's; the others (and every depth) rendered from the same world and scene
            kinds = (DEPTH_PERSPECTIVE,) if folder in served else (SCENE, DEPTH_PERSPECTIVE)
            views = render(world, p, q, cameras[name], kinds)
            if folder in served:
                writer.write_png(folder, step.tick, step.views[served[folder]])
            else:
                writer.write_rgb(folder, step.tick, views[SCENE])
            writer.write_depth(folder, step.tick, views[DEPTH_PERSPECTIVE])
    target = source.target
    first, last = flight.samples[0], flight.samples[max(flight.samples)]
    from aerialvla.kernel.geometry import yaw_of

    writer.write_mark(target.name, target.position, (0.0, 0.0, yaw_of(target.orientation)),
                      start={"position": list(first.position), "orientation": list(first.orientation)},
                      end={"position": list(last.position), "orientation": list(last.orientation)})
    writer.write_descriptions(list(source.descriptions))
    writer.write_scene(list(source.scene))
    write_expert_labels(writer.dir, provenance, [ExpertLabel(s.tick, s.label, s.land, s.actor) for s in flight.steps])
    final.parent.mkdir(parents=True, exist_ok=True)
    os.replace(writer.dir, final)
    shutil.rmtree(tmp_root, ignore_errors=True)
    return final


# ---------------------------------------------------------------------- a round

@dataclass(frozen=True)
class EpisodeOutcome:
    episode_id: str
    uuid: str
    reused: bool
    steps: int
    expert_steps: int
    termination: str
    recoveries: int
    agreement: dict[str, int]  # per axis: policy steps whose bin equals the expert's / within one bin


@dataclass
class RoundReport:
    out: Path
    settings: RoundSettings
    outcomes: list[EpisodeOutcome]

    def summary(self) -> str:
        steps = sum(o.steps for o in self.outcomes)
        expert = sum(o.expert_steps for o in self.outcomes)
        reused = sum(o.reused for o in self.outcomes)
        ends: dict[str, int] = {}
        for o in self.outcomes:
            ends[o.termination] = ends.get(o.termination, 0) + 1
        return (f"round {self.settings.round}: {len(self.outcomes)} trajectories in {self.out} ({reused} reused), "
                f"{steps} labelled states, {expert} flown by the expert (beta {self.settings.beta}); ends: "
                + ", ".join(f"{k} {v}" for k, v in sorted(ends.items())))


def check_episodes(episodes: list[EpisodeSource]) -> None:
    """Training episodes only, never a map of the unseen-map style: nothing the evaluation scores."""
    from aerialvla.sim.maps import style_of
    from aerialvla.sim.simulate import UNSEEN_MAP_STYLE  # its maps are the unseen-map test split

    for e in episodes:
        if e.split not in ("train", "all"):  # "all": a source without split files is training data
            raise ConfigError(f"dagger flies training episodes only; {e.episode_id} is in split {e.split}")
        if style_of(e.map_name) == UNSEEN_MAP_STYLE:
            raise ConfigError(f"dagger never flies {e.map_name}: its style ({UNSEEN_MAP_STYLE}) is the unseen-map test split")


def claim_round(out: Path, settings: RoundSettings) -> None:
    """Record the round's configuration in `out`, or refuse a folder that holds another."""
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out} is a file; give a folder for the round")
    path = out / DAGGER_FILE
    if path.is_file():
        try:
            held = read_json(path)
        except (ValueError, OSError) as e:
            raise ConfigError(f"{path} does not parse ({e}); give another --out") from None
        if not isinstance(held, dict) or held.get("identity") != settings.identity():
            raise RoundMismatch(f"{out} holds another DAgger configuration ({path}); give another --out")
        return
    if out.is_dir() and any(out.iterdir()):
        raise ConfigError(f"--out {out} is not empty and holds no {DAGGER_FILE}; give an empty or new folder")
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(path, {"identity": settings.identity(), "policy": settings.policy, "source": settings.source})


@dataclass
class _Worker:
    learner: Policy | None = None
    links: dict[str, tuple[EmbeddedServer, sim_client.AirSimLink]] = field(default_factory=dict)


_W = _Worker()


def _link_for(map_name: str) -> sim_client.AirSimLink:
    if map_name not in _W.links or not _W.links[map_name][0].alive:
        for server, link in _W.links.values():
            link.close()
            server.stop()
        _W.links.clear()
        server = EmbeddedServer.start(map_name)
        _W.links[map_name] = (server, sim_client.connect(server.host, server.port))
    return _W.links[map_name][1]


def _agreement(flight: DaggerFlight, space_name: str) -> dict[str, int]:
    space = action_space(space_name)
    out = {"policy_steps": 0, **{f"{a}_{k}": 0 for a in ("dx", "dz", "dpsi") for k in ("exact", "within1")}}
    for s in flight.steps:
        if s.actor != "policy" or s.text in ("LAND", "unparsable"):
            continue
        out["policy_steps"] += 1
        want, _, _ = quantize(list(s.label), space)
        got = [int(v) for v in s.text.split()]
        for a, w, g in zip(("dx", "dz", "dpsi"), want.tolist(), got):
            out[f"{a}_exact"] += int(w == g)
            out[f"{a}_within1"] += int(abs(w - g) <= 1)
    return out


def run_episode(out: Path, source: EpisodeSource, settings: RoundSettings) -> EpisodeOutcome:
    uuid = dagger_uuid(source.uuid, settings.round)
    final = out / source.map_name / uuid
    if (final / EXPERT_LABELS_FILE).is_file():
        _, labels = read_expert_labels(final)  # type: ignore[misc]
        experts = sum(1 for l in labels.values() if l.actor == "expert")
        return EpisodeOutcome(source.episode_id, uuid, True, len(labels), experts, "reused", 0, {})
    if _W.learner is None:
        _W.learner = settings.load_learner()
    teacher = ExpertPolicy(preset=settings.loop.preset)
    seed = int.from_bytes(hashlib.sha256(f"aerialvla-eval/{settings.seed}/{source.episode_id}".encode()).digest()[:8], "big")
    for attempt in range(2):
        try:
            flight = fly_dagger(_link_for(source.map_name), _W.learner, teacher, source, settings, seed)
            break
        except SimulatorError:
            if attempt:
                raise
            _W.links.clear()
    provenance = {"round": settings.round, "beta": settings.beta, "seed": settings.seed, "parent": settings.parent,
                  "policy": settings.policy, "source_trajectory": source.episode_id, "termination": flight.termination,
                  "recoveries": flight.recoveries, "labeller": "expert"}
    write_dagger_trajectory(out, source, uuid, flight, teacher, provenance)
    return EpisodeOutcome(source.episode_id, uuid, False, len(flight.steps), flight.expert_steps, flight.termination,
                          flight.recoveries, _agreement(flight, settings.loop.preset))


def _shutdown() -> None:
    for server, link in _W.links.values():
        link.close()
        server.stop()
    _W.links.clear()
    _W.learner = None  # the next round in this process may fly another policy


@dataclass(frozen=True)
class DaggerOptions:
    """One round as the `dagger` command, or make train's recipe, asks for it."""

    policy: str  # a load_policy spec: a checkpoint folder or a non-privileged baseline
    out: Path
    source: Path = TRAIN_DATA
    maps: Sequence[str] | None = None
    episodes: int | None = None  # at most this many per map
    beta: float = 0.4
    seed: int = 0
    round: int = 1
    control: str = "paper"
    decode: str | None = None  # the checkpoint's decoding rule, overridden
    workers: int = 2
    progress: bool = True


def record_round(options: DaggerOptions) -> RoundReport:
    """The `dagger` command: its options checked, and the embedded training set recorded when it is
    the source, before the round (`collect`) flies anything."""
    if not 0.0 <= options.beta <= 1.0:
        raise ConfigError(f"--beta must be in [0, 1], got {options.beta}")
    if options.control not in CONTROL_MODES:
        raise ConfigError(f"unknown --control {options.control!r}; choose one of {', '.join(CONTROL_MODES)}")
    from aerialvla.sim.maps import check_map_name

    for m in options.maps or []:
        check_map_name(m)
    if options.source == TRAIN_DATA:
        from aerialvla.sim.simulate import training_recording

        training_recording(TRAIN_DATA, progress=options.progress, workers=options.workers)
    return collect(options)


def collect(options: DaggerOptions) -> RoundReport:
    """One DAgger round: fly the policy on the source's training episodes (at most `episodes` per
    map, of `maps` when given) and record every flight with the expert's labels into `out`."""
    policy, source, out = options.policy, Path(options.source), options.out
    check_spec(policy)
    check_decode(options.decode)
    learner = load_policy(str(policy), **({"decode": options.decode} if options.decode else {}))
    # A checkpoint flies on the inputs it was trained on (its mosaic, preset, description seed), as
    # the evaluation flies it; a baseline on the default curation config's.
    inputs = learner.inputs or InputSettings.defaults(DEFAULT_PRESET)
    settings = RoundSettings(round=options.round, beta=options.beta, seed=options.seed,
                             loop=loop_settings(inputs, control=options.control), parent=parent_hash(policy),
                             policy=str(policy), source=str(options.source), decode=options.decode)
    settings = replace(settings, labeller=ExpertPolicy(preset=settings.loop.preset).describe(),
                       recording=_recording(source))
    if learner.privileged and settings.beta < 1.0:
        raise ConfigError(f"{policy} is privileged (it sees the pose): DAgger needs a policy that flies from the "
                          "images (only --beta 1, the expert alone, takes one)")
    chosen = select_episodes(source, splits=["train"] if _has_splits(source) else None,
                             description_seed=inputs.description_seed)
    if options.maps:
        unknown = sorted(set(options.maps) - {e.map_name for e in chosen})
        if unknown:
            raise ConfigError(f"{options.source} has no training episode on map(s) {unknown}")
        chosen = [e for e in chosen if e.map_name in options.maps]
    if options.episodes is not None:
        per: dict[str, int] = {}
        kept = []
        for e in chosen:
            per[e.map_name] = per.get(e.map_name, 0) + 1
            if per[e.map_name] <= options.episodes:
                kept.append(e)
        chosen = kept
    check_episodes(chosen)
    claim_round(out, settings)
    outcomes: list[EpisodeOutcome] = []
    bar = tqdm(total=len(chosen), desc=f"dagger round {settings.round}", unit="episode", disable=not options.progress,
               file=sys.stderr)
    try:
        if options.workers <= 1:
            _W.learner = learner  # flown in this process: the policy loaded above, not a second copy
            for e in chosen:
                outcomes.append(run_episode(out, e, settings))
                bar.update(1)
        else:
            ctx = multiprocessing.get_context("spawn")
            with ProcessPoolExecutor(max_workers=options.workers, mp_context=ctx) as pool:
                futures = {pool.submit(run_episode, out, e, settings): e for e in chosen}
                for f in as_completed(futures):
                    outcomes.append(f.result())
                    bar.update(1)
    finally:
        bar.close()
        _shutdown()
    outcomes.sort(key=lambda o: o.episode_id)
    write_json_atomic(out / "round.json", {"identity": settings.identity(), "episodes": [asdict(o) for o in outcomes]})
    return RoundReport(out, settings, outcomes)


def _recording(source: Path) -> dict[str, Any] | None:
    from aerialvla.sim.simulate import RECORDING_FILE

    path = source / RECORDING_FILE
    return read_json(path) if path.is_file() else None  # a source recorded elsewhere has none


def _has_splits(source: Path) -> bool:
    return any((source / f).is_file() for f in SPLIT_FILES.values())
