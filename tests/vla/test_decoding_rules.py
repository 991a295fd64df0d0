import json
import math
import shutil

import numpy as np
import pytest
import torch
from tokenizers import Tokenizer, decoders, models, pre_tokenizers, trainers
from transformers import PreTrainedTokenizerFast

from aerialvla.eval.evaluate import spec_options
from aerialvla.eval.registry import load_policy
from aerialvla.formats.inputs import InputSettings
from aerialvla.kernel.actions import action_text, parse_action_text
from aerialvla.kernel.errors import ConfigError
from aerialvla.kernel.hints import HINTS
from aerialvla.kernel.mosaic import mosaic_jpeg
from aerialvla.kernel.prompt import build_prompt
from aerialvla.policy import CheckpointError, Observation
from aerialvla.vla.checkpoint import load_checkpoint_policy, save_checkpoint
from aerialvla.vla.decoding import (
    DECODE_RULES,
    DEFAULT_DECODE,
    ActionGrammar,
    bin_decoding,
    choose_bins,
    decode_actions,
    greedy_actions,
)
from aerialvla.vla.model import compact_model, image_inputs
from aerialvla.vla.tokenizer import ExampleEncoder, build_tokenizer
from aerialvla.vla.training_config import resolve

PROMPTS = [build_prompt(h, d) for h in HINTS[:4] for d in ("a red car", "the big blue truck near the tree")]
TINY = {"lm_hidden": 32, "lm_layers": 1, "lm_heads": 2, "lm_intermediate": 64}


def _tiny(seed: int = 0):
    """A tiny compact model, randomised (seeded) so that its outputs depend on the prompt, the image
    and the digits before; the project tokenizer; the grammar."""
    tok = build_tokenizer(PROMPTS)
    model, _ = compact_model(resolve(TINY), tok)
    torch.manual_seed(seed)
    with torch.no_grad():
        for p in model.model.language_model.parameters():
            if p.dim() == 2:
                p.normal_(0.0, 0.3)
        for p in model.model.multi_modal_projector.parameters():
            p.normal_(0.0, 0.2)
        model.lm_head.weight.normal_(0.0, 1.0)
    enc = ExampleEncoder(tok, model.config.image_token_id, model.config.image_seq_length)
    return tok, model.eval(), enc, ActionGrammar(tok, model.config.text_config.vocab_size)


def _feats(n: int, seed: int = 0) -> torch.Tensor:
    return torch.randn(n, 49, 1280, generator=torch.Generator().manual_seed(seed)).to(torch.float16)


@torch.no_grad()
def _brute_force_bins(model, prompt, feats, context, digits):
    """P of every bin after prompt + context: each full two-digit continuation scored by a plain
    forward pass (no cache), each digit's softmax over the digit tokens, renormalised over 0..98."""
    rows = [prompt + context + [digits[a], digits[b]] for a in range(10) for b in range(10) if 10 * a + b < 99]
    ids = torch.tensor(rows)
    logits = model(input_ids=ids, attention_mask=torch.ones_like(ids), use_cache=False,
                   **image_inputs(model, features=feats.expand(len(rows), -1, -1))).logits
    lp = torch.log_softmax(logits[:, -3:-1].double()[..., digits], -1)  # the predictions of a and of b
    p = torch.tensor([lp[k, 0, r[-2] - digits[0]] + lp[k, 1, r[-1] - digits[0]] for k, r in enumerate(rows)]).exp()
    return (p / p.sum()).numpy()


def test_exact_distributions_equal_brute_force_for_every_axis_and_land():
    tok, model, enc, g = _tiny(seed=1)
    digits, space = g.digit_tokens("median")
    assert digits == list(range(digits[0], digits[0] + 10))  # the brute force reads a digit as its offset
    land_id = tok.convert_tokens_to_ids("▁LAND")
    prompts = [enc.prompt_ids(p) for p in PROMPTS[:3]]
    assert len({len(p) for p in prompts}) > 1  # left padding is exercised
    feats = _feats(3)
    out = bin_decoding(model, prompts, image_inputs(model, features=feats), g, tok.pad_token_id, "median")
    assert out.bins.shape == (3, 3, 99) and out.land.shape == (3,)
    np.testing.assert_allclose(out.bins.sum(-1), 1.0, atol=1e-12)
    for i, p in enumerate(prompts):
        bins, land = parse_action_text(out.texts[i])
        text_ids = [g.spelling[c] for c in action_text(bins, False)]
        for axis in range(3):
            want = _brute_force_bins(model, p, feats[i:i + 1], text_ids[:3 * axis], digits)
            np.testing.assert_allclose(out.bins[i, axis], want, atol=1e-5)
        ids = torch.tensor([p + text_ids])
        with torch.no_grad():
            last = model(input_ids=ids, use_cache=False, **image_inputs(model, features=feats[i:i + 1])).logits[0, -1]
        p_land = torch.softmax(last[[tok.eos_token_id, land_id]].double(), -1)[1].item()
        assert out.land[i] == pytest.approx(p_land, abs=1e-5) and land == (p_land > 0.5)
        single = bin_decoding(model, [p], image_inputs(model, features=feats[i:i + 1]), g, tok.pad_token_id, "median")
        assert single.texts == [out.texts[i]]
        np.testing.assert_allclose(single.bins[0], out.bins[i], atol=1e-5)
    assert space == tok.convert_tokens_to_ids("▁")


