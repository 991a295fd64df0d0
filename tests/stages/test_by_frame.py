"""Stages hand part rows to one another as named records: a field reads the column of its name,
whatever the part's column order, and a record naming a column the part lacks fails loudly."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple

import pytest

from stages.bin_actions import StepPoses
from stages.common import by_frame
from stages.derive_hints import Sighting
from stages.filter_geometry import RATE_COLUMN, Turning
from stages.ingest import SCHEMA as INGEST_SCHEMA


class _Part:
    """A context whose one part holds `columns` (column -> values, in the order given)."""

    def __init__(self, columns: dict[str, list[Any]]) -> None:
        self.columns = columns

    def read_columns(self, stage: str, task_id: str, names: Sequence[str]) -> dict[str, list[Any]]:
        return {n: self.columns[n] for n in names}


class _Pose(NamedTuple):
    px: float
    terminal: bool


def test_fields_are_read_by_name_whatever_the_part_order() -> None:
    forward = _Part({"frame": [0, 5], "px": [1.0, 2.0], "terminal": [False, True]})
    backward = _Part({"terminal": [False, True], "px": [1.0, 2.0], "frame": [0, 5]})
    for ctx in (forward, backward):
        poses = by_frame(ctx, "ingest", "t", _Pose)
        assert poses == {0: _Pose(px=1.0, terminal=False), 5: _Pose(px=2.0, terminal=True)}
        assert poses[5].terminal is True


def test_a_field_can_read_a_column_of_another_name() -> None:
    ctx = _Part({"frame": [0], "yaw_rate_imu": [0.25], "yaw_rate_step": [9.0], "terminal": [False]})
    assert by_frame(ctx, "ingest", "t", Turning, yaw_rate="yaw_rate_imu") == {0: Turning(0.25, False)}
    with pytest.raises(TypeError, match="no field rate"):
        by_frame(ctx, "ingest", "t", Turning, rate="yaw_rate_imu")
    with pytest.raises(KeyError):
        by_frame(ctx, "ingest", "t", Turning)  # the ingest part has no column `yaw_rate`


def test_the_records_read_columns_the_ingest_writes() -> None:
    for record in (StepPoses, Sighting):
        assert set(record._fields) <= set(INGEST_SCHEMA), record.__name__
    for column in RATE_COLUMN.values():  # the geofilter's yaw_rate reads the rate its config names
        assert {column if f == "yaw_rate" else f for f in Turning._fields} <= set(INGEST_SCHEMA)
