import copy
import json
import shutil
from collections import Counter

import numpy as np
import polars as pl
import pytest
import torch
from vla_factory import N_FRAMES, TEST_SEEN, TRAJECTORIES, recoded, rewrite_action_text

from aerialvla.formats.run_manifest import RunManifest
from aerialvla.formats.shard_schema import content_config
from aerialvla.kernel.mosaic import decode_jpeg_rgb
from aerialvla.vla.data import (
    DatasetError,
    ImageBatches,
    ImagePreprocessor,
    RowReader,
    collate,
    direction,
    epoch_plan,
    held_out_trajectories,
    image_loader,
    open_runs,
    repeats,
    run_identity,
    split_rows,
)
from aerialvla.vla.tokenizer import Example
from pipeline.hashing import stable_hash


def test_index_holds_every_row_with_its_labels_and_location(tiny_run):
    ix = open_runs([tiny_run])
    assert ix.labels.height == len(TRAJECTORIES) * N_FRAMES
    assert ix.labels.get_column("row").to_list() == list(range(ix.labels.height))
    assert ix.preset == "paper" and list(ix.manifests) == [str(tiny_run)]
    assert [f.path.relative_to(tiny_run).as_posix() for f in ix.files] == [
        "shards/parquet/test_seen/shard-00000.parquet", "shards/parquet/train/shard-00000.parquet",
        "shards/parquet/train/shard-00001.parquet", "shards/parquet/train/shard-00002.parquet"]
    assert [f.first_row for f in ix.files] == [0, 6, 26, 46]
    reader = RowReader(ix.files)
    assert reader.locate(0) == (0, 0, 0) and reader.locate(6) == (1, 0, 0) and reader.locate(47) == (3, 0, 1)
    import pyarrow.parquet as pq

    want = pq.read_table(ix.files[2].path, columns=["image"]).column("image").to_pylist()[7]
    assert reader.images([33]) == [want]


def test_bad_runs_are_refused_with_one_clear_line(tiny_run, tmp_path):
    with pytest.raises(DatasetError, match="does not exist"):
        open_runs([tmp_path / "nope"])
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match=r"empty/manifest.json is missing: .*empty is not a completed run"):
        open_runs([tmp_path / "empty"])
    broken = tmp_path / "broken"
    shutil.copytree(tiny_run, broken)
    with open(broken / "shards/parquet/train/shard-00001.parquet", "r+b") as f:
        f.seek(100)
        f.write(b"\0\0\0\0")
    with pytest.raises(DatasetError, match=r"is not a usable curated run: shards/parquet/train/shard-00001.parquet: sha256"):
        open_runs([broken])


@pytest.mark.parametrize("text", ["1 2 3", "12 34", "12 34 99", "12 34 56 land", ""])
def test_action_texts_not_of_the_codec_form_are_refused(tiny_run, tmp_path, text):
    bad = tmp_path / "bad"
    shutil.copytree(tiny_run, bad)
    rewrite_action_text(bad, "shards/parquet/train/shard-00001.parquet", 3, text)
    with pytest.raises(DatasetError, match=rf"shard-00001.parquet: row 3 has action text {text!r}, not of the form"):
        open_runs([bad])


def test_a_trajectory_in_two_runs_is_refused(tiny_run, tmp_path):
    twin = tmp_path / "twin"
    shutil.copytree(tiny_run, twin)
    with pytest.raises(DatasetError, match=r"trajectory MapA/t-left-0 is in two runs"):
        open_runs([tiny_run, twin])


def test_validation_holds_out_whole_trajectories_chosen_by_hash(tiny_run):
    ix = open_runs([tiny_run])
    train_ids = sorted({f"{m}/{u}" for m, u, _, _ in TRAJECTORIES} - {TEST_SEEN})
    held = held_out_trajectories(train_ids, 0.2, 0)
    assert len(held) == 2  # ceil(0.2 x 7)
    assert held == held_out_trajectories(list(reversed(train_ids)) * 2, 0.2, 0)
    assert held != held_out_trajectories(train_ids, 0.2, 1) or held != held_out_trajectories(train_ids, 0.2, 2)
    assert held_out_trajectories(train_ids, 0.0, 0) == set()
    assert len(held_out_trajectories(["a", "b"], 0.9, 0)) == 1  # never every trajectory
    train, groups = split_rows(ix.labels, 0.2, 0)
    lab = ix.labels
    assert set(groups) == {"val", "test_seen"}
    assert set(lab[groups["val"].tolist()].get_column("traj_id")) == held
    assert set(lab[groups["test_seen"].tolist()].get_column("traj_id")) == {TEST_SEEN}
    assert set(lab[train.tolist()].get_column("traj_id")) == set(train_ids) - held
    assert len(train) + len(groups["val"]) + len(groups["test_seen"]) == lab.height


