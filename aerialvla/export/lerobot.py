"""`export lerobot`: a curated run as a LeRobot v3.0 dataset, one episode per trajectory.

Layout (what `LeRobotDataset(repo_id, root=DIR)` reads, offline):

    meta/info.json                             codebase_version "v3.0", fps 2, features, totals, splits, paths
    meta/tasks.parquet                         task (the index, as pandas reads it) -> task_index
    meta/episodes/chunk-000/file-000.parquet   per episode: tasks, length, data file, index range, stats/*, source ids
    meta/stats.json                            min max mean std count q01 q10 q50 q90 q99 per feature (exact)
    meta/aerialvla.json                        provenance: the run's manifest sha256, shard hashes, toolkit versions
    data/chunk-CCC/file-FFF.parquet            frames; the mosaic JPEG embedded as an image feature
    README.md                                  a short card whose `configs` let `datasets.load_dataset(DIR)` read data/

Frames keep the run's order (split, trajectory, tick). `frame_index` counts an episode's exported
frames 0..n-1 and `timestamp` = frame_index / fps, so frames the curation dropped leave no gap;
`source.frame` keeps the log tick each frame came from. The folder is written under a temporary
name beside DIR and renamed into place when complete.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from aerialvla import __version__
from aerialvla.export.source import RunSource, iter_trajectories, open_run
from aerialvla.export.stats import STAT_KEYS, PixelHistogram, to_json, vector_stats
from aerialvla.formats.hf_features import parquet_metadata
from aerialvla.formats.shard_row import COLUMNS, Column, LeRobotFeature
from aerialvla.kernel.errors import ExportError, ShardFormatError
from aerialvla.kernel.prompt import build_prompt, task_text
from pipeline.atomic import publish_folder

CODEBASE_VERSION = "v3.0"
ROBOT_TYPE = "multirotor"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
CHUNKS_SIZE = 1000  # LeRobot's default: files per chunk folder
DATA_FILE_MB = 100.0  # LeRobot's default data file size; an episode is never split across files
VIDEO_FILE_MB = 200  # LeRobot's default, recorded for its writers; this export holds no video
_ROW_BYTES = 64  # estimated Parquet bytes of a frame's non-image columns
_REPO_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,95}/[A-Za-z0-9][A-Za-z0-9._-]{0,95}$")

IMAGE_TYPE = pa.struct([("bytes", pa.binary()), ("path", pa.string())])  # datasets' Image storage


@dataclass(frozen=True)
class Feature:
    key: str
    dtype: str  # LeRobot's: image, float32, int64, bool, string
    shape: tuple[int, ...]
    names: list[str] | None
    arrow: pa.DataType
    meaning: str
    columns: tuple[str, ...] = ()  # the shard columns it is made of, in order (none: LeRobot's bookkeeping)

    @property
    def has_stats(self) -> bool:
        return self.dtype != "string"

    def info(self) -> dict[str, Any]:
        return {"dtype": self.dtype, "shape": list(self.shape), "names": self.names}


_ARROW = {"float32": pa.float32(), "int64": pa.int64(), "bool": pa.bool_(), "string": pa.string()}
_NUMPY = {"float32": np.float32, "int64": np.int64, "bool": np.bool_}
# LeRobot lists observations, then the action, then the rest; table order within each group
_GROUPS = ("observation.", "action", "label.", "source.")
_BOOKKEEPING = (
    Feature("timestamp", "float32", (1,), None, pa.float32(), "frame_index / fps, s"),
    Feature("frame_index", "int64", (1,), None, pa.int64(), "0..n-1 within the episode"),
    Feature("episode_index", "int64", (1,), None, pa.int64(), "0..episodes-1, one episode per trajectory"),
    Feature("index", "int64", (1,), None, pa.int64(), "0..frames-1 over the dataset"),
    Feature("task_index", "int64", (1,), None, pa.int64(), "row of meta/tasks.parquet"),
)


def features(mosaic_size: int, columns: Sequence[Column] = COLUMNS) -> tuple[Feature, ...]:
    """Every column of a data file, in order: the shard columns' features, LeRobot's five bookkeeping ones last."""
    parts: dict[LeRobotFeature, list[Column]] = {}
    for c in columns:
        if c.lerobot is not None:
            parts.setdefault(c.lerobot.feature, []).append(c)
    ordered = sorted(parts, key=lambda f: _group(f.key))  # a stable sort: table order within a group
    return (*(_feature(f, parts[f], mosaic_size) for f in ordered), *_BOOKKEEPING)


def _group(key: str) -> int:
    for i, group in enumerate(_GROUPS):
        if key == group or (group.endswith(".") and key.startswith(group)):
            return i
    raise ValueError(f"LeRobot feature {key!r} is not an observation.*, the action, a label.* or a source.*")


def _feature(f: LeRobotFeature, cols: list[Column], mosaic_size: int) -> Feature:
    names = tuple(c.name for c in cols)
    if f.dtype == "image":
        if len(cols) != 1:
            raise ValueError(f"the image feature {f.key!r} is made of one column, not {len(cols)}")
        return Feature(f.key, "image", (mosaic_size, mosaic_size, 3), ["height", "width", "channels"], IMAGE_TYPE,
                       f.meaning, names)
    width = sum(c.width for c in cols)
    if width == 1:
        return Feature(f.key, f.dtype, (1,), None, _ARROW[f.dtype], f.meaning, names)
    entries = [n for c in cols for n in c.lerobot.names]
    if f.dtype == "string" or len(entries) != width:
        raise ValueError(f"LeRobot feature {f.key!r} is a vector of {width}: numbers, one name each (given {entries})")
    return Feature(f.key, f.dtype, (width,), entries, pa.list_(_ARROW[f.dtype], width), f.meaning, names)


@dataclass
class ExportReport:
    out: Path
    repo_id: str
    episodes: int
    frames: int
    tasks: int
    data_files: int
    splits: dict[str, str] = field(default_factory=dict)  # split -> episode range "a:b"


def default_repo_id(dataset_name: str) -> str:
    return f"aerialvla/{re.sub(r'[^A-Za-z0-9._-]+', '-', dataset_name).strip('-.') or 'dataset'}"


def export_lerobot(run: Path, out: Path, *, repo_id: str | None = None, splits: Sequence[str] | None = None,
                   data_file_mb: float = DATA_FILE_MB, files_per_chunk: int = CHUNKS_SIZE,
                   progress: bool = False) -> ExportReport:
    """Write the run's chosen splits (default: all) as a LeRobot v3.0 dataset at `out`; an
    earlier export there is replaced, any other non-empty folder is refused."""
    if data_file_mb <= 0 or files_per_chunk < 1:
        raise ExportError("the data file size must be positive and a chunk must hold at least one file")
    source = open_run(run, splits)
    repo_id = repo_id or default_repo_id(source.manifest.dataset.name)
    if not _REPO_ID.match(repo_id):
        raise ExportError(f"repo id {repo_id!r} is not of the form NAMESPACE/NAME (letters, digits, '.', '_', '-')")
    out = Path(out)
    _check_out(out, source.run)
    for stale in out.parent.glob(f".{out.name}.*.tmp"):  # a killed export's folder
        shutil.rmtree(stale, ignore_errors=True)
    tmp = out.parent / f".{out.name}.{os.getpid()}.tmp"
    tmp.mkdir(parents=True)
    try:
        report = write_dataset(source, tmp, repo_id=repo_id, data_file_mb=data_file_mb,
                               files_per_chunk=files_per_chunk, progress=progress)
        publish_folder(tmp, out)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
    report.out = out
    return report


def _check_out(out: Path, run: Path) -> None:
    target, src = out.resolve(), run.resolve()
    if target == src or target in src.parents:
        raise ExportError(f"--out {out} would replace the run {run} itself")
    if out.is_file():
        raise ExportError(f"--out {out} is a file; give a folder")
    if out.is_dir() and any(out.iterdir()) and not (out / "meta" / "info.json").is_file():
        raise ExportError(f"--out {out} is a non-empty folder that is not a LeRobot dataset; give a new or empty folder")


# ---------------------------------------------------------------- writing

class _DataFiles:
    """data/chunk-CCC/file-FFF.parquet, rolled over when the next episode would pass the size budget."""

    def __init__(self, root: Path, schema: pa.Schema, budget_bytes: float, files_per_chunk: int) -> None:
        self.root, self.schema, self.budget, self.per_chunk = root, schema, budget_bytes, files_per_chunk
        self.chunk, self.file, self.filled = 0, 0, 0
        self.writer: pq.ParquetWriter | None = None
        self.paths: list[Path] = []

    def write(self, table: pa.Table, estimated_bytes: int) -> tuple[int, int]:
        if self.writer is not None and self.filled + estimated_bytes > self.budget:
            self.close()
            self.file += 1
            if self.file == self.per_chunk:
                self.chunk, self.file = self.chunk + 1, 0
        if self.writer is None:
            path = self.root / DATA_PATH.format(chunk_index=self.chunk, file_index=self.file)
            path.parent.mkdir(parents=True, exist_ok=True)
            self.writer = pq.ParquetWriter(path, self.schema, compression="snappy")
            self.paths.append(path)
            self.filled = 0
        self.writer.write_table(table)  # one row group per episode
        self.filled += estimated_bytes
        return self.chunk, self.file

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.writer = None
            _fsync(self.paths[-1])


@dataclass
class _Episode:
    """One episode's columns and statistics, from one trajectory's shard rows."""
    table: pa.Table
    tasks: list[str]
    stats: dict[str, dict[str, np.ndarray]]
    vectors: dict[str, np.ndarray]  # every non-image feature with statistics, (frames, dims)
    pixels: PixelHistogram
    image_bytes: int


def write_dataset(source: RunSource, root: Path, *, repo_id: str, data_file_mb: float = DATA_FILE_MB,
                  files_per_chunk: int = CHUNKS_SIZE, progress: bool = False) -> ExportReport:
    """Write the dataset's files into the (new, empty) folder `root`."""
    from tqdm import tqdm

    size = int(source.manifest.config["mosaic"]["size"])
    fps = source.fps
    feats = features(size)
    schema = pa.schema([(f.key, f.arrow) for f in feats])
    schema = schema.with_metadata(parquet_metadata(schema, image_columns={f.key for f in feats if f.dtype == "image"}))
    data = _DataFiles(root, schema, data_file_mb * 1024 * 1024, files_per_chunk)
    task_index: dict[str, int] = {}
    episodes: list[dict[str, Any]] = []
    vectors: dict[str, list[np.ndarray]] = {}
    pixels = PixelHistogram()
    split_ranges: dict[str, list[int]] = {}
    frames = 0
    bar = tqdm(total=source.frames, unit="frame", desc="export lerobot", disable=not progress, leave=False)
    try:
        for ref, rows in iter_trajectories(source):
            index = len(episodes)
            ep = _episode(rows, ref.path, index, frames, task_index, feats, fps)
            chunk, file = data.write(ep.table, ep.image_bytes + _ROW_BYTES * ep.table.num_rows)
            first = rows.slice(0, 1).to_pylist()[0]
            episodes.append({
                "episode_index": index, "tasks": ep.tasks, "length": ep.table.num_rows,
                "data/chunk_index": chunk, "data/file_index": file,
                "dataset_from_index": frames, "dataset_to_index": frames + ep.table.num_rows,
                "stats": ep.stats,
                "split": ref.split, "traj_id": first["traj_id"], "map": first["map"], "uuid": first["uuid"],
                "difficulty": first["difficulty"],
            })
            for key, values in ep.vectors.items():
                vectors.setdefault(key, []).append(values)
            pixels.merge(ep.pixels)
            split_ranges.setdefault(ref.split, [index, index])[1] = index + 1
            frames += ep.table.num_rows
            bar.update(ep.table.num_rows)
    finally:
        data.close()
        bar.close()

    stats = {f.key: pixels.stats() if f.dtype == "image" else vector_stats(np.concatenate(vectors[f.key]))
             for f in feats if f.has_stats}
    splits = {s: f"{a}:{b}" for s, (a, b) in split_ranges.items()}
    _write_parquet(root / "meta" / "tasks.parquet", _tasks_table(task_index))
    _write_parquet(root / EPISODES_PATH.format(chunk_index=0, file_index=0), _episodes_table(episodes, feats))
    _write_json(root / "meta" / "stats.json", {k: to_json(v) for k, v in stats.items()})
    info = {
        "codebase_version": CODEBASE_VERSION, "robot_type": ROBOT_TYPE,
        "total_episodes": len(episodes), "total_frames": frames, "total_tasks": len(task_index),
        "chunks_size": files_per_chunk, "data_files_size_in_mb": _number(data_file_mb),
        "video_files_size_in_mb": VIDEO_FILE_MB, "fps": fps, "splits": splits,
        "data_path": DATA_PATH, "video_path": None, "features": {f.key: f.info() for f in feats},
    }
    _write_json(root / "meta" / "info.json", info)
    _write_json(root / "meta" / "aerialvla.json", _provenance(source, repo_id, splits, episodes))
    _write_text(root / "README.md", _card(source, repo_id, info, feats))
    return ExportReport(root, repo_id, len(episodes), frames, len(task_index), len(data.paths), splits)


