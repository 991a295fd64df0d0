"""The baselines `load_policy` knows: random, fixed, hint (here) and expert (`expert.py`).

Each answers with action text through the labels' codec (`quantize`, `action_text`), so it is
decoded exactly as a trained policy's output is, and each is seeded: the same episode seed gives
the same actions.

- random: uniform bins on every axis (the whole preset range), LAND at the demonstrations' LAND
  rate (`episodes.land_rate`, passed by the evaluation; `default_land_rate` without it).
- fixed: always FIXED_BINS, forward 2.96 m and 0.51 m up per step (a straight climb-out: level
  flight from a start on the ground would only skim the ground); never lands.
- hint: no vision, no pose. Climbs HINT_CLIMB_STEPS steps of 5 m (10 m up) turning towards the
  hint, then per hint: straight ahead -> 4 m forward; forward-left/right -> 2 m forward and a
  37.5 degree turn (the middle of the hint's sector); left/right -> a 90 degree turn in place;
  left/right rear -> a 150 degree turn. It lands when the hint turns to a rear one after having
  been ahead (it has just passed the target) or vanishes (the target is below it).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from aerialvla.kernel.actions import LAND, action_text, preset as action_space, quantize
from aerialvla.policy import Episode, Observation, Policy, PolicySpecError

# The paper's corpus: 420k image frames from 7,922 trajectories, one LAND frame each (paper preset).
FRAMES_PER_TRAJECTORY = 420_000 / 7_922
FIXED_BINS = (58, 44, 49)
HINT_CLIMB_STEPS = 2
HINT_CLIMB_M = 5.0
_AHEAD = ("straight ahead", "forward-left", "forward-right")
_REAR = ("to your left rear", "to your right rear")
_HINT_MOVES = {  # hint -> (forward m, yaw change degrees)
    "straight ahead": (4.0, 0.0),
    "forward-right": (2.0, 37.5), "forward-left": (2.0, -37.5),
    "to your right": (0.0, 90.0), "to your left": (0.0, -90.0),
    "to your right rear": (0.0, 150.0), "to your left rear": (0.0, -150.0),
    "": (0.0, 0.0),
}


def default_land_rate(preset: str) -> float:
    return action_space(preset).land_frames / FRAMES_PER_TRAJECTORY


def _text(preset: str, dx: float, dz: float, dpsi: float) -> str:
    bins, _, _ = quantize([dx, dz, dpsi], action_space(preset))
    return action_text(bins, False)


class RandomPolicy(Policy):
    privileged = False

    def __init__(self, *, seed: int, land_rate: float, name: str = "random") -> None:
        if not 0.0 <= land_rate <= 1.0:
            raise PolicySpecError(f"random: land_rate must be in [0, 1], got {land_rate}")
        self.name, self.seed, self.land_rate = name, seed, float(land_rate)
        self.rng = np.random.default_rng(seed)

    def reset(self, episode: Episode) -> None:
        self.rng = np.random.default_rng([self.seed, episode.seed])

    def act(self, observation: Observation) -> str:
        if self.rng.random() < self.land_rate:
            return LAND
        return action_text(self.rng.integers(0, 99, size=3), False)

    def describe(self) -> dict[str, Any]:
        return {**super().describe(), "seed": self.seed, "land_rate": round(self.land_rate, 6),
                "rule": "uniform bins 00..98 per axis; LAND with probability land_rate per step"}


class FixedPolicy(Policy):
    name, privileged = "fixed", False

    def act(self, observation: Observation) -> str:
        return action_text(FIXED_BINS, False)

    def describe(self) -> dict[str, Any]:
        return {**super().describe(), "action": action_text(FIXED_BINS, False), "rule": "the same action every step, never lands"}


class HintPolicy(Policy):
    name, privileged = "hint", False

    def __init__(self, *, preset: str) -> None:
        self.preset = preset
        self.seen_ahead = False

    def reset(self, episode: Episode) -> None:
        self.seen_ahead = False

    def act(self, observation: Observation) -> str:
        hint = observation.hint
        climbing = observation.step < HINT_CLIMB_STEPS
        if not climbing and (hint == "" or (hint in _REAR and self.seen_ahead)):
            return LAND
        self.seen_ahead = self.seen_ahead or (hint in _AHEAD and not climbing)
        forward, turn_deg = _HINT_MOVES[hint]
        if climbing:
            return _text(self.preset, 0.0, -HINT_CLIMB_M, math.radians(turn_deg))
        return _text(self.preset, forward, 0.0, math.radians(turn_deg))

    def describe(self) -> dict[str, Any]:
        return {**super().describe(), "climb_m": HINT_CLIMB_STEPS * HINT_CLIMB_M,
                "moves": {k or "(none)": list(v) for k, v in _HINT_MOVES.items()},
                "rule": "turn towards the hint, fly forward; land when the hint turns rear after being ahead"}


def make_baseline(name: str, arg: str | None, *, preset: str = "paper", **options: Any) -> Policy:
    """The baseline `name` (`random[:SEED]`, `fixed`, `hint`, `expert`); PolicySpecError otherwise."""
    action_space(preset)
    if name == "random":
        if arg is not None and not arg.lstrip("-").isdigit():
            raise PolicySpecError(f"random:SEED wants an integer seed, got {arg!r}")
        land_rate = options.pop("land_rate", None)
        _no_options(name, options)
        return RandomPolicy(seed=int(arg) if arg is not None else 0,
                            land_rate=default_land_rate(preset) if land_rate is None else float(land_rate),
                            name="random" if arg is None else f"random-{int(arg)}")
    if arg is not None:
        raise PolicySpecError(f"the {name} baseline takes no argument, got {name}:{arg}")
    _no_options(name, options)
    if name == "fixed":
        return FixedPolicy()
    if name == "hint":
        return HintPolicy(preset=preset)
    if name == "expert":
        from aerialvla.eval.expert import ExpertPolicy

        return ExpertPolicy(preset=preset)
    raise PolicySpecError(f"unknown baseline {name!r}")


def _no_options(name: str, options: dict[str, Any]) -> None:
    if options:
        raise PolicySpecError(f"the {name} baseline takes no option {sorted(options)}")
