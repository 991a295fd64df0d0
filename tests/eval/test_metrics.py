"""The metric functions against answers worked out by hand from the benchmark's definitions."""

import math

import pytest

from aerialvla.eval.metrics import by_difficulty, navigation_error, policy_metrics, spl_score, summarize
from aerialvla.kernel.trajectory import difficulty

# A ground truth of two legs: 30 m north then 40 m east, so L = 70 m and L - 20 = 50 m; it ends at
# (30, 40, 0). The object the episode looks for sits elsewhere, at (35, 40, 0).
GT = [(0.0, 0.0, 0.0), (30.0, 0.0, 0.0), (30.0, 40.0, 0.0)]


def test_ne_is_the_distance_to_the_end_of_the_ground_truth_not_to_the_object():
    assert navigation_error((30.0, 40.0, -3.0), GT) == 3.0  # 5 m from the object (35, 40, 0) would be wrong
    assert navigation_error((0.0, 0.0, 0.0), GT) == 50.0  # a 30-40-50 triangle back to the start


def test_spl_uses_l_minus_20_and_clamps_at_zero():
    flown_40 = [(0.0, 0.0, 0.0), (0.0, 40.0, 0.0)]  # P = 40 < L - 20 = 50
    flown_100 = [(0.0, 0.0, 0.0), (0.0, 60.0, 0.0), (0.0, 100.0, 0.0)]  # P = 100
    assert spl_score(True, GT, flown_40) == 1.0  # 50 / max(50, 40)
    assert spl_score(True, GT, flown_100) == 0.5  # 50 / max(50, 100)
    assert spl_score(False, GT, flown_40) == 0.0  # failures score 0
    short = [(0.0, 0.0, 0.0), (15.0, 0.0, 0.0)]  # L = 15: L - 20 = -5
    assert spl_score(True, short, [(0.0, 0.0, 0.0), (10.0, 0.0, 0.0)]) == 0.0  # -5 / max(-5, 10) < 0 -> clamp
    assert spl_score(True, short, [(1.0, 1.0, 1.0)]) == 0.0  # -5 / max(-5, 0): the script's -inf, clamped
    exactly_20 = [(0.0, 0.0, 0.0), (20.0, 0.0, 0.0)]
    assert math.isnan(spl_score(True, exactly_20, [(3.0, 3.0, 3.0)]))  # 0 / 0, as the script computes it


def test_easy_is_the_full_length_up_to_250_m():
    assert difficulty(250.0) == "easy" and difficulty(250.000001) == "hard"
    assert difficulty(260.0) == "hard"  # L - 20 = 240 would say easy: the rule uses the full L
    rows = [_row(True, True, 1.0, 1.0, "easy"), _row(False, True, 9.0, 0.0, "hard"), _row(False, False, 20.0, 0.0, "hard")]
    split = by_difficulty(rows)
    assert (split["full"]["n"], split["easy"]["n"], split["hard"]["n"]) == (3, 1, 2)
    assert split["hard"]["ne"] == 14.5 and split["easy"]["spl"] == 100.0


def test_successes_count_as_oracle_and_the_script_guards_the_division():
    # The success's own oracle flag is False: it is still an oracle success (the script counts
    # "success" names as both); one oracle-only failure; one plain failure.
    rows = [_row(True, False, 2.0, 0.6, "easy"), _row(False, True, 30.0, 0.0, "easy"), _row(False, False, 70.0, 0.0, "easy")]
    m = summarize(rows)
    assert m["n"] == 3
    assert m["sr"] == pytest.approx(100 / 3, abs=1e-6) and f"{m['sr']:.2f}" == "33.33"
    assert m["osr"] == pytest.approx(200 / 3, abs=1e-6) and f"{m['osr']:.2f}" == "66.67"
    assert m["ne"] == 34.0  # (2 + 30 + 70) / 3: successes included
    assert m["spl"] == pytest.approx(20.0)  # (0.6 + 0 + 0) / 3 in percent
    assert summarize([]) == {"n": 0, "ne": None, "sr": 0.0, "osr": 0.0, "spl": None}


def test_errored_episodes_are_counted_but_not_scored():
    rows = [_row(True, True, 1.0, 1.0, "easy", split="test_seen"),
            {**_row(False, False, 0.0, 0.0, "easy", split="test_seen"), "termination": "error"}]
    m = policy_metrics(rows, ["test_seen", "test_unseen_map"])
    assert (m["episodes"], m["scored"], m["errors"]) == (2, 1, 1)
    assert m["overall"]["full"]["sr"] == pytest.approx(100.0) and m["terminations"] == {"error": 1, "landed": 1}
    assert m["splits"]["test_unseen_map"]["full"]["n"] == 0


def _row(success, oracle, ne, spl, diff, split="test_seen"):
    return {"success": success, "oracle": oracle, "ne_m": ne, "spl": spl, "difficulty": diff, "split": split,
            "termination": "landed" if success else "collision", "unparsable": 0}
