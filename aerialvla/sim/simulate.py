"""Record expert episodes in the embedded world, in the TravelUAV layout, with split files.

`episodes` counts episodes PER MAP. Episode `index` of a map is seeded from (seed, map, index)
only, so the output does not depend on `workers` or on which episodes ran before; its folder is
`<out>/<map>/<uuid>` with the uuid derived from the same triple. An attempt whose expert fails (no
path, collision, landing more than 20 m from the target) is not written: it is reported and the
episode is retried with the next attempt seed (seed, map, index, attempt + 1), up to MAX_ATTEMPTS.
Episodes already present are skipped (resume); the split files always cover every requested
episode that exists.

Splits: every episode on a map of the held-out style (UNSEEN_MAP_STYLE, the park: TravelUAV holds
out ModularPark) is test_unseen_map; elsewhere episode index i is test_seen when i % 8 == 2,
test_unseen_object when i % 8 == 5 (its target drawn from UNSEEN_OBJECT_CATEGORIES, which no other
split uses as target), train otherwise. test_unseen is the union of the two unseen splits, as the
benchmark's unseen_valset.json.

Each episode spawns its own target (with two distractors, `catalogue.place_targets`) into a copy
of the map's world; mark.json names it "target_<category>_<colour>_NN", which is what a
closed-loop evaluation needs to spawn it again (server asset "<colour>_<category>").
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import math
import multiprocessing
import shutil
import sys
import time
import uuid as uuidlib
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field, replace
from pathlib import Path
from collections.abc import Callable, Collection, Mapping, Sequence

import numpy as np
from tqdm import tqdm

from aerialvla.formats.paths import check_out_path
from aerialvla.kernel import fdlibm
from aerialvla.kernel.errors import AerialVLAError, ConfigError

from aerialvla.formats.traveluav.layout import CAMERAS, IMAGE_EVERY, LOG_DIR
from aerialvla.formats.traveluav.reader import list_ticks
from aerialvla.formats.traveluav.recording import write_split_files
from aerialvla.sim.catalogue import CATALOGUE, place_targets
from aerialvla.sim.maps import DEFAULT_MAPS, shared_world, style_of
from aerialvla.sim.pilot import (
    CLEARANCE_M,
    COLUMN_CLEARANCE_M,
    GRID_RES_M,
    Pilot,
    PilotProfile,
    city_altitude_cap,
)
from aerialvla.sim.planner import endpoint_free
from aerialvla.sim.recorder import EpisodeResult, EpisodeSpec, record_episode
from aerialvla.sim.world import World
from pipeline.atomic import write_json_atomic
from pipeline.hashing import source_fingerprint

MAX_ATTEMPTS = 8
UNSEEN_MAP_STYLE = "park"
# One vehicle, one structure, one animal; all placed in every map style.
UNSEEN_OBJECT_CATEGORIES = ("motorcycle", "kiosk", "dog")
SPLIT_CYCLE = 8
_SEEN_AT, _UNSEEN_OBJECT_AT = 2, 5
SPLITS = ("train", "test_seen", "test_unseen_object", "test_unseen_map")

LANDING_RING_M = (2.0, 6.0)  # landing spot distance beyond the target's footprint radius
EDGE_MARGIN_M = 15.0  # starts and landing spots stay this far inside the map
_ANGLES_PER_DISTANCE = 20

DEFAULT_SEED = 20240607
DEFAULT_EPISODES = 8  # per map, for default_recording


@dataclass(frozen=True)
class EpisodeProfile:
    """What episodes are drawn from: start distance from the target and the pilot's ranges."""

    start_distance: tuple[float, float] = (60.0, 300.0)
    pilot: PilotProfile = field(default_factory=PilotProfile)


# Short episodes for the default recording (`make curate` with no arguments must stay quick):
# starts 50-100 m from the target, brisk climbs and descents, about 50 image frames per trajectory,
# most of them in cruise (closer starts made climbing and descending two thirds of the frames).
# Cruise at 14-20 m: a side view's lowest ray sees the ground at 1.41 x altitude, so below 14 m
# every side view is within 20 m and the geometry filter could never drop a frame.
QUICK_PROFILE = EpisodeProfile(
    start_distance=(50.0, 100.0),
    pilot=PilotProfile(speed=(5.0, 8.0), altitude=(14.0, 20.0), climb_rate=(3.0, 4.0), descent_rate=(3.0, 4.0),
                       reaction_delay=(0.5, 2.0), hover=(0.2, 0.5), ceiling=30.0),
)


