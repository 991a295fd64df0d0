"""`datasets.load_dataset(RUN)`, offline, from the run folder where `curate` writes the card as
README.md: every split, the right features, the mosaic as an Image; likewise for a LeRobot export."""

from __future__ import annotations

import json
from pathlib import Path

import polars as pl
import pytest
from curated_run import curate

from aerialvla.export.lerobot import export_lerobot

datasets = pytest.importorskip("datasets")


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return curate(tmp_path_factory.mktemp("hf"))


def load(path: Path, cache: Path):
    return datasets.load_dataset(str(path), cache_dir=str(cache))  # a cache of its own: nothing from the user's


def test_load_dataset_reads_every_split_with_the_shard_features(run: Path, tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    ds = load(run, tmp_path / "cache")
    manifest = json.loads((run / "manifest.json").read_text())
    assert {s: ds[s].num_rows for s in ds} == {s: v["frames"] for s, v in manifest["splits"].items()} == {
        "train": 10, "test_seen": 5}
    features = ds["train"].features
    assert isinstance(features["image"], datasets.Image)
    assert features["position"] == datasets.List(datasets.Value("float64"), length=3)
    assert features["bin_dx"] == datasets.Value("int16") and features["land"] == datasets.Value("bool")
    shard = pl.read_parquet(run / "shards" / "parquet" / "train" / "shard-00001.parquet")
    row = ds["train"][9]  # the last train frame: MapA/gappy tick 25, in the second shard
    assert (row["traj_id"], row["frame"], row["action_text"]) == ("MapA/gappy", 25, "00 49 49 LAND")
    assert row["image"].size == (56, 56) and row["image"].mode == "RGB"
    raw = ds["train"].cast_column("image", datasets.Image(decode=False))[9]["image"]
    assert raw["bytes"] == shard["image"][1]  # the shard's JPEG, byte for byte
    assert row["position"] == shard["position"][1].to_list()


def test_load_dataset_reads_a_lerobot_export(run: Path, tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    out = tmp_path / "lerobot"
    export_lerobot(run, out)
    ds = load(out, tmp_path / "cache")
    assert list(ds) == ["train"] and ds["train"].num_rows == 15  # the export's files hold every split's episodes
    assert isinstance(ds["train"].features["observation.images.mosaic"], datasets.Image)
    assert ds["train"].features["action"] == datasets.List(datasets.Value("float32"), length=3)
    assert ds["train"][6]["source.frame"] == 0 and ds["train"][6]["episode_index"] == 1
