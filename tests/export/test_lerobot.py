"""The LeRobot v3 export's structure and values, checked without lerobot: info.json, contiguous
indices, timestamps, tasks, episode metadata, stats against values computed by hand, determinism,
file rollover, split selection and the output folder's safety rules."""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import polars as pl
import pyarrow.parquet as pq
import pytest
from curated_run import KEPT_TICKS, TRAJECTORIES, curate
from shard_rows import make_rows, synthetic_manifest, write_parquet

from aerialvla.export.lerobot import export_lerobot, write_dataset
from aerialvla.export.source import RunSource, ShardRef
from aerialvla.kernel.errors import ExportError, ShardFormatError

FEATURES = {
    "observation.images.mosaic": {"dtype": "image", "shape": [56, 56, 3], "names": ["height", "width", "channels"]},
    "observation.state": {"dtype": "float32", "shape": [4], "names": ["x", "y", "z", "yaw"]},
    "action": {"dtype": "float32", "shape": [3], "names": ["dx", "dz", "dpsi"]},
    "label.bins": {"dtype": "int64", "shape": [3], "names": ["dx", "dz", "dpsi"]},
    "label.text": {"dtype": "string", "shape": [1], "names": None},
    "label.land": {"dtype": "bool", "shape": [1], "names": None},
    "label.evasion": {"dtype": "bool", "shape": [1], "names": None},
    "source.frame": {"dtype": "int64", "shape": [1], "names": None},
    "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    "frame_index": {"dtype": "int64", "shape": [1], "names": None},
    "episode_index": {"dtype": "int64", "shape": [1], "names": None},
    "index": {"dtype": "int64", "shape": [1], "names": None},
    "task_index": {"dtype": "int64", "shape": [1], "names": None},
}
DESCRIPTION = {"MapA/ahead": "a red pickup truck parked next to a tree", "MapA/gappy": "a red pickup truck parked next to a tree",
               "MapB/seen": "the red truck"}  # the seeded choice among the factory's two descriptions


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return curate(tmp_path_factory.mktemp("export"))


@pytest.fixture(scope="module")
def export(run: Path) -> Path:
    out = run.parent / "lerobot"
    export_lerobot(run, out, repo_id="test/exported")
    return out


def data(export: Path) -> pl.DataFrame:
    return pl.concat([pl.read_parquet(p) for p in sorted((export / "data").glob("*/*.parquet"))])


def source_rows(run: Path) -> dict[tuple[str, int], dict]:
    rows = pl.concat([pl.read_parquet(p) for p in sorted((run / "shards" / "parquet").glob("*/*.parquet"))])
    return {(r["traj_id"], r["frame"]): r for r in rows.iter_rows(named=True)}


def test_layout(export: Path) -> None:
    files = sorted(str(p.relative_to(export)) for p in export.rglob("*") if p.is_file())
    assert files == ["README.md", "data/chunk-000/file-000.parquet", "meta/aerialvla.json",
                     "meta/episodes/chunk-000/file-000.parquet", "meta/info.json", "meta/stats.json", "meta/tasks.parquet"]
    assert not list(export.parent.glob(".lerobot.*"))  # no temporary folder left beside it


def test_info_json(export: Path) -> None:
    info = json.loads((export / "meta" / "info.json").read_text())
    assert info == {
        "codebase_version": "v3.0", "robot_type": "multirotor", "total_episodes": 3, "total_frames": 15,
        "total_tasks": 3, "chunks_size": 1000, "data_files_size_in_mb": 100, "video_files_size_in_mb": 200,
        "fps": 2, "splits": {"train": "0:2", "test_seen": "2:3"},
        "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet", "video_path": None,
        "features": FEATURES,
    }
    assert list(info["features"]) == list(FEATURES)  # the data files' column order
    assert all("/" not in key for key in info["features"])


