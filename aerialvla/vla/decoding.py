"""Constrained greedy decoding: at every step only the tokens that keep the output a prefix of a
valid action text ("NN NN NN" or "NN NN NN LAND", each number 00..98) and from which such a text
can still be finished, so every output parses with `aerialvla.actions.parse_action_text`.

The grammar works on the text tokens spell, for any tokenizer: each token's surface string is
what it adds when decoded after the prompt's last tokens. Allowed-token masks are cached per
grammar state (position, whether a pending tens digit is 9, the LAND letters so far), so a step
costs one forward pass (with the KV cache) and one table look-up per row.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from transformers import PreTrainedTokenizerBase

from aerialvla.actions import LAND_TEXT, N_BINS

_TEMPLATE = "dd dd dd"
_ALPHABET = set("0123456789 " + LAND_TEXT)
_UNITS = (1, 4, 7)  # template positions of a number's second digit
_MAX_TENS = str((N_BINS - 1) // 10)  # "9": a number starting with it must end <= 8
_MAX_UNITS = str((N_BINS - 1) % 10)


def valid_prefix(text: str) -> bool:
    for i, ch in enumerate(text[:len(_TEMPLATE)]):
        if _TEMPLATE[i] == "d":
            if not ch.isdigit() or (i in _UNITS and text[i - 1] == _MAX_TENS and ch > _MAX_UNITS):
                return False
        elif ch != " ":
            return False
    return LAND_TEXT.startswith(text[len(_TEMPLATE):])


def complete(text: str) -> bool:
    return valid_prefix(text) and (len(text) == len(_TEMPLATE) or text[len(_TEMPLATE):] == LAND_TEXT)


def _state(text: str) -> tuple[int, bool, str]:
    """What decides which continuations of a valid prefix are valid."""
    n = len(text)
    return n, n > 0 and text[-1] == _MAX_TENS and n - 1 in (0, 3, 6), text[len(_TEMPLATE):]


def token_surfaces(tokenizer: PreTrainedTokenizerBase) -> list[str | None]:
    """Per token id, the text it adds after "Action: " (None for special tokens and for tokens
    that cannot occur in an action text)."""
    anchor = tokenizer("Action: ", add_special_tokens=False).input_ids
    head = tokenizer.decode(anchor, skip_special_tokens=False, clean_up_tokenization_spaces=False)
    special = set(tokenizer.all_special_ids)
    out: list[str | None] = []
    for t in range(len(tokenizer)):
        text = None
        if t not in special:
            full = tokenizer.decode(anchor + [t], skip_special_tokens=False, clean_up_tokenization_spaces=False)
            if full.startswith(head):
                text = full[len(head):]
        out.append(text if text and set(text) <= _ALPHABET else None)
    return out


class ActionGrammar:
    """Allowed next tokens for a partial action text, as a boolean mask over the vocabulary."""

    def __init__(self, tokenizer: PreTrainedTokenizerBase, vocab_size: int | None = None) -> None:
        self.surfaces = token_surfaces(tokenizer)
        self.vocab_size = vocab_size or len(self.surfaces)
        self.eos = tokenizer.eos_token_id
        self.candidates = [(t, s) for t, s in enumerate(self.surfaces) if s is not None]
        self._masks: dict[tuple[int, bool, str], torch.Tensor] = {}
        self._finishable: dict[tuple[int, bool, str], bool] = {}
        self._only: dict[tuple[int, bool, str], int | None] = {}
        if not self.finishable(""):
            raise ValueError("the tokenizer cannot spell an action text (no digit or space tokens)")

    def finishable(self, text: str) -> bool:
        """A valid prefix from which the candidate tokens can reach a complete action text."""
        key = _state(text)
        if key not in self._finishable:
            self._finishable[key] = False  # guards the recursion; the grammar only ever grows the text
            self._finishable[key] = complete(text) or any(
                valid_prefix(text + s) and self.finishable(text + s) for _, s in self.candidates)
        return self._finishable[key]

    def allowed(self, text: str) -> torch.Tensor:
        key = _state(text)
        mask = self._masks.get(key)
        if mask is None:
            mask = torch.zeros(self.vocab_size, dtype=torch.bool)
            for t, s in self.candidates:
                if valid_prefix(text + s) and self.finishable(text + s):
                    mask[t] = True
            if complete(text):
                mask[self.eos] = True
            self._masks[key] = mask
        return mask

    def only(self, text: str) -> int | None:
        """The one token allowed after `text`, or None when there are several."""
        key = _state(text)
        if key not in self._only:
            idx = torch.nonzero(self.allowed(text)).flatten()
            self._only[key] = int(idx[0]) if len(idx) == 1 else None
        return self._only[key]

    def max_tokens(self) -> int:
        """An upper bound on the tokens of a complete text plus end-of-sequence."""
        return len(_TEMPLATE) + len(LAND_TEXT) + 1


@torch.inference_mode()
def greedy_actions(model: Any, prompts: Sequence[Sequence[int]], images: dict[str, Any], grammar: ActionGrammar,
                   pad_id: int) -> list[str]:
    """Constrained greedy decoding of a batch (prompts left-padded, positions counted from each
    prompt's first token, one KV cache); `images` are the forward's image arguments for the batch.

    A token the grammar forces (the only one allowed, for every row still writing: the spaces
    between numbers) needs no forward pass of its own: it goes into the cache together with the
    token before it, and a row whose only continuation is end-of-sequence is finished at once."""
    device = next(model.parameters()).device
    n = max(len(p) for p in prompts)
    ids = torch.full((len(prompts), n), pad_id, dtype=torch.long)
    mask = torch.zeros((len(prompts), n), dtype=torch.long)
    for i, p in enumerate(prompts):
        ids[i, n - len(p):] = torch.tensor(p, dtype=torch.long)
        mask[i, n - len(p):] = 1
    ids, mask = ids.to(device), mask.to(device)
    positions = (mask.cumsum(-1) - 1).clamp(min=0)
    out = model(input_ids=ids, attention_mask=mask, position_ids=positions, use_cache=True, logits_to_keep=1, **images)
    texts = [""] * len(prompts)
    done = [False] * len(prompts)
    rows = range(len(prompts))

    def take(column: list[int]) -> None:
        for i in rows:
            if done[i]:
                continue
            if column[i] == grammar.eos:
                done[i] = True
            else:
                texts[i] += grammar.surfaces[column[i]]  # type: ignore[operator]

    for _ in range(grammar.max_tokens()):
        logits = out.logits[:, -1].float()
        allowed = torch.stack([grammar.allowed(t) for t in texts]).to(device)
        column = logits.masked_fill(~allowed[:, :logits.shape[-1]], float("-inf")).argmax(-1).tolist()
        take(column)
        feed = [column]
        while True:  # forced tokens ride along with the next forward pass
            forced = {i: grammar.only(texts[i]) for i in rows if not done[i]}
            for i, t in forced.items():
                if t == grammar.eos:
                    done[i] = True
            active = [i for i in forced if not done[i]]
            if not active or any(forced[i] is None for i in active):
                break
            column = [forced[i] if i in active else pad_id for i in rows]  # type: ignore[misc]
            take(column)
            feed.append(column)
        if all(done):
            break
        step = torch.tensor(feed, dtype=torch.long, device=device).T
        mask = torch.cat([mask, mask.new_ones(step.shape)], dim=1)
        positions = positions[:, -1:] + torch.arange(1, step.shape[1] + 1, device=device)
        out = model(input_ids=step, attention_mask=mask, position_ids=positions, cache=out.cache,
                    use_cache=True, logits_to_keep=1)
    return texts
