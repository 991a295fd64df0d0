"""The model: a compact Llava built from a config, or a local Llava checkpoint with LoRA.

Both are `LlavaForConditionalGeneration`: image tokens from a vision tower through the
multi-modal projector into a Llama language model at the `<image>` positions. Training, the
loss, decoding and the policy run the same code on either.

- compact: an EfficientNet-Lite0 tower with ImageNet weights, frozen (its features are cached,
  `aerialvla.vla.features`), or a small SigLIP tower trained from scratch; a 4-layer Llama.
  Trained: everything but the frozen backbone.
- base: any local Llava checkpoint (for example a 7B one); LoRA on the language model's
  q, k, v, o, gate, up and down projections only (not the vision tower's), the projector trained
  fully (saved with the adapter), the tower frozen; bf16 and gradient checkpointing on a GPU
  (`aerialvla.vla.training.Trainer` chooses; both run on the CPU too).
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn
from transformers import (
    LlamaConfig,
    LlavaConfig,
    LlavaForConditionalGeneration,
    PreTrainedTokenizerBase,
    SiglipVisionConfig,
)
from transformers.modeling_outputs import BaseModelOutputWithPooling

from aerialvla.kernel.errors import AerialVLAError
from aerialvla.kernel.prompt import IMAGE_TOKEN
from aerialvla.vla.data import ImagePreprocessor
from aerialvla.vla.tower import IMAGE_MEAN, IMAGE_STD, EfficientNetLiteTowerConfig
from aerialvla.vla.training_config import IMAGE_SIZE, TrainConfig

MAX_POSITIONS = 512
PROJECTOR = "multi_modal_projector"
LLAVA_TYPES = ("llava",)


class BaseModelError(AerialVLAError, ValueError):
    """A --base folder is not a loadable Llava-family checkpoint."""


def compact_model(cfg: TrainConfig,
                  tokenizer: PreTrainedTokenizerBase) -> tuple[LlavaForConditionalGeneration, ImagePreprocessor]:
    """A fresh compact model (seeded initialisation; the EfficientNet backbone from ImageNet) and
    its image preprocessing."""
    if cfg.tower == "efficientnet-lite0":
        vision: Any = EfficientNetLiteTowerConfig(image_size=IMAGE_SIZE, feature=cfg.tower_feature)
        tokens = vision.num_tokens
        preprocess = ImagePreprocessor(IMAGE_SIZE, IMAGE_MEAN, IMAGE_STD)
    else:
        # No pooling head: Llava reads the patch tokens, and a head would get no gradient.
        vision = SiglipVisionConfig(hidden_size=cfg.siglip_hidden, intermediate_size=cfg.siglip_intermediate,
                                    num_hidden_layers=cfg.siglip_layers, num_attention_heads=cfg.siglip_heads,
                                    image_size=IMAGE_SIZE, patch_size=cfg.siglip_patch, vision_use_head=False)
        tokens = (IMAGE_SIZE // cfg.siglip_patch) ** 2
        preprocess = ImagePreprocessor(IMAGE_SIZE, (0.5, 0.5, 0.5), (0.5, 0.5, 0.5))
    text = LlamaConfig(vocab_size=len(tokenizer), hidden_size=cfg.lm_hidden, intermediate_size=cfg.lm_intermediate,
                       num_hidden_layers=cfg.lm_layers, num_attention_heads=cfg.lm_heads,
                       num_key_value_heads=cfg.lm_heads, max_position_embeddings=MAX_POSITIONS,
                       bos_token_id=tokenizer.bos_token_id, eos_token_id=tokenizer.eos_token_id,
                       pad_token_id=tokenizer.pad_token_id, tie_word_embeddings=False)
    # Every image token is a feature (strategy "full", no CLS to drop), read from the last layer.
    config = LlavaConfig(vision_config=vision, text_config=text, image_token_index=tokenizer.convert_tokens_to_ids(IMAGE_TOKEN),
                         image_seq_length=tokens, vision_feature_layer=-1, vision_feature_select_strategy="full",
                         projector_hidden_act="gelu")
    torch.manual_seed(cfg.seed)
    model = LlavaForConditionalGeneration(config)
    if cfg.tower == "efficientnet-lite0":
        model.model.vision_tower.load_imagenet_weights()
    return model, preprocess


def freeze_for_training(model: LlavaForConditionalGeneration, cfg: TrainConfig) -> None:
    """The compact model trains everything but a pretrained backbone."""
    for name, p in model.named_parameters():
        p.requires_grad_(not (cfg.tower == "efficientnet-lite0" and name.startswith("model.vision_tower.backbone.")))


def lora_target_pattern(modules: tuple[str, ...]) -> str:
    """A regex peft matches against full module names: the language model's layers only (a plain
    name list would also hit the vision tower's q/k/v projections)."""
    attn = [m for m in modules if m in ("q_proj", "k_proj", "v_proj", "o_proj")]
    mlp = [m for m in modules if m not in attn]
    parts = []
    if attn:
        parts.append(rf"self_attn\.(?:{'|'.join(attn)})")
    if mlp:
        parts.append(rf"mlp\.(?:{'|'.join(mlp)})")
    return rf"model\.language_model\.layers\.\d+\.(?:{'|'.join(parts)})"


