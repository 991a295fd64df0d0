import hashlib
import json
import uuid
from pathlib import Path

import numpy as np
import pytest

from aerialvla.formats.traveluav.layout import CAMERAS, depth_dir
from aerialvla.formats.traveluav.png import PngHeader, read_png_header
from aerialvla.formats.traveluav.reader import list_ticks, read_descriptions, read_json, read_mark_target, read_scene
from aerialvla.formats.traveluav.splits import SPLIT_FILES, read_split_files
from aerialvla.kernel.geometry import yaw_of
from aerialvla.sim import simulate as sim
from aerialvla.sim.catalogue import CATALOGUE, distractors_of
from aerialvla.sim.maps import DEFAULT_MAPS
from aerialvla.sim.pilot import PilotProfile
from aerialvla.sim.recorder import EpisodeResult, fly_episode

# Tiny episodes (starts 20-25 m from the target, 10 m altitude) keep the recording tests fast.
TINY = sim.EpisodeProfile(
    start_distance=(20.0, 25.0),
    pilot=PilotProfile(speed=(6.0, 8.0), altitude=(10.0, 11.0), climb_rate=(3.0, 3.0), descent_rate=(3.0, 3.0),
                       reaction_delay=(0.5, 1.0), hover=(0.3, 0.3), ceiling=11.0),
)


def tree_hashes(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def test_one_episode_is_written_in_the_traveluav_layout(tmp_path):
    report = sim.simulate(tmp_path, ["CityBlocks"], 1, 5, 1, progress=False, profile=TINY)
    assert report.failures == [] and report.missing == [] and len(report.written) == 1
    r = report.written[0]
    uid = sim.episode_uuid(5, "CityBlocks", 0)
    assert r.uuid == uid and uuid.UUID(uid).version == 4
    traj = tmp_path / "CityBlocks" / uid
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["CityBlocks", sim.RECORDING_FILE, *SPLIT_FILES.values()])
    logs = sorted(list_ticks(traj / "log", ".json"))
    assert logs == list(range(r.n_ticks)) and r.n_ticks % 5 == 1  # 0..N-1, ending on an image tick
    images = list(range(0, r.n_ticks, 5))
    assert len(images) == r.n_image_frames
    for cam in CAMERAS:
        assert sorted(list_ticks(traj / cam, ".png")) == images
        assert sorted(list_ticks(traj / depth_dir(cam), ".png")) == images
        assert read_png_header(traj / cam / "000000.png") == PngHeader(256, 256, 3, 8)
        assert read_png_header(traj / depth_dir(cam) / "000005.png") == PngHeader(256, 256, 1, 8)
    rec = read_json(traj / "log" / f"{r.n_ticks - 1:06d}.json")
    state = rec["sensors"]["state"]
    assert rec["frame"] == r.n_ticks - 1 and state["timestamp"] == (r.n_ticks - 1) * 100_000_000
    assert state["collision"] == {"has_collided": False, "object_name": ""}
    assert set(rec["sensors"]["imu"]) == {"time_stamp", "rotation", "orientation", "linear_acceleration",
                                          "angular_velocity"}
    name, target = read_mark_target(traj)
    assert name == r.object_name and name.startswith(f"target_{r.category}_")
    assert np.linalg.norm(np.subtract(state["position"], target)) == pytest.approx(r.landing_error_m)
    assert r.landing_error_m <= 20.0
    descriptions = read_descriptions(traj)
    assert len(descriptions) == 4 and all(CATALOGUE[r.category].nouns[0] in d or CATALOGUE[r.category].nouns[1] in d
                                          for d in descriptions)
    # Index 0 is train; one entry per image frame, 1-based.
    train = json.loads((tmp_path / "trainset.json").read_text())
    assert train == [{"json": f"CityBlocks/{uid}/merged_data.json", "frame": k} for k in range(1, len(images) + 1)]
    for split in ("seen_valset.json", "unseen_valset.json", "unseen_object_valset.json", "unseen_map_valset.json"):
        assert json.loads((tmp_path / split).read_text()) == []
    assert not any(p.name.startswith(".tmp-") for p in tmp_path.iterdir())

    # Resume: nothing is flown again and not a byte changes.
    before = tree_hashes(tmp_path)
    again = sim.simulate(tmp_path, ["CityBlocks"], 1, 5, 1, progress=False, profile=TINY)
    assert again.written == [] and again.present == [("CityBlocks", 0, uid)]
    assert tree_hashes(tmp_path) == before


