"""The training config: two presets (the compact CPU model, the paper's LoRA recipe for `--base`),
overrides from a TOML or JSON file and the command line, and the identity a resume must match.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from aerialvla.kernel.errors import ConfigError
from aerialvla.kernel.ranges import number_problem
from aerialvla.vla.decoding import DECODE_RULES, DEFAULT_DECODE
from pipeline.hashing import stable_hash

IMAGE_SIZE = 224  # the mosaic's size: the compact towers read it as it is


@dataclass(frozen=True)
class TrainConfig:
    model: str = "compact"  # "compact" or "base" (a local Llava checkpoint with LoRA)
    base: str | None = None  # the base checkpoint folder, as given
    # compact model: the tower, the projector into a small Llama
    tower: str = "efficientnet-lite0"  # pretrained and frozen, features cached; or "siglip" (from scratch)
    tower_feature: str = "head"  # efficientnet: "head" (1280 channels) or "blocks" (320)
    siglip_hidden: int = 192
    siglip_layers: int = 4
    siglip_heads: int = 4
    siglip_intermediate: int = 512
    siglip_patch: int = 32
    lm_hidden: int = 192
    lm_layers: int = 4
    lm_heads: int = 4
    lm_intermediate: int = 512
    # base model: LoRA on the language model's projections; the projector trains fully
    lora_r: int = 64
    lora_alpha: int = 128
    lora_dropout: float = 0.05
    lora_modules: tuple[str, ...] = ("q_proj", "k_proj", "v_proj", "o_proj", "gate_proj", "up_proj", "down_proj")
    # schedule
    epochs: float = 2.0
    minutes: float | None = None  # instead of epochs: a time budget, turned into a step count once
    batch_size: int = 64  # samples per optimizer step
    micro_batch_size: int = 64  # samples per forward pass; batch_size / micro_batch_size = accumulation
    lr: float = 1e-3
    weight_decay: float = 0.03
    warmup: float = 0.05  # fraction of the steps
    grad_clip: float = 1.0
    seed: int = 0
    # data
    val_fraction: float = 0.1  # of the training trajectories, held out whole
    shuffle_buffer: int = 2048
    repeat_turn: int = 4  # a frame whose expert turns (|dpsi bin - 49| >= 2) appears this often per epoch
    repeat_land: int = 3  # a LAND frame appears this often per epoch
    turn_dpsi_weight: float = 2.0  # loss weight of the yaw digits on turning frames
    # per --run, in order: how often its frames appear per epoch (demonstrations beside DAgger
    # rounds); empty: 1 each. A fraction keeps a seeded part of the run's frames.
    run_weights: tuple[float, ...] = ()
    # CPU threads of the training process: on a shared 2-core machine one thread is faster than
    # two fighting for the cores (see README); part of the identity, as it can change the last bits
    threads: int = 1
    # bookkeeping (does not change the weights)
    decode: str = DEFAULT_DECODE  # how the checkpoint's policy turns the model's output into action text
    workers: int = 2
    checkpoint_every: int = 100  # optimizer steps between resumable states
    log_every: int = 10
    max_val_frames: int | None = None  # validate on at most this many frames per split (seeded choice)
    # a folder the frozen tower's features are cached in per curated run, shared by trainings on
    # the same runs (None: OUT/features); the features are the same whichever folder holds them
    feature_cache: str | None = None

    def __post_init__(self) -> None:
        if self.model not in ("compact", "base"):
            raise ConfigError(f"model must be 'compact' or 'base', got {self.model!r}")
        if self.model == "base" and not self.base:
            raise ConfigError("model 'base' needs the base checkpoint folder (--base DIR)")
        if self.tower not in ("efficientnet-lite0", "siglip"):
            raise ConfigError(f"tower must be 'efficientnet-lite0' or 'siglip', got {self.tower!r}")
        if self.tower_feature not in ("head", "blocks"):
            raise ConfigError(f"tower_feature must be 'head' or 'blocks', got {self.tower_feature!r}")
        for name, (low, high, low_ok) in _FLOAT_RANGES.items():
            value = getattr(self, name)
            if value is None:  # minutes: the epochs count the steps
                continue
            if wanted := number_problem(value, low, high, low_ok=low_ok, high_ok=False):
                raise ConfigError(f"{name} must be {wanted}, got {value}")
        for name, least in _INT_MINIMA.items():
            value = getattr(self, name)
            if value is not None and value < least:
                raise ConfigError(f"{name} must be at least {least}, got {value}")
        if self.siglip_patch > IMAGE_SIZE:  # no patch would fit: a tower without image tokens
            raise ConfigError(f"siglip_patch must be at most {IMAGE_SIZE} (the image's side), got {self.siglip_patch}")
        # the language model and the SigLIP tower split their width evenly across attention heads;
        # Llama's rotary embedding rotates pairs of a head's channels
        for width, heads, even in (("lm_hidden", "lm_heads", True), ("siglip_hidden", "siglip_heads", False)):
            w, h = getattr(self, width), getattr(self, heads)
            if w % h or even and (w // h) % 2:
                raise ConfigError(f"{width} ({w}) must be a multiple of {heads} ({h})"
                                  + (" with an even head size" if even else ""))
        if self.batch_size < 1 or self.micro_batch_size < 1 or self.batch_size % self.micro_batch_size:
            raise ConfigError(f"batch_size ({self.batch_size}) must be a positive multiple of micro_batch_size "
                              f"({self.micro_batch_size})")
        if self.decode not in DECODE_RULES:
            raise ConfigError(f"unknown decode rule {self.decode!r}; known: {', '.join(DECODE_RULES)}")
        if any(not (math.isfinite(w) and w >= 0) for w in self.run_weights) or (self.run_weights and not any(self.run_weights)):
            raise ConfigError(f"run_weights must be finite, >= 0 and not all 0, got {list(self.run_weights)}")

    @property
    def accumulation(self) -> int:
        return self.batch_size // self.micro_batch_size

    @property
    def cached_features(self) -> bool:
        """The frozen pretrained tower's features are computed once and reused every epoch."""
        return self.model == "compact" and self.tower == "efficientnet-lite0"

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["lora_modules"] = list(self.lora_modules)
        d["run_weights"] = list(self.run_weights)
        return d

    def identity(self) -> str:
        """Hash of everything that changes the trained weights (not the decode rule, workers,
        logging, or how often a resumable state is saved)."""
        d = self.to_dict()
        for k in ("decode", "workers", "checkpoint_every", "log_every", "feature_cache"):
            d.pop(k)
        return stable_hash(d)


