"""The --base path on a tiny random Llava checkpoint the test saves (CLIP tower, the Llava-1.5
layout: strategy "default", feature layer -2), trained offline on the tiny run."""

import json

import pytest
import torch
from safetensors.torch import load_file
from transformers import CLIPVisionConfig, LlamaConfig, LlavaConfig, LlavaForConditionalGeneration

from aerialvla.prompt import build_prompt
from aerialvla.vla.config import resolve
from aerialvla.vla.model import BaseModelError, base_model
from aerialvla.vla.tokenizer import ExampleEncoder, build_tokenizer
from aerialvla.vla.training import train

LAYERS = 2


@pytest.fixture(scope="module")
def base_dir(tmp_path_factory):
    folder = tmp_path_factory.mktemp("base") / "tiny-llava"
    tok = build_tokenizer([build_prompt("to your left", "the left target box"), build_prompt("forward-right", "anything")])
    vision = CLIPVisionConfig(hidden_size=32, intermediate_size=64, num_hidden_layers=2, num_attention_heads=2,
                              image_size=32, patch_size=8, projection_dim=32)
    text = LlamaConfig(vocab_size=len(tok), hidden_size=32, intermediate_size=64, num_hidden_layers=LAYERS,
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


def _cfg(base_dir, **kw):
    return resolve({"base": str(base_dir), "batch_size": 8, "micro_batch_size": 4, "epochs": 1.0, "workers": 0,
                    "val_fraction": 0.2, **kw}, base=True)


def test_lora_attaches_to_exactly_the_language_models_projections(base_dir):
    model, tok, pre = base_model(base_dir, _cfg(base_dir), device=torch.device("cpu"))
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


def test_base_run_trains_saves_the_adapter_and_flies_merged(base_dir, tiny_run, tmp_path):
    out = tmp_path / "out"
    report = train(_cfg(base_dir), [tiny_run], out, progress=False)
    ckpt = out / "checkpoint"
    assert (ckpt / "adapter_config.json").is_file() and not (ckpt / "model.safetensors").exists()
    adapter = load_file(str(ckpt / "adapter_model.safetensors"))
    assert any("multi_modal_projector" in k for k in adapter) and any("lora_B" in k for k in adapter)
    assert all("vision_tower" not in k for k in adapter)
    meta = json.loads((ckpt / "aerialvla.json").read_text())
    assert meta["kind"] == "lora" and meta["base"] == str(base_dir) and report.steps == meta["steps"]
    base_tok = json.loads((base_dir / "tokenizer.json").read_text())["model"]["vocab"]
    assert json.loads((ckpt / "tokenizer.json").read_text())["model"]["vocab"] == base_tok  # the base's own

    from peft import PeftModel

    from aerialvla.policy import load_policy

    policy = load_policy(str(ckpt))
    merged = policy.model
    unmerged = PeftModel.from_pretrained(LlavaForConditionalGeneration.from_pretrained(base_dir), ckpt).eval()
    plain = LlavaForConditionalGeneration.from_pretrained(base_dir).eval()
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
        base_model(tmp_path / "llama", _cfg(tmp_path / "llama"), device=torch.device("cpu"))
    (tmp_path / "empty").mkdir()
    with pytest.raises(BaseModelError, match="not a transformers checkpoint \\(no config.json\\)"):
        base_model(tmp_path / "empty", _cfg(tmp_path / "empty"), device=torch.device("cpu"))
