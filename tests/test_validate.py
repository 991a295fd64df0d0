"""`validate_run` on a damaged run: every problem is reported, none raises."""

from __future__ import annotations

from pathlib import Path

from curated_run import curate

from aerialvla.tools.validate import validate_run


def test_a_truncated_parquet_shard_with_an_mcap_twin_is_reported_not_raised(tmp_path: Path) -> None:
    run = curate(tmp_path)
    shard = run / "shards" / "parquet" / "train" / "shard-00001.parquet"
    shard.write_bytes(shard.read_bytes()[:-8])  # the footer is gone: pyarrow cannot open it
    problems, _ = validate_run(run)
    assert [p.split(":")[0] for p in problems] == ["shards/parquet/train/shard-00001.parquet"] * 2 + [
        "shards/mcap/train/shard-00001.mcap"]
    assert problems[2].startswith("shards/mcap/train/shard-00001.mcap: its Parquet twin "
                                  "shards/parquet/train/shard-00001.parquet is unreadable (")
