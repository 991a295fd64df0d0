"""The shard contract: the Parquet schema (one row per kept frame: the format users load without
this tool) and the metadata every shard carries (Parquet key `aerialvla`, MCAP record `aerialvla`).

Schema version 2: MCAP shards name their per-trajectory metadata records `trajectory/<traj_id>`,
their log and publish times both follow the shard's timeline, and their labels carry
`timestamp_s` (the frame's time in its trajectory). The Parquet columns are those of version 1.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import pyarrow as pa

SCHEMA_VERSION = 2
METADATA_KEY = b"aerialvla"

SHARD_SCHEMA = pa.schema([
    ("traj_id", pa.string()), ("map", pa.string()), ("uuid", pa.string()), ("frame", pa.int64()),
    ("frame_index", pa.int32()), ("timestamp_s", pa.float64()), ("image", pa.binary()), ("prompt", pa.string()),
    ("hint", pa.string()), ("description", pa.string()), ("bearing_deg", pa.float64()),
    ("action_dx", pa.float64()), ("action_dz", pa.float64()), ("action_dpsi", pa.float64()),
    ("bin_dx", pa.int16()), ("bin_dz", pa.int16()), ("bin_dpsi", pa.int16()), ("action_text", pa.string()),
    ("land", pa.bool_()), ("evasion", pa.bool_()), ("split", pa.string()), ("difficulty", pa.string()),
    ("position", pa.list_(pa.float64(), 3)), ("orientation", pa.list_(pa.float64(), 4)), ("yaw", pa.float64()),
    ("target", pa.list_(pa.float64(), 3)),
])


def content_config(config: Mapping[str, Any]) -> dict[str, Any]:
    """The config without what only describes the dataset (its name, licence): the same data
    curated under another name, or from another folder, gives the same shard bytes."""
    from aerialvla.config import DESCRIPTIVE_KEYS

    return {k: v for k, v in config.items() if k not in DESCRIPTIVE_KEYS}


def shard_metadata(config: Mapping[str, Any]) -> dict[str, Any]:
    """The metadata of every shard: preset, the content config's hash, the schema version."""
    from pipeline.hashing import stable_hash

    return {"preset": config["preset"], "config_hash": stable_hash(content_config(config)), "schema_version": SCHEMA_VERSION}
