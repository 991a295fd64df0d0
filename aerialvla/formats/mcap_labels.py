"""The /labels record of an MCAP shard (JSON, one per frame) and its JSON schema, derived from the
shard columns that carry a `shard_row.Label`: a column's key, or one array per shared key, in
table order. The schema's bytes are in every MCAP shard: changing them needs a new schema version.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import pyarrow as pa

from aerialvla.formats.shard_row import COLUMNS, Column, Label

LABELS_SCHEMA_NAME = "aerialvla.FrameLabels"

_JSON_TYPES = ((pa.types.is_string, "string", str), (pa.types.is_integer, "integer", int),
               (pa.types.is_floating, "number", float), (pa.types.is_boolean, "boolean", bool))


def _json_type(t: pa.DataType) -> tuple[str, Callable[[Any], Any]]:
    """The JSON type of an Arrow type's values, and the Python type a record holds them as."""
    for test, name, python in _JSON_TYPES:
        if test(t):
            return name, python
    raise ValueError(f"no JSON type for the Arrow type {t} (a /labels value is a string, number or boolean)")


@dataclass(frozen=True)
class _LabelKey:
    name: str
    columns: tuple[str, ...]  # one: its value; several: an array of their values
    json_type: str
    python: Callable[[Any], Any]
    label: Label  # of its first column: the JSON schema's words, whether null is a value


class LabelRecord:
    """The /labels record and its JSON schema, derived from the shard columns that carry a `Label`."""

    def __init__(self, columns: Sequence[Column]) -> None:
        grouped: dict[str, list[Column]] = {}
        for c in columns:
            if c.label is not None:
                grouped.setdefault(c.label.key or c.name, []).append(c)
        self.keys: list[_LabelKey] = []
        for name, cols in grouped.items():
            types = {_json_type(c.arrow) for c in cols}
            if len(types) > 1:
                raise ValueError(f"the columns of the /labels array {name!r} are not of one JSON type")
            if len(cols) > 1 and any(c.label != Label(c.label.key) for c in cols):
                raise ValueError(f"the columns of the /labels array {name!r} carry nothing but its key")
            json_type, python = types.pop()
            self.keys.append(_LabelKey(name, tuple(c.name for c in cols), json_type, python, cols[0].label))
        # the Parquet shard columns the record is made of (from_row reads exactly these)
        self.columns = tuple(c for k in self.keys for c in k.columns)

    def from_row(self, row: Mapping[str, Any]) -> dict[str, Any]:
        """The record of a Parquet shard row (plain Python types, fixed key order)."""
        record: dict[str, Any] = {}
        for k in self.keys:
            if len(k.columns) > 1:
                record[k.name] = [k.python(row[c]) for c in k.columns]
            else:
                value = row[k.columns[0]]
                record[k.name] = None if value is None and k.label.nullable else k.python(value)
        return record

    def json_schema(self) -> dict[str, Any]:
        """One property per key, in table order, every one required."""
        properties: dict[str, Any] = {}
        for k in self.keys:
            if len(k.columns) > 1:
                n = len(k.columns)
                properties[k.name] = {"type": "array", "items": {"type": k.json_type}, "minItems": n, "maxItems": n}
                continue
            prop: dict[str, Any] = {"type": [k.json_type, "null"] if k.label.nullable else k.json_type}
            if k.label.description:
                prop["description"] = k.label.description
            if k.label.enum:
                prop["enum"] = list(k.label.enum)
            properties[k.name] = prop
        return {
            "$schema": "https://json-schema.org/draft/2020-12/schema",
            "title": LABELS_SCHEMA_NAME,
            "description": "AerialVLA labels of one mosaic frame; action = (dx m, dz m NED down, dpsi rad) to the next "
                           "image frame, in the heading (yaw-only) frame.",
            "type": "object",
            "properties": properties,
            "required": list(properties),
            "additionalProperties": False,
        }


LABELS = LabelRecord(COLUMNS)
LABELS_JSON_SCHEMA = LABELS.json_schema()
LABEL_COLUMNS = LABELS.columns


def labels_from_row(row: Mapping[str, Any]) -> dict[str, Any]:
    """The /labels record of a Parquet shard row (plain Python types, fixed key order)."""
    return LABELS.from_row(row)
