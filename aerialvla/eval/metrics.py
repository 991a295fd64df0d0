"""NE, SR, OSR and SPL exactly as the benchmark's metric script (TravelUAV utils/metric.py) computes
them, so that its numbers on our results folder equal ours (evaluation.md, part A):

- NE: the 3D distance from the episode's last logged position to the END of the ground-truth path
  (its last log position), not to the object; averaged over every episode, successes included.
- SR = 100 * successes / (N + 1e-8); OSR = 100 * (successes + oracle-only) / (N + 1e-8): a
  success counts as an oracle success.
- SPL: 0 for a failure; for a success max(0, (L - 20) / max(L - 20, P)), L the ground-truth path
  length over every log tick, P the flown length over every logged sample; mean in percent.
  L - 20 = 0 with P = 0 is nan (the script divides 0 by 0); L < 20 with P = 0 gives 0.
- easy: the full L <= 250 m (not L - 20); hard: L > 250 m.
An empty selection has SR = OSR = 0 and NE = SPL = nan (None in JSON), as the script prints them.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from aerialvla.kernel.trajectory import path_length

SPL_MARGIN_M = 20.0
_EPS = 1e-8  # the script's guard in SR and OSR


def navigation_error(final_position: Sequence[float], gt_positions: Sequence[Sequence[float]]) -> float:
    return float(np.linalg.norm(np.asarray(gt_positions[-1], dtype=np.float64) - np.asarray(final_position, dtype=np.float64)))


def spl_score(success: bool, gt_positions: Sequence[Sequence[float]], flown_positions: Sequence[Sequence[float]]) -> float:
    if not success:
        return 0.0
    reference = path_length(gt_positions) - SPL_MARGIN_M
    flown = path_length(flown_positions)
    denominator = max(reference, flown)
    if denominator == 0.0:
        return math.nan if reference == 0.0 else 0.0
    return max(reference / denominator, 0.0)


def summarize(rows: Iterable[Mapping[str, Any]]) -> dict[str, Any]:
    """n, NE (m), SR, OSR, SPL (percent) of rows holding `success`, `oracle`, `ne_m`, `spl`."""
    rows = list(rows)
    n = len(rows)
    successes = sum(1 for r in rows if r["success"])
    oracles = sum(1 for r in rows if r["success"] or r["oracle"])
    ne = float(np.mean([r["ne_m"] for r in rows])) if n else math.nan
    spl = float(np.mean([r["spl"] for r in rows])) * 100.0 if n else math.nan
    return {"n": n, "ne": _json_float(ne), "sr": successes / (n + _EPS) * 100.0, "osr": oracles / (n + _EPS) * 100.0,
            "spl": _json_float(spl)}


def by_difficulty(rows: Sequence[Mapping[str, Any]]) -> dict[str, dict[str, Any]]:
    return {"full": summarize(rows), "easy": summarize(r for r in rows if r["difficulty"] == "easy"),
            "hard": summarize(r for r in rows if r["difficulty"] == "hard")}


def policy_metrics(rows: Sequence[Mapping[str, Any]], splits: Sequence[str]) -> dict[str, Any]:
    """metrics.json's numbers: overall and per split, each full / easy / hard; errored episodes are
    left out (they have no results folder, so the benchmark's script does not see them either)."""
    scored = [r for r in rows if r["termination"] != "error"]
    terminations: dict[str, int] = {}
    for r in rows:
        terminations[r["termination"]] = terminations.get(r["termination"], 0) + 1
    return {
        "episodes": len(rows), "scored": len(scored), "errors": len(rows) - len(scored),
        "overall": by_difficulty(scored),
        "splits": {s: by_difficulty([r for r in scored if r["split"] == s]) for s in splits},
        "terminations": dict(sorted(terminations.items())),
        "unparsable_outputs": int(sum(r["unparsable"] for r in rows)),
    }


def _json_float(x: float) -> float | None:
    return None if math.isnan(x) else x
