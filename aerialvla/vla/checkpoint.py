"""The checkpoint folder training writes, and the policy `aerialvla.policy.load_policy(DIR)` flies.

A checkpoint folder holds:
- compact: `config.json` + `model.safetensors` (`LlavaForConditionalGeneration.save_pretrained`;
  loads with `from_pretrained` once `aerialvla.vla.tower` is imported, which registers the tower);
- LoRA on a base: `adapter_config.json` + `adapter_model.safetensors` (peft; the projector is
  saved with the adapter), the base named in `aerialvla.json` as given;
- the tokenizer (`tokenizer.json`, `tokenizer_config.json`), `preprocessor_config.json`;
- `aerialvla.json`: what this toolkit needs to trust and fly it: kind, action preset, the curated
  runs' manifest hashes, the training config (with the decode rule the policy flies with), step
  count, parameter counts, validation figures.
"""

from __future__ import annotations

import json
import shutil
from contextlib import nullcontext
from pathlib import Path
from typing import Any

import torch

from aerialvla.policy import CheckpointError, Observation, Policy
from pipeline.atomic import publish_folder, write_json_atomic

META = "aerialvla.json"
FORMAT = "aerialvla-vla-checkpoint"
FORMAT_VERSION = 1
KINDS = ("compact", "lora")