# The embedded benchmark: `make train` records its training set and `make eval` its evaluation set
# from this one profile, with different seeds, so the closed loop flies episodes of the training
# distribution that training never saw. Starts up to 270 m away make some episodes hard (the
# ground-truth path, climb and descent included, over 250 m). Its pilot flies as the closed loop
# must: out along the first leg while climbing (a vertical climb of 14-20 m takes 9-15 image
# steps, long enough for the benchmark's no-progress rule to end the episode) and ends hovering
# 3 m above the landing spot (a descent into the ground is a collision in closed loop).
BENCHMARK_PROFILE = EpisodeProfile(start_distance=(50.0, 270.0),
                                   pilot=replace(QUICK_PROFILE.pilot, fly_out=True, end_hover_m=3.0))
PROFILES: dict[str, EpisodeProfile] = {"default": EpisodeProfile(), "quick": QUICK_PROFILE, "benchmark": BENCHMARK_PROFILE}
TEST_SPLITS = ("test_seen", "test_unseen_object", "test_unseen_map")
TRAIN_SEED = 7001  # the `make train` recording (train split only)
EVAL_SEED = 7002  # the `make eval` recording (test splits only): other episodes, other uuids


def episode_uuid(seed: int, map_name: str, index: int) -> str:
    digest = hashlib.sha256(f"aerialvla-sim/{seed}/{map_name}/{index}".encode()).digest()
    return str(uuidlib.UUID(bytes=digest[:16], version=4))


def episode_rng(seed: int, map_name: str, index: int, attempt: int) -> np.random.Generator:
    digest = hashlib.sha256(f"aerialvla-sim/{seed}/{map_name}/{index}/{attempt}".encode()).digest()
    return np.random.default_rng(int.from_bytes(digest[:16], "little"))


def split_of(map_name: str, index: int) -> str:
    if style_of(map_name) == UNSEEN_MAP_STYLE:
        return "test_unseen_map"
    r = index % SPLIT_CYCLE
    return "test_seen" if r == _SEEN_AT else "test_unseen_object" if r == _UNSEEN_OBJECT_AT else "train"


def target_categories(split: str, style: str) -> list[str]:
    held_out = split == "test_unseen_object"
    return [c for c, cat in CATALOGUE.items() if (c in UNSEEN_OBJECT_CATEGORIES) == held_out and style in cat.styles]


class EpisodeSetupError(RuntimeError):
    """The drawn episode has no target spot, landing spot or start."""


def _ground_spot(world: World, rng: np.random.Generator, centre: np.ndarray, ring: tuple[float, float],
                 altitude: float, what: str, tries: int = 200) -> np.ndarray:
    """A ground point `ring` metres from `centre`, inside the map, from which the expert can climb
    to (or descend from) `altitude` (see `planner.endpoint_free`)."""
    edge = world.half_extent - EDGE_MARGIN_M
    for k in range(tries):
        if k % _ANGLES_PER_DISTANCE == 0:  # several directions per distance: far starts stay as likely as near ones
            r = rng.uniform(*ring)
        a = rng.uniform(-math.pi, math.pi)
        p = centre[:2] + r * np.array([fdlibm.cos(a), fdlibm.sin(a)])
        if np.all(np.abs(p) <= edge) and endpoint_free(world, p, altitude=altitude, clearance=CLEARANCE_M,
                                                       column_clearance=COLUMN_CLEARANCE_M, grid_res=GRID_RES_M):
            return np.array([p[0], p[1], 0.0])
    raise EpisodeSetupError(f"no free {what} in {tries} draws")