def test_same_seed_same_episode_and_flight():
    """The byte-level check over workers is the slow test below; this one is the cheap core of it."""
    runs = []
    for _ in range(2):
        world, spec, rng = sim.prepare_attempt("LowTown", 11, 4, 0, TINY)
        result, flight = fly_episode(world, spec, rng)
        runs.append((spec, result, flight))
    (s1, r1, f1), (s2, r2, f2) = runs
    assert s1.start == s2.start and s1.target.name == s2.target.name and s1.pilot == s2.pilot and r1 == r2
    assert len(f1.ticks) == len(f2.ticks) > 100
    for a, b in zip(f1.ticks, f2.ticks):
        assert a.tick == b.tick
        assert np.array_equal(a.state.position, b.state.position)
        assert np.array_equal(a.state.orientation, b.state.orientation)
        assert np.array_equal(a.imu["angular_velocity"], b.imu["angular_velocity"])  # seeded noise


def test_a_failed_attempt_is_reported_not_written_and_replaced(tmp_path, monkeypatch):
    real = sim.record_episode

    def fail_first(world, spec, out_root, rng, **options):
        if spec.attempt == 0:
            return EpisodeResult(spec.map_name, spec.index, 0, spec.uuid, spec.split, False, "collision with wall",
                                 spec.target.name, spec.target.category, None, None, 0, 0)
        return real(world, spec, out_root, rng, **options)

    monkeypatch.setattr(sim, "record_episode", fail_first)
    report = sim.simulate(tmp_path, ["ForestPark"], 1, 3, 1, progress=False, profile=TINY)
    assert [(f.attempt, f.reason) for f in report.failures] == [(0, "collision with wall")]
    assert [(r.attempt, r.ok) for r in report.written] == [(1, True)]
    # the replacement is written under the episode's own uuid, and the unseen map holds it
    uid = sim.episode_uuid(3, "ForestPark", 0)
    assert [p.name for p in (tmp_path / "ForestPark").iterdir()] == [uid]
    assert report.splits["test_unseen_map"] == report.splits["test_unseen"] == [(f"ForestPark/{uid}",
                                                                                  report.written[0].n_image_frames)]


def test_splits_and_held_out_categories():
    assert [sim.split_of("CityBlocks", i) for i in range(10)] == [
        "train", "train", "test_seen", "train", "train", "test_unseen_object", "train", "train", "train", "train"]
    assert {sim.split_of("ForestPark", i) for i in range(10)} == {"test_unseen_map"}
    assert sim.split_of("ModularPark", 2) == "test_unseen_map"  # the style decides, as TravelUAV's
    for split in ("train", "test_seen", "test_unseen_map"):
        assert not set(sim.target_categories(split, "town")) & set(sim.UNSEEN_OBJECT_CATEGORIES)
    assert sim.target_categories("test_unseen_object", "city") == list(sim.UNSEEN_OBJECT_CATEGORIES)
    # drawn targets obey it (no flight: drawing is cheap)
    for i in range(8):
        _, spec, _ = sim.prepare_attempt("LowTown", 0, i, 0, sim.EpisodeProfile())
        assert (spec.target.category in sim.UNSEEN_OBJECT_CATEGORIES) == (spec.split == "test_unseen_object")
        assert 60.0 <= np.linalg.norm(np.subtract(spec.start, spec.target.position)) <= 300.0


def test_uuid_and_rng_depend_on_seed_map_index_only():
    assert sim.episode_uuid(1, "CityBlocks", 0) == sim.episode_uuid(1, "CityBlocks", 0)
    ids = {sim.episode_uuid(s, m, i) for s in (1, 2) for m in DEFAULT_MAPS for i in range(5)}
    assert len(ids) == 30
    a = sim.episode_rng(1, "LowTown", 3, 0).random(4)
    np.testing.assert_array_equal(a, sim.episode_rng(1, "LowTown", 3, 0).random(4))
    assert not np.array_equal(a, sim.episode_rng(1, "LowTown", 3, 1).random(4))


@pytest.mark.slow
def test_workers_do_not_change_a_byte(tmp_path):
    one, two = tmp_path / "one", tmp_path / "two"
    r1 = sim.simulate(one, DEFAULT_MAPS, 2, 17, 1, progress=False, profile=TINY)
    r2 = sim.simulate(two, DEFAULT_MAPS, 2, 17, 2, progress=False, profile=TINY)
    assert len(r1.written) == len(r2.written) == 6
    h1 = tree_hashes(one)
    assert len(h1) > 600 and h1 == tree_hashes(two)


@pytest.mark.slow
def test_default_recording_is_small(tmp_path):
    out = sim.default_recording(tmp_path / "rec", progress=False)
    trajs = [p for m in DEFAULT_MAPS for p in (out / m).iterdir()]
    assert len(trajs) == 3 * sim.DEFAULT_EPISODES == 24
    frames = [len(list_ticks(t / "frontcamera", ".png")) for t in trajs]
    assert np.mean(frames) <= 60
    splits = read_split_files(out)
    assert {k: len(v) for k, v in splits.items()} == {
        "train": 12, "test_seen": 2, "test_unseen": 10, "test_unseen_object": 2, "test_unseen_map": 8}


