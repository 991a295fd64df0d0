"""The hints and shards stages through the pipeline, with hand-computed values."""

from __future__ import annotations

import json
import math
from pathlib import Path

import polars as pl
import pyarrow.parquet as pq
import pytest
from factory import write_trajectory

from aerialvla.formats.shard_schema import METADATA_KEY, SCHEMA_VERSION


def test_hints_bearing_hint_and_prompt_per_frame(make_run) -> None:
    """Flying north at 2 m/s from (0, 0, -20), target at (5, 5, 0): at frame k (x = k m) the
    bearing is atan2(5, 5 - k), 45 deg at frame 0, 90 deg at frame 25 (x = 5)."""
    run = make_run(lambda root: write_trajectory(root, "MapA", "t", target=(5.0, 5.0, 0.0),
                                                 descriptions=("a blue van",)))
    rows = {r["frame"]: r for r in run.part("hints", "MapA/t").iter_rows(named=True)}
    expected = {0: ("forward-right", 45.0), 5: ("forward-right", math.degrees(math.atan2(5, 4))),
                10: ("forward-right", math.degrees(math.atan2(5, 3))), 15: ("to your right", math.degrees(math.atan2(5, 2))),
                20: ("to your right", math.degrees(math.atan2(5, 1))), 25: ("to your right", 90.0)}
    for f, (hint, bearing) in expected.items():
        assert rows[f]["bearing_deg"] == pytest.approx(bearing, abs=1e-9)
        assert rows[f]["bearing_true_deg"] == rows[f]["bearing_deg"]  # no noise configured
        assert rows[f]["hint"] == hint
        assert rows[f]["prompt"] == f"<image>\nFly {hint} and find the target. a blue van\nAction: "
    assert run.manifest["hints"] == {"forward-right": 3, "to your right": 3}
    run.assert_reconciled()


def _shard_rows(run) -> list[dict]:
    out = []
    for rec in run.manifest["shards"]:
        if rec["format"] == "parquet":
            out += [r | {"_shard": rec["path"]} for r in pq.read_table(run.out / rec["path"]).to_pylist()]
    return out


def test_shards_cut_order_and_row_values(make_run) -> None:
    """Two trajectories of 6 frames, 8 frames per shard: shard 0 = MapA/a (6) + MapA/b frames 0, 5;
    shard 1 = MapA/b frames 10..25. Row values come from the stages' parts."""
    def build(root: Path) -> None:
        write_trajectory(root, "MapA", "a", descriptions=("the truck",))
        write_trajectory(root, "MapA", "b", speed=4.0, descriptions=("the truck",))

    run = make_run(build)
    rows = _shard_rows(run)
    assert [(r["_shard"][len("shards/parquet/"):], r["traj_id"], r["frame"]) for r in rows] == (
        [("train/shard-00000.parquet", "MapA/a", f) for f in (0, 5, 10, 15, 20, 25)]
        + [("train/shard-00000.parquet", "MapA/b", f) for f in (0, 5)]
        + [("train/shard-00001.parquet", "MapA/b", f) for f in (10, 15, 20, 25)])
    b10 = rows[8]
    assert b10["position"] == pytest.approx([4.0, 0.0, -20.0], abs=1e-12)  # 4 m/s for 1 s
    assert b10["orientation"] == [0.0, 0.0, 0.0, 1.0] and b10["yaw"] == 0.0
    assert b10["target"] == [100.0, 50.0, 0.0]
    assert b10["action_dx"] == pytest.approx(2.0, abs=1e-12) and b10["action_text"] == "39 49 49"
    assert (b10["frame_index"], b10["timestamp_s"], b10["split"], b10["difficulty"]) == (2, 1.0, "train", "easy")
    assert b10["image"][:2] == b"\xff\xd8" and b10["land"] is False and b10["evasion"] is False
    assert [r["land"] for r in rows if r["traj_id"] == "MapA/b"] == [False] * 5 + [True]
    run.assert_reconciled()


def test_shard_metadata_and_a_renamed_dataset_keeps_the_shard_bytes(make_run) -> None:
    """The shards carry preset, content-config hash and schema version; the dataset's name and
    licence only describe it, so changing them rewrites no shard."""
    run = make_run(lambda root: write_trajectory(root, "MapA", "a"))
    first = run.shard_hashes()
    meta = json.loads(pq.read_schema(run.out / run.manifest["shards"][0]["path"]).metadata[METADATA_KEY])
    assert meta["preset"] == "paper" and meta["schema_version"] == SCHEMA_VERSION == 2
    assert meta["config_hash"] == run.manifest["config_hash"]
    renamed = make_run(config={"name": "other", "dataset": {"license": "cc-by-4.0"}}, out="renamed")
    assert renamed.shard_hashes() == first
    assert renamed.manifest["config_hash"] == run.manifest["config_hash"]
    image = pq.read_table(run.out / run.manifest["shards"][0]["path"]).schema.field("image")
    assert str(image.type) == "binary"
    col = pq.ParquetFile(run.out / run.manifest["shards"][0]["path"]).metadata.row_group(0).column(6)
    assert (col.path_in_schema, col.compression) == ("image", "UNCOMPRESSED")  # JPEG bytes do not compress


def test_the_ledger_reaches_every_shard_row(make_run) -> None:
    run = make_run(lambda root: write_trajectory(root, "MapA", "a"))
    kept = run.ledger.filter(pl.col("status") == "kept")
    assert sorted(kept.get_column("shard").unique().to_list()) == ["shards/parquet/train/shard-00000.parquet"]
    assert kept.height == 6
