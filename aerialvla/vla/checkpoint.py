"""The checkpoint folder training writes, and the policy `aerialvla.eval.registry.load_policy(DIR)` flies.

A checkpoint folder holds:
- compact: `config.json` + `model.safetensors` (`LlavaForConditionalGeneration.save_pretrained`;
  loads with `from_pretrained` once `aerialvla.vla.tower` is imported, which registers the tower);
- LoRA on a base: `adapter_config.json` + `adapter_model.safetensors` (peft; the projector is
  saved with the adapter), the base named in `aerialvla.json` as given;
- the tokenizer (`tokenizer.json`, `tokenizer_config.json`), `preprocessor_config.json`;
- `aerialvla.json`: what this toolkit needs to trust and fly it: kind, action preset, the input
  settings of the curated runs (`aerialvla.formats.inputs`: the closed loop builds its steps with them),
  the runs' manifest hashes, the training config (with the decode rule the policy flies with),
  step count, parameter counts, validation figures.

Format versions: 2 records the input settings; 1 (written before they were) still loads and flies
with the default curation config of its preset, as every checkpoint did then.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Iterator
from contextlib import contextmanager, nullcontext
from pathlib import Path
from typing import Any

import torch

from aerialvla.formats.inputs import InputSettings
from aerialvla.kernel.errors import ConfigError
from aerialvla.policy import CheckpointError, Observation, Policy
from pipeline.atomic import publish_folder, write_json_atomic

META = "aerialvla.json"
FORMAT = "aerialvla-vla-checkpoint"
FORMAT_VERSION = 2
READABLE_VERSIONS = (1, FORMAT_VERSION)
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
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise CheckpointError(f"{folder / META} does not parse: {e}") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT or meta.get("kind") not in KINDS:
        raise CheckpointError(f"{folder / META} is not an {FORMAT} description")
    if meta.get("format_version") not in READABLE_VERSIONS:
        raise CheckpointError(f"{folder} has checkpoint format version {meta.get('format_version')}, "
                              f"this toolkit reads {' and '.join(map(str, READABLE_VERSIONS))}")
    return meta


def records_inputs(meta: dict[str, Any]) -> bool:
    """Whether the checkpoint records its input settings (format 2 on), or flies with the defaults."""
    return meta["format_version"] >= 2


def checkpoint_inputs(folder: Path, meta: dict[str, Any], preset: str | None = None) -> InputSettings:
    """The input settings a checkpoint flies with: those it records, or for format 1 the default
    curation config of its preset. CheckpointError when they are not valid settings, disagree with
    its preset, or when `preset` is given and is not its preset."""
    if not isinstance(meta.get("preset"), str):
        raise CheckpointError(f"{Path(folder) / META} records no action preset")
    try:
        inputs = (InputSettings.from_record(meta.get("inputs")) if records_inputs(meta)
                  else InputSettings.defaults(meta["preset"]))
    except ConfigError as e:
        raise CheckpointError(f"{Path(folder) / META}: {e}") from None
    if inputs.preset != meta.get("preset"):
        raise CheckpointError(f"{Path(folder) / META} records action preset {meta.get('preset')!r} and input "
                              f"settings of preset {inputs.preset!r}")
    if preset is not None and inputs.preset != preset:
        raise CheckpointError(f"{folder} was trained on action preset {inputs.preset!r}, the evaluation uses {preset!r}")
    return inputs


def _json_object(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise CheckpointError(f"{path} cannot be read: {e}") from None
    if not isinstance(data, dict):
        raise CheckpointError(f"{path} is not a JSON object")
    return data


def _check_safetensors(path: Path) -> None:
    """The header parses and its tensors cover the file exactly (safetensors checks both on open,
    reading no tensor data): a truncated, empty or padded file is refused."""
    from safetensors import SafetensorError, safe_open

    try:
        with safe_open(str(path), framework="pt"):
            pass
    except (OSError, SafetensorError) as e:
        raise CheckpointError(f"{path} is not a complete safetensors file ({str(e).splitlines()[0]})") from None


def _check_sizes(folder: Path, config: dict[str, Any], meta: dict[str, Any]) -> None:
    """A compact checkpoint's config.json builds the model its training config records, so no
    other model is built; from_pretrained would otherwise fill any part the file leaves out with
    transformers' defaults (a 7B language model, a CLIP tower). The vocabulary is checked against
    the tokenizer once it is loaded."""
    from aerialvla.vla.model import MAX_POSITIONS
    from aerialvla.vla.tower import MODEL_TYPE
    from aerialvla.vla.training_config import IMAGE_SIZE

    tc = meta.get("training_config")
    if not isinstance(tc, dict):
        raise CheckpointError(f"{folder / META} records no training config")
    text, vision = config.get("text_config"), config.get("vision_config")
    if config.get("model_type") != "llava" or not isinstance(text, dict) or not isinstance(vision, dict):
        raise CheckpointError(f"{folder / 'config.json'} is not a Llava config with a text_config and a vision_config")
    want_text = {"model_type": "llama", "hidden_size": tc.get("lm_hidden"),
                 "intermediate_size": tc.get("lm_intermediate"), "num_hidden_layers": tc.get("lm_layers"),
                 "num_attention_heads": tc.get("lm_heads"), "num_key_value_heads": tc.get("lm_heads"),
                 "max_position_embeddings": MAX_POSITIONS}
    if tc.get("tower") == "siglip":
        want_vision = {"model_type": "siglip_vision_model", "hidden_size": tc.get("siglip_hidden"),
                       "intermediate_size": tc.get("siglip_intermediate"), "num_hidden_layers": tc.get("siglip_layers"),
                       "num_attention_heads": tc.get("siglip_heads"), "patch_size": tc.get("siglip_patch"),
                       "image_size": IMAGE_SIZE}
    else:
        want_vision = {"model_type": MODEL_TYPE, "feature": tc.get("tower_feature"), "image_size": IMAGE_SIZE}
    for part, got, want in (("text_config", text, want_text), ("vision_config", vision, want_vision)):
        for key, value in want.items():
            if got.get(key) != value or type(got.get(key)) is not type(value):
                raise CheckpointError(f"{folder / 'config.json'}: {part}.{key} is {got.get(key)!r}, its training "
                                      f"config makes it {value!r}")


def check_checkpoint(folder: Path, meta: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Every file `load_model` reads is there and well formed, before any model is built; a LoRA
    checkpoint's base is an existing local folder (never a hub repository id). Returns the JSON
    files, parsed once, by name."""
    from aerialvla.vla.model import BaseModelError, read_base_config

    weights = {"compact": "model.safetensors", "lora": "adapter_model.safetensors"}[meta["kind"]]
    config = {"compact": "config.json", "lora": "adapter_config.json"}[meta["kind"]]
    for name in (config, weights, "tokenizer.json", "tokenizer_config.json", "preprocessor_config.json"):
        if not (folder / name).is_file():
            raise CheckpointError(f"{folder} lacks {name}: not a complete checkpoint")
    parsed = {name: _json_object(folder / name)
              for name in (config, "tokenizer.json", "tokenizer_config.json", "preprocessor_config.json")}
    _check_safetensors(folder / weights)
    if meta["kind"] == "compact":
        _check_sizes(folder, parsed[config], meta)
    else:
        base = meta.get("base")
        if not (isinstance(base, str) and base and Path(base).is_dir()):
            raise CheckpointError(f"{folder}: its base {base!r} is not a local folder (a LoRA checkpoint's base "
                                  "is read from disk, never from a model hub)")
        try:
            read_base_config(Path(base))
        except BaseModelError as e:
            raise CheckpointError(f"{folder}: {e}") from None
    return parsed


