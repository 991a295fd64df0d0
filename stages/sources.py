"""Planning the ingest: which trajectories exist, which split each is in, which target table applies.

Split files and the spawn-area table are optional. A split entry naming a trajectory that is not
in the source (or a path leaving it) becomes a task that records the problem: nothing is skipped
silently.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from aerialvla import traveluav as tu
from aerialvla.errors import LayoutError
from pipeline.hashing import task_id
from pipeline.stage import RunContext, Task

# The most specific split wins when a trajectory is named twice (the benchmark's unseen file mixes
# unseen-object and unseen-map episodes; our refined files tell them apart).
SPLIT_PRIORITY = ("test_unseen_map", "test_unseen_object", "test_unseen", "test_seen", "train")
NO_SPLIT_FILES = "train"  # a user's own flights with no split files: all training data
UNLISTED = "unassigned"  # split files given, but none names this trajectory


def resolve_splits(names: dict[str, list[str]]) -> dict[str, str]:
    out: dict[str, str] = {}
    for split in reversed(SPLIT_PRIORITY):
        for key in names.get(split, []):
            out[key] = split
    return out


def plan_sources(ctx: RunContext) -> list[Task]:
    inputs: dict[str, Any] = dict(ctx.config.get("inputs", {}))
    root = ctx.source_root
    splits_dir = Path(inputs["splits_dir"]) if inputs.get("splits_dir") else root
    split_names = tu.read_split_files(splits_dir)
    split_of = resolve_splits(split_names)
    spawn = tu.read_spawn_areas(Path(inputs["spawn_areas"])) if inputs.get("spawn_areas") else {}

    tasks: list[Task] = []
    found: set[str] = set()
    for ref in tu.discover_trajectories(root):
        found.add(ref.traj_id)
        split = split_of.get(ref.traj_id, UNLISTED if split_names else NO_SPLIT_FILES)
        payload = {"map": ref.map, "uuid": ref.uuid, "rel": ref.traj_id, "split": split,
                   "spawn_points": [list(p) for p in spawn.get(ref.map, [])]}
        tasks.append(Task(task_id(ref.traj_id), ref.traj_id, payload))
    for key, split in sorted(split_of.items()):
        if key in found:
            continue
        parts = key.split("/")
        escapes = ".." in parts or key.startswith("/")
        error = "path_escapes_root" if escapes else "split_names_missing_trajectory"
        detail = (f"split {split} names {key!r}, a path outside the source root" if escapes
                  else f"split {split} names {key}, which is not in the source")
        map_name, uuid = (parts + ["", ""])[:2] if len(parts) >= 2 else (key, "")
        tasks.append(Task(task_id(key), key, {"map": map_name, "uuid": uuid, "rel": key if not escapes else ".", "split": split,
                                             "error": error, "error_detail": detail}))
    return tasks


def check_source(root: Path) -> None:
    """Fail early, with one clear line, when the source cannot be a TravelUAV-layout folder."""
    if not root.exists():
        raise LayoutError(f"source folder {root} does not exist")
    if not root.is_dir():
        raise LayoutError(f"source {root} is a file; give the folder holding the <Map>/<uuid>/ folders")
    if not any(True for _ in tu.discover_trajectories(root)):
        raise LayoutError(f"source folder {root} holds no <Map>/<uuid>/ trajectory folders (expected the TravelUAV layout)")