# Every float field: (lowest, highest, whether the lowest itself is allowed); finite and below the highest.
_FLOAT_RANGES: dict[str, tuple[float, float, bool]] = {
    "lora_dropout": (0.0, 1.0, True), "epochs": (0.0, math.inf, False), "minutes": (0.0, math.inf, False),
    "lr": (0.0, math.inf, False), "weight_decay": (0.0, math.inf, True), "warmup": (0.0, 1.0, True),
    "grad_clip": (0.0, math.inf, False), "val_fraction": (0.0, 1.0, True), "turn_dpsi_weight": (0.0, math.inf, True),
}
# Every integer field: its least value (None, where allowed, is not checked); numpy's seeded
# generators refuse a negative seed.
_INT_MINIMA: dict[str, int] = {
    **{f"{part}_{size}": 1 for part in ("siglip", "lm") for size in ("hidden", "layers", "heads", "intermediate")},
    "siglip_patch": 1, "lora_r": 1, "lora_alpha": 1, "shuffle_buffer": 1, "repeat_turn": 1, "repeat_land": 1,
    "threads": 1, "workers": 0, "checkpoint_every": 1, "log_every": 1, "max_val_frames": 1, "seed": 0,
}


# The paper's recipe (AdamW, weight decay 0.03, cosine, peak 2e-4, 5% warm-up, global batch 64,
# 5 epochs, LoRA r 64 / alpha 128 / dropout 0.05); no oversampling, no loss weights.
BASE_PRESET: dict[str, Any] = {"model": "base", "lr": 2e-4, "epochs": 5.0, "batch_size": 64, "micro_batch_size": 8,
                               "repeat_turn": 1, "repeat_land": 1, "turn_dpsi_weight": 1.0, "workers": 4}
FIELDS = {f.name for f in dataclasses.fields(TrainConfig)}


def load_config_file(path: Path) -> dict[str, Any]:
    """A TOML or JSON file read as the curation's config files are; it must hold a table."""
    from aerialvla.formats.curation_config import load_config_file as read_config

    data = read_config(path)
    if not isinstance(data, dict):
        raise ConfigError(f"config {path} must hold a table of keys")
    return data


def resolve(overrides: Mapping[str, Any], *, base: bool = False) -> TrainConfig:
    """The preset (`base` for a LoRA run) with `overrides` applied; unknown keys are an error."""
    unknown = sorted(set(overrides) - FIELDS)
    if unknown:
        raise ConfigError(f"unknown training config key(s) {unknown}; known: {sorted(FIELDS)}")
    values: dict[str, Any] = dict(BASE_PRESET) if base else {}
    values.update(overrides)
    for k, v in values.items():
        values[k] = _typed(k, v)
    return TrainConfig(**values)


def _typed(key: str, value: Any) -> Any:
    """`value` as the field's type (an integer is a valid float), or a ConfigError naming the key."""
    kind = _KINDS[key]
    if value is None and kind.endswith("?"):
        return None
    kind = kind.rstrip("?")
    if kind == "int" and isinstance(value, int) and not isinstance(value, bool):
        return value
    if kind == "float" and isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    if kind == "str" and isinstance(value, str):
        return value
    if kind == "strs" and isinstance(value, (list, tuple)) and all(isinstance(v, str) for v in value):
        return tuple(value)
    if kind == "floats" and isinstance(value, (list, tuple)) and all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
        return tuple(float(v) for v in value)
    raise ConfigError(f"training config key {key!r} must be {kind.replace('strs', 'a list of strings').replace('floats', 'a list of numbers')}, got {value!r}")


_KINDS = {f.name: {int: "int", float: "float", str: "str", tuple: "strs"}.get(type(f.default), "")
          for f in dataclasses.fields(TrainConfig)}
_KINDS.update({"base": "str?", "minutes": "float?", "max_val_frames": "int?", "feature_cache": "str?",
               "run_weights": "floats"})
