import json
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
from shard_rows import SHARD_METADATA, jpeg, make_rows

from aerialvla.formats.mcap_io import McapShardWriter, iter_mcap_labels, read_mcap_frame, read_mcap_summary
from aerialvla.formats.mcap_labels import LABELS_JSON_SCHEMA, labels_from_row
from aerialvla.kernel.errors import FrameIndexError, ShardFormatError

# make_rows(): trajectory A has 6 frames (ticks 0..25), B has 4 (ticks 0..15); B starts 1 s after A's last frame.
A_LOG_NS = [0, 500_000_000, 1_000_000_000, 1_500_000_000, 2_000_000_000, 2_500_000_000]
B_START_NS = 3_500_000_000
B_LOG_NS = [B_START_NS + t for t in (0, 500_000_000, 1_000_000_000, 1_500_000_000)]


def _write(path: Path, rows: list[dict]) -> Path:
    with McapShardWriter(path, metadata=SHARD_METADATA) as writer:
        for row in rows:
            writer.write_row(row)
    return path


@pytest.fixture(scope="module")
def rows() -> list[dict]:
    return make_rows()


@pytest.fixture(scope="module")
def shard(tmp_path_factory: pytest.TempPathFactory, rows: list[dict]) -> Path:
    return _write(tmp_path_factory.mktemp("mcap") / "shard-00000.mcap", rows)


def test_summary_statistics_and_indexes(shard: Path) -> None:
    with open(shard, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        header = reader.get_header()
    assert summary is not None and summary.statistics is not None
    assert header.library.startswith("aerialvla-data/0.1.0 mcap-python/")
    assert header.profile == ""
    stats = summary.statistics
    assert stats.message_count == 30
    assert dict(stats.channel_message_counts) == {1: 10, 2: 10, 3: 10}
    assert (stats.message_start_time, stats.message_end_time) == (0, B_LOG_NS[-1])
    assert stats.metadata_count == 3
    topics = {c.id: (c.topic, c.message_encoding, summary.schemas[c.schema_id].name, summary.schemas[c.schema_id].encoding)
              for c in summary.channels.values()}
    assert topics == {
        1: ("/camera/mosaic", "protobuf", "foxglove.CompressedImage", "protobuf"),
        2: ("/uav/pose", "protobuf", "foxglove.PoseInFrame", "protobuf"),
        3: ("/labels", "json", "aerialvla.FrameLabels", "jsonschema"),
    }
    assert json.loads(summary.schemas[3].data) == LABELS_JSON_SCHEMA
    assert len(summary.chunk_indexes) == 1
    for index in summary.chunk_indexes:
        assert index.compression == "zstd"
        assert set(index.message_index_offsets) == {1, 2, 3}
        assert index.message_index_length > 0


def test_messages_decode_back_through_embedded_schemas(shard: Path, rows: list[dict]) -> None:
    with open(shard, "rb") as f:
        decoded = list(make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
            topics=["/camera/mosaic", "/uav/pose"], log_time_order=False))
    images = [(m, d) for _, c, m, d in decoded if c.topic == "/camera/mosaic"]
    poses = [(m, d) for _, c, m, d in decoded if c.topic == "/uav/pose"]
    assert len(images) == len(poses) == 10
    assert [m.log_time for m, _ in images] == A_LOG_NS + B_LOG_NS
    # publish time follows the shard timeline too (both increase across trajectories: a clean
    # `rerun mcap check`); the time within the trajectory is in the labels
    assert [m.publish_time for m, _ in images] == A_LOG_NS + B_LOG_NS
    assert [m.sequence for m, _ in images] == list(range(10))
    for row, (message, image), (_, pose) in zip(rows, images, poses):
        assert image.data == row["image"]  # the exact JPEG bytes
        assert (image.format, image.frame_id) == ("jpeg", "base_link")
        assert image.timestamp.seconds * 10**9 + image.timestamp.nanos == message.log_time
        assert pose.frame_id == "map"
        assert [pose.pose.position.x, pose.pose.position.y, pose.pose.position.z] == row["position"]
        o = pose.pose.orientation
        assert [o.x, o.y, o.z, o.w] == row["orientation"]


def test_labels_and_frames_read_back(shard: Path, rows: list[dict]) -> None:
    labels = list(iter_mcap_labels(shard))
    assert labels == [labels_from_row(r) for r in rows]
    schema = LABELS_JSON_SCHEMA
    json_type = {"string": str, "integer": int, "number": float, "boolean": bool, "array": list, "null": type(None)}
    for record in labels:
        assert list(record) == schema["required"]
        for key, value in record.items():
            declared = schema["properties"][key]["type"]
            types = tuple(json_type[t] for t in (declared if isinstance(declared, list) else [declared]))
            assert isinstance(value, types), key
    image, frame_labels = read_mcap_frame(shard, 7)
    assert image == rows[7]["image"]
    assert frame_labels == labels_from_row(rows[7])
    assert frame_labels["traj_id"] == "NewYorkCity/9f8e" and frame_labels["frame"] == 5
    for n in (-1, 10):
        with pytest.raises(FrameIndexError, match=f"frame {n} out of range"):
            read_mcap_frame(shard, n)


