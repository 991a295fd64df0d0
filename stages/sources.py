"""Planning the ingest: which trajectories exist, which split each is in, which target table applies.

Split files and the spawn-area table are optional. A split entry naming a trajectory that is not
in the source (or a path leaving it) becomes a task that records the problem: nothing is skipped
silently.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any

from aerialvla.formats.traveluav.reader import discover_trajectories, read_spawn_objects
from aerialvla.formats.traveluav.splits import SPLIT_FILES, read_split_files, split_of_trajectories
from aerialvla.kernel.errors import LayoutError
from aerialvla.kernel.trajectory import SpawnArea
from pipeline.hashing import task_id
from pipeline.stage import RunContext, Task

NO_SPLIT_FILES = "train"  # a user's own flights with no split files: all training data
UNLISTED = "unassigned"  # split files given, but none names this trajectory


_tables: dict[tuple[Any, ...], tuple[dict[str, list[str]], dict[str, list[SpawnArea]]]] = {}


def _stat(path: Path) -> tuple[int, int] | None:
    try:
        st = os.stat(path)
    except OSError:
        return None
    return st.st_mtime_ns, st.st_size


def _read_tables(splits_dir: Path, spawn_areas: Path | None) -> tuple[dict[str, list[str]], dict[str, list[SpawnArea]]]:
    """Split names and spawn points, parsed once per process while the files are unchanged (every
    stage plans from them, and the benchmark's split files list 420k frames)."""
    key = (str(splits_dir), *(_stat(splits_dir / f) for f in SPLIT_FILES.values()),
           str(spawn_areas), spawn_areas and _stat(spawn_areas))
    if key not in _tables:
        _tables.clear()
        _tables[key] = (read_split_files(splits_dir), read_spawn_objects(spawn_areas) if spawn_areas else {})
    return _tables[key]


def plan_sources(ctx: RunContext) -> list[Task]:
    root = ctx.source_root
    splits_dir = Path(ctx.inputs["splits_dir"]) if ctx.inputs.get("splits_dir") else root
    spawn_file = ctx.inputs.get("spawn_areas")
    split_names, spawn = _read_tables(splits_dir, Path(spawn_file) if spawn_file else None)
    split_of = split_of_trajectories(split_names)

    tasks: list[Task] = []
    found: set[str] = set()
    for ref in discover_trajectories(root):
        found.add(ref.traj_id)
        split = split_of.get(ref.traj_id, UNLISTED if split_names else NO_SPLIT_FILES)
        payload = {"map": ref.map, "uuid": ref.uuid, "rel": ref.traj_id, "split": split,
                   "spawn_areas": [dataclasses.asdict(a) for a in spawn.get(ref.map, [])]}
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
    if not any(True for _ in discover_trajectories(root)):
        raise LayoutError(f"source folder {root} holds no <Map>/<uuid>/ trajectory folders (expected the TravelUAV layout)")
