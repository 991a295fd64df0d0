"""The episodes an evaluation flies, read from a TravelUAV-layout source (never modified).

Per episode: the start pose (the first log record), the scene to spawn (the recording's
`scene_objects.json`; for a recording without one the target alone, from mark.json; with a
spawn-area table the table's entry the benchmark snaps mark.json's target to), the object
description (the curation's seeded choice), the ground truth (every log position: the path
length L, easy/hard, the end NE is measured to) and the split.

Splits come from the source's split files with the curation's priority
(`traveluav.splits.split_of_trajectories`); the benchmark's mixed unseen file is refined by the metric
script's own rule (Carla_Town03 / ModularPark are unseen maps, every other map an unseen object).
A source without split files is one split, "all".
"""

from __future__ import annotations

import math
import re
from collections.abc import Collection, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

from aerialvla.formats.traveluav.layout import IMAGE_EVERY, MARK_FILE, SCENE_FILE, SceneObjectSpec
from aerialvla.formats.traveluav.reader import (
    TrajectoryRef,
    discover_trajectories,
    read_descriptions,
    read_log_ticks,
    read_mark,
    read_scene,
    read_spawn_objects,
)
from aerialvla.formats.traveluav.splits import UNSEEN_SCENE_MAPS, read_split_files, split_of_trajectories
from aerialvla.kernel.errors import LayoutError
from aerialvla.kernel.geometry import quat_from_euler
from aerialvla.kernel.trajectory import SpawnArea, choose_description, difficulty, path_length, spawn_entry
from aerialvla.sim.catalogue import asset_name

TEST_SPLITS = ("test_seen", "test_unseen_object", "test_unseen_map")
ALL = "all"  # the one split of a source without split files
SELECTABLE_SPLITS = (*TEST_SPLITS, "train", "unassigned", ALL)
SPLIT_LABELS = {"test_seen": "Test seen", "test_unseen_object": "Test unseen object",
                "test_unseen_map": "Test unseen map", "train": "Train", "unassigned": "Unassigned", ALL: "All"}
UNSEEN_OBJECT_NAME = "aerialvla_target"  # the spawn name of a target rebuilt from a spawn-area table
# The embedded world's target names: "target_<category>_<colour>_<NN>" (asset "<colour>_<category>").
_EMBEDDED_TARGET = re.compile(r"^target_(?P<category>[a-z_]+)_(?P<colour>[a-z]+)_(?P<index>\d+)$")


@dataclass(frozen=True)
class EpisodeSource:
    """One source trajectory, as the closed loop needs it."""

    map_name: str
    uuid: str
    source_dir: Path  # resolved
    split: str
    start_position: tuple[float, float, float]
    start_orientation: tuple[float, float, float, float]
    scene: tuple[SceneObjectSpec, ...]  # the target first
    scene_origin: str  # "scene_objects.json" | "mark.json" | "spawn-area table"
    descriptions: tuple[str, ...]
    description_index: int
    gt_ticks: tuple[int, ...]  # every log tick of the demonstration, in order
    gt_positions: tuple[tuple[float, float, float], ...]  # at those ticks: L and the NE end point
    gt_orientations: tuple[tuple[float, float, float, float], ...]
    image_ticks: tuple[int, ...]

    @property
    def episode_id(self) -> str:
        return f"{self.map_name}/{self.uuid}"

    @property
    def target(self) -> SceneObjectSpec:
        return self.scene[0]

    @property
    def description(self) -> str:
        return self.descriptions[self.description_index]

    @property
    def gt_path_length(self) -> float:
        return path_length(self.gt_positions)

    @property
    def difficulty(self) -> str:
        return difficulty(self.gt_path_length)

    @property
    def gt_end(self) -> tuple[float, float, float]:
        return self.gt_positions[-1]

    def content(self) -> dict:
        """Everything the flight depends on (what an episode's reuse fingerprint hashes)."""
        return {"episode": self.episode_id, "split": self.split, "start": [self.start_position, self.start_orientation],
                "scene": [[o.name, o.asset, o.position, o.orientation, o.scale, o.is_target] for o in self.scene],
                "description": self.description, "gt": [self.gt_positions[0], self.gt_end, len(self.gt_positions),
                                                        round(self.gt_path_length, 9)]}


def scene_from_mark(mark: dict) -> SceneObjectSpec:
    """A recording without a scene file: the target alone, from mark.json. An embedded-world name
    ("target_car_red_03") gives its asset ("red_car") and mark.json's rotation (roll, pitch, yaw,
    radians, the embedded world's convention); any other name is used as the asset, upright."""
    name = str(mark.get("object_name", ""))
    position = tuple(float(v) for v in mark["target"]["position"])
    orientation = (0.0, 0.0, 0.0, 1.0)
    asset = name
    m = _EMBEDDED_TARGET.match(name)
    if m:
        asset = asset_name(m['category'], m['colour'])
        rotation = mark["target"].get("rotation")
        if isinstance(rotation, list) and len(rotation) == 3 and all(
                isinstance(v, (int, float)) and math.isfinite(v) for v in rotation):
            orientation = tuple(quat_from_euler(*(float(v) for v in rotation)).tolist())
    if not asset:
        raise LayoutError("mark.json has no object_name to spawn")
    return SceneObjectSpec(name=name, asset=asset, position=position, orientation=orientation,  # type: ignore[arg-type]
                           scale=(1.0, 1.0, 1.0), is_target=True)


