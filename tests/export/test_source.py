"""Reading a run for export: split order, one table per trajectory across shard boundaries, and
shards that break the contract (a trajectory split in two, ticks out of order)."""

from __future__ import annotations

from pathlib import Path

import pytest
from shard_rows import make_rows, synthetic_manifest, write_parquet

from aerialvla.export.source import RunSource, ShardRef, iter_trajectories, splits_with_shards
from aerialvla.kernel.errors import ShardFormatError


def source(run: Path, parts: list[list[dict]]) -> RunSource:
    refs = []
    for i, rows in enumerate(parts):
        path = f"shards/parquet/{rows[0]['split']}/shard-{i:05d}.parquet"
        (run / path).parent.mkdir(parents=True, exist_ok=True)
        write_parquet(run / path, rows)
        refs.append(ShardRef(rows[0]["split"], path, len(rows), ""))
    return RunSource(run, synthetic_manifest(), tuple(dict.fromkeys(r.split for r in refs)), tuple(refs))


def test_split_order_is_the_layouts_then_sorted() -> None:
    shards = [{"split": s, "format": f} for s in ("zeta", "test_unseen_map", "train", "alpha", "test_seen")
              for f in ("parquet", "mcap")] + [{"split": "only_mcap", "format": "mcap"}]
    assert splits_with_shards(synthetic_manifest(shards=shards)) == ["train", "test_seen", "test_unseen_map", "alpha", "zeta"]


def test_a_trajectory_spanning_shards_is_one_table(tmp_path: Path) -> None:
    rows = [r for r in make_rows() if r["split"] == "train"]  # ModularPark/0a1b, 6 frames
    got = list(iter_trajectories(source(tmp_path, [rows[:4], rows[4:]])))
    assert len(got) == 1
    ref, table = got[0]
    assert ref.path == "shards/parquet/train/shard-00000.parquet"
    assert table.column("frame").to_pylist() == [0, 5, 10, 15, 20, 25]


def test_trajectories_in_shard_order(tmp_path: Path) -> None:
    rows = make_rows()
    train, seen = [r for r in rows if r["split"] == "train"], [r for r in rows if r["split"] == "test_seen"]
    got = [(ref.split, t.column("traj_id")[0].as_py(), t.num_rows)
           for ref, t in iter_trajectories(source(tmp_path, [train, seen]))]
    assert got == [("train", "ModularPark/0a1b", 6), ("test_seen", "NewYorkCity/9f8e", 4)]


def test_a_trajectory_split_by_another_is_refused(tmp_path: Path) -> None:
    rows = make_rows()
    a, b = rows[:6], rows[6:]
    for r in b:
        r["split"] = "train"
    with pytest.raises(ShardFormatError, match="ModularPark/0a1b appears again"):
        list(iter_trajectories(source(tmp_path, [a[:3] + b + a[3:]])))


def test_ticks_out_of_order_are_refused(tmp_path: Path) -> None:
    rows = [r for r in make_rows() if r["split"] == "train"]
    rows[2], rows[3] = rows[3], rows[2]
    with pytest.raises(ShardFormatError, match="not in increasing tick order"):
        list(iter_trajectories(source(tmp_path, [rows])))
