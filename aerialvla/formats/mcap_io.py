"""MCAP shards: the frames of a Parquet shard, in the same order, as a log Foxglove and Rerun open.

Layout (shard schema version 2): trajectories follow one another on the shard's time axis, a 1 s
gap between them; each kept frame is three messages with the same time: the mosaic
(foxglove.CompressedImage), the pose (foxglove.PoseInFrame), both protobuf, and the labels (JSON
with a jsonschema schema, both derived from the shard row: `mcap_labels`). log_time and
publish_time are both that shard time, so both increase across the whole shard (`rerun mcap check`
finds nothing to report); the frame's time within its trajectory is the labels' `timestamp_s`. The protobuf header timestamps carry the same shard time.
One metadata record per trajectory, named `trajectory/<traj_id>`, gives its start on the shard
timeline and its frame count. The message sequence number is the row index in the shard. Nothing
here reads the clock or draws random ids, so identical rows give identical bytes.
"""

from __future__ import annotations

import json
import os
import struct
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import zstandard
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
from google.protobuf.message import DecodeError
from google.protobuf.timestamp_pb2 import Timestamp
from mcap.exceptions import McapError
from mcap.reader import McapReader, make_reader
from mcap.records import Statistics
from mcap.summary import Summary
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import LIBRARY_IDENTIFIER, MCAP0_MAGIC, CompressionType, Writer
from mcap_protobuf.schema import build_file_descriptor_set

from aerialvla import __version__
from aerialvla.formats.mcap_labels import LABELS_JSON_SCHEMA, LABELS_SCHEMA_NAME, labels_from_row
from aerialvla.kernel.errors import FrameIndexError, ShardFormatError

MOSAIC_TOPIC = "/camera/mosaic"
POSE_TOPIC = "/uav/pose"
LABELS_TOPIC = "/labels"
CHUNK_SIZE = 1024 * 1024
TRAJECTORY_GAP_NS = 1_000_000_000
TRAJECTORY_RECORD = "trajectory/"  # + traj_id: one metadata record per trajectory
LIBRARY = f"aerialvla-data/{__version__} {LIBRARY_IDENTIFIER}"

# Errors a damaged file raises from inside mcap, zstandard, protobuf or json decoding.
_READ_ERRORS = (McapError, struct.error, zstandard.ZstdError, DecodeError, EOFError, KeyError, ValueError)


def metadata_strings(metadata: Mapping[str, Any]) -> dict[str, str]:
    """MCAP metadata holds str -> str: strings stay as they are, every other value becomes compact JSON; keys sorted."""
    return {
        str(key): value if isinstance(value, str) else json.dumps(value, sort_keys=True, separators=(",", ":"))
        for key, value in sorted(metadata.items())
    }


def _seconds_to_ns(seconds: float) -> int:
    # round, not truncate: 0.3 s is 299999999.99999994 ns in float64
    return int(round(float(seconds) * 1e9))


