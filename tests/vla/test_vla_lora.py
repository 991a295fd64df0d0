"""The --base path on a tiny random Llava checkpoint (`vla_factory.write_tiny_base`: CLIP tower, the
Llava-1.5 layout: strategy "default", feature layer -2), trained offline on the tiny run."""

import json

import pytest
import torch
from safetensors.torch import load_file
from transformers import LlavaForConditionalGeneration
from vla_factory import TINY_BASE_LAYERS as LAYERS
from vla_factory import tiny_base_config

from aerialvla.kernel.prompt import build_prompt
from aerialvla.vla.model import BaseModelError, base_model
from aerialvla.vla.tokenizer import ExampleEncoder
from aerialvla.vla.training import train


def test_lora_attaches_to_exactly_the_language_models_projections(tiny_base):
    model, tok, pre = base_model(tiny_base, tiny_base_config(tiny_base), device=torch.device("cpu"))
    names = {n.removeprefix("base_model.model.") for n, m in model.named_modules() if hasattr(m, "lora_A") and m.lora_A}
    want = {f"model.language_model.layers.{i}.{part}" for i in range(LAYERS)
            for part in ("self_attn.q_proj", "self_attn.k_proj", "self_attn.v_proj", "self_attn.o_proj",
                         "mlp.gate_proj", "mlp.up_proj", "mlp.down_proj")}
    assert names == want  # the CLIP tower's q/k/v projections carry no adapter
    trainable = {n for n, p in model.named_parameters() if p.requires_grad}
    assert trainable and all(".lora_A." in n or ".lora_B." in n or "multi_modal_projector.modules_to_save." in n
                             for n in trainable)
    assert {n for n in trainable if "multi_modal_projector" in n} == {
        f"base_model.model.model.multi_modal_projector.modules_to_save.default.{k}"
        for k in ("linear_1.weight", "linear_1.bias", "linear_2.weight", "linear_2.bias")}
    lora = next(m for n, m in model.named_modules() if n.endswith("language_model.layers.0.self_attn.q_proj"))
    assert lora.r["default"] == 64 and lora.scaling["default"] == 128 / 64 and lora.lora_dropout["default"].p == 0.05
    assert pre.size == 32 and tok.convert_tokens_to_ids("<image>") == model.config.image_token_id


def test_base_run_trains_saves_the_adapter_and_flies_merged(tiny_base, tiny_run, tmp_path):
    out = tmp_path / "out"
    report = train(tiny_base_config(tiny_base), [tiny_run], out, progress=False)
    ckpt = out / "checkpoint"
    assert (ckpt / "adapter_config.json").is_file() and not (ckpt / "model.safetensors").exists()
    adapter = load_file(str(ckpt / "adapter_model.safetensors"))
    assert any("multi_modal_projector" in k for k in adapter) and any("lora_B" in k for k in adapter)
    assert all("vision_tower" not in k for k in adapter)
    meta = json.loads((ckpt / "aerialvla.json").read_text())
    assert meta["kind"] == "lora" and meta["base"] == str(tiny_base) and report.steps == meta["steps"]
    base_tok = json.loads((tiny_base / "tokenizer.json").read_text())["model"]["vocab"]
    assert json.loads((ckpt / "tokenizer.json").read_text())["model"]["vocab"] == base_tok  # the base's own

    from peft import PeftModel

    from aerialvla.eval.registry import load_policy

    policy = load_policy(str(ckpt))
    merged = policy.model
    unmerged = PeftModel.from_pretrained(LlavaForConditionalGeneration.from_pretrained(tiny_base), ckpt).eval()
    plain = LlavaForConditionalGeneration.from_pretrained(tiny_base).eval()
    enc = ExampleEncoder(policy.tokenizer, merged.config.image_token_id, merged.config.image_seq_length)
    ids = torch.tensor([enc.prompt_ids(build_prompt("to your left", "the left target box"))])
    px = torch.rand(1, 3, 32, 32)
    with torch.no_grad():
        a = merged(input_ids=ids, pixel_values=px).logits
        b = unmerged(input_ids=ids, pixel_values=px).logits
        c = plain(input_ids=ids, pixel_values=px).logits
    assert torch.allclose(a, b, atol=1e-5, rtol=0)  # merging changes nothing but rounding
    assert (a - c).abs().max() > 1e-3  # and the adapter did change the model


def test_a_base_that_is_not_llava_is_refused(tmp_path):
    (tmp_path / "llama").mkdir()
    (tmp_path / "llama" / "config.json").write_text(json.dumps({"model_type": "llama"}))
    with pytest.raises(BaseModelError, match="is not a Llava-family checkpoint \\(model_type 'llama'"):
        base_model(tmp_path / "llama", tiny_base_config(tmp_path / "llama"), device=torch.device("cpu"))
    (tmp_path / "empty").mkdir()
    with pytest.raises(BaseModelError, match="not a transformers checkpoint \\(no config.json\\)"):
        base_model(tmp_path / "empty", tiny_base_config(tmp_path / "empty"), device=torch.device("cpu"))