def load_model(folder: Path, meta: dict[str, Any], *, device: torch.device | None = None) -> tuple[Any, Any, Any]:
    """(model in eval mode, tokenizer, preprocessing) of a checkpoint; a LoRA checkpoint's adapter
    is merged into its base. Only local files are read (`check_checkpoint` first), a compact
    model's weights only from its safetensors; CheckpointError (one line) for anything that does
    not load."""
    from huggingface_hub.errors import StrictDataclassError
    from transformers import AutoTokenizer, LlavaForConditionalGeneration
    from transformers.utils import logging as hf_logging

    import aerialvla.vla.tower  # noqa: F401 - registers the compact tower's config type
    from aerialvla.vla.data import ImagePreprocessor

    hf_logging.disable_progress_bar()
    folder = Path(folder)
    device = device or torch.device("cpu")
    parsed = check_checkpoint(folder, meta)
    try:
        tokenizer = AutoTokenizer.from_pretrained(folder, local_files_only=True)
        preprocess = ImagePreprocessor.from_hf(parsed["preprocessor_config.json"])
        if meta["kind"] == "compact":
            vocab = parsed["config.json"]["text_config"]["vocab_size"]
            if vocab != len(tokenizer):
                raise CheckpointError(f"{folder / 'config.json'}: text_config.vocab_size is {vocab!r}, its tokenizer "
                                      f"has {len(tokenizer)} tokens")
            with _quiet_transformers():  # a mismatch is reported in one line below, not as a table
                model, info = LlavaForConditionalGeneration.from_pretrained(
                    folder, local_files_only=True, use_safetensors=True, output_loading_info=True)
            if info["missing_keys"] or info["unexpected_keys"]:
                raise CheckpointError(f"{folder / 'model.safetensors'} does not hold the weights its config names "
                                      f"({len(info['missing_keys'])} missing, {len(info['unexpected_keys'])} unexpected)")
        else:
            from peft import PeftModel

            dtype = torch.bfloat16 if device.type == "cuda" else torch.float32
            with _quiet_transformers():
                base = LlavaForConditionalGeneration.from_pretrained(meta["base"], dtype=dtype, local_files_only=True)
                model = PeftModel.from_pretrained(base, folder, local_files_only=True).merge_and_unload()
    except CheckpointError:
        raise
    except (OSError, ValueError, KeyError, TypeError, RuntimeError, StrictDataclassError) as e:
        # a config's type error names the field on its first line and the types on the second
        detail = " ".join(line.strip() for line in str(e).strip().splitlines()[:2]) or type(e).__name__
        raise CheckpointError(f"cannot load the checkpoint {folder}: {detail}") from None
    return model.to(device).eval(), tokenizer, preprocess