def draw_episode(world: World, map_name: str, seed: int, index: int, attempt: int, profile: EpisodeProfile,
                 rng: np.random.Generator) -> EpisodeSpec:
    """Spawn the episode's target into `world` (a copy owned by the episode) and draw the rest."""
    split = split_of(map_name, index)
    try:
        (target,) = place_targets(world, rng, 1, categories=target_categories(split, world.style))
    except ValueError as e:
        raise EpisodeSetupError(str(e)) from None
    centre = np.asarray(target.position, dtype=np.float64)
    pilot = Pilot.draw(profile.pilot, rng, altitude_cap=city_altitude_cap(world, centre))
    r_obj = CATALOGUE[target.category].radius
    ring = (r_obj + LANDING_RING_M[0], r_obj + LANDING_RING_M[1])
    spot = _ground_spot(world, rng, centre, ring, pilot.altitude, "landing spot")
    start = _ground_spot(world, rng, centre, profile.start_distance, pilot.altitude, "start")
    return EpisodeSpec(
        map_name=map_name, index=index, attempt=attempt, uuid=episode_uuid(seed, map_name, index), split=split,
        target=target, start=tuple(start), start_yaw=float(rng.uniform(-math.pi, math.pi)),
        landing_spot=tuple(spot), pilot=pilot,
    )


def prepare_attempt(map_name: str, seed: int, index: int, attempt: int,
                    profile: EpisodeProfile) -> tuple[World, EpisodeSpec, np.random.Generator]:
    """The attempt's own world (the map plus its target and distractors), its spec, and the rng
    the flight goes on drawing from. Raises EpisodeSetupError."""
    rng = episode_rng(seed, map_name, index, attempt)
    world = copy.deepcopy(shared_world(map_name))
    return world, draw_episode(world, map_name, seed, index, attempt, profile, rng), rng


def setup_failure(map_name: str, seed: int, index: int, attempt: int, reason: str) -> EpisodeResult:
    return EpisodeResult(map_name=map_name, index=index, attempt=attempt, uuid=episode_uuid(seed, map_name, index),
                         split=split_of(map_name, index), ok=False, reason=reason, object_name="", category="",
                         landing_error_m=None, path_length_m=None, n_ticks=0, n_image_frames=0)


def run_episode(out_dir: Path, map_name: str, seed: int, index: int, profile: EpisodeProfile,
                images: bool = True) -> tuple[EpisodeResult | None, list[EpisodeResult]]:
    """Attempts 0, 1, ... of one episode until one is written: (that result or None, the failures)."""
    failures = []
    for attempt in range(MAX_ATTEMPTS):
        try:
            world, spec, rng = prepare_attempt(map_name, seed, index, attempt, profile)
        except EpisodeSetupError as e:
            failures.append(setup_failure(map_name, seed, index, attempt, str(e)))
            continue
        result = record_episode(world, spec, out_dir, rng, images=images)
        if result.ok:
            return result, failures
        failures.append(result)
    return None, failures


@dataclass
class SimulationReport:
    out_dir: Path
    requested: int
    written: list[EpisodeResult]  # flown and written by this run
    present: list[tuple[str, int, str]]  # (map, index, uuid) found already written (resume)
    failures: list[EpisodeResult]  # attempts not written, with their reasons
    missing: list[tuple[str, int]]  # episodes that ran out of attempts
    splits: dict[str, list[tuple[str, int]]]  # split -> [(map/uuid, n_image_frames)]
    wall_s: float

    @property
    def landing_errors(self) -> list[float]:
        return [r.landing_error_m for r in self.written if r.landing_error_m is not None]

    def summary(self) -> str:
        errs = np.array(self.landing_errors)
        lines = [f"{len(self.written)} written, {len(self.present)} already present, {len(self.missing)} missing "
                 f"of {self.requested} requested; {len(self.failures)} failed attempts; {self.wall_s:.1f} s"]
        if errs.size:
            lines.append(f"landing error m: median {np.median(errs):.2f}, max {errs.max():.2f}")
        lines.append("splits: " + ", ".join(f"{k} {len(v)}" for k, v in self.splits.items()))
        for f in self.failures:
            lines.append(f"  failed {f.map_name}#{f.index} attempt {f.attempt}: {f.reason}")
        return "\n".join(lines)


def _image_frames(traj_dir: Path) -> int:
    """Image frames of a trajectory: its front PNGs, or for a recording without images (an
    evaluation set) the image ticks of its log (the same count a recording with images has)."""
    if (traj_dir / CAMERAS[0]).is_dir():
        return len(list_ticks(traj_dir / CAMERAS[0], ".png"))
    return sum(1 for tick in list_ticks(traj_dir / LOG_DIR, ".json") if tick % IMAGE_EVERY == 0)


RECORDING_FILE = "recording.json"  # beside the split files: what the episodes were recorded with


class RecordingMismatch(AerialVLAError, ValueError):
    """A folder holds episodes recorded with other settings (profile, seed, images, simulator code)."""


