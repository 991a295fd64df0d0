"""The shard contract: the Parquet schema (one row per kept frame: the format users load without
this tool; its columns are `shard_row.COLUMNS`) and the metadata every shard carries (Parquet key
`aerialvla`, MCAP record `aerialvla`).

Schema version 2: MCAP shards name their per-trajectory metadata records `trajectory/<traj_id>`,
their log and publish times both follow the shard's timeline, and their labels carry
`timestamp_s` (the frame's time in its trajectory). The Parquet columns are those of version 1.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import pyarrow as pa

from aerialvla.formats.shard_row import COLUMNS, Column

SCHEMA_VERSION = 2
METADATA_KEY = b"aerialvla"


def arrow_schema(columns: Sequence[Column] = COLUMNS) -> pa.Schema:
    return pa.schema([(c.name, c.arrow) for c in columns])


SHARD_SCHEMA = arrow_schema()


def content_config(config: Mapping[str, Any]) -> dict[str, Any]:
    """The config without what only describes the dataset (its name, licence): the same data
    curated under another name, or from another folder, gives the same shard bytes."""
    from aerialvla.formats.curation_config import DESCRIPTIVE_KEYS

    return {k: v for k, v in config.items() if k not in DESCRIPTIVE_KEYS}


def shard_metadata(config: Mapping[str, Any]) -> dict[str, Any]:
    """The metadata of every shard: preset, the content config's hash, the schema version."""
    from pipeline.hashing import stable_hash

    return {"preset": config["preset"], "config_hash": stable_hash(content_config(config)), "schema_version": SCHEMA_VERSION}
