"""Feature declarations for Hugging Face `datasets`, checked against the library's own."""

from __future__ import annotations

import json

import pyarrow as pa
import pytest
import yaml

from aerialvla.export.lerobot import features
from aerialvla.formats.hf_features import feature_json, parquet_metadata
from aerialvla.formats.shard_row import LEROBOT_IMAGE
from aerialvla.formats.shard_schema import SHARD_SCHEMA
from aerialvla.tools.datacard import shard_features_yaml

datasets = pytest.importorskip("datasets")
from datasets import Features, Image, List, Value  # noqa: E402

SHARDS = Features({
    "traj_id": Value("string"), "map": Value("string"), "uuid": Value("string"), "frame": Value("int64"),
    "frame_index": Value("int32"), "timestamp_s": Value("float64"), "image": Image(), "prompt": Value("string"),
    "hint": Value("string"), "description": Value("string"), "bearing_deg": Value("float64"),
    "action_dx": Value("float64"), "action_dz": Value("float64"), "action_dpsi": Value("float64"),
    "bin_dx": Value("int16"), "bin_dz": Value("int16"), "bin_dpsi": Value("int16"), "action_text": Value("string"),
    "land": Value("bool"), "evasion": Value("bool"), "split": Value("string"), "difficulty": Value("string"),
    "position": List(Value("float64"), length=3), "orientation": List(Value("float64"), length=4),
    "yaw": Value("float64"), "target": List(Value("float64"), length=3),
})


def test_card_yaml_reads_back_as_the_shard_features() -> None:
    lines = shard_features_yaml()
    info = datasets.DatasetInfo._from_yaml_dict({"features": yaml.safe_load("\n".join(lines))})
    assert info.features == SHARDS
    assert list(info.features) == SHARD_SCHEMA.names


def test_parquet_metadata_is_what_datasets_writes() -> None:
    schema = pa.schema([(f.key, f.arrow) for f in features(224)])
    meta = json.loads(parquet_metadata(schema, image_columns={LEROBOT_IMAGE.key})[b"huggingface"])
    expected = Features({
        LEROBOT_IMAGE.key: Image(), "observation.state": List(Value("float32"), length=4),
        "action": List(Value("float32"), length=3), "label.bins": List(Value("int64"), length=3),
        "label.text": Value("string"), "label.land": Value("bool"), "label.evasion": Value("bool"),
        "source.frame": Value("int64"), "timestamp": Value("float32"), "frame_index": Value("int64"),
        "episode_index": Value("int64"), "index": Value("int64"), "task_index": Value("int64"),
    })
    assert meta == {"info": {"features": expected.to_dict()}}
    # and the storage datasets expects for those features is the export's Arrow schema
    assert expected.arrow_schema.remove_metadata() == schema


def test_variable_length_lists_and_unknown_types() -> None:
    assert feature_json(pa.list_(pa.int32())) == Features({"x": List(Value("int32"))}).to_dict()["x"]
    with pytest.raises(ValueError, match="no datasets Value dtype"):
        feature_json(pa.timestamp("s"))