def test_a_split_filter_records_only_that_split_with_the_unfiltered_indices(tmp_path):
    # CityBlocks indices 0..5 are train, train, test_seen, train, train, test_unseen_object.
    report = sim.simulate(tmp_path, ["CityBlocks"], 6, 5, 1, progress=False, profile=TINY,
                          splits=["test_seen", "test_unseen_object"])
    assert report.requested == 2 and report.missing == [] and [r.index for r in report.written] == [2, 5]
    assert sorted(p.name for p in (tmp_path / "CityBlocks").iterdir()) == sorted(
        [sim.episode_uuid(5, "CityBlocks", 2), sim.episode_uuid(5, "CityBlocks", 5)])
    assert {k: len(v) for k, v in report.splits.items()} == {
        "train": 0, "test_seen": 1, "test_unseen_object": 1, "test_unseen_map": 0, "test_unseen": 1}
    assert json.loads((tmp_path / "trainset.json").read_text()) == []


def test_per_map_episode_counts_and_an_unknown_split_is_refused(tmp_path):
    report = sim.simulate(tmp_path, ["CityBlocks", "ForestPark"], {"CityBlocks": 0, "ForestPark": 1}, 5, 1,
                          progress=False, profile=TINY)
    assert report.requested == 1 and [(r.map_name, r.index) for r in report.written] == [("ForestPark", 0)]
    with pytest.raises(ValueError, match="unknown split"):
        sim.simulate(tmp_path, ["CityBlocks"], 1, 5, 1, progress=False, profile=TINY, splits=["val"])


def test_the_scene_file_names_what_the_episode_spawned_and_images_can_be_left_out(tmp_path):
    with_images = sim.simulate(tmp_path / "a", ["LowTown"], 1, 9, 1, progress=False, profile=TINY)
    without = sim.simulate(tmp_path / "b", ["LowTown"], 1, 9, 1, progress=False, profile=TINY, images=False)
    [r] = with_images.written
    uid = sim.episode_uuid(9, "LowTown", 0)
    a, b = tmp_path / "a" / "LowTown" / uid, tmp_path / "b" / "LowTown" / uid
    assert sorted(p.name for p in b.iterdir()) == ["log", "mark.json", "object_description.json", "scene_objects.json"]
    ha, hb = tree_hashes(tmp_path / "a"), tree_hashes(tmp_path / "b")
    # same flight, same split files (frame counts); only the recorded settings say images differ
    assert {k: v for k, v in ha.items() if "camera" not in k and k != sim.RECORDING_FILE} == {
        k: v for k, v in hb.items() if k != sim.RECORDING_FILE}
    assert without.splits == with_images.splits and with_images.splits["train"] == [(f"LowTown/{uid}", r.n_image_frames)]
    # the objects are the attempt's target and the two distractors placed for it, as the server spawns them
    world, spec, _ = sim.prepare_attempt("LowTown", 9, 0, r.attempt, TINY)
    expected = [spec.target, *distractors_of(world, spec.target)]
    scene = read_scene(a)
    assert [o.name for o in scene] == [o.name for o in expected] and len(scene) == 3
    assert scene[0].is_target and not any(o.is_target for o in scene[1:])
    assert scene[0].name == read_mark_target(a)[0] == r.object_name
    for o, obj in zip(scene, expected):
        assert o.asset == f"{obj.colour}_{obj.category}" and o.position == obj.position and o.scale == (1.0, 1.0, 1.0)
        assert yaw_of(o.orientation) == pytest.approx(obj.yaw, abs=1e-12)


def test_a_folder_recorded_with_other_settings_is_refused_and_a_cache_is_recorded_again(tmp_path):
    first = tmp_path / "first"
    sim.simulate(first, ["CityBlocks"], 1, 5, 1, progress=False, profile=TINY)
    settings = json.loads((first / sim.RECORDING_FILE).read_text())
    assert settings["seed"] == 5 and settings["images"] is True and settings["profile"]["start_distance"] == [20.0, 25.0]
    with pytest.raises(sim.RecordingMismatch, match="another seed"):
        sim.simulate(first, ["CityBlocks"], 2, 6, 1, progress=False, profile=TINY)
    with pytest.raises(sim.RecordingMismatch, match="another profile, images"):
        sim.simulate(first, ["CityBlocks"], 1, 5, 1, progress=False, profile=sim.QUICK_PROFILE, images=False)
    legacy = tmp_path / "legacy"
    (legacy / "CityBlocks" / "some-uuid").mkdir(parents=True)
    with pytest.raises(sim.RecordingMismatch, match="without recording.json"):
        sim.simulate(legacy, ["CityBlocks"], 1, 5, 1, progress=False, profile=TINY)
    # The toolkit's own caches are recorded again, whole: the stray folder is gone.
    report = sim.cached_recording(legacy, lambda: sim.simulate(legacy, ["CityBlocks"], 1, 5, 1, progress=False, profile=TINY))
    assert len(report.written) == 1 and not (legacy / "CityBlocks" / "some-uuid").exists()
    assert tree_hashes(legacy) == tree_hashes(first)
