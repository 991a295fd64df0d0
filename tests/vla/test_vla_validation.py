import polars as pl
import pytest

from aerialvla.kernel.prompt import build_prompt
from aerialvla.vla.data import DatasetError, direction
from aerialvla.vla.validation import figures, hint_side, majority, mirror_hint, validate


def test_mirror_and_sides():
    assert [mirror_hint(h) for h in ("forward-left", "to your right", "to your left rear", "straight ahead", "")] == \
        ["forward-right", "to your left", "to your right rear", "straight ahead", ""]
    assert [hint_side(h) for h in ("forward-left", "to your right rear", "straight ahead", "")] == [-1, 1, 0, 0]
    assert direction([46, 47, 48, 49, 50, 51, 52]).tolist() == [-1, -1, 0, 0, 0, 1, 1]


def _rows(items):
    """items: (traj, hint, bins, land)"""
    return pl.DataFrame({
        "row": list(range(len(items))), "traj_id": [i[0] for i in items], "hint": [i[1] for i in items],
        "description": ["a red car"] * len(items), "prompt": [build_prompt(i[1], "a red car") for i in items],
        "bin_dx": [i[2][0] for i in items], "bin_dz": [i[2][1] for i in items], "bin_dpsi": [i[2][2] for i in items],
        "land": [i[3] for i in items]})


ROWS = _rows([
    ("t/a", "forward-left", (60, 49, 40), False),    # expert turns left
    ("t/a", "to your right", (0, 49, 58), False),    # expert turns right
    ("t/a", "straight ahead", (60, 48, 49), False),
    ("t/b", "forward-right", (0, 30, 48), False),     # lateral, expert does not turn
    ("t/b", "straight ahead", (0, 49, 49), True),
])


def test_figures_by_hand():
    base = majority(ROWS)
    assert base == {"dx": 0, "dz": 49, "dpsi": 49}
    texts = ["60 49 41", "01 49 60", "59 49 49", "00 31 55", "00 49 49 LAND"]
    mirrored = {0: "60 49 58", 1: "00 49 57", 3: "00 30 49"}
    f = figures(ROWS, texts, mirrored, base)
    assert f["frames"] == 5 and f["trajectories"] == 2 and f["unparsable"] == 0
    dx, dz, dpsi = f["axes"]["dx"], f["axes"]["dz"], f["axes"]["dpsi"]
    assert (dx["exact"], dx["within2"], dx["majority_exact"], dx["majority_within2"]) == (0.6, 1.0, 0.6, 0.6)
    assert (dz["exact"], dz["within2"], dz["majority_exact"], dz["majority_within2"]) == (0.6, 1.0, 0.6, 0.8)
    assert (dpsi["exact"], dpsi["within2"], dpsi["majority_exact"]) == (0.4, 0.8, 0.4)
    assert dx["mean_abs_error"] == pytest.approx(0.4)
    assert f["dx_hover"] == {"accuracy": 0.8, "majority": 0.6}  # only row 1 wrong: it hovers, 01 moves
    assert f["dz_direction"] == {"accuracy": 1.0, "majority": 0.8}
    assert f["dpsi_direction"] == {"accuracy": 0.8, "majority": 0.6}
    assert f["land"] == {"labels": 1, "predicted": 1, "precision": 1.0, "recall": 1.0}
    h = f["hint"]
    # lateral rows 0, 1, 3: predicted turns left, right, right; the hint's sides left, right, right
    assert h["lateral"] == {"frames": 3, "predicted_turns": 3, "turn_agrees_with_hint": 1.0,
                            "turn_agrees_with_expert": 1.0, "mirror_flips": 1 / 3, "mirror_flips_of_predicted_turns": 1 / 3}
    assert h["lateral_expert_turning"] == {"frames": 2, "predicted_turns": 2, "turn_agrees_with_hint": 1.0,
                                           "turn_agrees_with_expert": 1.0, "mirror_flips": 0.5,
                                           "mirror_flips_of_predicted_turns": 0.5}
    assert h["false_turns"] == pytest.approx(1 / 3) and h["expert_turning_frames"] == 2


def test_unparsable_outputs_count_as_wrong_and_never_as_turns():
    f = figures(ROWS, ["garbage"] * 5, {}, majority(ROWS))
    assert f["unparsable"] == 5 and f["axes"]["dx"]["exact"] == 0.0 and f["axes"]["dx"]["mean_abs_error"] is None
    assert f["hint"]["lateral"]["predicted_turns"] == 0 and f["land"]["precision"] is None


def test_validate_asks_for_original_and_mirrored_prompts():
    asked = []

    def predict(prompts, rows):
        asked.append((list(prompts), rows.tolist()))
        return ["00 49 49"] * len(prompts)

    validate(ROWS, predict, majority(ROWS))
    assert asked[0] == (ROWS["prompt"].to_list(), [0, 1, 2, 3, 4])
    assert asked[1] == ([build_prompt("forward-right", "a red car"), build_prompt("to your left", "a red car"),
                         build_prompt("forward-left", "a red car")], [0, 1, 3])
    bad = ROWS.with_columns(prompt=pl.lit("<image>\nGo.\nAction: "))
    with pytest.raises(DatasetError, match="not the prompt format build_prompt writes"):
        validate(bad, predict, majority(ROWS))