def test_metadata_records(shard: Path) -> None:
    summary = read_mcap_summary(shard)
    assert summary["metadata"] == [
        {"name": "aerialvla", "data": {"preset": "paper", "config_hash": "c0ffee", "schema_version": "1"}},
        {"name": "trajectory/ModularPark/0a1b", "data": {"traj_id": "ModularPark/0a1b", "start_log_time_ns": "0", "frames": "6"}},
        {"name": "trajectory/NewYorkCity/9f8e", "data": {"traj_id": "NewYorkCity/9f8e", "start_log_time_ns": str(B_START_NS), "frames": "4"}},
    ]
    assert summary["message_count"] == 30
    assert summary["chunk_count"] == 1 and summary["compression"] == {"zstd": 1}
    assert summary["duration_s"] == 5.0
    assert [c["rate_hz"] for c in summary["channels"]] == [2.0, 2.0, 2.0]


def test_rewrite_is_byte_identical(tmp_path: Path, rows: list[dict], shard: Path) -> None:
    again = _write(tmp_path / "again.mcap", rows)
    assert again.read_bytes() == shard.read_bytes()


def test_chunks_are_about_one_mebibyte(tmp_path: Path, rows: list[dict]) -> None:
    image = jpeg(0)
    many = [dict(rows[0], traj_id=f"ModularPark/{i:04d}", image=image) for i in range(150)]
    summary = read_mcap_summary(_write(tmp_path / "many.mcap", many))
    assert summary["message_count"] == 450
    assert summary["chunk_count"] == 3  # 150 x ~19 KB
    with open(tmp_path / "many.mcap", "rb") as f:
        chunk_sizes = [c.uncompressed_size for c in make_reader(f).get_summary().chunk_indexes]
    assert all(size <= 1024 * 1024 + 3 * len(image) for size in chunk_sizes)
    assert chunk_sizes[0] > 1024 * 1024


def test_rows_breaking_the_contract_are_rejected(tmp_path: Path, rows: list[dict]) -> None:
    path = tmp_path / "bad.mcap"
    with McapShardWriter(path, metadata=SHARD_METADATA) as writer:
        writer.write_row(rows[0])
        writer.write_row(rows[1])
        with pytest.raises(ShardFormatError, match="not after the previous"):
            writer.write_row(rows[1])
        with pytest.raises(ShardFormatError, match="not JPEG"):
            writer.write_row(dict(rows[2], image=b"\x89PNG\r\n"))
        with pytest.raises(ValueError):
            writer.write_row(dict(rows[2], action_dx=float("nan")))
        writer.write_row(rows[6])
        with pytest.raises(ShardFormatError, match="appears twice"):
            writer.write_row(rows[2])
    # the rejected rows left no trace
    assert [(r["traj_id"], r["frame"]) for r in iter_mcap_labels(path)] == [
        ("ModularPark/0a1b", 0), ("ModularPark/0a1b", 5), ("NewYorkCity/9f8e", 0)]
    assert read_mcap_summary(path)["metadata"][1:] == [
        {"name": "trajectory/ModularPark/0a1b", "data": {"traj_id": "ModularPark/0a1b", "start_log_time_ns": "0", "frames": "2"}},
        {"name": "trajectory/NewYorkCity/9f8e", "data": {"traj_id": "NewYorkCity/9f8e", "start_log_time_ns": "1500000000", "frames": "1"}},
    ]


def test_failed_write_leaves_no_valid_shard(tmp_path: Path, rows: list[dict]) -> None:
    path = tmp_path / "aborted.mcap"
    with pytest.raises(KeyError):
        with McapShardWriter(path, metadata=SHARD_METADATA) as writer:
            writer.write_row(rows[0])
            writer.write_row({"traj_id": "x"})
    with pytest.raises(ShardFormatError, match="corrupt or truncated"):
        read_mcap_summary(path)


def test_rerun_mcap_check_reports_nothing(shard: Path) -> None:
    """Two trajectories in one shard: log and publish times both increase across the shard, so
    Rerun's checker finds no row-order conflict on any topic."""
    import shutil
    import subprocess
    import sys

    exe = shutil.which("rerun", path=str(Path(sys.executable).parent)) or shutil.which("rerun")
    if exe is None:
        pytest.skip("the rerun command is not installed")
    out = subprocess.run([exe, "mcap", "check", str(shard)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    rows = [ln.split() for ln in out.stdout.splitlines() if ln.split()[:1] in (["ok"], ["PROBLEM"])]
    assert [r[3] for r in rows] == ["/camera/mosaic", "/uav/pose", "/labels"], out.stdout
    assert all(r[0] == "ok" and r[4] == "—" for r in rows), out.stdout
