"""Writing the closed-loop evaluation's output in the benchmark's own layout (what its metric
script reads):

    <results>/<prefix><uuid>/log/NNNNNN.json, <camera>/NNNNNN.png, ori_info.json, object_description.json
    <sources>/<Map>/<uuid>/merged_data.json       trajectory_raw_detailed: the source's every log tick
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from aerialvla.formats.traveluav.layout import CAMERAS, DEPTH_SUFFIX, DESCRIPTION_FILE, LOG_DIR, MERGED_FILE
from aerialvla.formats.traveluav.reader import LogTick
from aerialvla.formats.traveluav.writing import json_bytes, write_file
from aerialvla.kernel.errors import LayoutError

ORI_INFO_FILE = "ori_info.json"

class EvalEpisodeWriter:
    """One closed-loop episode folder in the benchmark's results layout (evaluation.md):
    `log/NNNNNN.json` for every sample, `<camera>/NNNNNN.png` where the sample carried images,
    `ori_info.json` pointing at the folder holding the source's merged_data.json, and the
    source's `object_description.json`."""

    def __init__(self, folder: Path) -> None:
        self.dir = Path(folder)

    def write_log(self, index: int, record: Mapping[str, Any]) -> None:
        write_file(self.dir / LOG_DIR / f"{index:06d}.json", json_bytes(record))

    def write_png(self, camera: str, index: int, png: bytes) -> None:
        """PNG bytes exactly as the simulator sent them (no re-encoding)."""
        if camera not in CAMERAS and camera.removesuffix(DEPTH_SUFFIX) not in CAMERAS:
            raise LayoutError(f"unknown camera folder {camera!r}; expected one of {CAMERAS} (or their _depth twins)")
        write_file(self.dir / camera / f"{index:06d}.png", png)

    def write_ori_info(self, source_dir: Path) -> None:
        """`{"ori_traj_dir": ...}`: absolute, as the benchmark writes it (its metric script opens the
        path as given, so a relative one would only work from one working directory)."""
        write_file(self.dir / ORI_INFO_FILE, json_bytes({"ori_traj_dir": os.path.abspath(source_dir)}))

    def write_descriptions(self, descriptions: Sequence[str]) -> None:
        write_file(self.dir / DESCRIPTION_FILE, json_bytes([str(d) for d in descriptions]))


def write_merged_data(folder: Path, ticks: Sequence[LogTick], image_ticks: Sequence[int], instruction: str) -> Path:
    """`merged_data.json` as the benchmark's tools generate it: `trajectory_raw_detailed` (position and
    orientation of every log tick, in tick order: what the metric script reads), `trajectory_raw` and
    `index` (the image ticks), `length`, and the instruction in `conversations`."""
    by_tick = {t.tick: t for t in ticks}
    detailed = [{"position": list(t.position), "orientation": list(t.orientation)} for t in ticks]
    raw = [{"position": list(by_tick[k].position), "orientation": list(by_tick[k].orientation)} for k in image_ticks]
    merged = {
        "trajectory_raw": raw,
        "trajectory_raw_detailed": detailed,
        "index": list(image_ticks),
        "length": len(image_ticks),
        "conversations": [{"from": "human", "value": instruction}, {"from": "gpt", "value": ""}],
    }
    path = Path(folder) / MERGED_FILE
    write_file(path, (json.dumps(merged) + "\n").encode())
    return path
