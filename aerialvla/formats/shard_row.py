"""One definition of a shard row: per column its name, Arrow type, meaning, the curation stage
that makes it, and where it goes in each format. The Parquet schema (`shard_schema`), the shards
stage's join of the parts, the MCAP /labels record and its JSON schema (`mcap_io`), the data
card's field list, the training loader's columns (`vla.data`) and the LeRobot export's features
(`export.lerobot`) are all derived from `COLUMNS`: a new column is one entry here.

Changing the Parquet or /labels side of this table changes the shards: it needs a new
`shard_schema.SCHEMA_VERSION`.
"""

from __future__ import annotations

from dataclasses import dataclass

import pyarrow as pa


@dataclass(frozen=True)
class Label:
    """A column's place in the MCAP /labels record (a JSON object, its JSON schema's words)."""

    key: str | None = None  # None: the column's name; columns sharing a key make one array, in table order
    description: str = ""
    enum: tuple[str, ...] = ()
    nullable: bool = False  # null is a value (JSON schema type [T, "null"])


@dataclass(frozen=True)
class LeRobotFeature:
    key: str  # observation.*, action, label.* or source.* (the export orders features by that)
    dtype: str  # LeRobot's: image, float32, int64, bool, string
    meaning: str


@dataclass(frozen=True)
class FeaturePart:
    """What of a LeRobot feature a column fills: columns naming one feature fill it in table order."""

    feature: LeRobotFeature
    names: tuple[str, ...] = ()  # the column's entries' names, where the feature is a vector


@dataclass(frozen=True)
class Column:
    name: str
    arrow: pa.DataType
    meaning: str  # as the data card gives it ("" where the card has always given none)
    stage: str  # the curation stage whose part holds it
    parts: tuple[str, ...] = ()  # that part's columns it is made of (one renamed, or several as a list); () its name
    label: Label | None = None
    loader: bool = False  # the training loader reads it for every row up front (the image only per batch)
    lerobot: FeaturePart | None = None
    dictionary: bool = False  # few distinct values in a shard: Parquet dictionary-encodes it
    image: bool = False  # JPEG bytes: stored uncompressed (JPEG does not compress), an Image to `datasets`

    @property
    def part_columns(self) -> tuple[str, ...]:
        return self.parts or (self.name,)

    @property
    def width(self) -> int:
        """Values per row: a fixed-size list's length, else 1."""
        return self.arrow.list_size if pa.types.is_fixed_size_list(self.arrow) else 1


LEROBOT_IMAGE = LeRobotFeature("observation.images.mosaic", "image",
                               "RGB mosaic as the shards hold it (JPEG): front view on top, down view below")
_STATE = LeRobotFeature("observation.state", "float32", "NED world position (m) and yaw (rad, positive turns right)")
_ACTION = LeRobotFeature(
    "action", "float32", "body-frame offset to the next image frame: forward m, vertical m (positive down), yaw change rad")
_BINS = LeRobotFeature("label.bins", "int64", "the action's bins, 0..98 per axis")
_TEXT = LeRobotFeature("label.text", "string", 'the action text, e.g. "76 58 54" or "00 49 49 LAND"')
_LAND = LeRobotFeature("label.land", "bool", "terminal frame (LAND)")
_EVASION = LeRobotFeature("label.evasion", "bool", "kept by the geometry filter as an evasion")
_SOURCE_FRAME = LeRobotFeature("source.frame", "int64", "log tick of the source frame (0.1 s each)")

_XYZ = pa.list_(pa.float64(), 3)

COLUMNS: tuple[Column, ...] = (
    Column("traj_id", pa.string(), "`<map>/<uuid>`", "ingest", label=Label(description="<Map>/<uuid>"), loader=True,
           dictionary=True),
    Column("map", pa.string(), "", "ingest", dictionary=True),
    Column("uuid", pa.string(), "", "ingest", dictionary=True),
    Column("frame", pa.int64(), "log tick (0.1 s each)", "ingest", label=Label(description="log tick"), loader=True,
           lerobot=FeaturePart(_SOURCE_FRAME)),
    Column("frame_index", pa.int32(), "0-based index among the trajectory's image frames", "ingest",
           label=Label(description="0-based index among the trajectory's image frames")),
    Column("timestamp_s", pa.float64(), "frame tick * 0.1 s", "ingest",
           label=Label(description="the frame's time in its trajectory (log tick * log period)")),
    Column("image", pa.binary(), "RGB mosaic, JPEG: front view on top, down view below (seam at the middle row)",
           "mosaic", parts=("mosaic",), lerobot=FeaturePart(LEROBOT_IMAGE), image=True),
    Column("prompt", pa.string(), "full prompt up to and including \"Action: \"", "hints", label=Label(), loader=True,
           dictionary=True),
    Column("hint", pa.string(), "fuzzy directional hint (\"\" when the target is overhead)", "hints", label=Label(),
           loader=True, dictionary=True),
    Column("description", pa.string(), "object description", "ingest", label=Label(), loader=True, dictionary=True),
    Column("bearing_deg", pa.float64(), "target bearing in the body frame, degrees, positive right", "hints",
           label=Label(description="null when the target is overhead (no hint)", nullable=True)),
    Column("action_dx", pa.float64(), "forward displacement over one image step (heading frame), m", "binning",
           label=Label("action"), lerobot=FeaturePart(_ACTION, ("dx",))),
    Column("action_dz", pa.float64(), "vertical displacement, m (NED: positive down)", "binning",
           label=Label("action"), lerobot=FeaturePart(_ACTION, ("dz",))),
    Column("action_dpsi", pa.float64(), "yaw change, rad", "binning",
           label=Label("action"), lerobot=FeaturePart(_ACTION, ("dpsi",))),
    Column("bin_dx", pa.int16(), "bin 0..98", "binning", label=Label("bins"), loader=True,
           lerobot=FeaturePart(_BINS, ("dx",))),
    Column("bin_dz", pa.int16(), "bin 0..98", "binning", label=Label("bins"), loader=True,
           lerobot=FeaturePart(_BINS, ("dz",))),
    Column("bin_dpsi", pa.int16(), "bin 0..98", "binning", label=Label("bins"), loader=True,
           lerobot=FeaturePart(_BINS, ("dpsi",))),
    Column("action_text", pa.string(), "target text, e.g. \"76 58 54\" or \"00 49 49 LAND\"", "binning",
           label=Label(), loader=True, lerobot=FeaturePart(_TEXT)),
    Column("land", pa.bool_(), "terminal frame (LAND)", "binning", label=Label(), loader=True,
           lerobot=FeaturePart(_LAND)),
    Column("evasion", pa.bool_(), "kept by the geometry filter as an evasion", "geofilter", label=Label(),
           lerobot=FeaturePart(_EVASION)),
    Column("split", pa.string(), "", "ingest", label=Label(), loader=True, dictionary=True),
    Column("difficulty", pa.string(), "easy (ground-truth path <= 250 m) or hard", "ingest",
           label=Label(enum=("easy", "hard")), dictionary=True),
    Column("position", _XYZ, "NED world position, m", "ingest", parts=("px", "py", "pz"),
           lerobot=FeaturePart(_STATE, ("x", "y", "z"))),
    Column("orientation", pa.list_(pa.float64(), 4), "quaternion (x, y, z, w)", "ingest",
           parts=("qx", "qy", "qz", "qw")),
    Column("yaw", pa.float64(), "rad, positive turns right", "ingest", lerobot=FeaturePart(_STATE, ("yaw",))),
    Column("target", _XYZ, "NED world position of the target, m", "ingest", parts=("target_x", "target_y", "target_z")),
)
