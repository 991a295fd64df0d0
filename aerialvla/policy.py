"""The policy interface: what the closed loop flies and what training supplies.

A policy sees, at each step, exactly what a curated training row holds: the mosaic JPEG (built
with `aerialvla.mosaic.mosaic_jpeg`, the curation's own function) and the prompt (built with
`aerialvla.hints.hint_at` and `aerialvla.prompt.build_prompt`, the curation's hint rule and
prompt). It answers with action text, "NN NN NN" or "00 49 49 LAND", which the loop parses with
`aerialvla.actions.parse_action_text`, the same codec the labels were written with.

Privileged baselines (the expert) also get the pose, the target and the episode's scene; the loop
fills those fields only for a policy whose `privileged` is True, so a learned policy cannot lean
on them by accident.

`load_policy(spec)` turns a command-line spec into a policy: `random[:seed]`, `fixed`, `hint`,
`expert`, or a checkpoint folder written by training. A trained policy's `inputs` are the input
settings of its training runs (`aerialvla.inputs`), which the closed loop builds its steps with;
a baseline has none and flies with the evaluation's defaults.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from aerialvla.errors import AerialVLAError
from aerialvla.traveluav import SceneObjectSpec

if TYPE_CHECKING:
    from aerialvla.inputs import InputSettings


class PolicySpecError(AerialVLAError, ValueError):
    """A policy spec names no known baseline and no checkpoint folder."""


class CheckpointError(AerialVLAError, ValueError):
    """A checkpoint folder is missing, incomplete or not a checkpoint of this toolkit."""


@dataclass(frozen=True)
class Episode:
    """What a policy is told when an episode starts."""

    episode_id: str  # "<Map>/<uuid>" of the source trajectory
    map_name: str
    split: str
    difficulty: str
    description: str  # the object description in the prompt (the curation's seeded choice)
    preset: str  # the action space the policy's text is decoded with
    seed: int  # the episode's own seed (baselines draw from it)
    # Privileged: filled only for policies with `privileged = True`.
    target: tuple[float, float, float] | None = None
    scene: tuple[SceneObjectSpec, ...] | None = None
    reference_path: tuple[tuple[float, float, float], ...] | None = None  # the demonstration's every log position


@dataclass(frozen=True)
class Observation:
    """What a policy sees at one step."""

    step: int  # 0-based policy step
    image_jpeg: bytes  # the front-over-down mosaic (224x224 by default), encoded as the shards' `image` column
    prompt: str  # the shards' prompt format, up to and including "Action: "
    hint: str  # the hint inside the prompt ("" when the target is overhead)
    # Privileged: filled only for policies with `privileged = True`.
    position: tuple[float, float, float] | None = None  # NED metres
    orientation: tuple[float, float, float, float] | None = None  # (x, y, z, w)
    target: tuple[float, float, float] | None = None

    def image_rgb(self) -> np.ndarray:
        """The mosaic decoded to H x W x 3 RGB uint8 (as the training loader decodes a shard row)."""
        from aerialvla.mosaic import decode_jpeg_rgb

        return decode_jpeg_rgb(self.image_jpeg)


class Policy(ABC):
    """A closed-loop policy: `reset` once per episode, then `act` once per step."""

    name: str
    privileged: bool = False
    inputs: InputSettings | None = None  # the input settings it was trained on; None: the evaluation's defaults

    def reset(self, episode: Episode) -> None:  # noqa: B027 - optional hook
        """Called before an episode's first step."""

    @abstractmethod
    def act(self, observation: Observation) -> str:
        """Action text: "NN NN NN" or "00 49 49 LAND" (anything else counts as unparsable)."""

    def describe(self) -> dict[str, Any]:
        """What the evaluation report records about this policy (seeds, rates, checkpoint)."""
        return {"name": self.name, "privileged": self.privileged}


BASELINES = ("random", "fixed", "hint", "expert")


def check_spec(spec: str, preset: str | None = None) -> None:
    """Refuse a spec that names neither a baseline nor an existing folder, or a checkpoint folder
    trained on another action preset than `preset` (when given): cheap, so a command can check its
    specs before it records or flies anything."""
    if spec.partition(":")[0] in BASELINES:
        return
    path = Path(spec)
    if path.is_dir():
        if preset is not None:
            from aerialvla.vla.checkpoint import checkpoint_inputs, read_meta

            checkpoint_inputs(path, read_meta(path), preset)
        return
    if path.exists():
        raise CheckpointError(f"{spec} is a file, not a checkpoint folder")
    if "/" in spec or spec.startswith("."):
        raise CheckpointError(f"checkpoint folder {spec} does not exist")
    raise PolicySpecError(f"unknown policy {spec!r}: give one of {', '.join(BASELINES)} (random:SEED for a seed) "
                          "or a checkpoint folder written by `aerialvla-data train`")


def check_decode(rule: str | None) -> None:
    """A decoding rule override, refused when unknown whatever policies it would reach."""
    if rule is None:
        return
    from aerialvla.vla.decoding import DECODE_RULES

    if rule not in DECODE_RULES:
        raise PolicySpecError(f"unknown decode rule {rule!r}; known: {', '.join(DECODE_RULES)}")


def load_policy(spec: str, *, preset: str | None = None, **options: Any) -> Policy:
    """`random[:seed]`, `fixed`, `hint`, `expert`, or a checkpoint folder.

    `preset`: the action space a baseline writes its text in (default: the curation's default
    preset); a checkpoint flies its own and is refused when `preset` is given and another.
    `options` are passed to the baseline's constructor (for example the random baseline's
    `land_rate`), except `decode`: a checkpoint's decode rule instead of its own (baselines write
    their text directly and ignore it); a checkpoint carries the rest of its configuration."""
    check_spec(spec)
    name, _, arg = spec.partition(":")
    decode = options.pop("decode", None)
    if name in BASELINES:
        from aerialvla.eval.baselines import make_baseline
        from aerialvla.inputs import DEFAULT_PRESET

        return make_baseline(name, arg or None, preset=preset or DEFAULT_PRESET, **options)
    from aerialvla.vla.checkpoint import load_checkpoint_policy

    return load_checkpoint_policy(Path(spec), preset=preset, decode=decode)