def test_indices_are_contiguous_and_timestamps_are_frame_index_over_fps(export: Path) -> None:
    d = data(export)
    assert d.columns == list(FEATURES)
    assert d["episode_index"].to_list() == [0] * 6 + [1] * 4 + [2] * 5
    assert d["index"].to_list() == list(range(15))
    assert d["frame_index"].to_list() == [0, 1, 2, 3, 4, 5, 0, 1, 2, 3, 0, 1, 2, 3, 4]
    assert d["timestamp"].dtype == pl.Float32
    assert d["timestamp"].to_list() == [0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 0.0, 0.5, 1.0, 1.5, 0.0, 0.5, 1.0, 1.5, 2.0]
    # the curation dropped ticks 10 and 15 of MapA/gappy: no gap in frame_index, the ticks tell
    assert d["source.frame"].to_list() == [0, 5, 10, 15, 20, 25, 0, 5, 20, 25, 0, 5, 10, 15, 20]


def test_rows_carry_the_source_shard_values(run: Path, export: Path) -> None:
    src = source_rows(run)
    episodes = pl.read_parquet(export / "meta" / "episodes" / "chunk-000" / "file-000.parquet")
    traj_of = dict(zip(episodes["episode_index"], episodes["traj_id"]))
    image = pq.read_table(sorted((export / "data").glob("*/*.parquet"))[0]).column("observation.images.mosaic").to_pylist()
    for i, r in enumerate(data(export).iter_rows(named=True)):
        s = src[(traj_of[r["episode_index"]], r["source.frame"])]
        assert image[i] == {"bytes": s["image"], "path": None}  # the shard's JPEG, byte for byte
        assert r["action"] == [float(np.float32(s[f"action_{a}"])) for a in ("dx", "dz", "dpsi")]
        assert r["observation.state"] == [float(np.float32(v)) for v in (*s["position"], s["yaw"])]
        assert r["label.bins"] == [s["bin_dx"], s["bin_dz"], s["bin_dpsi"]]
        assert (r["label.text"], r["label.land"], r["label.evasion"]) == (s["action_text"], s["land"], s["evasion"])
    assert [traj_of[e] for e in range(3)] == list(TRAJECTORIES)


def test_tasks_are_the_prompts_instruction_and_description(run: Path, export: Path) -> None:
    tasks = pq.read_table(export / "meta" / "tasks.parquet")
    assert tasks.column_names == ["task_index", "task"]
    assert tasks.to_pylist() == [
        {"task_index": 0, "task": "Fly forward-right and find the target. a red pickup truck parked next to a tree"},
        {"task_index": 1, "task": "Fly to your right and find the target. a red pickup truck parked next to a tree"},
        {"task_index": 2, "task": "Fly forward-left and find the target. the red truck"},
    ]
    pd = pytest.importorskip("pandas")  # LeRobot reads it with pandas: the task is the index
    frame = pd.read_parquet(export / "meta" / "tasks.parquet")
    assert frame.index.name == "task" and frame.iloc[2].name == "Fly forward-left and find the target. the red truck"
    assert int(frame.loc["Fly to your right and find the target. a red pickup truck parked next to a tree"].task_index) == 1
    # every frame's task rebuilds its shard prompt
    src = source_rows(run)
    names = tasks.column("task").to_pylist()
    for r in data(export).iter_rows(named=True):
        traj = TRAJECTORIES[r["episode_index"]]
        assert f"<image>\n{names[r['task_index']]}\nAction: " == src[(traj, r["source.frame"])]["prompt"]
        assert names[r["task_index"]].endswith(DESCRIPTION[traj])


def test_episode_metadata(export: Path) -> None:
    ep = pl.read_parquet(export / "meta" / "episodes" / "chunk-000" / "file-000.parquet")
    plain = [c for c in ep.columns if not c.startswith("stats/")]
    assert plain == ["episode_index", "tasks", "length", "data/chunk_index", "data/file_index", "dataset_from_index",
                     "dataset_to_index", "meta/episodes/chunk_index", "meta/episodes/file_index", "split", "traj_id",
                     "map", "uuid", "difficulty"]
    assert ep.select(plain).rows() == [
        (0, ["Fly forward-right and find the target. a red pickup truck parked next to a tree"], 6, 0, 0, 0, 6, 0, 0,
         "train", "MapA/ahead", "MapA", "ahead", "easy"),
        (1, ["Fly to your right and find the target. a red pickup truck parked next to a tree"], 4, 0, 0, 6, 10, 0, 0,
         "train", "MapA/gappy", "MapA", "gappy", "easy"),
        (2, ["Fly forward-left and find the target. the red truck"], 5, 0, 0, 10, 15, 0, 0,
         "test_seen", "MapB/seen", "MapB", "seen", "easy"),
    ]
    stats = {c.split("/")[1] for c in ep.columns if c.startswith("stats/")}
    assert stats == set(FEATURES) - {"label.text"}  # no statistics of a string