def test_oversampling_counts(tiny_run):
    ix = open_runs([tiny_run])
    rows = np.arange(ix.labels.height)
    counts = repeats(ix.labels, rows, 8, 3)
    turn = direction(ix.labels.get_column("bin_dpsi").to_numpy()) != 0
    land = ix.labels.get_column("land").to_numpy()
    assert turn.sum() == 6 * (N_FRAMES - 1) and land.sum() == len(TRAJECTORIES)
    assert (counts[turn & ~land] == 8).all() and (counts[land] == 3).all() and (counts[~turn & ~land] == 1).all()
    assert (direction(np.array([47, 48, 49, 50, 51])) != 0).tolist() == [True, False, False, False, True]


def test_epoch_plan_is_seeded_complete_and_local(tiny_run):
    ix = open_runs([tiny_run])
    rows = np.arange(6, 46)  # the two 20-row train shards
    counts = repeats(ix.labels, rows, 8, 3)
    a = epoch_plan(ix.labels, rows, counts, seed=0, epoch=0, buffer=4)
    assert np.array_equal(a, epoch_plan(ix.labels, rows, counts, seed=0, epoch=0, buffer=4))
    assert not np.array_equal(a, epoch_plan(ix.labels, rows, counts, seed=0, epoch=1, buffer=4))
    assert Counter(a.tolist()) == {int(r): int(c) for r, c in zip(rows, counts)}
    # Each of these files is one row group of 20 rows. Through a 4-row buffer, the first 16
    # outputs can only be rows of the first row group in the seeded order.
    once = epoch_plan(ix.labels, rows, np.ones_like(counts), seed=0, epoch=0, buffer=4)
    files = ix.labels.get_column("file").to_numpy()
    assert len(set(files[once[:16]].tolist())) == 1
    assert len(set(files[once].tolist())) == 2


def test_preprocess_normalises_exactly_and_reads_hf_processor_configs():
    p = ImagePreprocessor(4, (0.5, 0.5, 0.5), (0.5, 0.5, 0.5))
    img = np.zeros((1, 4, 4, 3), np.uint8)
    img[0, 0, 0] = (255, 0, 51)
    x = p.normalize(img)
    assert x.shape == (1, 3, 4, 4) and x.dtype == torch.float32
    assert x[0, :, 0, 0].tolist() == pytest.approx([1.0, -1.0, -0.6], abs=1e-6)
    assert x[0, :, 1, 1].tolist() == [-1.0, -1.0, -1.0]
    clip = {"do_resize": True, "size": {"shortest_edge": 336}, "do_center_crop": True, "crop_size": {"height": 336, "width": 336},
            "image_mean": [0.48145466, 0.4578275, 0.40821073], "image_std": [0.26862954, 0.26130258, 0.27577711]}
    q = ImagePreprocessor.from_hf(clip)
    assert q.size == 336 and q.mean[0] == 0.48145466 and q.std[2] == 0.27577711
    assert q.resize(np.zeros((224, 224, 3), np.uint8)).shape == (336, 336, 3)
    assert ImagePreprocessor.from_hf(p.to_hf()) == p
    with pytest.raises(ValueError, match="non-square"):
        ImagePreprocessor.from_hf({"size": {"height": 224, "width": 256}})


def test_loader_gives_the_same_batches_in_plan_order_for_any_worker_count(tiny_run):
    ix = open_runs([tiny_run])
    plan = np.array([40, 3, 3, 17, 45, 9, 22, 8, 30, 1, 47], dtype=np.int64)
    pre = ImagePreprocessor(224, (0.5, 0.5, 0.5), (0.5, 0.5, 0.5))
    serial = list(image_loader(ImageBatches(ix.files, plan, 4, pre), 0))
    parallel = list(image_loader(ImageBatches(ix.files, plan, 4, pre), 2))
    tail = list(image_loader(ImageBatches(ix.files, plan, 4, pre), 0, start=1))
    assert [b["rows"].tolist() for b in serial] == [[40, 3, 3, 17], [45, 9, 22, 8], [30, 1, 47]]
    for a, b in zip(serial, parallel):
        assert torch.equal(a["rows"], b["rows"]) and torch.equal(a["pixel_values"], b["pixel_values"])
    assert [b["rows"].tolist() for b in tail] == [[45, 9, 22, 8], [30, 1, 47]]
    jpeg = RowReader(ix.files).images([3])[0]
    assert torch.equal(serial[0]["pixel_values"][1], pre.normalize(decode_jpeg_rgb(jpeg)[None])[0])