@contextmanager
def _quiet_transformers() -> Iterator[None]:
    """transformers' warnings off (its multi-line load report among them), then restored."""
    from transformers.utils import logging as hf_logging

    before = hf_logging.get_verbosity()
    hf_logging.set_verbosity_error()
    try:
        yield
    finally:
        hf_logging.set_verbosity(before)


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
    action text out, decoded with the checkpoint's rule (`checkpoint_decode`); its `inputs` are
    those of its training runs (`checkpoint_inputs`).

    A step runs on one CPU thread: on a 2-core machine shared with other work, two threads made
    a step up to 17x slower (README, Performance); on an idle machine two are about 25% faster."""

    privileged = False
    threads = 1

    def __init__(self, folder: Path, meta: dict[str, Any], inputs: InputSettings, model: Any, tokenizer: Any,
                 preprocess: Any, decode: str | None = None) -> None:
        from aerialvla.vla.decoding import ActionGrammar
        from aerialvla.vla.model import uses_cached_features
        from aerialvla.vla.tokenizer import ExampleEncoder

        self.folder, self.meta, self.inputs = Path(folder), meta, inputs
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
                "preset": self.meta["preset"], "inputs": self.inputs_origin(), "runs": self.meta.get("runs"),
                "steps": self.meta.get("steps"), "parameters": self.meta.get("parameters")}

    def inputs_origin(self) -> str:
        if records_inputs(self.meta):
            return "recorded by training (its runs' curation config)"
        return (f"the default curation config of preset {self.inputs.preset} (checkpoint format 1, written before "
                "the input settings were recorded)")


def load_checkpoint_policy(path: Path, *, preset: str | None = None, decode: str | None = None) -> Policy:
    """The policy of a checkpoint folder, decoding with `decode` instead of its own rule when given;
    CheckpointError (one line) for a missing folder, a folder that is not a checkpoint, one trained
    on another action preset than `preset` (when given), or an unknown decode rule."""
    meta = read_meta(path)
    inputs = checkpoint_inputs(path, meta, preset)  # refused before the model loads, as the decode rule
    checkpoint_decode(meta, decode)
    device = torch.device("cuda" if meta["kind"] == "lora" and torch.cuda.is_available() else "cpu")
    model, tokenizer, preprocess = load_model(path, meta, device=device)
    return CheckpointPolicy(path, meta, inputs, model, tokenizer, preprocess, decode)