def test_episode_stats_by_hand(export: Path) -> None:
    ep = pl.read_parquet(export / "meta" / "episodes" / "chunk-000" / "file-000.parquet").row(1, named=True)  # MapA/gappy

    def stat(feature: str, name: str):
        return ep[f"stats/{feature}/{name}"]

    # frame_index 0, 1, 2, 3
    assert [stat("frame_index", k) for k in ("min", "max", "count")] == [[0], [3], [4]]
    assert stat("frame_index", "mean") == [1.5]
    assert stat("frame_index", "std") == pytest.approx([math.sqrt(1.25)], rel=1e-15)
    assert [stat("frame_index", q)[0] for q in ("q01", "q10", "q50", "q90", "q99")] == pytest.approx(
        [0.03, 0.3, 1.5, 2.7, 2.97], rel=1e-12)
    assert [stat("timestamp", k)[0] for k in ("min", "max", "mean")] == [0.0, 1.5, 0.75]
    # source ticks 0, 5, 20, 25: mean 12.5, deviations 12.5, 7.5, 7.5, 12.5
    assert stat("source.frame", "mean") == [12.5]
    assert stat("source.frame", "std") == pytest.approx([math.sqrt(106.25)], rel=1e-15)
    assert stat("source.frame", "q50") == [12.5]
    assert stat("index", "min") == [6] and stat("index", "max") == [9]
    assert stat("episode_index", "std") == [0.0]
    # dx 1.5, 1.5, 1.5, 0 (LAND): mean 1.125, std sqrt(2.25 * 3 / 4 - 1.125^2)
    assert stat("action", "min") == [0.0, 0.0, 0.0] and stat("action", "max") == [1.5, 0.0, 0.0]
    assert stat("action", "mean") == [1.125, 0.0, 0.0]
    assert stat("action", "std")[0] == pytest.approx(math.sqrt(0.421875), rel=1e-15)
    assert stat("action", "q01")[0] == pytest.approx(0.045, rel=1e-12)
    assert stat("action", "q10")[0] == pytest.approx(0.45, rel=1e-12)
    assert stat("action", "q50")[0] == 1.5
    assert stat("label.land", "min") == [False] and stat("label.land", "max") == [True]
    assert stat("label.land", "mean") == [0.25]
    # ticks 0 and 5 are evasions (the right view is blocked); 20 is too; 25 is the terminal frame,
    # never a filter candidate (a LAND label is not a straight-flight label), so not an evasion
    assert stat("label.evasion", "mean") == [0.75]
    assert stat("observation.state", "max") == [7.5, 0.0, -20.0, 0.0]
    img = stat("observation.images.mosaic", "mean")
    assert len(img) == 3 and all(len(c) == 1 and len(c[0]) == 1 for c in img)  # LeRobot's (3, 1, 1)
    assert stat("observation.images.mosaic", "count") == [4]


