"""The baselines' action texts (bins worked out by hand from the codec's formula) and their seeds."""

import pytest

from aerialvla.eval.baselines import FIXED_BINS, default_land_rate, make_baseline
from aerialvla.eval.evaluate import spec_options
from aerialvla.eval.registry import load_policy
from aerialvla.kernel.actions import parse_action_text
from aerialvla.policy import CheckpointError, Episode, Observation, PolicySpecError


def episode(seed: int = 7, **privileged) -> Episode:
    return Episode(episode_id="MapA/u1", map_name="MapA", split="test_seen", difficulty="easy",
                   description="a red car", preset="paper", seed=seed, **privileged)


def obs(step: int, hint: str) -> Observation:
    return Observation(step=step, image_jpeg=b"", prompt="", hint=hint)


def test_hint_climbs_turns_flies_and_lands_after_passing_the_target():
    p = load_policy("hint")
    p.reset(episode())
    # step 0-1: climb 5 m (dz bin 0 = -5.0 m), turning towards the hint meanwhile
    assert p.act(obs(0, "straight ahead")) == "00 00 49"
    assert p.act(obs(1, "forward-right")) == "00 00 59"  # 37.5 deg: floor((0.6545 + pi) / 2pi * 98) = 59
    # a rear hint before the target was ever ahead is a turn (150 deg to the left: bin 8), not a landing
    assert p.act(obs(2, "to your left rear")) == "00 49 08"
    assert p.act(obs(3, "to your right")) == "00 49 73"  # 90 deg
    assert p.act(obs(4, "straight ahead")) == "78 49 49"  # 4 m: floor(4 / 5 * 98) = 78
    assert p.act(obs(5, "forward-right")) == "39 49 59"  # 2 m and 37.5 deg
    assert p.act(obs(6, "to your right rear")) == "00 49 49 LAND"  # passed it
    p.reset(episode())  # a new episode forgets that the target was ahead
    assert p.act(obs(2, "to your right rear")) != "00 49 49 LAND"
    assert p.act(obs(3, "")) == "00 49 49 LAND"  # the target is straight below
    assert p.act(obs(0, "")) == "00 00 49"  # ... but not while still climbing


def test_hint_turns_are_clipped_to_the_aerovla_yaw_range():
    p = load_policy("hint", preset="aerovla")
    p.reset(episode())
    assert p.act(obs(2, "to your left rear")) == "00 49 00"  # -150 deg clips to -1.1 rad
    assert p.act(obs(3, "forward-right")) == "39 49 78"  # floor((0.6545 + 1.1) / 2.2 * 98) = 78


def test_fixed_is_one_forward_climb_and_never_lands():
    p = load_policy("fixed")
    texts = {p.act(obs(i, h)) for i, h in enumerate(["", "straight ahead", "to your left rear"] * 3)}
    assert texts == {"58 44 49"} and FIXED_BINS == (58, 44, 49)
    assert parse_action_text("58 44 49") == ((58, 44, 49), False)


def test_random_is_seeded_per_episode_and_lands_at_its_rate():
    a, b = load_policy("random:3", land_rate=0.0), load_policy("random:3", land_rate=0.0)
    assert a.name == "random-3" and load_policy("random").name == "random"
    a.reset(episode(seed=11))
    b.reset(episode(seed=11))
    seq_a = [a.act(obs(i, "")) for i in range(50)]
    assert seq_a == [b.act(obs(i, "")) for i in range(50)]
    b.reset(episode(seed=12))
    assert seq_a != [b.act(obs(i, "")) for i in range(50)]
    bins = [parse_action_text(t)[0] for t in seq_a]
    assert all(x is not None and all(0 <= v <= 98 for v in x) for x in bins)
    assert len({v for x in bins for v in x}) > 40  # the whole range is drawn
    always = load_policy("random", land_rate=1.0)
    always.reset(episode())
    assert {always.act(obs(i, "")) for i in range(5)} == {"00 49 49 LAND"}
    # without a measured rate: one LAND frame per trajectory of the paper's corpus (420k / 7,922)
    assert default_land_rate("paper") == pytest.approx(7922 / 420000) and default_land_rate("aerovla") == pytest.approx(
        2 * 7922 / 420000)


def test_bad_specs_are_named_errors(tmp_path):
    with pytest.raises(PolicySpecError, match="integer seed"):
        load_policy("random:abc")
    with pytest.raises(PolicySpecError, match="takes no argument"):
        load_policy("fixed:3")
    with pytest.raises(PolicySpecError, match="land_rate must be in"):
        load_policy("random", land_rate=1.5)
    with pytest.raises(PolicySpecError, match="takes no option"):
        make_baseline("hint", None, preset="paper", speed=3)
    for name in ("fixed", "hint", "expert"):  # the evaluation offers land_rate to random specs only
        with pytest.raises(PolicySpecError, match=r"takes no option \['land_rate'\]"):
            load_policy(name, land_rate=0.1)
    assert spec_options("random:3", {"land_rate": 0.1}) == {"land_rate": 0.1}
    assert spec_options("hint", {"land_rate": 0.1}) == spec_options("runs/ckpt", {"land_rate": 0.1}) == {}
    with pytest.raises(CheckpointError, match="checkpoint folder runs/nothing/ does not exist"):
        load_policy("runs/nothing/")
    (tmp_path / "ckpt").mkdir()
    with pytest.raises(CheckpointError):  # no loader on this branch, or the loader refuses an empty folder
        load_policy(str(tmp_path / "ckpt"))


def test_the_expert_refuses_to_act_without_its_privileges():
    p = load_policy("expert")
    assert p.privileged
    with pytest.raises(PolicySpecError, match="privileged"):
        p.reset(episode())
