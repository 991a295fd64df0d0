"""The installed `lerobot` package loads an export offline from its folder, and samples match the
source shard rows: image pixels, action, task, labels, indices.

Runs only in the environment `make test-lerobot` builds (.venv-lerobot: lerobot 0.4.4 requires
torch < 2.11, the project pins 2.13), with `--noconftest`: nothing of aerialvla is importable
there. The Makefile target simulates, curates and exports with the project's own environment
first and names the folder in AERIALVLA_LEROBOT_CHECK (holding run/ and lerobot/); it sets
HF_HUB_OFFLINE=1 (nothing may be downloaded) and HF_DATASETS_CACHE inside that folder.
"""

from __future__ import annotations

import json
import os
from io import BytesIO
from pathlib import Path

import pytest

lerobot = pytest.importorskip("lerobot", reason="the LeRobot check runs in its own environment: make test-lerobot")

import numpy as np  # noqa: E402
import pyarrow.parquet as pq  # noqa: E402
import torch  # noqa: E402
from lerobot.datasets.lerobot_dataset import LeRobotDataset  # noqa: E402
from PIL import Image  # noqa: E402

REPO_ID = "aerialvla/check"


@pytest.fixture(scope="module")
def folders() -> tuple[Path, Path]:
    base = os.environ.get("AERIALVLA_LEROBOT_CHECK")
    if not base:
        pytest.fail("AERIALVLA_LEROBOT_CHECK is not set: run this through `make test-lerobot`")
    return Path(base) / "run", Path(base) / "lerobot"


@pytest.fixture(scope="module")
def source(folders: tuple[Path, Path]) -> dict[tuple[str, int], dict]:
    run, _ = folders
    manifest = json.loads((run / "manifest.json").read_text())
    rows = {}
    for shard in manifest["shards"]:
        if shard["format"] == "parquet":
            for r in pq.read_table(run / shard["path"]).to_pylist():
                rows[(r["traj_id"], r["frame"])] = r
    return rows


@pytest.fixture(scope="module")
def dataset(folders: tuple[Path, Path]) -> LeRobotDataset:
    return LeRobotDataset(REPO_ID, root=folders[1])


def test_loads_every_frame_and_episode(dataset: LeRobotDataset, source: dict, folders: tuple[Path, Path]) -> None:
    manifest = json.loads((folders[0] / "manifest.json").read_text())
    assert len(dataset) == len(source) == manifest["totals"]["kept"]
    assert dataset.num_episodes == len({traj for traj, _ in source}) == dataset.meta.total_episodes
    assert dataset.fps == 2
    assert dataset.meta.camera_keys == ["observation.images.mosaic"]
    assert set(dataset.meta.stats) >= {"observation.images.mosaic", "observation.state", "action"}


def test_samples_match_the_source_shard_rows(dataset: LeRobotDataset, source: dict) -> None:
    episodes = dataset.meta.episodes
    checked = 0
    for ep in range(dataset.num_episodes):
        start, stop = episodes[ep]["dataset_from_index"], episodes[ep]["dataset_to_index"]
        traj = episodes[ep]["traj_id"]
        for i in sorted({start, (start + stop) // 2, stop - 1}):
            item = dataset[i]
            row = source[(traj, int(item["source.frame"]))]
            pixels = torch.from_numpy(np.array(Image.open(BytesIO(row["image"])).convert("RGB"))).permute(2, 0, 1)
            assert torch.equal(item["observation.images.mosaic"], pixels.float() / 255.0)
            assert torch.equal(item["action"], torch.tensor([row["action_dx"], row["action_dz"], row["action_dpsi"]],
                                                            dtype=torch.float32))
            assert torch.equal(item["observation.state"], torch.tensor([*row["position"], row["yaw"]], dtype=torch.float32))
            assert f"<image>\n{item['task']}\nAction: " == row["prompt"]
            assert item["label.text"] == row["action_text"]
            assert item["label.bins"].tolist() == [row["bin_dx"], row["bin_dz"], row["bin_dpsi"]]
            assert bool(item["label.land"]) == row["land"]
            assert int(item["episode_index"]) == ep and int(item["index"]) == i
            assert int(item["frame_index"]) == i - start
            assert float(item["timestamp"]) == (i - start) / 2
            checked += 1
    assert checked >= dataset.num_episodes


def test_dropped_frames_leave_no_gap(dataset: LeRobotDataset) -> None:
    """The check's recording has geofilter drops: ticks jump by more than 5 where frame_index does not."""
    frame_index = [int(f) for f in dataset.hf_dataset["frame_index"]]
    ticks = [int(t) for t in dataset.hf_dataset["source.frame"]]
    episode = [int(e) for e in dataset.hf_dataset["episode_index"]]
    same = [i for i in range(len(episode) - 1) if episode[i] == episode[i + 1]]
    assert any(ticks[i + 1] - ticks[i] > 5 for i in same), "the check needs a recording with dropped frames"
    assert {frame_index[i + 1] - frame_index[i] for i in same} == {1}


def test_delta_timestamps_and_episode_selection(folders: tuple[Path, Path], dataset: LeRobotDataset) -> None:
    last = dataset.num_episodes - 1
    sub = LeRobotDataset(REPO_ID, root=folders[1], episodes=[last], delta_timestamps={"action": [0.0, 0.5]})
    ep = dataset.meta.episodes[last]
    assert len(sub) == ep["length"]
    first = sub[0]
    assert first["action"].shape == (2, 3)
    assert torch.equal(first["action"][0], dataset[ep["dataset_from_index"]]["action"])
    assert torch.equal(first["action"][1], dataset[ep["dataset_from_index"] + 1]["action"])


def test_datasets_loads_the_run_card_with_this_version(folders: tuple[Path, Path], tmp_path: Path) -> None:
    import datasets

    run, _ = folders
    ds = datasets.load_dataset(str(run), cache_dir=str(tmp_path))
    manifest = json.loads((run / "manifest.json").read_text())
    assert {s: ds[s].num_rows for s in ds} == {s: v["frames"] for s, v in manifest["splits"].items()}
    assert all(isinstance(ds[s].features["image"], datasets.Image) for s in ds)
