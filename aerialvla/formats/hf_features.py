"""Hugging Face `datasets` feature declarations for Arrow columns, written without importing
`datasets`: the JSON a Parquet file's `huggingface` metadata holds, and the YAML of a dataset
card's `dataset_info.features`. Both in the form of datasets >= 4 (`List`, where 3.x wrote
`Sequence`); a column named as an image becomes an `Image` feature (JPEG or PNG bytes, decoded
to a PIL image on access).
"""

from __future__ import annotations

import json
from collections.abc import Collection
from typing import Any

import pyarrow as pa

METADATA_KEY = b"huggingface"

_VALUE_DTYPES = {
    pa.string(): "string", pa.large_string(): "large_string", pa.binary(): "binary", pa.bool_(): "bool",
    pa.int8(): "int8", pa.int16(): "int16", pa.int32(): "int32", pa.int64(): "int64",
    pa.float32(): "float32", pa.float64(): "float64",
}


def _value_dtype(t: pa.DataType) -> str:
    try:
        return _VALUE_DTYPES[t]
    except KeyError:
        raise ValueError(f"no datasets Value dtype for the Arrow type {t}") from None


def feature_json(t: pa.DataType, *, image: bool = False) -> dict[str, Any]:
    """One column's feature as `datasets.Features.to_dict()` writes it."""
    if image:
        return {"_type": "Image"}
    if pa.types.is_fixed_size_list(t):
        return {"feature": feature_json(t.value_type), "length": t.list_size, "_type": "List"}
    if pa.types.is_list(t):
        return {"feature": feature_json(t.value_type), "_type": "List"}
    return {"dtype": _value_dtype(t), "_type": "Value"}


def parquet_metadata(schema: pa.Schema, image_columns: Collection[str] = ()) -> dict[bytes, bytes]:
    """The `huggingface` schema metadata: `datasets` then loads the file with these features
    (images decoded) even with no card beside it."""
    features = {f.name: feature_json(f.type, image=f.name in image_columns) for f in schema}
    return {METADATA_KEY: json.dumps({"info": {"features": features}}).encode()}


def card_features_yaml(schema: pa.Schema, image_columns: Collection[str] = (), indent: str = "") -> list[str]:
    """`dataset_info.features` entries of a dataset card, one column each, in schema order."""
    lines = []
    for f in schema:
        lines.append(f"{indent}- name: {json.dumps(f.name)}")
        if f.name in image_columns:
            lines.append(f'{indent}  dtype: "image"')
        elif pa.types.is_fixed_size_list(f.type) or pa.types.is_list(f.type):
            lines.append(f"{indent}  list: {json.dumps(_value_dtype(f.type.value_type))}")
            if pa.types.is_fixed_size_list(f.type):
                lines.append(f"{indent}  length: {f.type.list_size}")
        else:
            lines.append(f"{indent}  dtype: {json.dumps(_value_dtype(f.type))}")
    return lines