def _spread() -> np.ndarray:
    """0.3 at bin 0 (hovering), 0.7 spread evenly over the moving bins 30..60."""
    p = np.zeros(99)
    p[0] = 0.3
    p[30:61] = 0.7 / 31
    return p


def test_mode_median_and_mean_by_hand():
    p = _spread()
    # mode: bin 0 (0.3 > 0.7 / 31); median: 0.3 + 9 x 0.7/31 = 0.503 is the first cumulative >= 1/2 (bin 38)
    assert int(choose_bins(p, "mode")) == 0 and int(choose_bins(p, "median")) == 38
    half = np.zeros(99)
    half[[0, 42]] = [0.25, 0.75]  # expected bin 31.5 exactly (dyadic): a half rounds up
    below = np.zeros(99)
    below[[31, 32]] = [0.51, 0.49]  # expected bin 31.49: rounds down
    assert int(choose_bins(half, "mean")) == 32 and int(choose_bins(below, "mean")) == 31
    assert int(choose_bins(half, "median")) == 42 and int(choose_bins(half, "mode")) == 42
    tie = np.zeros(99)
    tie[[10, 70]] = 0.5
    assert int(choose_bins(tie, "mode")) == 10  # the lowest of equal maxima
    assert int(choose_bins(tie, "median")) == 10  # cumulative exactly 1/2 at bin 10
    batch = np.stack([p, tie, np.full(99, 1 / 99)])
    assert choose_bins(batch, "median").tolist() == [38, 10, 49] and choose_bins(batch, "mode").tolist() == [0, 10, 0]
    assert choose_bins(batch, "mean").tolist()[1:] == [40, 49]
    with pytest.raises(ValueError, match="mode, median, mean"):
        choose_bins(p, "greedy")


def _set_digit_model(land_p: float):
    """A model whose next-token logits depend on the current token only (attention and MLP outputs
    zeroed, each action token's embedding a basis vector): after the space, P(tens digit) puts 0.3
    on 0 and 0.7 spread over 3..6 as `_spread` does; after tens 0 or 6 the units digit is 0, after
    3..5 uniform; after any digit LAND has probability `land_p` against end-of-sequence."""
    tok, model, enc, g = _tiny()
    digits, space = g.digit_tokens("median")
    land_id = tok.convert_tokens_to_ids("▁LAND")
    lm = model.model.language_model
    d = model.config.text_config.hidden_size
    tens = np.full(10, -30.0)
    tens[0], tens[[3, 4, 5]], tens[6] = math.log(0.3), math.log(0.7 * 10 / 31), math.log(0.7 / 31)
    with torch.no_grad():
        for layer in lm.layers:
            layer.self_attn.o_proj.weight.zero_()
            layer.mlp.down_proj.weight.zero_()
        emb = model.get_input_embeddings().weight
        head = model.lm_head.weight
        head.zero_()
        for k, t in enumerate([space, *digits]):
            emb[t] = 0.0
            emb[t, k] = 1.0
        scale = math.sqrt(1 / d + model.config.text_config.rms_norm_eps)  # undoes the norm exactly
        head[digits, 0] = torch.tensor(tens, dtype=head.dtype) * scale
        for a in range(10):
            units = np.zeros(10) if a in (3, 4, 5) else np.where(np.arange(10) == 0, 0.0, -30.0)
            head[digits, 1 + a] = torch.tensor(units, dtype=head.dtype) * scale
            head[land_id, 1 + a] = math.log(land_p / (1 - land_p)) * scale
    return tok, model, enc, g


@pytest.mark.parametrize("land_p", [0.4, 0.6])
def test_median_moves_where_greedy_writes_0x(land_p):
    tok, model, enc, g = _set_digit_model(land_p)
    prompt = [enc.prompt_ids(PROMPTS[0])]
    assert prompt[0][-1] == tok.convert_tokens_to_ids("▁")  # the prompt ends with the space the head reads
    images = image_inputs(model, features=_feats(1))
    land = " LAND" if land_p > 0.5 else ""
    assert greedy_actions(model, prompt, images, g, tok.pad_token_id) == ["00 00 00" + land]
    assert decode_actions(model, prompt, images, g, tok.pad_token_id, "mode") == ["00 00 00" + land]
    out = bin_decoding(model, prompt, images, g, tok.pad_token_id, "median")
    assert out.texts == ["38 38 38" + land]
    np.testing.assert_allclose(out.bins[0], np.stack([_spread()] * 3), atol=1e-6)
    assert out.land[0] == pytest.approx(land_p, abs=1e-6)


