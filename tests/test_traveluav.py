import json

import numpy as np
import pytest

from aerialvla.formats.traveluav.benchmark_results import write_merged_data
from aerialvla.formats.traveluav.layout import SCENE_FILE
from aerialvla.formats.traveluav.png import decode_png, read_png_header
from aerialvla.formats.traveluav.reader import (
    LogTick,
    discover_trajectories,
    parse_log_record,
    read_descriptions,
    read_json,
    read_log_ticks,
    read_mark_target,
    read_scene,
    read_spawn_objects,
)
from aerialvla.formats.traveluav.recording import TrajectoryWriter, make_log_record, write_split_files
from aerialvla.formats.traveluav.splits import read_split_files
from aerialvla.kernel.depth import decode_depth_m, encode_depth_uint8
from aerialvla.kernel.errors import LayoutError
from aerialvla.policy import SceneObjectSpec


def test_depth_encoding_boundaries() -> None:
    d = np.array([0.0, 20.0, 20.2, 50.0, 100.0, 150.0, np.inf, np.nan, -1.0])
    counts = encode_depth_uint8(d)
    assert counts.tolist() == [0, 51, 52, 128, 255, 255, 255, 255, 0]
    assert decode_depth_m(np.array([51], np.uint8))[0] == 20.0  # exactly, not 20.000000000000004
    assert decode_depth_m(np.array([52], np.uint8))[0] == pytest.approx(20.392, abs=1e-3)
    metres = np.linspace(0, 100, 10001)
    assert np.abs(decode_depth_m(encode_depth_uint8(metres)) - metres).max() <= 100 / 255 / 2 + 1e-12


def test_writer_and_reader_round_trip(tmp_path) -> None:
    w = TrajectoryWriter(tmp_path, "MapA", "u1")
    rgb = np.zeros((8, 8, 3), np.uint8)
    rgb[..., 0] = 255  # red in RGB
    w.write_rgb("frontcamera", 5, rgb)
    w.write_depth("leftcamera", 5, np.full((8, 8), 20.0))
    w.write_log(5, make_log_record(5, [1, 2, -3], [0, 0, 0, 1], imu_angular_velocity=[0, 0, 0.5]))
    w.write_mark("car", [10, 20, 0])
    w.write_descriptions(["a red car", "  ", "the car"])
    assert (tmp_path / "MapA/u1/frontcamera/000005.png").is_file()
    bgr = decode_png((tmp_path / "MapA/u1/frontcamera/000005.png").read_bytes())
    assert bgr[0, 0].tolist() == [0, 0, 255]  # the PNG holds RGB; cv2 hands back BGR
    depth = decode_png((tmp_path / "MapA/u1/leftcamera_depth/000005.png").read_bytes(), grayscale=True)
    assert depth.shape == (8, 8) and int(depth[0, 0]) == 51
    h = read_png_header(tmp_path / "MapA/u1/leftcamera_depth/000005.png")
    assert (h.width, h.height, h.channels, h.bit_depth) == (8, 8, 1, 8)
    lt = parse_log_record(5, read_json(tmp_path / "MapA/u1/log/000005.json"))
    assert lt.position == (1.0, 2.0, -3.0) and lt.imu_angular_velocity == (0.0, 0.0, 0.5) and lt.timestamp_ns == 500_000_000
    broken_imu = make_log_record(5, [1, 2, -3], [0, 0, 0, 1], imu_angular_velocity=[0, 0, 0.5])
    broken_imu["sensors"]["imu"]["angular_velocity"] = "n/a"
    assert parse_log_record(5, broken_imu).imu_angular_velocity is None  # optional: ignored, not fatal
    assert read_mark_target(tmp_path / "MapA/u1") == ("car", (10.0, 20.0, 0.0))
    assert read_descriptions(tmp_path / "MapA/u1") == ["a red car", "the car"]
    assert [r.traj_id for r in discover_trajectories(tmp_path)] == ["MapA/u1"]


def test_split_files_round_trip_and_only_map_uuid_identifies(tmp_path) -> None:
    write_split_files(tmp_path, {"train": [("MapA/u1", 3)], "test_seen": [("MapB/u2", 2)]})
    rows = json.loads((tmp_path / "trainset.json").read_text())
    assert rows == [{"json": "MapA/u1/merged_data.json", "frame": k} for k in (1, 2, 3)]
    (tmp_path / "unseen_valset.json").write_text(json.dumps([{"json": "/abs/data/MapC/u3/merged_data.json", "frame": 1}]))
    assert read_split_files(tmp_path) == {"train": ["MapA/u1"], "test_seen": ["MapB/u2"], "test_unseen": ["MapC/u3"]}
    with pytest.raises(LayoutError):
        write_split_files(tmp_path, {"validation": []})


def test_png_header_rejects_empty_and_non_png(tmp_path) -> None:
    (tmp_path / "a.png").write_bytes(b"")
    (tmp_path / "b.png").write_bytes(b"GIF89a" + b"\0" * 40)
    with pytest.raises(LayoutError, match="zero-byte"):
        read_png_header(tmp_path / "a.png")
    with pytest.raises(LayoutError, match="not a PNG"):
        read_png_header(tmp_path / "b.png")


