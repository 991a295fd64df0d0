"""A tiny curated run for the training tests: TravelUAV-layout trajectories written with
tests/factory.py (some turning left or right, targets on both sides), curated by the real
pipeline, so the shards pass `validate` exactly as a user's would. And a tiny training config
whose runs take seconds."""

from __future__ import annotations

import copy
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import pytest
from conftest import execute
from factory import write_trajectory

from aerialvla.formats.traveluav.recording import write_split_files

# (map, uuid, yaw rate rad/s, target (N, E, D)); 6 image frames each (26 log ticks).
TRAJECTORIES = (
    ("MapA", "t-left-0", -0.5, (60.0, -80.0, 0.0)),
    ("MapA", "t-right-0", 0.5, (60.0, 80.0, 0.0)),
    ("MapA", "t-straight-0", 0.0, (200.0, 5.0, 0.0)),
    ("MapA", "t-left-1", -0.4, (20.0, -60.0, 0.0)),
    ("MapB", "t-right-1", 0.4, (20.0, 60.0, 0.0)),
    ("MapB", "t-straight-1", 0.0, (150.0, -40.0, 0.0)),
    ("MapB", "t-left-2", -0.6, (-30.0, -50.0, 0.0)),
    ("MapB", "t-right-2", 0.6, (-30.0, 50.0, 0.0)),
)
TEST_SEEN = "MapB/t-right-2"  # in the test_seen split file; everything else is train
N_FRAMES = 6

TINY = {"lm_hidden": 32, "lm_layers": 1, "lm_heads": 2, "lm_intermediate": 64, "batch_size": 8, "micro_batch_size": 4,
        "epochs": 1.0, "val_fraction": 0.2, "checkpoint_every": 2, "log_every": 1, "workers": 0, "shuffle_buffer": 16,
        "repeat_turn": 2,
        "lr": 3e-3}


def write_source(root: Path) -> None:
    for map_name, uuid, yaw_rate, target in TRAJECTORIES:
        write_trajectory(root, map_name, uuid, n_frames=N_FRAMES, yaw_rate=yaw_rate, target=target, speed=3.0,
                         descriptions=(f"the {uuid.split('-')[1]} target box",))
    entries = {s: [] for s in ("train", "test_seen")}
    for map_name, uuid, _, _ in TRAJECTORIES:
        key = f"{map_name}/{uuid}"
        entries["test_seen" if key == TEST_SEEN else "train"].append((key, N_FRAMES))
    write_split_files(root, entries)


RUN_CONFIG = {"mosaic": {"size": 224}, "shards": {"frames_per_shard": 20}}


def make_run(tmp: Path, config: Mapping[str, Any] | None = None) -> Path:
    """Curate the tiny source into tmp/run with `config` (default RUN_CONFIG: 224-pixel mosaics, as
    the benchmark's)."""
    src = tmp / "src"
    write_source(src)
    execute(src, tmp / "run", config or RUN_CONFIG)
    return tmp / "run"


def rewrite_action_text(run: Path, shard: str, row: int, text: str) -> None:
    """Replace one row's action text and re-record the shard's hash and size in the manifest, so
    the run still passes `validate` (the tampering a hash cannot catch)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from pipeline.hashing import file_record

    path = run / shard
    table = pq.read_table(path)
    texts = table.column("action_text").to_pylist()
    texts[row] = text
    table = table.set_column(table.schema.get_field_index("action_text"), "action_text", pa.array(texts, pa.string()))
    pq.write_table(table, path, row_group_size=256)
    manifest = json.loads((run / "manifest.json").read_text())
    for rec in manifest["shards"]:
        if rec["path"] == shard:
            rec.update(file_record(path, run))  # the same path, the new sha256 and size
    (run / "manifest.json").write_text(json.dumps(manifest, indent=2, sort_keys=True))


def recoded(manifest: dict[str, Any]) -> dict[str, Any]:
    """`manifest` as other code would write it for the same shard bytes: other code fingerprints."""
    m = copy.deepcopy(manifest)
    m["code_fingerprint"] = "f" * 16
    for stage in m["stages"].values():
        stage["code_fingerprint"] = "e" * 16
    return m


TINY_BASE_LAYERS = 2


def write_tiny_base(folder: Path) -> Path:
    """A tiny random Llava checkpoint saved as a user's --base folder would be: a CLIP tower in the
    Llava-1.5 layout (strategy "default", feature layer -2), its tokenizer and processor config."""
    import torch
    from transformers import CLIPVisionConfig, LlamaConfig, LlavaConfig, LlavaForConditionalGeneration

    from aerialvla.kernel.prompt import build_prompt
    from aerialvla.vla.tokenizer import build_tokenizer

    tok = build_tokenizer([build_prompt("to your left", "the left target box"), build_prompt("forward-right", "anything")])
    vision = CLIPVisionConfig(hidden_size=32, intermediate_size=64, num_hidden_layers=2, num_attention_heads=2,
                              image_size=32, patch_size=8, projection_dim=32)
    text = LlamaConfig(vocab_size=len(tok), hidden_size=32, intermediate_size=64, num_hidden_layers=TINY_BASE_LAYERS,
                       num_attention_heads=2, num_key_value_heads=2, max_position_embeddings=256,
                       bos_token_id=tok.bos_token_id, eos_token_id=tok.eos_token_id, pad_token_id=tok.pad_token_id)
    config = LlavaConfig(vision_config=vision, text_config=text, image_token_index=tok.convert_tokens_to_ids("<image>"),
                         image_seq_length=16)
    torch.manual_seed(0)
    LlavaForConditionalGeneration(config).save_pretrained(folder)
    tok.save_pretrained(folder)
    (folder / "preprocessor_config.json").write_text(json.dumps({
        "image_processor_type": "CLIPImageProcessor", "do_resize": True, "size": {"shortest_edge": 32},
        "do_center_crop": True, "crop_size": {"height": 32, "width": 32}, "do_normalize": True,
        "image_mean": [0.48145466, 0.4578275, 0.40821073], "image_std": [0.26862954, 0.26130258, 0.27577711]}))
    return folder


def tiny_base_config(base: Path, **overrides: Any) -> Any:
    """The --base preset on the tiny base, sized for seconds."""
    from aerialvla.vla.training_config import resolve

    return resolve({"base": str(base), "batch_size": 8, "micro_batch_size": 4, "epochs": 1.0, "workers": 0,
                    "val_fraction": 0.2, **overrides}, base=True)


def tiny_config(**overrides: Any) -> Any:
    from aerialvla.vla.training_config import resolve

    return resolve({**TINY, **overrides})


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The tiny curated run, built once per session; tests must not modify it (copy it first)."""
    return make_run(tmp_path_factory.mktemp("vla-run"))


@pytest.fixture(scope="session")
def tiny_base(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The tiny --base checkpoint folder (`write_tiny_base`), built once per session."""
    return write_tiny_base(tmp_path_factory.mktemp("base") / "tiny-llava")


@pytest.fixture(scope="session")
def trained(tiny_run: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A finished tiny training run (compact model, EfficientNet tower) on the tiny run: its OUT folder."""
    from aerialvla.vla.training import train

    out = tmp_path_factory.mktemp("vla-train") / "out"
    train(tiny_config(epochs=2.0), [tiny_run], out, progress=False)
    return out
