"""Episode sources: the scene (recorded, rebuilt from mark.json, or from the spawn-area table as the
benchmark snaps it), the ground truth, the splits, and the bad inputs that must stop an evaluation."""

import json
import shutil
from pathlib import Path

import pytest
from factory import write_trajectory

from aerialvla.eval.episodes import land_rate, select_episodes
from aerialvla.formats.traveluav.layout import SCENE_FILE
from aerialvla.formats.traveluav.reader import read_descriptions, read_log_ticks, read_mark_target, read_scene
from aerialvla.kernel.errors import LayoutError
from aerialvla.kernel.geometry import yaw_of
from aerialvla.kernel.trajectory import choose_description


def test_a_recording_gives_one_episode_per_test_split_with_its_whole_scene(tiny_source: Path):
    episodes = select_episodes(tiny_source)
    assert [e.split for e in episodes] == ["test_seen", "test_unseen_object", "test_unseen_map"]
    for e in episodes:
        traj = tiny_source / e.episode_id
        ticks = read_log_ticks(traj)
        assert e.gt_positions == tuple(t.position for t in ticks) and e.start_position == ticks[0].position
        assert e.image_ticks == tuple(range(0, len(ticks), 5))
        assert e.scene_origin == "scene_objects.json" and e.scene == read_scene(traj) and len(e.scene) == 3
        assert e.target.is_target and e.target.name == read_mark_target(traj)[0]
        descriptions = read_descriptions(traj)
        assert e.description == descriptions[choose_description(descriptions, 0, e.episode_id)]  # the curation's pick
    assert [e.split for e in select_episodes(tiny_source, splits=["test_unseen_map"])] == ["test_unseen_map"]
    with pytest.raises(LayoutError, match=r"unknown split\(s\) \['val'\]"):
        select_episodes(tiny_source, splits=["val"])
    with pytest.raises(LayoutError, match="no episode of split"):
        select_episodes(tiny_source, splits=["train"])


def test_an_old_recording_without_a_scene_file_spawns_its_target_from_mark_json(tiny_source: Path, tmp_path: Path):
    shutil.copytree(tiny_source, tmp_path / "src")
    recorded = {e.episode_id: e.scene[0] for e in select_episodes(tmp_path / "src")}
    for key in recorded:
        (tmp_path / "src" / key / SCENE_FILE).unlink()
    for e in select_episodes(tmp_path / "src"):
        target = recorded[e.episode_id]
        assert e.scene_origin == "mark.json" and len(e.scene) == 1  # the distractors cannot be rebuilt
        got = e.scene[0]
        assert (got.name, got.asset, got.position, got.scale) == (target.name, target.asset, target.position,
                                                                   (1.0, 1.0, 1.0))
        assert yaw_of(got.orientation) == pytest.approx(yaw_of(target.orientation), abs=1e-9)


def test_a_spawn_area_table_snaps_as_the_benchmark_does(tmp_path: Path):
    src = tmp_path / "src"
    write_trajectory(src, "NewYorkCity", "u1", target=(100.0, 50.0, 0.0))
    # Entry A's key (box min + (1, 1, 0.5)) = (96, 46, 0) is 5.7 m from mark.json's target, its object far
    # away; entry B's object sits 0.7 m from the target but its key (81, 41, 0.5) is 21 m away: A wins.
    a = [95, 45, -0.5, 97, 47, 1, 0, 0, 0, 120.0, 70.0, 0.0, 1.0, 0.0, 0.0, 0.0, "SM_A", 2.0]
    b = [80, 40, 0.0, 82, 42, 1, 0, 0, 0, 100.5, 50.5, 0.0, 1.0, 0.0, 0.0, 0.0, "SM_B", 1.0]
    table = tmp_path / "map_spawnarea_info.json"
    table.write_text(json.dumps({"NewYorkCity": [b, a]}))
    [e] = select_episodes(src, spawn_areas=table)
    assert e.split == "all" and e.scene_origin == "spawn-area table"
    o = e.target
    assert (o.name, o.asset, o.position, o.orientation, o.scale) == (
        "aerialvla_target", "SM_A", (120.0, 70.0, 0.0), (0.0, 0.0, 0.0, 1.0), (2.0, 2.0, 2.0))
    [plain] = select_episodes(src)  # without the table: mark.json's name as the asset, its position
    assert (plain.target.asset, plain.target.position) == ("target_truck", (100.0, 50.0, 0.0))


def test_splits_refine_the_benchmarks_mixed_unseen_file_by_map(tmp_path: Path):
    src = tmp_path / "src"
    for m in ("ModularPark", "NewYorkCity", "Carla_Town01"):
        write_trajectory(src, m, "u1", n_frames=3)
    entries = [{"json": f"{m}/u1/merged_data.json", "frame": 1} for m in ("ModularPark", "NewYorkCity")]
    (src / "unseen_valset.json").write_text(json.dumps(entries))
    (src / "seen_valset.json").write_text(json.dumps([{"json": "Carla_Town01/u1/merged_data.json", "frame": 1}]))
    got = {e.map_name: e.split for e in select_episodes(src)}
    assert got == {"ModularPark": "test_unseen_map", "NewYorkCity": "test_unseen_object", "Carla_Town01": "test_seen"}
    assert [e.map_name for e in select_episodes(src, per_split=1, splits=["test_seen", "test_unseen_map"])] == [
        "Carla_Town01", "ModularPark"]


def test_the_random_baselines_land_rate_is_the_demonstrations(tmp_path: Path):
    src = tmp_path / "src"
    write_trajectory(src, "MapA", "u1", n_frames=4)
    write_trajectory(src, "MapA", "u2", n_frames=6)
    episodes = select_episodes(src)
    assert [len(e.image_ticks) for e in episodes] == [4, 6]
    assert land_rate(episodes, 1) == 0.2 and land_rate(episodes, 2) == 0.4  # 2 or 4 LAND frames of 10


def test_a_broken_log_or_a_missing_mark_stops_with_the_file_named(tmp_path: Path):
    src = tmp_path / "src"
    traj = write_trajectory(src, "MapA", "u1", n_frames=3)
    (traj / "log" / "000007.json").write_text('{"frame": 7, "sensors": {"state": {"position": [1, 2], '
                                              '"orientation": [0, 0, 0, 1]}}}')
    with pytest.raises(LayoutError, match="^episode source MapA/u1: log record log/000007.json: position is not a list of 3"):
        select_episodes(src)
    traj = write_trajectory(src, "MapA", "u1", n_frames=3)
    (traj / "mark.json").unlink()
    with pytest.raises(LayoutError, match="episode source MapA/u1: mark.json is missing"):
        select_episodes(src)
    with pytest.raises(LayoutError, match="does not exist"):
        select_episodes(tmp_path / "nowhere")