def _episode(rows: pa.Table, shard: str, episode: int, first_index: int, task_index: dict[str, int],
             feats: Sequence[Feature], fps: int) -> _Episode:
    n = rows.num_rows
    cols = rows.select(["traj_id", "frame", "hint", "description", "prompt"]).to_pydict()
    tasks: list[int] = []
    for traj, tick, hint, description, prompt in zip(*cols.values()):
        if build_prompt(hint, description) != prompt:
            raise ShardFormatError(f"{shard}: {traj} tick {tick}: the prompt does not read as hint + description")
        tasks.append(task_index.setdefault(task_text(hint, description), len(task_index)))
    names = list(task_index)
    episode_tasks = [names[i] for i in dict.fromkeys(tasks)]

    image = next(f for f in feats if f.dtype == "image")
    pixels = PixelHistogram()
    images = rows.column(image.columns[0]).combine_chunks()
    jpegs = images.to_pylist()
    for i, jpeg in enumerate(jpegs):
        bgr = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
        if bgr is None or bgr.shape != image.shape:
            found = "not a decodable JPEG" if bgr is None else f"{bgr.shape}"
            raise ShardFormatError(f"{shard}: {cols['traj_id'][i]} tick {cols['frame'][i]}: mosaic is "
                                   f"{found}, the run's config says {image.shape}")
        pixels.add(bgr, channels="bgr")

    frame_index = np.arange(n, dtype=np.int64)
    vectors = {f.key: np.column_stack([_values(rows, c, n) for c in f.columns]).astype(_NUMPY[f.dtype])
               for f in feats if f.columns and f.dtype in _NUMPY}
    vectors |= {
        "timestamp": (frame_index / fps).astype(np.float32).reshape(n, 1),
        "frame_index": frame_index.reshape(n, 1),
        "episode_index": np.full((n, 1), episode, dtype=np.int64),
        "index": (first_index + frame_index).reshape(n, 1),
        "task_index": np.asarray(tasks, dtype=np.int64).reshape(n, 1),
    }
    arrays: dict[str, pa.Array] = {
        image.key: pa.StructArray.from_arrays([images, pa.nulls(n, pa.string())], fields=list(IMAGE_TYPE)),
        **{f.key: rows.column(f.columns[0]).combine_chunks().cast(pa.string()) for f in feats if f.dtype == "string"},
    }
    for f in feats:
        if f.key in vectors:
            v = vectors[f.key]
            arrays[f.key] = (pa.FixedSizeListArray.from_arrays(pa.array(v.ravel()), f.shape[0]) if f.shape != (1,)
                             else pa.array(v.ravel()))
    table = pa.table({f.key: arrays[f.key] for f in feats}, schema=pa.schema([(f.key, f.arrow) for f in feats]))
    stats = {f.key: pixels.stats() if f.dtype == "image" else vector_stats(vectors[f.key]) for f in feats if f.has_stats}
    return _Episode(table, episode_tasks, stats, vectors, pixels, sum(len(b) for b in jpegs))


