import json
import shutil

import numpy as np
import pyarrow.parquet as pq
import pytest

from aerialvla.eval.registry import load_policy
from aerialvla.kernel.actions import action_text, parse_action_text
from aerialvla.policy import CheckpointError, Observation
from aerialvla.vla.checkpoint import load_checkpoint_policy, load_model, read_meta
from aerialvla.vla.data import open_runs
from aerialvla.vla.decoding import ActionGrammar, decode_actions
from aerialvla.vla.features import cached_features
from aerialvla.vla.model import image_inputs
from aerialvla.vla.tokenizer import ExampleEncoder


def test_missing_foreign_and_other_preset_checkpoints_are_refused_in_one_line(trained, tmp_path):
    with pytest.raises(CheckpointError, match=r"checkpoint folder .*nope does not exist"):
        load_checkpoint_policy(tmp_path / "nope", preset="paper")
    (tmp_path / "plain").mkdir()
    (tmp_path / "plain" / "config.json").write_text("{}")
    with pytest.raises(CheckpointError, match=r"is not a checkpoint of this toolkit \(no aerialvla.json"):
        load_policy(str(tmp_path / "plain"))
    with pytest.raises(CheckpointError, match=r"was trained on action preset 'paper', the evaluation uses 'aerovla'"):
        load_policy(str(trained / "checkpoint"), preset="aerovla")
    broken = tmp_path / "broken"
    shutil.copytree(trained / "checkpoint", broken)
    (broken / "model.safetensors").unlink()
    with pytest.raises(CheckpointError, match=r"broken lacks model.safetensors: not a complete checkpoint"):
        load_policy(str(broken))
    (broken / "aerialvla.json").write_text("{not json")
    with pytest.raises(CheckpointError, match=r"aerialvla.json does not parse"):
        load_policy(str(broken))


def test_policy_flies_real_shard_rows_with_parseable_text_as_training_decoded_them(trained, tiny_run):
    policy = load_policy(str(trained / "checkpoint"))
    assert policy.name == "checkpoint:out" and not policy.privileged
    d = policy.describe()
    assert d["kind"] == "compact" and d["preset"] == "paper" and d["steps"] >= 1
    shard = tiny_run / "shards/parquet/test_seen/shard-00000.parquet"
    rows = pq.read_table(shard, columns=["image", "prompt", "hint"]).to_pylist()
    texts = []
    for i, row in enumerate(rows):
        obs = Observation(step=i, image_jpeg=row["image"], prompt=row["prompt"], hint=row["hint"])
        text = policy.act(obs)
        bins, land = parse_action_text(text)
        assert bins is not None and action_text(bins, land) == text
        texts.append(text)
    # The same rows through training's path: cached features, batched decoding, in-memory model.
    meta = read_meta(trained / "checkpoint")
    model, tok, pre = load_model(trained / "checkpoint", meta)
    index = open_runs([tiny_run])
    (chunk,) = (trained / "features").glob("*/chunk-00000.npy")  # one folder per curated run
    stamp = chunk.stat().st_mtime_ns
    feats = cached_features(model.model.vision_tower, index, pre, trained / "features", workers=0, progress=False)
    assert chunk.stat().st_mtime_ns == stamp  # the loaded model's tower finds training's cache valid
    enc = ExampleEncoder(tok, model.config.image_token_id, model.config.image_seq_length)
    grammar = ActionGrammar(tok, model.config.text_config.vocab_size)
    ids = [enc.prompt_ids(r["prompt"]) for r in rows]
    batched = decode_actions(model, ids, image_inputs(model, features=feats[: len(rows)]), grammar, tok.pad_token_id,
                             policy.decode)
    assert batched == texts


def test_checkpoint_description_records_data_and_config(trained, tiny_run):
    meta = json.loads((trained / "checkpoint" / "aerialvla.json").read_text())
    assert meta["format"] == "aerialvla-vla-checkpoint" and meta["format_version"] == 2
    assert meta["inputs"] == {"preset": "paper", "mosaic.size": 224, "mosaic.mode": "direct", "mosaic.quality": 95,
                              "ingest.description_seed": 0}  # the tiny run's curation config
    assert meta["dataset_hash"] == open_runs([tiny_run]).dataset_hash
    assert meta["parameters"]["trainable"] < meta["parameters"]["total"]
    assert meta["frames"] == {"train": 30, "val": 12, "test_seen": 6}
    cfg = json.loads((trained / "checkpoint" / "config.json").read_text())
    assert cfg["model_type"] == "llava" and cfg["vision_config"]["model_type"] == "aerialvla_efficientnet_lite"
    assert (cfg["image_seq_length"], cfg["vision_feature_layer"], cfg["vision_feature_select_strategy"]) == (49, -1, "full")
    assert np.isfinite(meta["validation"]["val"]["axes"]["dx"]["exact"])