def test_dataset_stats_against_the_source_rows(run: Path, export: Path) -> None:
    stats = json.loads((export / "meta" / "stats.json").read_text())
    assert list(stats) == [k for k in FEATURES if k != "label.text"]
    assert all(list(s) == ["min", "max", "mean", "std", "count", "q01", "q10", "q50", "q90", "q99"] for s in stats.values())
    rows = list(source_rows(run).values())
    actions = np.array([[r["action_dx"], r["action_dz"], r["action_dpsi"]] for r in rows], dtype=np.float32).astype(np.float64)
    assert stats["action"]["count"] == [15]
    assert stats["action"]["mean"] == pytest.approx(actions.mean(axis=0).tolist(), rel=1e-15)
    assert stats["action"]["mean"][0] == pytest.approx(17.5 / 15, rel=1e-15)  # 5 x 1.0 + 3 x 1.5 + 4 x 2.0
    assert stats["action"]["std"] == pytest.approx(actions.std(axis=0).tolist(), rel=1e-15)
    for q, key in ((0.01, "q01"), (0.1, "q10"), (0.5, "q50"), (0.9, "q90"), (0.99, "q99")):
        assert stats["action"][key] == pytest.approx(np.quantile(actions, q, axis=0).tolist(), rel=1e-15)
    assert stats["index"]["mean"] == [7.0]
    assert stats["index"]["std"] == pytest.approx([math.sqrt((15**2 - 1) / 12)], rel=1e-15)
    assert stats["label.land"]["mean"] == [0.2]  # one LAND frame per trajectory (preset paper)
    assert stats["episode_index"]["max"] == [2] and stats["task_index"]["max"] == [2]
    # images: every pixel of every frame, decoded independently here, scaled to [0, 1]
    pixels = np.stack([cv2.imdecode(np.frombuffer(r["image"], np.uint8), cv2.IMREAD_COLOR)[..., ::-1] for r in rows])
    per_channel = pixels.reshape(-1, 3).astype(np.float64) / 255.0
    img = stats["observation.images.mosaic"]
    assert img["count"] == [15]
    assert [c[0][0] for c in img["min"]] == per_channel.min(axis=0).tolist()
    assert [c[0][0] for c in img["max"]] == per_channel.max(axis=0).tolist()
    assert [c[0][0] for c in img["mean"]] == pytest.approx(per_channel.mean(axis=0).tolist(), rel=1e-12)
    assert [c[0][0] for c in img["std"]] == pytest.approx(per_channel.std(axis=0).tolist(), rel=1e-12)
    for q, key in ((0.01, "q01"), (0.1, "q10"), (0.5, "q50"), (0.9, "q90"), (0.99, "q99")):
        assert [c[0][0] for c in img[key]] == pytest.approx(np.quantile(per_channel, q, axis=0).tolist(), rel=1e-12)


def test_data_file_carries_the_datasets_features(export: Path) -> None:
    meta = pq.read_schema(sorted((export / "data").glob("*/*.parquet"))[0]).metadata
    features = json.loads(meta[b"huggingface"])["info"]["features"]
    assert list(features) == list(FEATURES)
    assert features["observation.images.mosaic"] == {"_type": "Image"}
    assert features["observation.state"] == {"feature": {"dtype": "float32", "_type": "Value"}, "length": 4, "_type": "List"}


def test_provenance(run: Path, export: Path) -> None:
    import hashlib

    prov = json.loads((export / "meta" / "aerialvla.json").read_text())
    manifest = json.loads((run / "manifest.json").read_text())
    assert prov["repo_id"] == "test/exported"
    assert prov["run"]["manifest_sha256"] == hashlib.sha256((run / "manifest.json").read_bytes()).hexdigest()
    assert prov["run"]["config_hash"] == manifest["config_hash"]
    assert prov["splits"] == {"train": {"episodes": "0:2", "frames": 10}, "test_seen": {"episodes": "2:3", "frames": 5}}
    listed = {s["path"]: s["sha256"] for s in manifest["shards"] if s["format"] == "parquet"}
    assert {s["path"]: s["sha256"] for s in prov["shards"]} == listed
    assert str(run) not in (export / "meta" / "aerialvla.json").read_text()  # no absolute path of this machine