class McapShardWriter:
    """Writes one MCAP shard row by row; `close()` writes the summary. The caller renames the temp path."""

    def __init__(self, path: Path, *, metadata: Mapping[str, Any]) -> None:
        self._file = open(path, "wb")
        self._writer = Writer(self._file, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library=LIBRARY)
        image_schema = self._register_protobuf(CompressedImage)
        pose_schema = self._register_protobuf(PoseInFrame)
        labels_schema = self._writer.register_schema(
            name=LABELS_SCHEMA_NAME,
            encoding=SchemaEncoding.JSONSchema,
            data=json.dumps(LABELS_JSON_SCHEMA, separators=(",", ":")).encode(),
        )
        self._image_channel = self._writer.register_channel(MOSAIC_TOPIC, MessageEncoding.Protobuf, image_schema)
        self._pose_channel = self._writer.register_channel(POSE_TOPIC, MessageEncoding.Protobuf, pose_schema)
        self._labels_channel = self._writer.register_channel(LABELS_TOPIC, MessageEncoding.JSON, labels_schema)
        self._writer.add_metadata("aerialvla", metadata_strings(metadata))
        self._rows = 0
        self._traj: str | None = None
        self._traj_start_ns = 0
        self._traj_frames = 0
        self._last_traj_ns = -1
        self._next_start_ns = 0
        self._finished: set[str] = set()
        self._closed = False

    def _register_protobuf(self, message_class: type) -> int:
        return self._writer.register_schema(
            name=message_class.DESCRIPTOR.full_name,
            encoding=SchemaEncoding.Protobuf,
            data=build_file_descriptor_set(message_class).SerializeToString(deterministic=True),
        )

    def write_row(self, row: Mapping[str, Any]) -> None:
        """Append one kept frame (a Parquet shard row). Rows of a trajectory must be contiguous, in frame order."""
        if self._closed:
            raise ShardFormatError("write_row on a closed McapShardWriter")
        traj = str(row["traj_id"])
        traj_ns = _seconds_to_ns(row["timestamp_s"])
        new_traj = traj != self._traj
        if new_traj and traj in self._finished:
            raise ShardFormatError(f"trajectory {traj} appears twice in the shard, not contiguously")
        if traj_ns < 0 or (not new_traj and traj_ns <= self._last_traj_ns):
            raise ShardFormatError(
                f"{traj} frame {row['frame']}: timestamp_s {row['timestamp_s']} is negative or not after the previous frame's"
            )
        image = bytes(row["image"])
        if image[:2] != b"\xff\xd8":
            raise ShardFormatError(f"{traj} frame {row['frame']}: image is not JPEG data")
        # Everything that can reject the row is computed before any state changes or bytes are written.
        labels = json.dumps(labels_from_row(row), ensure_ascii=False, separators=(",", ":"), allow_nan=False).encode()
        px, py, pz = (float(v) for v in row["position"])
        qx, qy, qz, qw = (float(v) for v in row["orientation"])

        if new_traj:
            self._end_trajectory()
            self._traj, self._traj_start_ns, self._traj_frames = traj, self._next_start_ns, 0
        log_ns = self._traj_start_ns + traj_ns
        stamp = Timestamp(seconds=log_ns // 1_000_000_000, nanos=log_ns % 1_000_000_000)
        image_msg = CompressedImage(timestamp=stamp, frame_id="base_link", data=image, format="jpeg")
        pose_msg = PoseInFrame(
            timestamp=stamp,
            frame_id="map",
            pose=Pose(position=Vector3(x=px, y=py, z=pz), orientation=Quaternion(x=qx, y=qy, z=qz, w=qw)),
        )
        add = self._writer.add_message
        add(self._image_channel, log_ns, image_msg.SerializeToString(), log_ns, self._rows)
        add(self._pose_channel, log_ns, pose_msg.SerializeToString(), log_ns, self._rows)
        add(self._labels_channel, log_ns, labels, log_ns, self._rows)
        self._rows += 1
        self._traj_frames += 1
        self._last_traj_ns = traj_ns
        self._next_start_ns = log_ns + TRAJECTORY_GAP_NS

    def _end_trajectory(self) -> None:
        if self._traj is None:
            return
        self._writer.add_metadata(
            TRAJECTORY_RECORD + self._traj,
            {"traj_id": self._traj, "start_log_time_ns": str(self._traj_start_ns), "frames": str(self._traj_frames)},
        )
        self._finished.add(self._traj)

    def close(self) -> None:
        """Write the last trajectory's metadata, the summary and the footer (the caller's atomic
        write makes the file durable before renaming it)."""
        if self._closed:
            return
        self._end_trajectory()
        self._writer.finish()
        self._file.close()
        self._closed = True

    def abort(self) -> None:
        """Close the file without a summary (after a failure); the caller deletes the temp path."""
        if not self._closed:
            self._file.close()
            self._closed = True

    def __enter__(self) -> McapShardWriter:
        return self

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


@contextmanager
def _reading(path: Path) -> Iterator[tuple[McapReader, Summary, Statistics]]:
    """An indexed reader, its summary and statistics; damage anywhere in the file surfaces as ShardFormatError."""
    try:
        with open(path, "rb") as stream:
            # An interrupted write (the usual damage) lacks the closing magic: say so plainly.
            size = stream.seek(0, os.SEEK_END)
            stream.seek(max(0, size - len(MCAP0_MAGIC)))
            if size < 2 * len(MCAP0_MAGIC) or stream.read() != MCAP0_MAGIC:
                raise ShardFormatError(
                    f"{path}: corrupt or truncated MCAP file (no closing magic: not MCAP, or its write never finished)"
                )
            stream.seek(0)
            reader = make_reader(stream, validate_crcs=True)
            summary = reader.get_summary()
            if summary is None or summary.statistics is None:
                raise ShardFormatError(f"{path}: MCAP file has no summary/statistics section (not an indexed shard)")
            yield reader, summary, summary.statistics
    except ShardFormatError:
        raise
    except _READ_ERRORS as error:
        raise ShardFormatError(f"{path}: corrupt or truncated MCAP file ({error or type(error).__name__})") from error


def _channel_id(summary: Summary, topic: str, path: Path) -> int:
    for channel in summary.channels.values():
        if channel.topic == topic:
            return channel.id
    raise ShardFormatError(f"{path}: no {topic} channel (not an aerialvla MCAP shard)")


def read_mcap_summary(path: Path) -> dict[str, Any]:
    """What `mcap info` shows, from the summary section only (no chunk is decompressed)."""
    with _reading(path) as (reader, summary, stats):
        header = reader.get_header()
        metadata = [{"name": record.name, "data": dict(record.metadata)} for record in reader.iter_metadata()]
    start, end = (stats.message_start_time, stats.message_end_time) if stats.message_count else (0, 0)
    duration_s = (end - start) / 1e9
    compressed = sum(index.compressed_size for index in summary.chunk_indexes)
    uncompressed = sum(index.uncompressed_size for index in summary.chunk_indexes)
    compression: dict[str, int] = {}
    for index in summary.chunk_indexes:
        name = index.compression or "none"
        compression[name] = compression.get(name, 0) + 1
    channels = []
    for channel in sorted(summary.channels.values(), key=lambda c: c.id):
        count = stats.channel_message_counts.get(channel.id, 0)
        schema = summary.schemas.get(channel.schema_id)
        channels.append({
            "id": channel.id,
            "topic": channel.topic,
            "message_count": count,
            "rate_hz": count / duration_s if duration_s > 0 else 0.0,
            "schema": schema.name if schema else "",
            "schema_encoding": schema.encoding if schema else "",
            "message_encoding": channel.message_encoding,
        })
    return {
        "library": header.library,
        "profile": header.profile,
        "file_bytes": Path(path).stat().st_size,
        "message_count": stats.message_count,
        "start_ns": start,
        "end_ns": end,
        "duration_s": duration_s,
        "chunk_count": len(summary.chunk_indexes),
        "compression": compression,
        "compressed_bytes": compressed,
        "uncompressed_bytes": uncompressed,
        "compression_ratio": uncompressed / compressed if compressed else 0.0,
        "schema_count": stats.schema_count,
        "channel_count": stats.channel_count,
        "metadata_count": stats.metadata_count,
        "attachment_count": stats.attachment_count,
        "channels": channels,
        "metadata": metadata,
    }


def iter_mcap_labels(path: Path) -> Iterator[dict[str, Any]]:
    """The /labels records in row order."""
    with _reading(path) as (reader, summary, _):
        _channel_id(summary, LABELS_TOPIC, path)
        for _, _, message in reader.iter_messages(topics=[LABELS_TOPIC], log_time_order=False):
            yield json.loads(message.data)


def read_mcap_frame(path: Path, n: int) -> tuple[bytes, dict[str, Any]]:
    """Row n's mosaic JPEG bytes and labels (n counts rows in file order, from 0)."""
    with _reading(path) as (reader, summary, stats):
        image_channel = _channel_id(summary, MOSAIC_TOPIC, path)
        _channel_id(summary, LABELS_TOPIC, path)
        total = stats.channel_message_counts.get(image_channel, 0)
        if not 0 <= n < total:
            raise FrameIndexError(f"{path}: frame {n} out of range (the shard has {total} frames: 0..{total - 1})")
        seen = {MOSAIC_TOPIC: 0, LABELS_TOPIC: 0}
        image: bytes | None = None
        labels: dict[str, Any] | None = None
        for schema, channel, message in reader.iter_messages(topics=list(seen), log_time_order=False):
            index = seen[channel.topic]
            seen[channel.topic] += 1
            if index != n:
                continue
            if channel.topic == MOSAIC_TOPIC:
                if schema is None or schema.name != CompressedImage.DESCRIPTOR.full_name:
                    raise ShardFormatError(f"{path}: {MOSAIC_TOPIC} is not foxglove.CompressedImage")
                image = CompressedImage.FromString(message.data).data
            else:
                labels = json.loads(message.data)
            if image is not None and labels is not None:
                return image, labels
    raise ShardFormatError(f"{path}: frame {n} has no {MOSAIC_TOPIC} or {LABELS_TOPIC} message")
