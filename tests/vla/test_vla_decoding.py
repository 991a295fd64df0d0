import pytest
import torch

from aerialvla.kernel.actions import action_text, parse_action_text
from aerialvla.kernel.prompt import build_prompt
from aerialvla.vla.decoding import ActionGrammar, complete, greedy_actions, token_surfaces, valid_prefix
from aerialvla.vla.model import compact_model, image_inputs
from aerialvla.vla.tokenizer import ExampleEncoder, build_tokenizer
from aerialvla.vla.training_config import resolve

PROMPTS = [build_prompt("forward-right", "a red car"), build_prompt("to your left", "the big blue truck near the tree"),
           build_prompt("", "a dog")]


@pytest.mark.parametrize("text, ok", [
    ("", True), ("9", True), ("98", True), ("99", False), ("0", True), ("00 ", True), ("00 4", True),
    ("00 49 49", True), ("00 49 49 ", True), ("00 49 49 LA", True), ("00 49 49 LAND", True),
    ("00 49 49 LANDX", False), ("00 49 49LAND", False), (" 0", False), ("0a", False), ("00  ", False),
    ("12 99", False), ("12 34 99", False), ("12 34 98 L", True), ("12 34 56 LAN D", False),
])
def test_valid_prefix_boundaries(text, ok):
    assert valid_prefix(text) is ok


def test_complete_texts_are_exactly_what_the_codec_writes():
    assert complete("00 49 49") and complete("98 00 12 LAND")
    assert not complete("00 49 4") and not complete("00 49 49 ") and not complete("00 49 49 LAN")


def _tiny():
    tok = build_tokenizer(PROMPTS)
    model, _ = compact_model(resolve({"lm_hidden": 32, "lm_layers": 1, "lm_heads": 2, "lm_intermediate": 64}), tok)
    return tok, model.eval()


def test_surfaces_and_allowed_masks_per_state():
    tok, model = _tiny()
    g = ActionGrammar(tok, model.config.text_config.vocab_size)
    surf = token_surfaces(tok)
    ids = {s: t for t, s in enumerate(surf) if s is not None}
    assert set(ids) == {" ", " LAND", *"0123456789"}

    def allowed(text):
        return {surf[t] if t != tok.eos_token_id else "</s>" for t in torch.nonzero(g.allowed(text)).flatten().tolist()}

    digits = set("0123456789")
    assert allowed("") == digits
    assert allowed("9") == digits - {"9"}
    assert allowed("1") == digits
    assert allowed("12") == {" "}
    assert allowed("12 9") == digits - {"9"}
    # " " alone could start " LAND", but no token spells "LAND" without its space: not finishable.
    assert allowed("12 34 56") == {"</s>", " LAND"}
    assert allowed("12 34 56 LAND") == {"</s>"}


def test_greedy_output_always_parses_even_when_the_model_prefers_other_tokens():
    tok, model = _tiny()
    with torch.no_grad():  # make the head prefer words and the unknown token over any action piece
        model.lm_head.weight.zero_()
        model.lm_head.weight[tok.convert_tokens_to_ids("<unk>")] = 1.0
        model.lm_head.weight[tok.convert_tokens_to_ids("▁the")] = 0.5
    enc = ExampleEncoder(tok, model.config.image_token_id, model.config.image_seq_length)
    g = ActionGrammar(tok, model.config.text_config.vocab_size)
    feats = torch.randn(3, 49, 1280).to(torch.float16)
    out = greedy_actions(model, [enc.prompt_ids(p) for p in PROMPTS], image_inputs(model, features=feats), g, tok.pad_token_id)
    for text in out:
        bins, land = parse_action_text(text)
        assert bins is not None and action_text(bins, land) == text


def test_batched_decoding_equals_one_by_one_and_transformers_generate():
    tok, model = _tiny()
    torch.manual_seed(3)
    with torch.no_grad():
        model.lm_head.weight.normal_(0.0, 2.0)  # an informative random head: outputs differ per prompt
    enc = ExampleEncoder(tok, model.config.image_token_id, model.config.image_seq_length)
    g = ActionGrammar(tok, model.config.text_config.vocab_size)
    feats = torch.randn(3, 49, 1280).to(torch.float16)
    prompts = [enc.prompt_ids(p) for p in PROMPTS]
    assert len({len(p) for p in prompts}) == 3  # left padding is exercised
    batched = greedy_actions(model, prompts, image_inputs(model, features=feats), g, tok.pad_token_id)
    for i, p in enumerate(prompts):
        single = greedy_actions(model, [p], image_inputs(model, features=feats[i:i + 1]), g, tok.pad_token_id)
        assert single == [batched[i]]
        ids = torch.tensor([p])

        def allowed_fn(_, seq, n=len(p)):
            text = "".join(g.surfaces[t] for t in seq[n:].tolist())
            return torch.nonzero(g.allowed(text)).flatten().tolist()

        gen = model.generate(input_ids=ids, attention_mask=torch.ones_like(ids), **image_inputs(model, features=feats[i:i + 1]),
                             max_new_tokens=g.max_tokens(), do_sample=False, prefix_allowed_tokens_fn=allowed_fn,
                             eos_token_id=tok.eos_token_id, pad_token_id=tok.pad_token_id)
        assert tok.decode(gen[0, len(p):], skip_special_tokens=True) == batched[i]