def file_hashes(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_same_run_gives_byte_identical_exports_and_a_rerun_replaces(run: Path, export: Path, tmp_path: Path) -> None:
    again = tmp_path / "again"
    export_lerobot(run, again, repo_id="test/exported")
    assert file_hashes(again) == file_hashes(export)
    (again / "meta" / "stats.json").write_text("{}")  # an earlier, different export in the same place
    (again / "stray.txt").write_text("old")
    export_lerobot(run, again, repo_id="test/exported")
    assert file_hashes(again) == file_hashes(export)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["again"]


def test_a_killed_exports_temporary_folder_is_cleared(run: Path, tmp_path: Path) -> None:
    stale = tmp_path / ".out.999999.tmp"
    (stale / "data").mkdir(parents=True)
    export_lerobot(run, tmp_path / "out")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_data_files_roll_over_by_size_and_chunk(run: Path, tmp_path: Path) -> None:
    out = tmp_path / "small"
    report = export_lerobot(run, out, data_file_mb=1e-6, files_per_chunk=2)  # every episode passes the budget
    assert sorted(str(p.relative_to(out)) for p in (out / "data").rglob("*.parquet")) == [
        "data/chunk-000/file-000.parquet", "data/chunk-000/file-001.parquet", "data/chunk-001/file-000.parquet"]
    assert report.data_files == 3
    ep = pl.read_parquet(out / "meta" / "episodes" / "chunk-000" / "file-000.parquet")
    assert ep.select("data/chunk_index", "data/file_index").rows() == [(0, 0), (0, 1), (1, 0)]
    info = json.loads((out / "meta" / "info.json").read_text())
    assert (info["chunks_size"], info["data_files_size_in_mb"]) == (2, 1e-6)
    assert data(out)["index"].to_list() == list(range(15))  # files read in path order keep the index order


def test_one_split(run: Path, tmp_path: Path) -> None:
    report = export_lerobot(run, tmp_path / "seen", splits=["test_seen"])
    assert (report.episodes, report.frames, report.splits, report.repo_id) == (1, 5, {"test_seen": "0:1"}, "aerialvla/src")
    d = data(tmp_path / "seen")
    assert d["episode_index"].to_list() == [0] * 5 and d["index"].to_list() == list(range(5))
    assert d["source.frame"].to_list() == KEPT_TICKS["MapB/seen"]
    assert d["task_index"].to_list() == [0] * 5
    info = json.loads((tmp_path / "seen" / "meta" / "info.json").read_text())
    assert (info["total_episodes"], info["total_frames"], info["total_tasks"]) == (1, 5, 1)


def test_refuses_to_replace_what_is_not_an_export(run: Path, tmp_path: Path) -> None:
    keep = tmp_path / "mine"
    keep.mkdir()
    (keep / "notes.txt").write_text("precious")
    with pytest.raises(ExportError, match="not a LeRobot dataset"):
        export_lerobot(run, keep)
    assert (keep / "notes.txt").read_text() == "precious"
    with pytest.raises(ExportError, match="would replace the run"):
        export_lerobot(run, run.parent)
    with pytest.raises(ExportError, match="NAMESPACE/NAME"):
        export_lerobot(run, tmp_path / "x", repo_id="no-slash")


def synthetic_source(root: Path, rows: list[dict], mosaic_size: int = 224) -> RunSource:
    """A RunSource over hand-made shard rows (tests/shard_rows.py), bypassing `validate`."""
    path = "shards/parquet/train/shard-00000.parquet"
    (root / path).parent.mkdir(parents=True)
    write_parquet(root / path, rows)
    (root / "manifest.json").write_text("{}\n")  # hashed into the provenance record, never parsed here
    return RunSource(root, synthetic_manifest(mosaic_size=mosaic_size), ("train",), (ShardRef("train", path, len(rows), ""),))


def test_synthetic_rows_export(tmp_path: Path) -> None:
    rows = [r for r in make_rows() if r["split"] == "train"]  # hints include "" (target overhead)
    report = write_dataset(synthetic_source(tmp_path, rows), tmp_path / "out", repo_id="t/s")
    assert (report.episodes, report.frames) == (1, 6)
    tasks = pq.read_table(tmp_path / "out" / "meta" / "tasks.parquet").column("task").to_pylist()
    assert tasks == ["Fly straight ahead and find the target. a red car parked next to the fountain",
                     "Fly forward-right and find the target. a red car parked next to the fountain",
                     "Fly to your right and find the target. a red car parked next to the fountain",
                     "Fly and find the target. a red car parked next to the fountain"]
    assert data(tmp_path / "out")["task_index"].to_list() == [0, 0, 1, 2, 3, 0]


def test_a_prompt_that_does_not_read_as_hint_and_description_is_refused(tmp_path: Path) -> None:
    rows = [r for r in make_rows() if r["split"] == "train"]
    rows[3]["prompt"] = rows[3]["prompt"].replace("Fly", "Go")
    with pytest.raises(ShardFormatError, match="ModularPark/0a1b tick 15: the prompt does not read"):
        write_dataset(synthetic_source(tmp_path, rows), tmp_path / "out", repo_id="t/s")


def test_a_mosaic_of_another_size_than_the_config_is_refused(tmp_path: Path) -> None:
    rows = [r for r in make_rows() if r["split"] == "train"]
    with pytest.raises(ShardFormatError, match=r"mosaic is \(224, 224, 3\), the run's config says \(56, 56, 3\)"):
        write_dataset(synthetic_source(tmp_path, rows, mosaic_size=56), tmp_path / "out", repo_id="t/s")
