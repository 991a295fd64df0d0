import torch

from aerialvla.kernel.prompt import build_prompt
from aerialvla.vla.model import compact_model, freeze_for_training, image_inputs
from aerialvla.vla.tokenizer import ExampleEncoder, build_tokenizer
from aerialvla.vla.tower import imagenet_state_dict
from aerialvla.vla.training_config import resolve

PROMPT = build_prompt("forward-left", "a red car")
SMALL = {"lm_hidden": 32, "lm_layers": 1, "lm_heads": 2, "lm_intermediate": 64}


def test_fresh_compact_model_starts_from_the_wheels_imagenet_weights_and_freezes_them():
    tok = build_tokenizer([PROMPT])
    cfg = resolve(SMALL)
    model, pre = compact_model(cfg, tok)
    state = model.model.vision_tower.backbone.state_dict()
    wheel = imagenet_state_dict()
    assert set(state) == set(wheel)
    assert all(torch.equal(state[k], wheel[k]) for k in wheel)
    freeze_for_training(model, cfg)
    frozen = {n for n, p in model.named_parameters() if not p.requires_grad}
    assert frozen == {f"model.vision_tower.backbone.{k}" for k, v in model.model.vision_tower.backbone.named_parameters()}
    assert {n for n, p in model.named_parameters() if p.requires_grad} >= {
        "model.vision_tower.norm.weight", "model.vision_tower.position_embedding", "model.multi_modal_projector.linear_1.weight",
        "lm_head.weight"}
    model.train()
    assert not model.model.vision_tower.backbone.training and model.model.vision_tower.norm.training
    assert (pre.size, pre.mean, pre.std) == (224, (0.5, 0.5, 0.5), (0.5, 0.5, 0.5))


def test_cached_feature_path_equals_llavas_own_pixel_path():
    tok = build_tokenizer([PROMPT])
    model, _ = compact_model(resolve(SMALL), tok)
    model.eval()
    enc = ExampleEncoder(tok, model.config.image_token_id, model.config.image_seq_length)
    ids = torch.tensor([enc.prompt_ids(PROMPT)])
    px = torch.rand(1, 3, 224, 224) * 2 - 1
    with torch.no_grad():
        feats = model.model.vision_tower.backbone_features(px)
        assert feats.shape == (1, 49, 1280) and feats.dtype == torch.float16
        a = model(input_ids=ids, **image_inputs(model, pixel_values=px)).logits
        b = model(input_ids=ids, **image_inputs(model, features=feats)).logits
    assert torch.equal(a, b)


def test_compact_model_saves_and_loads_like_any_transformers_model(tmp_path):
    from transformers import LlavaForConditionalGeneration

    tok = build_tokenizer([PROMPT])
    model, _ = compact_model(resolve({**SMALL, "tower_feature": "blocks"}), tok)
    model.eval().save_pretrained(tmp_path)
    again = LlavaForConditionalGeneration.from_pretrained(tmp_path).eval()
    enc = ExampleEncoder(tok, model.config.image_token_id, model.config.image_seq_length)
    ids = torch.tensor([enc.prompt_ids(PROMPT)])
    px = torch.rand(1, 3, 224, 224)
    with torch.no_grad():
        assert model.model.vision_tower.backbone_features(px).shape == (1, 49, 320)
        assert torch.equal(model(input_ids=ids, pixel_values=px).logits, again(input_ids=ids, pixel_values=px).logits)
