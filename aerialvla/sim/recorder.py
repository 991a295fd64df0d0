"""Record one expert episode in the TravelUAV layout (through `aerialvla.formats.traveluav.recording` only).

The expert flies first, without cameras; only a successful flight (landed, no collision, within
`MAX_LANDING_ERROR_M` of the target) is rendered and written, so failed attempts cost no
rendering. `images=False` writes everything but the camera folders (logs, mark, scene,
descriptions): enough for a closed-loop evaluation set, whose loop renders its own views and
never reads the recorded ones; recordings for curation keep the images. The write is atomic: everything goes to `<out>/.tmp-<uuid>/<map>/<uuid>/` and is
renamed to `<out>/<map>/<uuid>/` at the end, so a folder under `<map>/` is always complete.
"""

from __future__ import annotations

import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from aerialvla.formats.traveluav.layout import IMAGE_EVERY, SceneObjectSpec
from aerialvla.formats.traveluav.recording import TrajectoryWriter, make_log_record
from aerialvla.kernel.geometry import quat_from_euler, vec_norm
from aerialvla.sim.cameras import CAMERA_FOLDERS, load_camera_table
from aerialvla.sim.catalogue import asset_name, distractors_of
from aerialvla.sim.pilot import Expert, Flight, Pilot
from aerialvla.sim.planner import NoPathError
from aerialvla.sim.render import DEPTH_PERSPECTIVE, SCENE, render
from aerialvla.sim.vehicle import Multirotor
from aerialvla.sim.world import SceneObject, World

MAX_LANDING_ERROR_M = 20.0  # the benchmark's success radius
IMU_NOISE_STD = 0.005  # rad/s and m/s^2: a little sensor noise, seeded per episode


@dataclass(frozen=True)
class EpisodeSpec:
    """Everything an episode attempt is, drawn from (seed, map, index, attempt) by `simulate`."""

    map_name: str
    index: int
    attempt: int
    uuid: str
    split: str
    target: SceneObject  # already spawned in the world the episode runs in
    start: tuple[float, float, float]
    start_yaw: float
    landing_spot: tuple[float, float, float]
    pilot: Pilot


@dataclass(frozen=True)
class EpisodeResult:
    map_name: str
    index: int
    attempt: int
    uuid: str
    split: str
    ok: bool
    reason: str | None  # why the attempt was not written
    object_name: str
    category: str
    landing_error_m: float | None
    path_length_m: float | None  # summed over all log positions
    n_ticks: int
    n_image_frames: int
    pilot: Pilot | None = None


def landing_error(flight: Flight, target: SceneObject) -> float:
    return vec_norm(flight.final_position - np.asarray(target.position, dtype=np.float64))


def fly_episode(world: World, spec: EpisodeSpec, rng: np.random.Generator) -> tuple[EpisodeResult, Flight | None]:
    """Plan and fly `spec` without cameras: the result (ok when landed within MAX_LANDING_ERROR_M
    without a collision) and the flight (None when there was no path)."""
    base = dict(map_name=spec.map_name, index=spec.index, attempt=spec.attempt, uuid=spec.uuid, split=spec.split,
                object_name=spec.target.name, category=spec.target.category, pilot=spec.pilot)
    expert = Expert(world, spec.pilot, rng)
    start = np.asarray(spec.start, dtype=np.float64)
    try:
        plan = expert.plan(start, np.asarray(spec.landing_spot, dtype=np.float64))
    except NoPathError as e:
        return EpisodeResult(ok=False, reason=f"no path: {e}", landing_error_m=None, path_length_m=None,
                             n_ticks=0, n_image_frames=0, **base), None
    vehicle = Multirotor(world, start, yaw=spec.start_yaw, imu_noise_std=IMU_NOISE_STD,
                         seed=int(rng.integers(2**63)))
    flight = expert.fly(vehicle, plan, np.asarray(spec.target.position, dtype=np.float64))
    err = landing_error(flight, spec.target)
    n_images = sum(1 for t in flight.ticks if t.tick % IMAGE_EVERY == 0)
    measured = dict(landing_error_m=err, path_length_m=flight.path_length, n_ticks=len(flight.ticks),
                    n_image_frames=n_images)
    if flight.outcome not in ("landed", "hovering"):
        what = f"collision with {flight.collision}" if flight.outcome == "collision" else flight.outcome
        return EpisodeResult(ok=False, reason=what, **measured, **base), flight
    if err > MAX_LANDING_ERROR_M:
        return EpisodeResult(ok=False, reason=f"landed {err:.1f} m from the target", **measured, **base), flight
    return EpisodeResult(ok=True, reason=None, **measured, **base), flight


