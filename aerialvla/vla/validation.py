"""Held-out figures of a trained model, from its constrained outputs (decoded with its rule) on whole trajectories
it never saw.

Per axis: exact-bin and within-2-bins accuracy against the majority-class baseline (the training
rows' most frequent bin, scored on the same held-out rows). Directions use a dead band: dz and
dpsi with |bin - 49| <= 1 count as level / no turn (49 is exact zero; 48 is the truncating
quantizer meeting noise), dx with bin 0 as hover. LAND precision and recall. Hint use on frames
whose hint names a side: how often a predicted turn agrees with the hint's side, and how often
mirroring the hint (left <-> right, the prompt rebuilt with `build_prompt`) flips the predicted
turn, on the frames where the expert turns and on all lateral-hint frames.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import polars as pl

from aerialvla.kernel.actions import AXES, parse_action_text
from aerialvla.kernel.prompt import build_prompt
from aerialvla.vla.data import DatasetError, direction

# predict(prompts, rows) -> action texts: the model's decoded outputs for these prompts and the
# images of these rows.
Predictor = Callable[[Sequence[str], np.ndarray], list[str]]


def mirror_hint(hint: str) -> str:
    return hint.replace("left", "\0").replace("right", "left").replace("\0", "right")


def hint_side(hint: str) -> int:
    """+1 for a hint on the right, -1 on the left, 0 for straight ahead or none."""
    return 1 if "right" in hint else -1 if "left" in hint else 0


def majority(train: pl.DataFrame) -> dict[str, Any]:
    """The majority-class baseline: per axis the most frequent training bin (the smallest on a
    tie), and the most frequent direction classes."""
    out: dict[str, Any] = {}
    for axis in AXES:
        counts = Counter(train.get_column(f"bin_{axis}").to_list())
        out[axis] = min(counts, key=lambda b: (-counts[b], b))
    return out


def _parse(texts: Sequence[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(bins (N, 3), LAND flags, parsed flags); an unparsable output's bins are -100: never equal
    to a label, never within 2 of one."""
    bins = np.full((len(texts), 3), -100, dtype=np.int64)
    land = np.zeros(len(texts), dtype=bool)
    ok = np.zeros(len(texts), dtype=bool)
    for i, t in enumerate(texts):
        b, land[i] = parse_action_text(t)
        if b is not None:
            bins[i], ok[i] = b, True
    return bins, land, ok


def _predicted_turns(texts: Sequence[str]) -> np.ndarray:
    bins, _, ok = _parse(texts)
    return np.where(ok, direction(bins[:, 2]), 0)


def _rate(num: int | np.integer, den: int | np.integer) -> float | None:
    return float(num) / float(den) if den else None


def figures(rows: pl.DataFrame, texts: Sequence[str], mirrored: dict[int, str], base: dict[str, Any]) -> dict[str, Any]:
    """The figures of one held-out group. `rows`: its label rows; `texts`: the outputs for them;
    `mirrored`: position in `rows` -> the output with the mirrored hint (lateral-hint rows)."""
    bins, land, ok = _parse(texts)
    bad = int((~ok).sum())
    truth = np.stack([rows.get_column(f"bin_{a}").to_numpy() for a in AXES], axis=1).astype(np.int64)
    out: dict[str, Any] = {"frames": rows.height, "trajectories": rows.get_column("traj_id").n_unique(),
                           "unparsable": bad, "axes": {}}
    for k, axis in enumerate(AXES):
        maj = base[axis]
        out["axes"][axis] = {
            "exact": float(np.mean(bins[:, k] == truth[:, k])),
            "within2": float(np.mean(np.abs(bins[:, k] - truth[:, k]) <= 2)),
            "majority_bin": int(maj),
            "majority_exact": float(np.mean(truth[:, k] == maj)),
            "majority_within2": float(np.mean(np.abs(truth[:, k] - maj) <= 2)),
            "mean_abs_error": float(np.mean(np.abs(bins[:, k] - truth[:, k]))) if not bad else None,
        }
    hover_t, hover_p = truth[:, 0] == 0, bins[:, 0] == 0
    out["dx_hover"] = {"accuracy": float(np.mean(hover_t == hover_p)),
                       "majority": float(np.mean(hover_t == (base["dx"] == 0)))}
    for name, col in (("dz_direction", 1), ("dpsi_direction", 2)):
        t, p = direction(truth[:, col]), direction(bins[:, col])
        maj = direction(np.array([base[AXES[col]]]))[0]
        out[name] = {"accuracy": float(np.mean(t == p)), "majority": float(np.mean(t == maj))}
    land_t = rows.get_column("land").to_numpy()
    out["land"] = {"labels": int(land_t.sum()), "predicted": int(land.sum()),
                   "precision": _rate((land & land_t).sum(), land.sum()), "recall": _rate((land & land_t).sum(), land_t.sum())}
    positions = sorted(mirrored)
    out["hint"] = hint_figures(rows.get_column("hint").to_list(), direction(truth[:, 2]), _predicted_turns(texts),
                               dict(zip(positions, _predicted_turns([mirrored[i] for i in positions]).tolist())))
    return out


def hint_figures(hints: Sequence[str], true_turn: np.ndarray, pred_turn: np.ndarray,
                 mirrored_turn: dict[int, int]) -> dict[str, Any]:
    side = np.array([hint_side(h) for h in hints], dtype=np.int64)
    lateral = side != 0
    turning = true_turn != 0
    mirror = np.array([mirrored_turn.get(i, 0) for i in range(len(hints))], dtype=np.int64)
    flipped = (pred_turn != 0) & (mirror == -pred_turn)

    def block(sel: np.ndarray) -> dict[str, Any]:
        turns = sel & (pred_turn != 0)
        return {"frames": int(sel.sum()), "predicted_turns": int(turns.sum()),
                "turn_agrees_with_hint": _rate((turns & (pred_turn == side)).sum(), turns.sum()),
                "turn_agrees_with_expert": _rate((sel & turning & (pred_turn == true_turn)).sum(), (sel & turning).sum()),
                "mirror_flips": _rate((sel & flipped).sum(), sel.sum()),
                "mirror_flips_of_predicted_turns": _rate((sel & flipped).sum(), turns.sum())}

    return {"lateral": block(lateral), "lateral_expert_turning": block(lateral & turning),
            "false_turns": _rate(((pred_turn != 0) & ~turning).sum(), (~turning).sum()),
            "expert_turning_frames": int(turning.sum())}


def validate(rows: pl.DataFrame, predict: Predictor, base: dict[str, Any]) -> dict[str, Any]:
    """Outputs for `rows` (original prompts, then mirrored hints on the lateral-hint rows) and
    their figures. The prompts must be what `build_prompt` makes of each row's hint and
    description, or the mirrored prompt would not be comparable."""
    prompts = rows.get_column("prompt").to_list()
    hints = rows.get_column("hint").to_list()
    descriptions = rows.get_column("description").to_list()
    ids = rows.get_column("row").to_numpy()
    for p, h, d in zip(prompts, hints, descriptions):
        if build_prompt(h, d) != p:
            raise DatasetError(f"shard prompt {p!r} is not the prompt format build_prompt writes")
    texts = predict(prompts, ids)
    lateral = [i for i, h in enumerate(hints) if hint_side(h)]
    mirrored_texts = predict([build_prompt(mirror_hint(hints[i]), descriptions[i]) for i in lateral], ids[lateral])
    return figures(rows, texts, dict(zip(lateral, mirrored_texts)), base)
