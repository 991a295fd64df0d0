"""The Parquet shard schema: one row per kept frame (the format users load without this tool)."""

from __future__ import annotations

import pyarrow as pa

SCHEMA_VERSION = 1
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