def save_checkpoint(folder: Path, model: Any, tokenizer: Any, preprocess: Any, meta: dict[str, Any]) -> Path:
    """Write the checkpoint to `folder` whole: into a temporary sibling first, then renamed."""
    from transformers.utils import logging as hf_logging

    folder = Path(folder)
    tmp = folder.with_name(f".{folder.name}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    hf_logging.disable_progress_bar()
    model.save_pretrained(tmp)
    tokenizer.save_pretrained(tmp)
    write_json_atomic(tmp / "preprocessor_config.json", preprocess.to_hf())
    write_json_atomic(tmp / META, {"format": FORMAT, "format_version": FORMAT_VERSION, **meta})
    publish_folder(tmp, folder)
    return folder


def read_meta(folder: Path) -> dict[str, Any]:
    folder = Path(folder)
    if not folder.is_dir():
        raise CheckpointError(f"checkpoint folder {folder} does not exist")
    try:
        meta = json.loads((folder / META).read_text())
    except FileNotFoundError:
        raise CheckpointError(f"{folder} is not a checkpoint of this toolkit (no {META}; train one with "
                              "`aerialvla-data train`)") from None
    except json.JSONDecodeError as e:
        raise CheckpointError(f"{folder / META} does not parse: {e}") from None
    if meta.get("format") != FORMAT or meta.get("kind") not in KINDS:
        raise CheckpointError(f"{folder / META} is not an {FORMAT} description")
    if meta.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(f"{folder} has checkpoint format version {meta.get('format_version')}, "
                              f"this toolkit reads {FORMAT_VERSION}")
    return meta


def load_model(folder: Path, meta: dict[str, Any], *, device: torch.device | None = None) -> tuple[Any, Any, Any]:
    """(model in eval mode, tokenizer, preprocessing) of a checkpoint; a LoRA checkpoint's adapter
    is merged into its base."""
    from transformers import AutoTokenizer, LlavaForConditionalGeneration
    from transformers.utils import logging as hf_logging

    import aerialvla.vla.tower  # noqa: F401 - registers the compact tower's config type
    from aerialvla.vla.data import ImagePreprocessor

    hf_logging.disable_progress_bar()
    folder = Path(folder)
    device = device or torch.device("cpu")
    try:
        tokenizer = AutoTokenizer.from_pretrained(folder)
        preprocess = ImagePreprocessor.from_hf(json.loads((folder / "preprocessor_config.json").read_text()))
        if meta["kind"] == "compact":
            model = LlavaForConditionalGeneration.from_pretrained(folder)
        else:
            from peft import PeftModel

            dtype = torch.bfloat16 if device.type == "cuda" else torch.float32
            base = LlavaForConditionalGeneration.from_pretrained(meta["base"], dtype=dtype)
            model = PeftModel.from_pretrained(base, folder).merge_and_unload()
    except (OSError, ValueError, KeyError) as e:
        raise CheckpointError(f"cannot load the checkpoint {folder}: {str(e).splitlines()[0]}") from None
    return model.to(device).eval(), tokenizer, preprocess


def checkpoint_decode(meta: dict[str, Any], decode: str | None = None) -> str:
    """The decode rule a checkpoint flies with: `decode` when given, else its training config's; a
    checkpoint from before the rule was recorded was trained and measured with greedy."""
    from aerialvla.vla.decoding import DECODE_RULES

    rule = decode if decode is not None else (meta.get("training_config") or {}).get("decode", "greedy")
    if rule not in DECODE_RULES:
        raise CheckpointError(f"unknown decode rule {rule!r}; known: {', '.join(DECODE_RULES)}")
    return rule


class CheckpointPolicy(Policy):
    """The trained model flown step by step: the observation's mosaic and prompt in, constrained
    action text out, decoded with the checkpoint's rule (`checkpoint_decode`).

    A step runs on one CPU thread: on a 2-core machine shared with other work, two threads made
    a step up to 17x slower (README, Performance); on an idle machine two are about 25% faster."""

    privileged = False
    threads = 1

    def __init__(self, folder: Path, meta: dict[str, Any], model: Any, tokenizer: Any, preprocess: Any,
                 decode: str | None = None) -> None:
        from aerialvla.vla.decoding import ActionGrammar
        from aerialvla.vla.model import uses_cached_features
        from aerialvla.vla.tokenizer import ExampleEncoder

        self.folder, self.meta = Path(folder), meta
        # a training run's checkpoint/ is named after its run folder (runs/train/checkpoint -> checkpoint:train)
        named = self.folder.resolve().parent if self.folder.name == "checkpoint" else self.folder
        self.name = f"checkpoint:{named.name}"
        self.model, self.tokenizer, self.preprocess = model, tokenizer, preprocess
        self.encoder = ExampleEncoder(tokenizer, model.config.image_token_id, model.config.image_seq_length)
        self.grammar = ActionGrammar(tokenizer, model.config.text_config.vocab_size)
        self.decode = checkpoint_decode(meta, decode)
        if self.decode != "greedy":
            try:  # checked once here rather than failing at the first step
                self.grammar.digit_tokens(self.decode)
            except ValueError as e:
                raise CheckpointError(f"{self.folder}: {e}") from None
        self.cached = uses_cached_features(model)
        self.device = next(model.parameters()).device
        self._features = None
        if self.cached and self.device.type == "cpu":
            from aerialvla.vla.model import torch_threads
            from aerialvla.vla.tower import traced_features

            with torch_threads(self.threads):
                self._features = traced_features(model.model.vision_tower)

    @torch.inference_mode()
    def act(self, observation: Observation) -> str:
        from aerialvla.vla.decoding import decode_actions
        from aerialvla.vla.model import image_inputs, torch_threads, tower_dtype

        with torch_threads(self.threads) if self.device.type == "cpu" else nullcontext():
            rgb = self.preprocess.resize(observation.image_rgb())
            pixels = self.preprocess.normalize(rgb[None]).to(self.device, tower_dtype(self.model))
            if self.cached:
                tower = self._features if self._features is not None else self.model.model.vision_tower.backbone_features
                features = tower(pixels)
                images = image_inputs(self.model, features=features)
            else:
                images = image_inputs(self.model, pixel_values=pixels)
            prompt = self.encoder.prompt_ids(observation.prompt)
            return decode_actions(self.model, [prompt], images, self.grammar, self.tokenizer.pad_token_id,
                                  self.decode)[0]

    def describe(self) -> dict[str, Any]:
        return {"name": self.name, "privileged": False, "checkpoint": str(self.folder), "kind": self.meta["kind"],
                "threads": self.threads, "decode": self.decode,
                "preset": self.meta["preset"], "runs": self.meta.get("runs"), "steps": self.meta.get("steps"),
                "parameters": self.meta.get("parameters")}


def load_checkpoint_policy(path: Path, *, preset: str, decode: str | None = None) -> Policy:
    """The policy of a checkpoint folder, decoding with `decode` instead of its own rule when given;
    CheckpointError (one line) for a missing folder, a folder that is not a checkpoint, one trained
    on another action preset than `preset`, or an unknown decode rule."""
    meta = read_meta(path)
    if meta.get("preset") != preset:
        raise CheckpointError(f"{path} was trained on action preset {meta.get('preset')!r}, the evaluation uses {preset!r}")
    checkpoint_decode(meta, decode)  # before the model loads
    device = torch.device("cuda" if meta["kind"] == "lora" and torch.cuda.is_available() else "cpu")
    model, tokenizer, preprocess = load_model(path, meta, device=device)
    return CheckpointPolicy(path, meta, model, tokenizer, preprocess, decode)
