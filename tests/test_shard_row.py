"""The shard row is defined once (aerialvla/formats/shard_row.py): every format and reader follows it."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pyarrow as pa
import pytest
from shard_rows import make_rows

from aerialvla.export.lerobot import features
from aerialvla.formats.mcap_labels import LABELS_JSON_SCHEMA, LabelRecord
from aerialvla.formats.shard_row import COLUMNS, Column, FeaturePart, Label, LeRobotFeature
from aerialvla.formats.shard_schema import SHARD_SCHEMA, arrow_schema
from aerialvla.tools.datacard import shard_features_yaml, shard_fields
from aerialvla.vla.data import loader_columns
from stages import STAGE_ORDER
from stages.write_shards import stage_columns

DOCS = Path(__file__).resolve().parents[1] / "docs" / "run-layout.md"

WIND = Column("wind_mps", pa.float64(), "wind speed at the drone, m/s", "ingest", parts=("wind",),
              label=Label(description="m/s"), loader=True,
              lerobot=FeaturePart(LeRobotFeature("observation.wind", "float32", "wind speed, m/s")))
WITH_WIND = (*COLUMNS, WIND)


def test_a_column_added_to_the_table_reaches_every_format_and_reader() -> None:
    assert arrow_schema(WITH_WIND).field("wind_mps").type == pa.float64()
    assert stage_columns(WITH_WIND)["ingest"][-1] == "wind"  # the shards stage reads it from the ingest's part

    labels = LabelRecord(WITH_WIND)
    schema = labels.json_schema()
    assert schema["properties"]["wind_mps"] == {"type": "number", "description": "m/s"}
    assert schema["required"][-1] == "wind_mps"
    row = make_rows()[0] | {"wind_mps": 3.5}
    assert labels.from_row(row)["wind_mps"] == 3.5
    assert "wind_mps" in labels.columns

    assert shard_fields(WITH_WIND)[-1] == ("`wind_mps`", "`double`", "wind speed at the drone, m/s")
    assert shard_features_yaml(WITH_WIND)[-2:] == ['- name: "wind_mps"', '  dtype: "float64"']

    assert loader_columns(WITH_WIND)[-1] == "wind_mps"

    keys = [f.key for f in features(224, WITH_WIND)]
    assert keys[:3] == ["observation.images.mosaic", "observation.state", "observation.wind"]  # observations first
    wind = next(f for f in features(224, WITH_WIND) if f.key == "observation.wind")
    assert (wind.dtype, wind.shape, wind.names, wind.arrow, wind.columns) == ("float32", (1,), None, pa.float32(),
                                                                             ("wind_mps",))


def test_a_column_joining_a_feature_widens_it() -> None:
    speed = Column("speed", pa.float64(), "ground speed, m/s", "ingest", lerobot=FeaturePart(
        next(c.lerobot.feature for c in COLUMNS if c.name == "yaw"), ("speed",)))
    state = next(f for f in features(224, (*COLUMNS, speed)) if f.key == "observation.state")
    assert state.shape == (5,)
    assert state.names == ["x", "y", "z", "yaw", "speed"]
    assert state.columns == ("position", "yaw", "speed")


def test_the_labels_schema_is_schema_version_2s() -> None:
    """The bytes every MCAP shard embeds: a change here needs a new shard_schema.SCHEMA_VERSION."""
    data = json.dumps(LABELS_JSON_SCHEMA, separators=(",", ":")).encode()
    assert hashlib.sha256(data).hexdigest() == "bffd1d77c63cea878a7f0934bf938caed8a8ded4fae3b7834a258f2756b013f6"
    assert list(LABELS_JSON_SCHEMA["properties"]) == [
        "traj_id", "frame", "frame_index", "timestamp_s", "prompt", "hint", "description", "bearing_deg",
        "action", "bins", "action_text", "land", "evasion", "split", "difficulty"]


def test_what_the_table_cannot_express_is_refused() -> None:
    with pytest.raises(ValueError, match="not of one JSON type"):
        LabelRecord((Column("a", pa.float64(), "", "ingest", label=Label("ab")),
                     Column("b", pa.string(), "", "ingest", label=Label("ab"))))
    with pytest.raises(ValueError, match="nothing but its key"):
        LabelRecord((Column("a", pa.float64(), "", "ingest", label=Label("ab", description="x")),
                     Column("b", pa.float64(), "", "ingest", label=Label("ab"))))
    elsewhere = Column("x", pa.float64(), "", "ingest", lerobot=FeaturePart(LeRobotFeature("extra.x", "float32", "")))
    with pytest.raises(ValueError, match="not an observation"):
        features(224, (*COLUMNS, elsewhere))
    unnamed = Column("v", pa.list_(pa.float64(), 2), "", "ingest",
                     lerobot=FeaturePart(LeRobotFeature("label.v", "float32", "")))
    with pytest.raises(ValueError, match="one name each"):
        features(224, (*COLUMNS, unnamed))


def test_every_column_comes_from_a_stage_before_the_shards() -> None:
    before = STAGE_ORDER[: STAGE_ORDER.index("shards")]
    assert {c.stage for c in COLUMNS} <= set(before)
    assert len({c.name for c in COLUMNS}) == len(COLUMNS) == len(SHARD_SCHEMA)


def test_the_docs_table_is_the_table() -> None:
    table = "\n".join(["| column | Arrow type | made by | meaning |", "|---|---|---|---|",
                       *(f"| `{c.name}` | `{c.arrow}` | {c.stage} | {c.meaning} |" for c in COLUMNS)])
    assert table in DOCS.read_text()
