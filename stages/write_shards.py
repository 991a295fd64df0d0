"""shards: Parquet and MCAP shards of the kept frames, grouped by split.

The plan orders kept frames by (split, traj_id, frame) and cuts them every `frames_per_shard`;
each shard is one task, so shards are written in parallel, each holding at most one shard of
rows (plus one trajectory's parts) in memory, and their bytes do not depend on the worker count.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import polars as pl
import pyarrow as pa
import pyarrow.parquet as pq

from aerialvla.formats.shard_row import COLUMNS, Column
from aerialvla.formats.shard_schema import METADATA_KEY, SHARD_SCHEMA, content_config, shard_metadata
from pipeline import parts
from pipeline.atomic import write_atomic
from pipeline.hashing import file_record, stable_hash, task_id
from pipeline.parts import part_sha256
from pipeline.stage import KEPT, RunContext, Task, TaskResult
from stages import STAGE_ORDER
from stages.common import KEY, CurationStage
from stages.sources import plan_sources

READS = STAGE_ORDER[: STAGE_ORDER.index("shards")]  # every per-trajectory stage before this one


def shard_name(index: int) -> str:
    return f"shard-{index:05d}"


def stage_columns(columns: Sequence[Column] = COLUMNS) -> dict[str, list[str]]:
    """stage -> the columns of its part that shard rows are made of (the record key aside)."""
    wanted: dict[str, list[str]] = {}
    for c in columns:
        if c.name not in KEY:
            wanted.setdefault(c.stage, []).extend(c.part_columns)
    return wanted


def _shard_column(c: Column) -> pl.Expr:
    if len(c.part_columns) > 1:
        return pl.concat_list(*c.part_columns).alias(c.name)
    return pl.col(c.part_columns[0]).alias(c.name)


def load_rows(ctx: RunContext, segments: list[list[Any]]) -> pl.DataFrame:
    """The shard's rows: each [task id, traj_id, frames] segment's frames, in segment then frame
    order, joined across the stages' parts into shard columns (one read per stage for the shard)."""
    on = list(KEY)
    tids = [tid for tid, _, _ in segments]
    df = pl.DataFrame({"traj_id": [key for _, key, frames in segments for _ in frames],
                       "frame": [f for _, _, frames in segments for f in frames]},
                      schema={"traj_id": pl.String, "frame": pl.Int64}).with_row_index("_row")
    for stage, cols in stage_columns().items():
        df = df.join(parts.read_parts(ctx.out_dir, stage, tids, [*on, *cols]), on=on, how="left")
    return df.sort("_row").select(*(_shard_column(c) for c in COLUMNS))


