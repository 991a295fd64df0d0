"""A checkpoint folder a user did not write: every file it needs is checked before any model is
built, and whatever is wrong is one `error:` line (exit 2) from `eval --policy` and
`dagger --policy`, nothing written."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import torch
from cli_errors import one_error_line
from safetensors.torch import save_file
from typer.testing import CliRunner

from aerialvla.cli import app
from aerialvla.eval.registry import load_policy
from aerialvla.policy import CheckpointError

WIDE = {"COLUMNS": "250", "TERM": "dumb", "NO_COLOR": "1"}


def _config(edit):
    def mutate(folder: Path) -> None:
        config = json.loads((folder / "config.json").read_text())
        edit(config)
        (folder / "config.json").write_text(json.dumps(config))

    return mutate


def _meta(edit):
    def mutate(folder: Path) -> None:
        meta = json.loads((folder / "aerialvla.json").read_text())
        edit(meta)
        (folder / "aerialvla.json").write_text(json.dumps(meta))

    return mutate


def _truncate(folder: Path) -> None:
    data = (folder / "model.safetensors").read_bytes()
    (folder / "model.safetensors").write_bytes(data[: len(data) // 2])


# (what is wrong, how the folder is damaged, what the one line says)
DAMAGED = [
    ("no config.json", lambda f: (f / "config.json").unlink(), "lacks config.json: not a complete checkpoint"),
    ("config without its parts", lambda f: (f / "config.json").write_text('{"model_type": "llava"}'),
     "config.json is not a Llava config with a text_config and a vision_config"),
    ("config not an object", lambda f: (f / "config.json").write_text("[1, 2]"), "config.json is not a JSON object"),
    ("other sizes", _config(lambda c: c["text_config"].update(hidden_size=4096, intermediate_size=11008)),
     "config.json: text_config.hidden_size is 4096, its training config makes it 32"),
    ("more layers", _config(lambda c: c["text_config"].update(num_hidden_layers=32)),
     "config.json: text_config.num_hidden_layers is 32, its training config makes it 1"),
    ("another vocabulary", _config(lambda c: c["text_config"].update(vocab_size=32000)),
     "config.json: text_config.vocab_size is 32000, its tokenizer has 38 tokens"),
    ("a size of the wrong type", _config(lambda c: c["text_config"].update(hidden_size="32")),
     "config.json: text_config.hidden_size is '32', its training config makes it 32"),
    ("another field of the wrong type", _config(lambda c: c["text_config"].update(rms_norm_eps="x")),
     "Field 'rms_norm_eps' expected float, got str"),
    ("empty weights", lambda f: (f / "model.safetensors").write_bytes(b""),
     "model.safetensors is not a complete safetensors file"),
    ("truncated weights", _truncate, "model.safetensors is not a complete safetensors file"),
    ("no tokenizer", lambda f: (f / "tokenizer.json").unlink(), "lacks tokenizer.json: not a complete checkpoint"),
    ("description not an object", lambda f: (f / "aerialvla.json").write_text("[]"),
     "aerialvla.json is not an aerialvla-vla-checkpoint description"),
    ("another format version", _meta(lambda m: m.update(format_version=3)),
     "has checkpoint format version 3, this toolkit reads 1 and 2"),
    ("no input settings", _meta(lambda m: m.pop("inputs")),
     "aerialvla.json: the input settings None do not name exactly preset, mosaic.size, mosaic.mode, mosaic.quality, "
     "ingest.description_seed, the preset by its name"),
    ("an input setting out of range", _meta(lambda m: m["inputs"].update({"mosaic.quality": 101})),
     "aerialvla.json: mosaic.quality must be an integer in 1..100, got 101"),
    ("input settings of another preset", _meta(lambda m: m["inputs"].update(preset="aerovla")),
     "aerialvla.json records action preset 'paper' and input settings of preset 'aerovla'"),
]


@pytest.fixture()
def damaged(trained, tmp_path, request):
    _, mutate, _ = request.param
    folder = tmp_path / "ckpt"
    shutil.copytree(trained / "checkpoint", folder)
    mutate(folder)
    return folder


@pytest.mark.parametrize("command", ["eval", "dagger"])
@pytest.mark.parametrize("damaged, needle", [(d, d[2]) for d in DAMAGED], ids=[d[0] for d in DAMAGED],
                         indirect=["damaged"])
def test_eval_and_dagger_refuse_a_damaged_checkpoint_in_one_line(command, damaged, needle, tiny_source, tmp_path):
    out = tmp_path / "out"
    result = CliRunner().invoke(app, [command, "--policy", str(damaged), "--source", str(tiny_source), "--out", str(out),
                                      "--quiet"], env=WIDE)
    one_error_line(result, needle)
    assert not out.exists()


def test_a_checkpoint_missing_weights_its_config_names_is_refused(trained, tmp_path):
    from safetensors.torch import load_file

    folder = tmp_path / "ckpt"
    shutil.copytree(trained / "checkpoint", folder)
    weights = load_file(str(folder / "model.safetensors"))
    weights.pop(sorted(weights)[0])
    save_file(weights, str(folder / "model.safetensors"), metadata={"format": "pt"})
    with pytest.raises(CheckpointError, match=r"model.safetensors does not hold the weights its config names "
                                              r"\(1 missing, 0 unexpected\)"):
        load_policy(str(folder))


def test_a_lora_base_is_a_local_folder_never_a_hub_id(trained, tmp_path):
    folder = tmp_path / "lora"
    folder.mkdir()
    for name in ("tokenizer.json", "tokenizer_config.json", "preprocessor_config.json"):
        shutil.copyfile(trained / "checkpoint" / name, folder / name)
    (folder / "adapter_config.json").write_text("{}")
    save_file({"x": torch.zeros(1)}, str(folder / "adapter_model.safetensors"))
    meta = json.loads((trained / "checkpoint" / "aerialvla.json").read_text())
    (folder / "aerialvla.json").write_text(json.dumps({**meta, "kind": "lora", "base": "llava-hf/llava-1.5-7b-hf"}))
    with pytest.raises(CheckpointError, match=r"lora: its base 'llava-hf/llava-1.5-7b-hf' is not a local folder "
                                              r"\(a LoRA checkpoint's base is read from disk, never from a model hub\)"):
        load_policy(str(folder))
    (tmp_path / "not-llava").mkdir()
    (tmp_path / "not-llava" / "config.json").write_text('{"model_type": "llama"}')
    (folder / "aerialvla.json").write_text(json.dumps({**meta, "kind": "lora", "base": str(tmp_path / "not-llava")}))
    with pytest.raises(CheckpointError, match=r"is not a Llava-family checkpoint \(model_type 'llama'"):
        load_policy(str(folder))