def test_collate_masks_everything_but_the_labels():
    a = Example(np.array([1, 4, 4, 20, 7, 8, 2]), 4, np.array([False, True, False]))
    b = Example(np.array([1, 4, 4, 9, 2]), 3, np.array([True, False]))
    batch = collate([a, b], 0, [2.0, 1.0])
    assert batch["input_ids"].tolist() == [[1, 4, 4, 20, 7, 8, 2], [1, 4, 4, 9, 2, 0, 0]]
    assert batch["attention_mask"].tolist() == [[1] * 7, [1] * 5 + [0, 0]]
    assert batch["targets"].tolist() == [[-100] * 4 + [7, 8, 2], [-100] * 3 + [9, 2, -100, -100]]
    assert batch["weights"].tolist() == [[0, 0, 0, 0, 1, 2, 1], [0, 0, 0, 1, 1, 0, 0]]


def test_index_reads_labels_not_images(tiny_run):
    ix = open_runs([tiny_run])
    assert "image" not in ix.labels.columns
    assert ix.dataset_hash == open_runs([tiny_run]).dataset_hash
    manifest = json.loads((tiny_run / "manifest.json").read_text())
    assert manifest["totals"]["kept"] == ix.labels.height
    assert ix.labels.filter(pl.col("split") == "test_seen").height == N_FRAMES


def test_a_runs_identity_is_its_shards_and_curation_config_not_the_code(tiny_run):
    manifest = json.loads((tiny_run / "manifest.json").read_text())
    identity = run_identity(RunManifest.from_json(manifest))
    assert run_identity(RunManifest.from_json(recoded(manifest))) == identity
    other_shard = copy.deepcopy(manifest)
    next(s for s in other_shard["shards"] if s["format"] == "parquet")["sha256"] = "0" * 64
    assert run_identity(RunManifest.from_json(other_shard)) != identity
    other_config = copy.deepcopy(manifest)
    other_config["config"]["mosaic"]["size"] = 256
    other_config["config_hash"] = stable_hash(content_config(other_config["config"]))
    assert run_identity(RunManifest.from_json(other_config)) != identity


def test_a_recuration_that_wrote_the_same_shards_is_the_same_dataset(tiny_run, tmp_path):
    again = tmp_path / "again"
    shutil.copytree(tiny_run, again)
    (again / "manifest.json").write_text(json.dumps(recoded(json.loads((again / "manifest.json").read_text()))))
    ix, ix_again = open_runs([tiny_run]), open_runs([again])
    assert ix_again.manifests[str(again)] != ix.manifests[str(tiny_run)]
    assert ix_again.dataset_hash == ix.dataset_hash


def test_run_weights_scale_each_runs_frames_per_epoch(tiny_run):
    ix = open_runs([tiny_run])
    rows = np.arange(ix.labels.height)
    base = repeats(ix.labels, rows, 8, 3)
    lo, hi = 10, 30  # two pretend runs: rows [0, 10) and [10, 30), the rest outside both keep weight 1
    counts = repeats(ix.labels, rows, 8, 3, (2.0, 0.0), [(0, lo), (lo, hi)], seed=0)
    assert (counts[:lo] == 2 * base[:lo]).all() and (counts[lo:hi] == 0).all() and (counts[hi:] == base[hi:]).all()
    half = repeats(ix.labels, rows, 1, 1, (0.5,), [(0, ix.labels.height)], seed=4)
    assert set(half.tolist()) == {0, 1} and 0 < half.sum() < ix.labels.height
    assert (half == repeats(ix.labels, rows, 1, 1, (0.5,), [(0, ix.labels.height)], seed=4)).all()  # the same half


def test_validation_keeps_dagger_trajectories_of_held_out_demonstrations_out_of_training():
    """A DAgger round's trajectory `<map>/<uuid>-r<round>` shows its demonstration's scene: when the
    demonstration is held out, the round's trajectory is not trained on (and not validated on)."""
    demos = [f"M/d{i}" for i in range(10)]
    ids = demos + [f"{d}-r0" for d in demos] + [f"{d}-r1" for d in demos[:5]]
    labels = pl.DataFrame({"traj_id": ids, "split": ["train"] * len(ids)}).with_row_index("row").with_columns(
        pl.col("row").cast(pl.Int64))
    held = held_out_trajectories(demos, 0.2, 0)
    train, groups = split_rows(labels, 0.2, 0)
    assert set(labels[groups["val"].tolist()].get_column("traj_id")) == held
    trained = set(labels[train.tolist()].get_column("traj_id"))
    assert not any(t.removesuffix("-r0").removesuffix("-r1") in held for t in trained)
    assert len(train) == len(ids) - sum(1 for t in ids if t.split("-r")[0] in held)
    # the demonstrations alone hold out the same trajectories: adding rounds does not move validation
    alone, alone_groups = split_rows(labels.filter(pl.col("traj_id").is_in(demos)), 0.2, 0)
    assert (alone_groups["val"] == groups["val"]).all()


def test_a_run_given_twice_is_refused(tiny_run):
    with pytest.raises(DatasetError, match="given twice"):
        open_runs([tiny_run, tiny_run])
