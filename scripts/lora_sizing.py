"""The sizing table of docs/distributed-training.md: the paper's recipe (LoRA r 64 on the language
model's q, k, v, o, gate, up, down; the projector trained; frozen base in bf16, bf16 autocast,
gradient checkpointing; global batch 64 in micro-batches of 8; 5 epochs) for a Llava-1.5-7B base
and for OpenVLA-7B, data parallel over 4 and 8 GPUs. Prints figures; asserts nothing.

Counted (exact): the parameters of each architecture (built on the meta device: shapes, no
weights), the LoRA and projector parameters our `--base` path trains, steps per epoch.
Measured here: the bytes a small Llama-shaped language model with LoRA (bf16 weights, bf16
autocast, CPU, the same 11008/4096 MLP ratio) saves for its backward pass, per token, layer and
unit of width, at two widths and two lengths (the figure must not move: it scales to 4096 wide).
Assumed (the estimate): the sequence lengths, the allocator's and CUDA context's share, and the
achieved fraction of peak FLOP/s for the time figures.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

LORA_R = 64
FRAMES = 420_000  # the paper's dataset
BATCH, MICRO, EPOCHS = 64, 8, 5
PROMPT_TOKENS = 100  # instruction, hint and template in the Llama tokenizer, plus the action text (assumed)
OVERHEAD_GB = 2.0  # CUDA context, cuBLAS workspace, allocator fragmentation (assumed)
GB = 1e9


def llama2_7b():
    from transformers import LlamaConfig

    return LlamaConfig(vocab_size=32064, hidden_size=4096, intermediate_size=11008, num_hidden_layers=32,
                       num_attention_heads=32, num_key_value_heads=32, max_position_embeddings=4096)


def count(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def lora_count(lm: torch.nn.Module, r: int) -> int:
    """r x (in + out) for every projection the `--base` path adapts (model.lora_target_pattern)."""
    import re

    from aerialvla.vla.model import lora_target_pattern
    from aerialvla.vla.training_config import TrainConfig

    pattern = re.compile(lora_target_pattern(TrainConfig().lora_modules))
    return sum(r * (m.in_features + m.out_features) for n, m in lm.named_modules()
               if isinstance(m, torch.nn.Linear) and pattern.fullmatch(f"model.language_model.{n}"))


def architectures() -> dict[str, dict[str, float]]:
    """name -> parameter counts and sequence length, from the architectures on the meta device."""
    from transformers import (
        CLIPVisionConfig,
        Dinov2WithRegistersConfig,
        LlamaModel,
        LlavaConfig,
        LlavaForConditionalGeneration,
        SiglipVisionConfig,
    )
    from transformers.models.dinov2_with_registers.modeling_dinov2_with_registers import Dinov2WithRegistersModel
    from transformers.models.siglip.modeling_siglip import SiglipVisionModel

    out: dict[str, dict[str, float]] = {}
    with torch.device("meta"):
        clip = CLIPVisionConfig(hidden_size=1024, intermediate_size=4096, num_hidden_layers=24, num_attention_heads=16,
                                image_size=336, patch_size=14, projection_dim=768)
        llava = LlavaForConditionalGeneration(LlavaConfig(vision_config=clip, text_config=llama2_7b()))
        lm = llava.model.language_model
        out["Llava-1.5-7B"] = {"total": count(llava), "lm": count(lm) + count(llava.lm_head),
                               "vision": count(llava.model.vision_tower),
                               "projector": count(llava.model.multi_modal_projector), "lora": lora_count(lm, LORA_R),
                               "tokens": (336 // 14) ** 2 + PROMPT_TOKENS}
        # OpenVLA-7B (Prismatic): DINOv2 ViT-L/14 with registers + SigLIP ViT-SO400M/14 at 224, their
        # 1024 + 1152 features fused per patch, a 3-layer GELU MLP (2176 -> 8704 -> 4096 -> 4096)
        dino = Dinov2WithRegistersModel(Dinov2WithRegistersConfig(hidden_size=1024, num_hidden_layers=24,
                                                                  num_attention_heads=16, image_size=224, patch_size=14))
        siglip = SiglipVisionModel(SiglipVisionConfig(hidden_size=1152, intermediate_size=4304, num_hidden_layers=27,
                                                      num_attention_heads=16, image_size=224, patch_size=14))
        fused = 1024 + 1152
        projector = fused * 4 * fused + 4 * fused + 4 * fused * 4096 + 4096 + 4096 * 4096 + 4096
        lm7 = LlamaModel(llama2_7b())
        head = 32064 * 4096
        out["OpenVLA-7B"] = {"total": count(dino) + count(siglip) + projector + count(lm7) + head,
                             "lm": count(lm7) + head, "vision": count(dino) + count(siglip), "projector": projector,
                             "lora": lora_count(lm7, LORA_R), "tokens": (224 // 14) ** 2 + PROMPT_TOKENS}
    return out


def saved_bytes_per_token_layer_width(width: int, tokens: int, layers: int = 2, batch: int = 2) -> float:
    """Bytes saved for the backward pass (not weights), per token, layer and unit of width, by a
    Llama of `width` with LoRA r 16 on the seven projections: bf16 frozen weights, bf16 autocast."""
    from peft import LoraConfig, get_peft_model
    from transformers import LlamaConfig, LlamaModel

    torch.manual_seed(0)
    cfg = LlamaConfig(vocab_size=128, hidden_size=width, intermediate_size=width * 11008 // 4096,
                      num_hidden_layers=layers, num_attention_heads=width // 128, num_key_value_heads=width // 128,
                      attn_implementation="sdpa")
    model = LlamaModel(cfg).to(torch.bfloat16)
    model = get_peft_model(model, LoraConfig(r=16, lora_alpha=32, lora_dropout=0.05,
                                             target_modules=["q_proj", "k_proj", "v_proj", "o_proj", "gate_proj",
                                                             "up_proj", "down_proj"]))
    for p in model.parameters():
        if p.requires_grad:
            p.data = p.data.float()
    model.train()
    weights = {p.untyped_storage().data_ptr() for p in model.parameters()}
    seen: dict[int, int] = {}

    def pack(t: torch.Tensor) -> torch.Tensor:
        s = t.untyped_storage()
        if s.data_ptr() not in weights:
            seen[s.data_ptr()] = s.nbytes()
        return t

    x = torch.randn(batch, tokens, width, dtype=torch.bfloat16)
    with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t), torch.autocast("cpu", dtype=torch.bfloat16):
        h = model(inputs_embeds=x).last_hidden_state
    h.float().sum().backward()
    return sum(seen.values()) / (batch * tokens * layers * width)


def main() -> None:
    argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter).parse_args()
    torch.set_num_threads(1)
    per = {(w, t): saved_bytes_per_token_layer_width(w, t) for w in (256, 512) for t in (64, 128)}
    print("[measured] bytes saved for backward per token x layer x width (LoRA r 16, bf16 autocast, CPU):")
    for (w, t), v in per.items():
        print(f"  width {w:4d}, {t:3d} tokens: {v:.2f}")
    full = max(per.values())
    steps = FRAMES // BATCH
    print(f"\n[counted] steps per epoch: {FRAMES:,} frames // {BATCH} = {steps:,}; {EPOCHS} epochs: {EPOCHS * steps:,} steps")
    for name, a in architectures().items():
        trained = a["lora"] + a["projector"]
        frozen = a["total"] - a["projector"]
        T = int(a["tokens"])
        h, L = 4096, 32
        kept = L * MICRO * T * h * 2  # checkpointed: each layer's bf16 input
        replay = full * MICRO * T * h  # one layer replayed in the backward pass
        no_ckpt = full * MICRO * T * h * L
        states = trained * 16  # float32 weights, gradients, AdamW's two moments
        total = frozen * 2 + states + kept + replay + OVERHEAD_GB * GB
        flop = 6 * a["lm"] * T + 2 * a["vision"] * (T - PROMPT_TOKENS)  # forward, input grads, replay; tower forward
        print(f"\n{name}: {a['total']:,} parameters (language model {a['lm']:,}, vision {a['vision']:,}, projector "
              f"{a['projector']:,}); trained: LoRA r {LORA_R} {a['lora']:,} + projector = {trained:,}")
        print(f"  frozen weights bf16 {frozen * 2 / GB:.1f} GB; trained weights + grads + AdamW (16 B each) "
              f"{states / GB:.2f} GB; gradient all-reduce {trained * 4 / GB:.2f} GB per step")
        print(f"  activations per micro-batch of {MICRO} x {T} tokens: checkpointed {(kept + replay) / GB:.1f} GB "
              f"(without checkpointing {no_ckpt / GB:.1f} GB)")
        print(f"  per GPU, the same on 4 and 8 GPUs: ~{total / GB:.0f} GB (with {OVERHEAD_GB:.0f} GB assumed overhead)")
        for gpus in (4, 8):
            per_rank = BATCH // gpus
            print(f"  {gpus} GPUs: {per_rank} samples per rank and step = {per_rank // MICRO} x {MICRO}")
        print(f"  training FLOP per sample ~{flop:.2e}; per step {flop * BATCH:.2e}")


if __name__ == "__main__":
    main()