def recording_settings(seed: int, profile: EpisodeProfile, images: bool) -> dict:
    """What an episode's files depend on besides its map and index: resuming must not mix two."""
    return {"seed": seed, "profile": dataclasses.asdict(profile), "images": images,
            "simulator": source_fingerprint(__name__, ("aerialvla",))}


def claim_folder(out_dir: Path, settings: dict) -> None:
    """Record `settings` in a new recording folder, or check that a resumed one has them."""
    path = out_dir / RECORDING_FILE
    if path.is_file():
        old, new = json.loads(path.read_text()), json.loads(json.dumps(settings))  # as JSON gives them back
        if old != new:
            what = [k for k in new if old.get(k) != new[k]]
            raise RecordingMismatch(f"{out_dir} holds a recording made with another {', '.join(what)}; "
                                    "record into a new folder (or delete this one)")
        return
    if any(p.is_dir() and not p.name.startswith(".") for p in out_dir.iterdir()):
        raise RecordingMismatch(f"{out_dir} holds episodes without {RECORDING_FILE} (an earlier version's recording, "
                                "or not a recording); record into a new folder (or delete this one)")
    write_json_atomic(path, settings)


def cached_recording(out_dir: Path, record: Callable[[], SimulationReport]) -> SimulationReport:
    """One of the toolkit's own cached recordings (data/...): recorded on first use, reused after,
    and recorded afresh, whole, when it was made with other settings (a newer simulator)."""
    try:
        return record()
    except RecordingMismatch as e:
        print(f"{e}: it is the toolkit's own cache, so it is recorded again", file=sys.stderr)
        shutil.rmtree(out_dir)
        return record()


def simulate(
    out_dir: Path,
    maps: Sequence[str] = DEFAULT_MAPS,
    episodes: int | Mapping[str, int] = DEFAULT_EPISODES,
    seed: int = DEFAULT_SEED,
    workers: int = 1,
    progress: bool = True,
    *,
    profile: EpisodeProfile = EpisodeProfile(),
    splits: Collection[str] | None = None,
    images: bool = True,
) -> SimulationReport:
    """Record episode indices 0 .. episodes-1 of each map into `out_dir` (resuming), then write the
    split files. `episodes` is one count for every map or a count per map; with `splits`, only the
    indices whose split (`split_of`) is listed are recorded, the others are not even drawn, so a
    test set costs no training episodes and keeps the indices (and seeds) an unfiltered run has.
    `images=False` records no camera folders (see `recorder`): for evaluation sets only. A folder
    records its settings (`claim_folder`): resuming with others raises `RecordingMismatch`."""
    t0 = time.monotonic()
    out_dir = Path(out_dir)
    for m in maps:
        style_of(m)  # bad or unknown map names fail here, before anything is written
    if splits is not None and (unknown := set(splits) - set(SPLITS)):
        raise ValueError(f"unknown split(s) {sorted(unknown)}; choose from {', '.join(SPLITS)}")
    out_dir.mkdir(parents=True, exist_ok=True)
    claim_folder(out_dir, recording_settings(seed, profile, images))
    wanted = [(m, i) for m in maps for i in range(episodes[m] if isinstance(episodes, Mapping) else episodes)
              if splits is None or split_of(m, i) in splits]
    todo: list[tuple[str, int, str]] = []
    present: list[tuple[str, int, str]] = []
    for m, i in wanted:
        uid = episode_uuid(seed, m, i)
        (present if (out_dir / m / uid).is_dir() else todo).append((m, i, uid))
    results: dict[tuple[str, int], EpisodeResult] = {}
    failures: list[EpisodeResult] = []
    bar = tqdm(total=len(todo), desc="simulate", unit="episode", disable=not progress, file=sys.stderr)
    if workers <= 1:
        for m, i, _ in todo:
            result, failed = run_episode(out_dir, m, seed, i, profile, images)
            _collect(results, failures, (m, i), result, failed, bar)
    else:
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
            futures = {pool.submit(run_episode, out_dir, m, seed, i, profile, images): (m, i) for m, i, _ in todo}
            for fut in as_completed(futures):
                _collect(results, failures, futures[fut], *fut.result(), bar)
    bar.close()
    failures.sort(key=lambda r: (list(maps).index(r.map_name), r.index, r.attempt))
    split_entries: dict[str, list[tuple[str, int]]] = {s: [] for s in (*SPLITS, "test_unseen")}
    missing = []
    for m, i in wanted:
        uid = episode_uuid(seed, m, i)
        traj = out_dir / m / uid
        if not traj.is_dir():
            missing.append((m, i))
            continue
        split = split_of(m, i)
        entry = (f"{m}/{uid}", _image_frames(traj))
        split_entries[split].append(entry)
        if split.startswith("test_unseen_"):
            split_entries["test_unseen"].append(entry)
    write_split_files(out_dir, split_entries)
    written = [results[k] for k in sorted(results, key=lambda k: (list(maps).index(k[0]), k[1]))]
    return SimulationReport(out_dir=out_dir, requested=len(wanted), written=written,
                            present=present, failures=failures, missing=missing,
                            splits=split_entries, wall_s=time.monotonic() - t0)


