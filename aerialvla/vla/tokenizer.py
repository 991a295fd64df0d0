"""Tokens: the compact model's offline tokenizer, and how a shard row becomes a training example.

The compact tokenizer is a word-level vocabulary built from the training prompts (no download,
no hub): every digit is its own token and a space before a digit is its own token "▁", as
Llama-2's tokenizer splits numbers, so "76 58 54" is the eight tokens 7 6 ▁ 5 8 ▁ 5 4 and
" LAND" is the one token "▁LAND". Words the training prompts never held (an unseen object's
description) become <unk>. It saves and reloads with `AutoTokenizer`.

`ExampleEncoder` works with any tokenizer (the compact one, or a base checkpoint's own): the
prompt is tokenized alone, exactly as the policy tokenizes it at run time; the label tokens are
what tokenizing prompt + action text adds after the prompt's tokens, then end-of-sequence.
The single `<image>` token is expanded to the tower's number of image tokens, as the Llava
processor does.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from tokenizers import Regex, Tokenizer, decoders, models, normalizers, pre_tokenizers, processors
from transformers import PreTrainedTokenizerBase, PreTrainedTokenizerFast

from aerialvla.kernel.actions import LAND_TEXT
from aerialvla.kernel.errors import AerialVLAError
from aerialvla.kernel.prompt import IMAGE_TOKEN

PAD, BOS, EOS, UNK = "<pad>", "<s>", "</s>", "<unk>"
SPECIAL_TOKENS = (PAD, BOS, EOS, UNK, IMAGE_TOKEN)
SPACE = "▁"
# A word with its leading space, a single digit, a lone space, a newline, or one other character.
_PIECES = Regex(r"▁?[A-Za-z]+|\d|▁|\n|[^A-Za-z\d▁\n]")
# Every action text is written with these, whatever prompts the vocabulary was built from.
ACTION_PIECES = (SPACE, *"0123456789", SPACE + LAND_TEXT.strip())
DPSI_CHARS = (6, 8)  # "dx dz dpsi": the yaw bin's two digits sit at characters 6 and 7


class TokenizerError(AerialVLAError, ValueError):
    """A tokenizer cannot encode the prompt format (no <image> token, unstable prompt boundary)."""


def _backend(vocab: dict[str, int]) -> Tokenizer:
    tok = Tokenizer(models.WordLevel(vocab, unk_token=UNK))
    tok.normalizer = normalizers.Replace(" ", SPACE)
    tok.pre_tokenizer = pre_tokenizers.Split(_PIECES, behavior="isolated")
    tok.decoder = decoders.Sequence([decoders.Replace(SPACE, " "), decoders.Fuse()])
    tok.post_processor = processors.TemplateProcessing(single=f"{BOS} $A", special_tokens=[(BOS, vocab[BOS])])
    tok.add_special_tokens(list(SPECIAL_TOKENS))
    return tok


@lru_cache(maxsize=1)
def _splitter() -> Tokenizer:
    return _backend({t: i for i, t in enumerate(SPECIAL_TOKENS)})


def pieces(text: str) -> list[str]:
    """The word pieces the compact tokenizer splits `text` into (special tokens not recognised)."""
    probe = _splitter()
    normal = probe.normalizer.normalize_str(text)
    return [p for p, _ in probe.pre_tokenizer.pre_tokenize_str(normal)]


def build_tokenizer(texts: Iterable[str]) -> PreTrainedTokenizerFast:
    """The compact tokenizer: special tokens, the action pieces, then every other piece of `texts`
    in sorted order (the same texts in any order give the same ids)."""
    seen: set[str] = set()
    for text in texts:
        for part in text.split(IMAGE_TOKEN):
            seen.update(pieces(part))
    order = [*SPECIAL_TOKENS, *ACTION_PIECES]
    order += sorted(seen - set(order))
    vocab = {t: i for i, t in enumerate(order)}
    return PreTrainedTokenizerFast(tokenizer_object=_backend(vocab), bos_token=BOS, eos_token=EOS, pad_token=PAD,
                                   unk_token=UNK, extra_special_tokens={"image_token": IMAGE_TOKEN})


@dataclass(frozen=True)
class Example:
    """One training example: token ids, where the labels start, and which label tokens carry the yaw bin."""

    ids: np.ndarray  # int64 (L,): prompt with the image tokens expanded, action tokens, end-of-sequence
    n_prompt: int  # ids[n_prompt:] are the labels
    dpsi: np.ndarray  # bool (L - n_prompt,): label tokens that write the dpsi digits


class ExampleEncoder:
    """Prompt and action text to token ids, for the model's tokenizer and image-token count.

    Prompts repeat (hints times descriptions), so their encodings are cached."""

    def __init__(self, tokenizer: PreTrainedTokenizerBase, image_token_id: int, image_tokens: int) -> None:
        if tokenizer.convert_tokens_to_ids(IMAGE_TOKEN) != image_token_id:
            raise TokenizerError(f"the tokenizer's {IMAGE_TOKEN} token is not the model's image token id {image_token_id}")
        if tokenizer.eos_token_id is None:
            raise TokenizerError("the tokenizer has no end-of-sequence token")
        self.tokenizer = tokenizer
        self.image_token_id = image_token_id
        self.image_tokens = image_tokens
        self._prompts: dict[str, list[int]] = {}

    def _raw_prompt(self, prompt: str) -> list[int]:
        ids = self._prompts.get(prompt)
        if ids is None:
            ids = list(self.tokenizer(prompt).input_ids)
            if ids.count(self.image_token_id) != 1:
                raise TokenizerError(f"prompt {prompt!r} must hold exactly one {IMAGE_TOKEN}")
            self._prompts[prompt] = ids
        return ids

    def _expand(self, ids: list[int]) -> list[int]:
        i = ids.index(self.image_token_id)
        return ids[:i] + [self.image_token_id] * self.image_tokens + ids[i + 1:]

    def prompt_ids(self, prompt: str) -> list[int]:
        """What the model is given before it writes the action, image tokens expanded."""
        return self._expand(self._raw_prompt(prompt))

    def encode(self, prompt: str, action: str) -> Example:
        raw = self._raw_prompt(prompt)
        enc = self.tokenizer(prompt + action, return_offsets_mapping=True)
        full, offsets = list(enc.input_ids), enc.offset_mapping
        if full[:len(raw)] != raw:
            raise TokenizerError(f"tokenizing the action text changes the prompt's tokens ({prompt[-20:]!r} + {action!r})")
        start = len(prompt)
        labels = full[len(raw):] + [self.tokenizer.eos_token_id]
        lo, hi = start + DPSI_CHARS[0], start + DPSI_CHARS[1]
        dpsi = [a < hi and b > lo for a, b in offsets[len(raw):]] + [False]
        ids = self._expand(raw) + labels
        return Example(np.asarray(ids, dtype=np.int64), len(ids) - len(labels), np.asarray(dpsi, dtype=bool))