def test_every_rule_writes_valid_text_and_greedy_is_greedy_actions():
    texts: dict[str, list[str]] = {rule: [] for rule in DECODE_RULES}
    for seed in range(3):
        tok, model, enc, g = _tiny(seed=seed)
        prompts = [enc.prompt_ids(p) for p in PROMPTS]
        images = image_inputs(model, features=_feats(len(prompts), seed))
        for rule in DECODE_RULES:
            out = decode_actions(model, prompts, images, g, tok.pad_token_id, rule)
            for text in out:
                bins, land = parse_action_text(text)
                assert bins is not None and action_text(bins, land) == text
            texts[rule] += out
        assert texts["greedy"][-len(prompts):] == greedy_actions(model, prompts, images, g, tok.pad_token_id)
    every = sum(texts.values(), [])
    assert any(t.endswith("LAND") for t in every) and not all(t.endswith("LAND") for t in every)
    assert texts["median"] != texts["greedy"]  # the models are informative enough to tell the rules apart
    with pytest.raises(ValueError, match=r"unknown decode rule 'beam'; known: greedy, mode, median, mean"):
        decode_actions(model, prompts, images, g, tok.pad_token_id, "beam")


def test_bin_rules_need_single_digit_tokens():
    # A byte-level BPE trained on action texts merges digits: greedy still works on its surfaces.
    raw = Tokenizer(models.BPE(unk_token="<unk>"))
    raw.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
    raw.decoder = decoders.ByteLevel()
    texts = [f"Action: {a:02d} {b:02d} {c:02d}" for a in range(0, 99, 7) for b in range(0, 99, 11) for c in (0, 49, 98)]
    raw.train_from_iterator(texts, trainers.BpeTrainer(vocab_size=400, special_tokens=["<pad>", "<s>", "</s>", "<unk>"],
                                                       initial_alphabet=pre_tokenizers.ByteLevel.alphabet()))
    tok = PreTrainedTokenizerFast(tokenizer_object=raw, bos_token="<s>", eos_token="</s>", pad_token="<pad>",
                                  unk_token="<unk>")
    g = ActionGrammar(tok)
    assert g.spelling is None
    with pytest.raises(ValueError, match=r"decode rule 'median' needs a tokenizer that writes each digit"):
        g.digit_tokens("median")


def test_decode_rule_config():
    assert resolve({}).decode == DEFAULT_DECODE and resolve({}).to_dict()["decode"] == DEFAULT_DECODE
    assert resolve({"decode": "mode"}).identity() == resolve({"decode": "greedy"}).identity() == resolve({}).identity()
    with pytest.raises(ConfigError, match=r"unknown decode rule 'beam'; known: greedy, mode, median"):
        resolve({"decode": "beam"})


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory):
    """A tiny random compact checkpoint recording decode 'mode', and a copy from before the rule
    was recorded."""
    tok = build_tokenizer(PROMPTS)
    cfg = resolve({**TINY, "decode": "mode"})
    model, preprocess = compact_model(cfg, tok)
    root = tmp_path_factory.mktemp("decode-ckpt")
    meta = {"kind": "compact", "preset": "paper", "inputs": InputSettings.defaults("paper").record(),
            "training_config": cfg.to_dict(), "steps": 0}
    new = save_checkpoint(root / "new", model.eval(), tok, preprocess, meta)
    old = root / "old"
    shutil.copytree(new, old)
    meta = json.loads((old / "aerialvla.json").read_text())
    del meta["training_config"]["decode"]
    (old / "aerialvla.json").write_text(json.dumps(meta))
    return new, old


def test_checkpoint_policy_rule_override_and_describe(checkpoints):
    new, old = checkpoints
    assert load_policy(str(old)).describe()["decode"] == "greedy"
    policy = load_policy(str(new))
    assert policy.describe()["decode"] == "mode"
    front = np.random.default_rng(0).integers(0, 255, (256, 256, 3), dtype=np.uint8)
    obs = Observation(step=0, image_jpeg=mosaic_jpeg(front, front[::-1], size=224, mode="direct", quality=95),
                      prompt=PROMPTS[0], hint=HINTS[0])
    for rule in DECODE_RULES:
        policy.decode = rule
        bins, land = parse_action_text(policy.act(obs))
        assert bins is not None
    assert load_policy(str(old), decode="median").describe()["decode"] == "median"
    assert load_checkpoint_policy(old, preset="paper", decode="greedy").describe()["decode"] == "greedy"
    with pytest.raises(CheckpointError, match=r"^unknown decode rule 'beam'; known: greedy, mode, median, mean$"):
        load_policy(str(new), decode="beam")
    assert load_policy("hint", decode="beam").name == "hint"  # baselines ignore the rule


def test_eval_gives_decode_to_checkpoint_specs_only():
    options = {"land_rate": 0.1, "decode": "median"}
    assert spec_options("runs/train/checkpoint", options) == {"decode": "median"}
    assert spec_options("random:3", options) == {"land_rate": 0.1}
    assert spec_options("hint", options) == spec_options("expert", options) == {}
    assert spec_options("runs/train/checkpoint", {"land_rate": 0.1}) == {}