def record_episode(world: World, spec: EpisodeSpec, out_root: Path, rng: np.random.Generator, *,
                   images: bool = True) -> EpisodeResult:
    """Fly `spec` with the expert; write `<out_root>/<map>/<uuid>/` if the flight succeeded."""
    result, flight = fly_episode(world, spec, rng)
    if result.ok:
        write_trajectory(world, spec, flight, Path(out_root), images=images)
    return result


def scene_of(world: World, target: SceneObject) -> list[SceneObjectSpec]:
    """The objects the episode spawned: its target, then the distractors placed for it."""
    return [SceneObjectSpec(name=o.name, asset=asset_name(o.category, o.colour), position=o.position,
                            orientation=tuple(quat_from_euler(0.0, 0.0, o.yaw).tolist()), scale=(1.0, 1.0, 1.0),
                            is_target=o is target)
            for o in [target, *distractors_of(world, target)]]


def write_trajectory(world: World, spec: EpisodeSpec, flight: Flight, out_root: Path, *, images: bool = True) -> Path:
    """Logs for every tick, five RGB + depth views every IMAGE_EVERY ticks (with `images`), mark,
    scene and descriptions."""
    final = out_root / spec.map_name / spec.uuid
    tmp_root = out_root / f".tmp-{spec.uuid}"
    if tmp_root.exists():
        shutil.rmtree(tmp_root)  # left by an interrupted run
    writer = TrajectoryWriter(tmp_root, spec.map_name, spec.uuid)
    cameras = load_camera_table()
    for sample in flight.ticks:
        s, imu = sample.state, sample.imu
        writer.write_log(sample.tick, make_log_record(
            sample.tick, s.position, s.orientation,
            linear_velocity=s.linear_velocity, linear_acceleration=s.linear_acceleration,
            angular_velocity=s.angular_velocity, angular_acceleration=s.angular_acceleration,
            collision=(s.collision is not None, s.collision.object_name if s.collision else ""),
            timestamp_ns=s.time_ns,
            imu_angular_velocity=imu["angular_velocity"], imu_linear_acceleration=imu["linear_acceleration"],
        ))
        if not images or sample.tick % IMAGE_EVERY:
            continue
        for name, folder in CAMERA_FOLDERS.items():
            views = render(world, s.position, s.orientation, cameras[name], (SCENE, DEPTH_PERSPECTIVE))
            writer.write_rgb(folder, sample.tick, views[SCENE])
            writer.write_depth(folder, sample.tick, views[DEPTH_PERSPECTIVE])
    first, last = flight.ticks[0].state, flight.ticks[-1].state
    target = spec.target
    # rotation: (roll, pitch, yaw) in radians, our Euler convention (see aerialvla.kernel.geometry).
    writer.write_mark(
        target.name, target.position, (0.0, 0.0, target.yaw),
        start={"position": first.position.tolist(), "orientation": first.orientation.tolist()},
        end={"position": last.position.tolist(), "orientation": last.orientation.tolist()},
    )
    writer.write_descriptions(list(target.descriptions))
    writer.write_scene(scene_of(world, target))
    final.parent.mkdir(parents=True, exist_ok=True)
    os.replace(writer.dir, final)
    shutil.rmtree(tmp_root)
    return final
