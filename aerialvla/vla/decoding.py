"""Constrained decoding of action text ("NN NN NN" or "NN NN NN LAND", each number 00..98), so
every output parses with `aerialvla.kernel.actions.parse_action_text`. Three rules (`DECODE_RULES`):

- greedy: token by token, only the tokens that keep the output a prefix of a valid action text
  and from which such a text can still be finished. The grammar works on the text tokens spell,
  for any tokenizer: each token's surface string is what it adds when decoded after the prompt's
  last tokens. Allowed-token masks are cached per grammar state (position, whether a pending tens
  digit is 9, the LAND letters so far), so a step costs one forward pass (with the KV cache) and
  one table look-up per row.
- mode, median, mean: per axis, the model's exact distribution over the 99 bins (first digit times
  second digit given the first, all ten first digits in one batched forward), then its most
  probable bin, its median (the least expected absolute bin error) or its mean (the least
  expected squared error). Greedy commits to the tens
  digit first, so an axis whose mass is spread over many moving bins loses to a peak at 0x.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from numpy.typing import ArrayLike
from transformers import PreTrainedTokenizerBase

from aerialvla.kernel.actions import LAND_TEXT, N_BINS, action_text

DECODE_RULES = ("greedy", "mode", "median", "mean")
BIN_RULES = ("mode", "median", "mean")  # the rules that choose from each axis's exact bin distribution
# The rule a new checkpoint is flown with (`TrainConfig.decode`); one whose training config has no
# rule was trained and measured with greedy and keeps it.
DEFAULT_DECODE = "median"

_TEMPLATE = "dd dd dd"
_ALPHABET = set("0123456789 " + LAND_TEXT)
_UNITS = (1, 4, 7)  # template positions of a number's second digit
_MAX_TENS = str((N_BINS - 1) // 10)  # "9": a number starting with it must end <= 8
_MAX_UNITS = str((N_BINS - 1) % 10)
_PROBE = "01 23 45 67 89"  # every digit and the space between numbers
_MASKED_ATTENTION = ("sdpa", "eager")  # use a custom 4D attention mask as given (flash attention ignores it)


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


def single_char_tokens(tokenizer: PreTrainedTokenizerBase, surfaces: list[str | None]) -> dict[str, int] | None:
    """The token the tokenizer itself writes for each digit and for the space between numbers of an
    action text (the tokens the model was trained on), or None when it merges any of them with a
    neighbour or writes one character with several different tokens."""
    anchor = tokenizer("Action: ", add_special_tokens=False).input_ids
    ids = tokenizer("Action: " + _PROBE, add_special_tokens=False).input_ids
    tail = ids[len(anchor):]
    pairs = set(zip(_PROBE, tail))
    if ids[:len(anchor)] != anchor or [surfaces[t] for t in tail] != list(_PROBE) or len(pairs) != len(set(_PROBE)):
        return None
    return dict(pairs)


class ActionGrammar:
    """Allowed next tokens for a partial action text, as a boolean mask over the vocabulary."""

    def __init__(self, tokenizer: PreTrainedTokenizerBase, vocab_size: int | None = None) -> None:
        self.surfaces = token_surfaces(tokenizer)
        self.vocab_size = vocab_size or len(self.surfaces)
        self.eos = tokenizer.eos_token_id
        self.candidates = [(t, s) for t, s in enumerate(self.surfaces) if s is not None]
        self.spelling = single_char_tokens(tokenizer, self.surfaces)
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

    def digit_tokens(self, rule: str) -> tuple[list[int], int]:
        """(the token of each digit 0..9, the space token), which a rule scoring whole bins feeds; a
        ValueError naming the rule when the tokenizer does not write them one token each."""
        if self.spelling is None:
            raise ValueError(f"decode rule {rule!r} needs a tokenizer that writes each digit and the space between "
                             "numbers as a token of its own; this one does not (decode with 'greedy')")
        return [self.spelling[d] for d in "0123456789"], self.spelling[" "]


def _prefill(model: Any, prompts: Sequence[Sequence[int]], images: dict[str, Any],
             pad_id: int) -> tuple[Any, torch.Tensor, torch.Tensor]:
    """The forward over a batch of prompts, left-padded, positions counted from each prompt's first
    token, with its KV cache: (output, attention mask, positions)."""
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
    return out, mask, positions


@torch.inference_mode()
def greedy_actions(model: Any, prompts: Sequence[Sequence[int]], images: dict[str, Any], grammar: ActionGrammar,
                   pad_id: int) -> list[str]:
    """Constrained greedy decoding of a batch (prompts left-padded, positions counted from each
    prompt's first token, one KV cache); `images` are the forward's image arguments for the batch.

    A token the grammar forces (the only one allowed, for every row still writing: the spaces
    between numbers) needs no forward pass of its own: it goes into the cache together with the
    token before it, and a row whose only continuation is end-of-sequence is finished at once."""
    out, mask, positions = _prefill(model, prompts, images, pad_id)
    device = mask.device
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


def choose_bins(probs: ArrayLike | torch.Tensor, rule: str) -> torch.Tensor:
    """The bin `rule` picks from distributions over the bins (the last axis): mode the most probable
    (the lowest of a tie), median the lowest bin whose cumulative probability reaches 1/2, mean the
    expected bin rounded to the nearest (halves up): the least expected squared bin error."""
    p = torch.as_tensor(probs)
    if rule == "mode":
        return p.argmax(-1)
    if rule == "median":
        return (p.cumsum(-1) >= 0.5).int().argmax(-1)  # argmax returns the first of equal maxima
    if rule == "mean":
        bins = torch.arange(p.shape[-1], dtype=p.dtype, device=p.device)
        return torch.floor((p * bins).sum(-1) / p.sum(-1) + 0.5).long()
    raise ValueError(f"rule must be one of {', '.join(BIN_RULES)}, got {rule!r}")


@dataclass(frozen=True)
class BinDecoding:
    texts: list[str]
    bins: np.ndarray  # float64 (B, 3, N_BINS): each axis's distribution, given the bins chosen before it
    land: np.ndarray  # float64 (B,): P(LAND) against end-of-sequence after the three chosen numbers


def _branch_mask(seen: torch.Tensor, n_pending: int, n_branch: int) -> torch.Tensor:
    """The 4D attention mask (B, 1, L, cache + L; True: attends) of a pass that feeds `n_pending`
    tokens and then `n_branch` alternatives at one position: every new token sees the cache slots
    `seen` marks (B, cache), the pending tokens see each other causally, and each alternative sees
    the pending tokens and itself only."""
    size = n_pending + n_branch
    new = torch.ones((size, size), dtype=torch.bool, device=seen.device).tril()
    new[n_pending:, n_pending:] = torch.eye(n_branch, dtype=torch.bool, device=seen.device)
    n = seen.shape[0]
    return torch.cat([seen[:, None, None, :].expand(n, 1, size, -1), new.expand(n, 1, size, size)], dim=-1)


@torch.inference_mode()
def bin_decoding(model: Any, prompts: Sequence[Sequence[int]], images: dict[str, Any], grammar: ActionGrammar,
                 pad_id: int, rule: str) -> BinDecoding:
    """Decode a batch (as `greedy_actions` takes it) one axis at a time from the exact distribution
    over its bins: P(10a + b) = P(a | context) P(b | context, a), each digit's softmax over the ten
    digit tokens, renormalised over the valid bins 0..98. After the third number the text ends in
    LAND when the grammar's LAND continuation is more probable than end-of-sequence.

    Per axis one forward pass feeds the previous axis's units digit and the space (chosen, not yet
    in the cache), then all ten tens digits at the same position, each seeing the context but not
    the other nine (a 4D attention mask): the last two outputs give P(a) and P(b | a) for every a.
    The nine digits not chosen stay in the cache, masked out from then on. With the prompt's pass
    and the last units digit's (for LAND), five passes where greedy takes seven; repeating the
    cache ten times instead (a batch of ten) cost more than the passes it saved."""
    if rule not in BIN_RULES:
        raise ValueError(f"rule must be one of {', '.join(BIN_RULES)}, got {rule!r}")
    digit_list, space = grammar.digit_tokens(rule)
    attention = model.config.get_text_config()._attn_implementation
    if attention not in _MASKED_ATTENTION:
        raise ValueError(f"decode rule {rule!r} needs {' or '.join(_MASKED_ATTENTION)} attention, the model uses "
                         f"{attention}")
    out, mask, positions = _prefill(model, prompts, images, pad_id)
    device, n = mask.device, len(prompts)
    digits = torch.tensor(digit_list, device=device)
    cache, seen, last = out.cache, mask.bool(), positions[:, -1:]
    first_logits = out.logits[:, -1]
    pending = torch.empty((n, 0), dtype=torch.long, device=device)  # chosen tokens not yet in the cache
    dists, chosen = [], []
    for _ in range(3):
        k = pending.shape[1]
        step = torch.cat([pending, digits.expand(n, 10)], dim=1)
        position = torch.cat([last + torch.arange(1, k + 1, device=device), (last + k + 1).expand(n, 10)], dim=1)
        out = model(input_ids=step, attention_mask=_branch_mask(seen, k, 10), position_ids=position, cache=cache,
                    use_cache=True, logits_to_keep=10 + (k > 0))
        if k:  # the space's output: P(tens digit) of this axis
            first_logits = out.logits[:, 0]
        first = torch.log_softmax(first_logits.double()[:, digits], -1)  # (B, 10)
        second = torch.log_softmax(out.logits[:, -10:].double()[..., digits], -1)  # (B, 10 tens, 10 units)
        joint = (first[:, :, None] + second).exp().view(n, 100)[:, :N_BINS]
        joint = joint / joint.sum(-1, keepdim=True)  # 99 is no bin
        b = choose_bins(joint, rule)
        dists.append(joint)
        chosen.append(b)
        branch = torch.nn.functional.one_hot(b // 10, 10).bool()  # only the chosen tens digit stays visible
        seen = torch.cat([seen, seen.new_ones((n, k)), branch], dim=1)
        last = last + k + 1
        pending = torch.stack([digits[b % 10], torch.full_like(b, space)], dim=1)
    # the third units digit (no space follows it): its output decides LAND against end-of-sequence
    out = model(input_ids=pending[:, :1], attention_mask=_branch_mask(seen, 1, 0), position_ids=last + 1, cache=cache,
                use_cache=True, logits_to_keep=1)
    logits = out.logits[:, -1].double()
    allowed = grammar.allowed(_TEMPLATE.replace("d", "0")).to(device)[:logits.shape[-1]]  # EOS or LAND's start
    p = torch.softmax(logits.masked_fill(~allowed, float("-inf")), -1)
    land = 1.0 - p[:, grammar.eos]
    bins = torch.stack(chosen, 1).tolist()
    texts = [action_text(bins[i], bool(land[i] > p[i, grammar.eos])) for i in range(n)]
    return BinDecoding(texts, torch.stack(dists, 1).cpu().numpy(), land.cpu().numpy())


def decode_actions(model: Any, prompts: Sequence[Sequence[int]], images: dict[str, Any], grammar: ActionGrammar,
                   pad_id: int, rule: str) -> list[str]:
    """Action texts of a batch (as `greedy_actions` takes it) decoded with `rule` (`DECODE_RULES`)."""
    if rule not in DECODE_RULES:
        raise ValueError(f"unknown decode rule {rule!r}; known: {', '.join(DECODE_RULES)}")
    if rule == "greedy":
        return greedy_actions(model, prompts, images, grammar, pad_id)
    return bin_decoding(model, prompts, images, grammar, pad_id, rule).texts