def test_scene_file_round_trip_and_its_absence(tmp_path) -> None:
    w = TrajectoryWriter(tmp_path, "MapA", "u1")
    objects = [
        SceneObjectSpec("target_car_red_10", "red_car", (1.0, 2.0, 0.0), (0.0, 0.0, 0.0, 1.0), (1.0, 1.0, 1.0), True),
        SceneObjectSpec("distractor_10_colour_car_blue", "blue_car", (9.0, -4.5, 0.0), (0.0, 0.0, 0.7071067811865475,
                        0.7071067811865476), (1.0, 1.0, 1.0), False),
    ]
    assert read_scene(w.dir) is None  # an older recording: no scene file
    w.write_scene(objects)
    assert read_scene(w.dir) == tuple(objects)
    data = json.loads((w.dir / SCENE_FILE).read_text())
    assert data["version"] == 1 and [o["role"] for o in data["objects"]] == ["target", "distractor"]
    data["objects"][1]["role"] = "target"
    (w.dir / SCENE_FILE).write_text(json.dumps(data))
    with pytest.raises(LayoutError, match="exactly one target, it names 2"):
        read_scene(w.dir)
    (w.dir / SCENE_FILE).write_text('{"objects": [{"name": "x"}]}')
    with pytest.raises(LayoutError, match="lacks objects"):
        read_scene(w.dir)


def test_spawn_objects_as_the_benchmark_reads_the_table(tmp_path) -> None:
    # the object stands away from the point box min + (1, 1, 0.5), so key and position tell apart
    row = [10, 20, -1, 12, 22, 0, 0, 0, 90, 11.5, 20.75, -0.25, 0.5, 0.1, 0.2, 0.3, "SM_Car", 2.0]
    (tmp_path / "t.json").write_text(json.dumps({"MapA": [row, [1, 2, 3]], "MapB": []}))
    [area] = read_spawn_objects(tmp_path / "t.json")["MapA"]  # the 3-field entry is skipped, as the benchmark skips it
    assert area.key == (11.0, 21.0, -0.5)  # box min + (1, 1, 0.5), not the object position
    assert area.position == (11.5, 20.75, -0.25) and area.orientation == (0.1, 0.2, 0.3, 0.5)  # w x y z -> x y z w
    assert (area.asset, area.scale) == ("SM_Car", 2.0)
    bad = list(row)
    bad[16] = 7
    (tmp_path / "bad.json").write_text(json.dumps({"MapA": [bad]}))
    with pytest.raises(LayoutError, match="asset name"):
        read_spawn_objects(tmp_path / "bad.json")


def test_log_ticks_name_the_broken_file(tmp_path) -> None:
    w = TrajectoryWriter(tmp_path, "MapA", "u1")
    for tick in range(3):
        w.write_log(tick, make_log_record(tick, [tick, 0, -5], [0, 0, 0, 1]))
    assert [t.position for t in read_log_ticks(w.dir)] == [(0.0, 0.0, -5.0), (1.0, 0.0, -5.0), (2.0, 0.0, -5.0)]
    (w.dir / "log" / "000001.json").write_text("{not json")
    with pytest.raises(LayoutError, match="000001.json cannot be read as JSON"):
        read_log_ticks(w.dir)
    (w.dir / "log" / "000001.json").write_text('{"sensors": {"state": {"position": [1, 0]}}}')
    with pytest.raises(LayoutError, match="000001.json: log record lacks"):
        read_log_ticks(w.dir)


def test_log_record_gps_sits_where_the_benchmark_has_it() -> None:
    assert list(make_log_record(0, [0, 0, 0], [0, 0, 0, 1])["sensors"]["state"]) == [
        "position", "orientation", "linear_velocity", "linear_acceleration", "angular_velocity",
        "angular_acceleration", "collision", "timestamp"]
    state = make_log_record(0, [0, 0, 0], [0, 0, 0, 1], gps_location=[47.6, -122.1, 122.0])["sensors"]["state"]
    assert list(state)[-3:] == ["collision", "gps_location", "timestamp"] and state["gps_location"] == [47.6, -122.1, 122.0]


def test_merged_data_holds_every_tick_and_the_image_ticks(tmp_path) -> None:
    ticks = [LogTick(t, None, (float(t), 0.0, -2.0), (0.0, 0.0, 0.0, 1.0), None, None) for t in range(7)]
    path = write_merged_data(tmp_path / "MapA" / "u1", ticks, [0, 5], "<image>\nFly and find the target. a car")
    merged = json.loads(path.read_text())
    assert [p["position"] for p in merged["trajectory_raw_detailed"]] == [[float(t), 0.0, -2.0] for t in range(7)]
    assert merged["index"] == [0, 5] and merged["length"] == 2
    assert [p["position"][0] for p in merged["trajectory_raw"]] == [0.0, 5.0]
    assert merged["conversations"][0] == {"from": "human", "value": "<image>\nFly and find the target. a car"}