def read_base_config(base: Path) -> dict[str, Any]:
    path = Path(base) / "config.json"
    if not Path(base).is_dir():
        raise BaseModelError(f"base folder {base} does not exist")
    try:
        config = json.loads(path.read_text())
    except FileNotFoundError:
        raise BaseModelError(f"{base} is not a transformers checkpoint (no config.json)") from None
    except json.JSONDecodeError as e:
        raise BaseModelError(f"{path} does not parse: {e}") from None
    if config.get("model_type") not in LLAVA_TYPES:
        raise BaseModelError(f"{base} is not a Llava-family checkpoint (model_type {config.get('model_type')!r}; "
                             f"supported: {', '.join(LLAVA_TYPES)})")
    return config


def base_model(base: Path, cfg: TrainConfig, *, device: torch.device,
               bf16: bool = False) -> tuple[Any, PreTrainedTokenizerBase, ImagePreprocessor]:
    """The base checkpoint with LoRA attached (peft), its own tokenizer and image preprocessing;
    the frozen weights in bf16 when `bf16` (half the memory), the trained ones in float32."""
    from peft import LoraConfig, get_peft_model
    from transformers import AutoTokenizer

    read_base_config(base)
    try:
        tokenizer = AutoTokenizer.from_pretrained(base)
        preprocess = ImagePreprocessor.from_hf(json.loads((Path(base) / "preprocessor_config.json").read_text()))
        model = LlavaForConditionalGeneration.from_pretrained(base, dtype=torch.bfloat16 if bf16 else torch.float32)
    except (OSError, ValueError, KeyError) as e:
        raise BaseModelError(f"cannot load the base checkpoint {base}: {str(e).splitlines()[0]}") from None
    lora = LoraConfig(r=cfg.lora_r, lora_alpha=cfg.lora_alpha, lora_dropout=cfg.lora_dropout,
                      target_modules=lora_target_pattern(cfg.lora_modules), modules_to_save=[PROJECTOR], bias="none")
    model = get_peft_model(model, lora)
    for p in model.parameters():  # trained weights stay float32 (bf16 autocast does the arithmetic)
        if p.requires_grad:
            p.data = p.data.float()
    return model.to(device), tokenizer, preprocess


def enable_gradient_checkpointing(model: nn.Module) -> None:
    """Keep only each layer's input for the backward pass and recompute the rest (activation memory
    for compute). Non-reentrant, so frozen embeddings (inputs without grad) still backpropagate into
    LoRA and the projector."""
    kwargs = {"use_reentrant": False}
    enable = getattr(model, "activation_checkpointing_enable", None)  # transformers 5.x; the old name warns
    if enable is not None:
        enable(activation_checkpointing_kwargs=kwargs)
    else:
        model.gradient_checkpointing_enable(gradient_checkpointing_kwargs=kwargs)


def llava_of(model: nn.Module) -> LlavaForConditionalGeneration:
    """The Llava model inside a peft wrapper (or the model itself)."""
    return model.get_base_model() if hasattr(model, "get_base_model") else model  # type: ignore[return-value]


def image_inputs(model: nn.Module, *, pixel_values: torch.Tensor | None = None,
                 features: torch.Tensor | None = None) -> dict[str, Any]:
    """Forward arguments for the images: cached backbone features go through the tower's trained
    adapter and the projector (what Llava does inside for pixels), pixels go in as they are."""
    if features is not None:
        inner = llava_of(model).model
        image = getattr(inner, PROJECTOR)(inner.vision_tower.adapt(features))
        return {"mm_encoder_outputs": {"image": BaseModelOutputWithPooling(pooler_output=list(image))}}
    return {"pixel_values": pixel_values}


def tower_dtype(model: nn.Module) -> torch.dtype:
    return next(llava_of(model).model.vision_tower.parameters()).dtype


def uses_cached_features(model: nn.Module) -> bool:
    return llava_of(model).config.vision_config.model_type == EfficientNetLiteTowerConfig.model_type


def weighted_loss(model: nn.Module, batch: dict[str, torch.Tensor], images: dict[str, Any],
                  total_weight: float) -> tuple[torch.Tensor, torch.Tensor]:
    """(sum of weight x cross-entropy over the label tokens / total_weight, the unweighted sum of
    label-token cross-entropies). The head runs only where a label is predicted."""
    llava = llava_of(model)
    hidden = llava.model(input_ids=batch["input_ids"], attention_mask=batch["attention_mask"], **images).last_hidden_state
    targets = batch["targets"][:, 1:]
    where = targets != -100
    logits = llava.lm_head(hidden[:, :-1][where]).float()
    ce = F.cross_entropy(logits, targets[where], reduction="none")
    return (ce * batch["weights"][:, 1:][where]).sum() / total_weight, ce.detach().sum()


@contextmanager
def torch_threads(n: int) -> Iterator[None]:
    """Run with `n` intra-op threads, then restore the caller's setting."""
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def count_parameters(model: nn.Module) -> dict[str, int]:
    total = sum(p.numel() for p in model.parameters())
    trainable = sum(p.numel() for p in model.parameters() if p.requires_grad)
    return {"total": total, "trainable": trainable}