class ShardsStage(CurationStage):
    name = "shards"
    upstream = READS
    audit_columns = ("shard",)

    def config(self, config: Mapping[str, Any]) -> dict[str, Any]:
        return content_config(config)  # the shard metadata records the whole config's hash

    def plan(self, ctx: RunContext) -> list[Task]:
        per_split: dict[str, list[tuple[str, str, list[int]]]] = {}
        for t in plan_sources(ctx):
            if t.payload.get("error"):
                continue
            side = ctx.read_sidecar("binning", t.id)
            if side is None:
                continue  # the binning stage did not complete: the stage runner says so (StageOrderError)
            frames = side["summary"]["frames"]
            if frames:
                per_split.setdefault(t.payload["split"], []).append((t.id, t.key, sorted(frames)))
        n = int(ctx.config["shards"]["frames_per_shard"])
        mcap = bool(ctx.config["shards"]["mcap"])
        tasks = []
        for split in sorted(per_split):
            segments: list[list[Any]] = []
            filled, index = 0, 0
            for tid, key, frames in sorted(per_split[split], key=lambda x: x[1]):
                while frames:
                    take = frames[: n - filled]
                    frames = frames[len(take):]
                    segments.append([tid, key, take])
                    filled += len(take)
                    if filled == n:
                        tasks.append(_shard_task(split, index, segments, mcap))
                        segments, filled, index = [], 0, index + 1
            if segments:
                tasks.append(_shard_task(split, index, segments, mcap))
        return tasks

    def outputs(self, task: Task, ctx: RunContext) -> list[Path]:
        return [ctx.out_dir / task.payload[fmt] for fmt in ("parquet", "mcap") if task.payload.get(fmt)]

    def input_fingerprint(self, task: Task, ctx: RunContext) -> str:
        hashes = [part_sha256(ctx.out_dir, s, seg[0]) for seg in task.payload["segments"] for s in READS]
        return stable_hash([hashes, dict(task.payload)])

    def run(self, task: Task, ctx: RunContext) -> TaskResult:
        p = task.payload
        meta = shard_metadata(ctx.config)
        table = load_rows(ctx, p["segments"])
        arrow = table.to_arrow().cast(SHARD_SCHEMA)
        pq_path = ctx.out_dir / p["parquet"]
        write_atomic(pq_path, lambda tmp: _write_parquet(arrow, tmp, meta))
        if p.get("mcap"):
            from aerialvla.formats.mcap_io import McapShardWriter

            def write_mcap(tmp: Path) -> None:
                columns = table.to_dict(as_series=False)  # plain lists: cheaper than a dict per row from polars
                names = list(columns)
                with McapShardWriter(tmp, metadata=meta) as writer:
                    for values in zip(*columns.values()):
                        writer.write_row(dict(zip(names, values)))

            write_atomic(ctx.out_dir / p["mcap"], write_mcap)
        out = table.select("traj_id", "frame").with_columns(
            shard=pl.lit(p["parquet"]), status=pl.lit(KEPT), reason=pl.lit(None, pl.String), detail=pl.lit(None, pl.String))
        return TaskResult(out, {"split": p["split"], "rows": table.height, "trajectories": sorted(set(table["traj_id"].to_list()))})

    def finalize(self, ctx: RunContext, tasks: list[Task], summaries: list[dict[str, Any]]) -> dict[str, Any]:
        records, wanted = [], set()
        for t, s in zip(tasks, summaries):
            for fmt in ("parquet", "mcap"):
                if t.payload.get(fmt):
                    path = ctx.out_dir / t.payload[fmt]
                    wanted.add(path)
                    records.append(file_record(path, ctx.out_dir) | {"format": fmt, "split": s["split"], "rows": s["rows"]})
        root = ctx.out_dir / "shards"
        if root.is_dir():  # shards of an earlier, larger plan must not linger beside the new ones
            for f in root.rglob("shard-*"):
                if f not in wanted:
                    f.unlink()
        frames: dict[str, int] = {}
        trajs: dict[str, set[str]] = {}
        for s in summaries:  # a trajectory can span two shards: count it once
            frames[s["split"]] = frames.get(s["split"], 0) + s["rows"]
            trajs.setdefault(s["split"], set()).update(s["trajectories"])
        splits = {k: {"trajectories": len(trajs[k]), "frames": frames[k]} for k in sorted(frames)}
        return {"shards": records, "splits": splits}


def _shard_task(split: str, index: int, segments: list[list[Any]], mcap: bool) -> Task:
    name = shard_name(index)
    key = f"{split}/{name}"
    return Task(task_id(key), key, {"split": split, "segments": segments, "parquet": f"shards/parquet/{split}/{name}.parquet",
                                    "mcap": f"shards/mcap/{split}/{name}.mcap" if mcap else None})


def _write_parquet(table: pa.Table, path: Path, meta: Mapping[str, Any]) -> None:
    schema = table.schema.with_metadata({METADATA_KEY: json.dumps(meta, sort_keys=True).encode()})
    # Row groups of ~256 frames: a reader can fetch one frame without reading the whole shard.
    # zstd for every column but the JPEG images, which do not compress (it would only cost time).
    codecs = {c.name: "none" if c.image else "zstd" for c in COLUMNS}
    pq.write_table(table.replace_schema_metadata(schema.metadata), path, compression=codecs, row_group_size=256,
                   write_page_checksum=True, use_dictionary=[c.name for c in COLUMNS if c.dictionary])
