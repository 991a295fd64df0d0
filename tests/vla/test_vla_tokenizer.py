import numpy as np
import pytest
from transformers import AutoTokenizer

from aerialvla.kernel.prompt import build_prompt
from aerialvla.vla.tokenizer import ACTION_PIECES, SPECIAL_TOKENS, ExampleEncoder, TokenizerError, build_tokenizer

PROMPTS = [build_prompt("forward-right", "a red car by the kiosk"), build_prompt("", "the blue truck"),
           build_prompt("to your left rear", "a red car")]


def test_vocabulary_is_specials_then_action_pieces_then_sorted_words_whatever_the_order():
    a = build_tokenizer(PROMPTS)
    b = build_tokenizer(list(reversed(PROMPTS)) + PROMPTS)
    assert a.get_vocab() == b.get_vocab()
    tokens = a.convert_ids_to_tokens(list(range(len(a))))
    assert tokens[:5] == list(SPECIAL_TOKENS)
    assert tokens[5:17] == ["▁", *"0123456789", "▁LAND"] == list(ACTION_PIECES)
    words = tokens[17:]
    assert words == sorted(words) and "▁kiosk" in words and "▁rear" in words and "Action" in words


def test_digits_are_single_tokens_as_llama_splits_them():
    tok = build_tokenizer(PROMPTS)
    ids = tok("76 58 54 LAND", add_special_tokens=False).input_ids
    assert tok.convert_ids_to_tokens(ids) == ["7", "6", "▁", "5", "8", "▁", "5", "4", "▁LAND"]
    assert tok.decode(ids) == "76 58 54 LAND"
    assert tok.convert_ids_to_tokens(tok("00 49 49", add_special_tokens=False).input_ids) == \
        ["0", "0", "▁", "4", "9", "▁", "4", "9"]


def test_prompt_gets_bos_and_unknown_words_become_unk():
    tok = build_tokenizer(PROMPTS)
    ids = tok(build_prompt("forward-right", "a green zebra")).input_ids
    toks = tok.convert_ids_to_tokens(ids)
    assert toks[:3] == ["<s>", "<image>", "\n"]
    assert toks[-3:] == ["Action", ":", "▁"]
    assert toks.count("<unk>") == 2  # green, zebra


def test_saves_and_reloads_with_autotokenizer(tmp_path):
    tok = build_tokenizer(PROMPTS)
    tok.save_pretrained(tmp_path)
    again = AutoTokenizer.from_pretrained(tmp_path)
    for text in PROMPTS + ["12 34 56 LAND"]:
        assert again(text).input_ids == tok(text).input_ids
    assert (again.bos_token, again.eos_token, again.pad_token) == ("<s>", "</s>", "<pad>")


def test_example_labels_are_the_action_tokens_then_eos_and_the_yaw_digits_are_marked():
    tok = build_tokenizer(PROMPTS)
    image = tok.convert_tokens_to_ids("<image>")
    enc = ExampleEncoder(tok, image, 5)
    e = enc.encode(PROMPTS[0], "76 58 54")
    raw = tok(PROMPTS[0]).input_ids
    assert e.n_prompt == len(raw) - 1 + 5  # the one <image> became five
    assert list(e.ids[:e.n_prompt]) == enc.prompt_ids(PROMPTS[0])
    assert int((e.ids == image).sum()) == 5 and e.ids[1:6].tolist() == [image] * 5
    assert tok.convert_ids_to_tokens(e.ids[e.n_prompt:].tolist()) == ["7", "6", "▁", "5", "8", "▁", "5", "4", "</s>"]
    assert e.dpsi.tolist() == [False] * 6 + [True, True, False]
    land = enc.encode(PROMPTS[1], "00 49 49 LAND")
    assert tok.convert_ids_to_tokens(land.ids[land.n_prompt:].tolist())[-2:] == ["▁LAND", "</s>"]
    assert land.dpsi.tolist() == [False] * 6 + [True, True, False, False]
    assert np.array_equal(enc.encode(PROMPTS[0], "76 58 54").ids, e.ids)


def test_encoder_refuses_a_tokenizer_without_the_models_image_token():
    tok = build_tokenizer(PROMPTS)
    with pytest.raises(TokenizerError, match="not the model's image token id 99"):
        ExampleEncoder(tok, 99, 5)
    enc = ExampleEncoder(tok, tok.convert_tokens_to_ids("<image>"), 5)
    with pytest.raises(TokenizerError, match="exactly one <image>"):
        enc.prompt_ids("Fly and find the target. a car\nAction: ")