def _values(rows: pa.Table, column: str, n: int) -> np.ndarray:
    """A shard column as (rows, width): a fixed-size list's entries side by side."""
    values = rows.column(column).combine_chunks()
    if pa.types.is_fixed_size_list(values.type):
        return values.flatten().to_numpy(zero_copy_only=False).reshape(n, values.type.list_size)
    return values.to_numpy(zero_copy_only=False).reshape(n, 1)


def _tasks_table(task_index: dict[str, int]) -> pa.Table:
    """task_index plus the task string as the pandas index (LeRobot reads `tasks.iloc[i].name`)."""
    table = pa.table({"task_index": pa.array(list(task_index.values()), pa.int64()),
                      "task": pa.array(list(task_index), pa.string())})
    pandas_meta = {
        "index_columns": ["task"],
        "column_indexes": [{"name": None, "field_name": None, "pandas_type": "unicode", "numpy_type": "object",
                            "metadata": {"encoding": "UTF-8"}}],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64",
             "metadata": None},
            {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object", "metadata": None},
        ],
        "creator": {"library": "aerialvla-data"},
        "pandas_version": "2.2.0",
    }
    return table.replace_schema_metadata({b"pandas": json.dumps(pandas_meta).encode()})


def _episodes_table(episodes: list[dict[str, Any]], feats: Sequence[Feature]) -> pa.Table:
    """LeRobot's episode columns (stats flattened as stats/<feature>/<stat>), then the source ids."""
    i64, f64 = pa.int64(), pa.float64()
    fields: list[tuple[str, pa.DataType]] = [
        ("episode_index", i64), ("tasks", pa.list_(pa.string())), ("length", i64),
        ("data/chunk_index", i64), ("data/file_index", i64), ("dataset_from_index", i64), ("dataset_to_index", i64),
    ]
    for f in feats:
        if not f.has_stats:
            continue
        value: pa.DataType = {"image": f64, "float32": f64, "int64": i64, "bool": pa.bool_()}[f.dtype]
        for stat in STAT_KEYS:
            t = value if stat in ("min", "max") else (i64 if stat == "count" else f64)
            if f.dtype == "image" and stat != "count":
                t = pa.list_(pa.list_(t))
            fields.append((f"stats/{f.key}/{stat}", pa.list_(t)))
    fields += [("meta/episodes/chunk_index", i64), ("meta/episodes/file_index", i64)]
    fields += [(k, pa.string()) for k in ("split", "traj_id", "map", "uuid", "difficulty")]
    rows = []
    for ep in episodes:
        row = {k: v for k, v in ep.items() if k != "stats"}
        for key, stats in ep["stats"].items():
            row.update({f"stats/{key}/{stat}": v for stat, v in to_json(stats).items()})
        row["meta/episodes/chunk_index"], row["meta/episodes/file_index"] = 0, 0
        rows.append(row)
    return pa.Table.from_pylist(rows, schema=pa.schema(fields))


