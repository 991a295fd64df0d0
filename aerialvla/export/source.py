"""The run an export reads: its manifest, proof that it validates, the chosen splits' Parquet
shards, and their rows one trajectory at a time (a trajectory may span two shards)."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from aerialvla.formats.curation_config import config_image_step_s
from aerialvla.formats.run_manifest import RunManifest, run_file
from aerialvla.formats.traveluav.splits import SPLIT_FILES
from aerialvla.kernel.errors import ExportError, ManifestError, ShardFormatError

def load_manifest(run: Path) -> RunManifest:
    """RUN/manifest.json, typed and version-checked: the one place an export reads it."""
    try:
        return RunManifest.load(run)
    except ManifestError as e:
        raise ExportError(str(e)) from None


@dataclass(frozen=True)
class ShardRef:
    split: str
    path: str  # relative to the run, as the manifest lists it
    rows: int
    sha256: str


@dataclass(frozen=True)
class RunSource:
    run: Path
    manifest: RunManifest
    splits: tuple[str, ...]  # exported, in `splits_with_shards` order
    shards: tuple[ShardRef, ...]  # Parquet shards of those splits, split by split, in shard order

    @property
    def fps(self) -> int:
        """One frame per image step (2 fps at the benchmark's 0.1 s log period); LeRobot wants an integer."""
        rate = 1.0 / config_image_step_s(self.manifest.config)
        if abs(rate - round(rate)) > 1e-9:
            raise ExportError(f"{self.run}: an image step of {1 / rate:g} s is not a whole number of frames per second")
        return round(rate)

    @property
    def frames(self) -> int:
        return sum(s.rows for s in self.shards)


def splits_with_shards(manifest: RunManifest) -> list[str]:
    """Splits that hold Parquet shards, in the TravelUAV layout's order (train first), then any others sorted."""
    held = {s.split for s in manifest.shard_records("parquet")}
    ordered = [s for s in SPLIT_FILES if s in held]
    return ordered + sorted(held - set(ordered))


def open_run(run: Path, splits: Sequence[str] | None = None) -> RunSource:
    """The run, checked as `validate` checks it; `splits` None means every split with shards."""
    from aerialvla.tools.validate import validate_run

    run = Path(run)
    if not run.is_dir():
        raise ExportError(f"run folder {run} does not exist")
    manifest = load_manifest(run)
    problems, _ = validate_run(run)
    if problems:
        raise ExportError(f"{run} does not validate ({len(problems)} problem(s), first: {problems[0]}); "
                          f"see `aerialvla-data validate {run}`")
    available = splits_with_shards(manifest)
    wanted = list(dict.fromkeys(splits)) if splits else available
    unknown = [s for s in wanted if s not in available]
    if unknown:
        raise ExportError(f"unknown split {unknown[0]!r}: {run} has kept frames in "
                          f"{', '.join(available) if available else 'no split'}")
    chosen = tuple(s for s in available if s in wanted)
    shards = tuple(ShardRef(s.split, s.path, s.rows, s.sha256) for split in chosen
                   for s in manifest.shard_records("parquet", split))
    if not sum(s.rows for s in shards):
        raise ExportError(f"{run} has no kept frames to export")
    return RunSource(run, manifest, chosen, shards)


def iter_trajectories(source: RunSource) -> Iterator[tuple[ShardRef, pa.Table]]:
    """(first shard, rows) of every trajectory of the chosen splits, in shard order, rows ordered
    by log tick. One shard is in memory at a time, plus the trajectory carried across its end."""
    seen: set[str] = set()
    carry: pa.Table | None = None
    carry_ref: ShardRef | None = None
    for ref in source.shards:
        table = pq.read_table(run_file(source.run, ref.path))
        for part in _runs_of(table, "traj_id"):
            traj = part.column("traj_id")[0].as_py()
            if carry is not None and traj == carry.column("traj_id")[0].as_py() and carry_ref.split == ref.split:
                carry = pa.concat_tables([carry, part])
                continue
            if carry is not None:
                yield carry_ref, _checked(carry, carry_ref, seen)
            carry, carry_ref = part, ref
    if carry is not None:
        yield carry_ref, _checked(carry, carry_ref, seen)


def _runs_of(table: pa.Table, column: str) -> Iterator[pa.Table]:
    """Maximal slices of consecutive rows with one value of `column`."""
    values = table.column(column).combine_chunks()
    if len(values) == 0:
        return
    changed = pc.not_equal(values[1:], values[:-1]).to_numpy(zero_copy_only=False)
    starts = [0, *(int(i) + 1 for i in changed.nonzero()[0]), len(values)]
    for a, b in zip(starts[:-1], starts[1:]):
        yield table.slice(a, b - a)


def _checked(rows: pa.Table, ref: ShardRef, seen: set[str]) -> pa.Table:
    traj = rows.column("traj_id")[0].as_py()
    if traj in seen:
        raise ShardFormatError(f"{ref.path}: trajectory {traj} appears again after another one (shards hold "
                               "each trajectory's frames together)")
    seen.add(traj)
    ticks = rows.column("frame").to_pylist()
    if any(b <= a for a, b in zip(ticks, ticks[1:])):
        raise ShardFormatError(f"{ref.path}: frames of {traj} are not in increasing tick order")
    return rows
