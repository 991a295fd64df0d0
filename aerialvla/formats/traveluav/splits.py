"""The split files (`<Map>/<uuid>` keys per split) and the split each trajectory belongs to."""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path

from aerialvla.formats.traveluav.reader import read_json
from aerialvla.kernel.errors import LayoutError

# split name -> file name; the last two are this toolkit's refinements of the benchmark's mixed
# unseen file (the embedded world writes them; the real download does not have them).
SPLIT_FILES: dict[str, str] = {
    "train": "trainset.json",
    "test_seen": "seen_valset.json",
    "test_unseen": "unseen_valset.json",
    "test_unseen_object": "unseen_object_valset.json",
    "test_unseen_map": "unseen_map_valset.json",
}


def read_split_files(directory: Path) -> dict[str, list[str]]:
    """split name -> the `<Map>/<uuid>` keys its file names (in file order, deduplicated).

    Only the `<Map>/<uuid>` part of each entry's "json" path identifies the trajectory."""
    out: dict[str, list[str]] = {}
    for split, fname in SPLIT_FILES.items():
        path = Path(directory) / fname
        if not path.is_file():
            continue
        try:
            entries = read_json(path)
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise LayoutError(f"split file {path} is not valid JSON: {e}") from None
        if not isinstance(entries, list):
            raise LayoutError(f"split file {path} is not a JSON list")
        seen: dict[str, None] = {}
        for i, entry in enumerate(entries):
            ref = entry.get("json") if isinstance(entry, dict) else entry
            if not isinstance(ref, str):
                raise LayoutError(f"split file {path} entry {i} has no 'json' path")
            parts = [p for p in ref.replace("\\", "/").split("/") if p]
            if parts and parts[-1].endswith(".json"):
                parts = parts[:-1]
            seen.setdefault("/".join(parts[-2:]) if ".." not in parts else "/".join(parts), None)
        out[split] = list(seen)
    return out


# The most specific split wins when a trajectory is named twice (the benchmark's unseen file mixes
# unseen-object and unseen-map episodes; the embedded world's refined files tell them apart).
SPLIT_PRIORITY = ("test_unseen_map", "test_unseen_object", "test_unseen", "test_seen", "train")
# The maps the benchmark's metric script counts as unseen scenes (utils/metric.py split_data).
UNSEEN_SCENE_MAPS = ("Carla_Town03", "ModularPark")


def split_of_trajectories(names: Mapping[str, Sequence[str]]) -> dict[str, str]:
    """`<Map>/<uuid>` -> its split, from `read_split_files`' output, the most specific first."""
    out: dict[str, str] = {}
    for split in reversed(SPLIT_PRIORITY):
        for key in names.get(split, []):
            out[key] = split
    return out