def scene_from_spawn_area(mark_target: Sequence[float], areas: Sequence[SpawnArea]) -> SceneObjectSpec:
    """The benchmark's spawn: the entry whose key (box min + (1, 1, 0.5)) is nearest mark.json's
    target, at the entry's object pose, asset and (uniform) scale."""
    a = spawn_entry(mark_target, areas)
    return SceneObjectSpec(name=UNSEEN_OBJECT_NAME, asset=a.asset, position=a.position, orientation=a.orientation,
                           scale=(a.scale, a.scale, a.scale), is_target=True)


def load_episode(ref: TrajectoryRef, split: str, *, description_seed: int,
                 spawn_areas: dict[str, list[SpawnArea]] | None = None) -> EpisodeSource:
    """Read and validate one source trajectory; LayoutError names the trajectory and the problem."""
    try:
        ticks = read_log_ticks(ref.path)
        mark = read_mark(ref.path)
        descriptions = tuple(read_descriptions(ref.path))
        scene = read_scene(ref.path)
        if scene is not None:
            scene = tuple(sorted(scene, key=lambda o: not o.is_target))  # stable: the target first
            origin = SCENE_FILE
        elif spawn_areas and spawn_areas.get(ref.map):
            scene, origin = (scene_from_spawn_area(mark["target"]["position"], spawn_areas[ref.map]),), "spawn-area table"
        else:
            scene, origin = (scene_from_mark(mark),), MARK_FILE
    except LayoutError as e:
        raise LayoutError(f"episode source {ref.traj_id}: {e}") from None
    first = ticks[0]
    return EpisodeSource(
        map_name=ref.map, uuid=ref.uuid, source_dir=Path(ref.path).resolve(), split=split,
        start_position=first.position, start_orientation=first.orientation, scene=scene, scene_origin=origin,
        descriptions=descriptions, description_index=choose_description(descriptions, description_seed, ref.traj_id),
        gt_ticks=tuple(t.tick for t in ticks), gt_positions=tuple(t.position for t in ticks),
        gt_orientations=tuple(t.orientation for t in ticks),
        image_ticks=tuple(t.tick for t in ticks if t.tick % IMAGE_EVERY == 0),
    )


def splits_of_source(source: Path) -> dict[str, str]:
    """`<Map>/<uuid>` -> split for every trajectory of `source` (see the module doc)."""
    names = read_split_files(source)
    by_key = split_of_trajectories(names)
    out = {}
    for ref in discover_trajectories(source):
        if not names:
            out[ref.traj_id] = ALL
            continue
        split = by_key.get(ref.traj_id, "unassigned")
        if split == "test_unseen":
            split = "test_unseen_map" if ref.map in UNSEEN_SCENE_MAPS else "test_unseen_object"
        out[ref.traj_id] = split
    return out


def select_episodes(source: Path, *, splits: Collection[str] | None = None, per_split: int | None = None,
                    description_seed: int = 0, spawn_areas: Path | None = None) -> list[EpisodeSource]:
    """The episodes of `splits` (default: the three test splits, or every trajectory of a source
    without split files), at most `per_split` of each (in `<Map>/<uuid>` order), read and validated."""
    source = Path(source)
    if not source.is_dir():
        raise LayoutError(f"source folder {source} does not exist or is not a folder")
    if splits is not None and (unknown := set(splits) - set(SELECTABLE_SPLITS)):
        raise LayoutError(f"unknown split(s) {sorted(unknown)}; choose from {', '.join(SELECTABLE_SPLITS)}")
    split_of = splits_of_source(source)
    if splits is None:
        splits = (ALL,) if set(split_of.values()) == {ALL} else TEST_SPLITS
    table = read_spawn_objects(spawn_areas) if spawn_areas is not None else None
    refs = {r.traj_id: r for r in discover_trajectories(source)}
    chosen: list[EpisodeSource] = []
    for split in splits:
        keys = sorted(k for k, s in split_of.items() if s == split)
        for key in keys[:per_split] if per_split is not None else keys:
            chosen.append(load_episode(refs[key], split, description_seed=description_seed, spawn_areas=table))
    if not chosen:
        found = sorted(set(split_of.values()))
        raise LayoutError(f"no episode of split(s) {', '.join(splits)} in {source} "
                          f"(its trajectories are in: {', '.join(found) or 'none'})")
    return chosen


def with_description_seed(episodes: Sequence[EpisodeSource], seed: int) -> list[EpisodeSource]:
    """The episodes naming the object description the curation's choice with `seed` picks (what a
    policy trained on runs curated with that seed read in its prompts)."""
    return [replace(e, description_index=choose_description(e.descriptions, seed, e.episode_id)) for e in episodes]


def land_rate(episodes: Sequence[EpisodeSource], land_frames: int) -> float:
    """The demonstrations' LAND rate: LAND-labelled image frames (the preset's `land_frames` per
    trajectory) over all image frames, as the curated training data of the same distribution has it."""
    frames = sum(len(e.image_ticks) for e in episodes)
    return float(min(1.0, land_frames * len(episodes) / frames)) if frames else 0.0