def _provenance(source: RunSource, repo_id: str, splits: dict[str, str], episodes: list[dict[str, Any]]) -> dict[str, Any]:
    from pipeline.hashing import source_fingerprint

    m = source.manifest
    frames = {s: sum(e["length"] for e in episodes if e["split"] == s) for s in splits}
    return {
        "exported_by": {"name": "aerialvla-data", "version": __version__, "code_fingerprint": source_fingerprint(__name__, ("aerialvla", "pipeline", "stages"))},
        "repo_id": repo_id,
        "run": {
            "dataset": m.dataset.name, "toolkit": {"name": m.toolkit_name, "version": m.toolkit_version},
            "code_fingerprint": m.code_fingerprint, "preset": m.preset, "config_hash": m.config_hash,
            "manifest_sha256": hashlib.sha256((source.run / "manifest.json").read_bytes()).hexdigest(),
        },
        "splits": {s: {"episodes": r, "frames": frames[s]} for s, r in splits.items()},
        "shards": [{"path": s.path, "rows": s.rows, "sha256": s.sha256} for s in source.shards],
    }


def _card(source: RunSource, repo_id: str, info: dict[str, Any], feats: Sequence[Feature]) -> str:
    m = source.manifest
    name = m.dataset.name
    rows = "\n".join(f"| `{f.key}` | {f.dtype} | {list(f.shape)} | {f.meaning} |" for f in feats)
    ranges = ", ".join(f"{s} episodes {r}" for s, r in info["splits"].items())
    return f"""---
license: {json.dumps(m.dataset.license)}
task_categories:
- "robotics"
tags:
- "LeRobot"
- "aerialvla"
- "uav"
configs:
- config_name: "default"
  data_files: "data/*/*.parquet"
---

# {name} (LeRobot {CODEBASE_VERSION})

{info["total_episodes"]} episodes (one per trajectory), {info["total_frames"]} frames at {info['fps']} fps and \
{info["total_tasks"]} tasks, exported from the curated run of `{name}` (preset `{m.preset}`, config hash \
`{m.config_hash}`) by aerialvla-data {__version__}. Splits: {ranges}. The task of a frame is its prompt's \
instruction and object description; `meta/aerialvla.json` records the run's manifest sha256 and the source shards.

```python
from lerobot.datasets.lerobot_dataset import LeRobotDataset
ds = LeRobotDataset("{repo_id}", root="<this folder>")
```

| feature | dtype | shape | meaning |
|---|---|---|---|
{rows}

`frame_index` counts an episode's exported frames and `timestamp` = frame_index / {info['fps']}: where the curation dropped
frames, neighbours in an episode can be more than {1 / info['fps']:g} s apart in the source (`source.frame` tells).
"""


def _number(x: float) -> int | float:
    return int(x) if float(x).is_integer() else float(x)


def _fsync(path: Path) -> None:
    with open(path, "rb") as f:
        os.fsync(f.fileno())


def _write_with(path: Path, write: Callable[[Path], None]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    write(path)
    _fsync(path)


def _write_parquet(path: Path, table: pa.Table) -> None:
    _write_with(path, lambda p: pq.write_table(table, p, compression="snappy"))


def _write_json(path: Path, obj: Any) -> None:
    _write_text(path, json.dumps(obj, indent=4) + "\n")


def _write_text(path: Path, text: str) -> None:
    _write_with(path, lambda p: p.write_bytes(text.encode()))