@dataclass(frozen=True)
class SimulateOptions:
    """The `simulate` command's recording; `profile` names one of PROFILES."""

    out: Path
    maps: Sequence[str]  # empty: one map per style (DEFAULT_MAPS)
    episodes: int
    seed: int
    profile: str
    splits: Collection[str] | None
    images: bool
    workers: int
    progress: bool


def record(options: SimulateOptions) -> SimulationReport:
    """The `simulate` command: the profile's name and the output folder checked before anything is recorded."""
    if options.profile not in PROFILES:
        raise ConfigError(f"unknown profile {options.profile!r}; choose one of {', '.join(PROFILES)}")
    check_out_path(options.out, "--out")
    return simulate(options.out, options.maps or DEFAULT_MAPS, options.episodes, options.seed, options.workers,
                    options.progress, profile=PROFILES[options.profile], splits=options.splits, images=options.images)


def _collect(results: dict[tuple[str, int], EpisodeResult], failures: list[EpisodeResult], key: tuple[str, int],
             result: EpisodeResult | None, failed: list[EpisodeResult], bar: tqdm) -> None:
    failures.extend(failed)
    if result is not None:
        results[key] = result
    bar.update(1)


# `make eval`'s set: indices 0..79 of the city and the town give 10 test_seen and 10
# test_unseen_object episodes each (i % 8 == 2, 5), the park's 0..19 are all test_unseen_map: 20 per
# test split, drawn from BENCHMARK_PROFILE (easy and hard) with EVAL_SEED, recorded without images.
EVAL_EPISODES = {"CityBlocks": 80, "LowTown": 80, "ForestPark": 20}


def evaluation_recording(out_dir: Path, *, progress: bool = True, workers: int = 2) -> SimulationReport:
    """The seeded evaluation set `make eval` flies (simulated on first use, reused after)."""
    return cached_recording(out_dir, lambda: simulate(out_dir, tuple(EVAL_EPISODES), EVAL_EPISODES, EVAL_SEED, workers,
                                                      progress, profile=BENCHMARK_PROFILE, splits=TEST_SPLITS,
                                                      images=False))


# `make train`'s set: the seen map styles (the park is the unseen-map test split), indices 0..95 of
# each, of which the train split is 6 in every 8 (144 episodes; the others are the test indices the
# evaluation set records with its own seed), drawn from BENCHMARK_PROFILE with TRAIN_SEED.
TRAIN_EPISODES = {"CityBlocks": 96, "LowTown": 96}


def training_recording(out_dir: Path, *, progress: bool = True, workers: int = 2) -> SimulationReport:
    """The seeded training set `make train` curates and trains on (simulated on first use, reused after)."""
    return cached_recording(out_dir, lambda: simulate(out_dir, tuple(TRAIN_EPISODES), TRAIN_EPISODES, TRAIN_SEED, workers,
                                                      progress, profile=BENCHMARK_PROFILE, splits=("train",)))


def default_recording(out_dir: Path, *, progress: bool = True, workers: int = 2) -> Path:
    """The fixed seeded recording `make curate` uses with no arguments: the three default maps,
    DEFAULT_EPISODES short episodes each (QUICK_PROFILE). Simulated on first use, reused after."""
    cached_recording(out_dir, lambda: simulate(out_dir, DEFAULT_MAPS, DEFAULT_EPISODES, DEFAULT_SEED, workers, progress,
                                               profile=QUICK_PROFILE))
    return Path(out_dir)

