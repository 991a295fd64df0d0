"""The policy interface: what the closed loop flies and what training supplies.

A policy sees, at each step, exactly what a curated training row holds: the mosaic JPEG (built
with `aerialvla.kernel.mosaic.mosaic_jpeg`, the curation's own function) and the prompt (built with
`aerialvla.kernel.hints.hint_at` and `aerialvla.kernel.prompt.build_prompt`, the curation's hint rule and
prompt). It answers with action text, "NN NN NN" or "00 49 49 LAND", which the loop parses with
`aerialvla.kernel.actions.parse_action_text`, the same codec the labels were written with.

Privileged baselines (the expert) also get the pose, the target and the episode's scene; the loop
fills those fields only for a policy whose `privileged` is True, so a learned policy cannot lean
on them by accident.

A trained policy's `inputs` are the input settings of its training runs (`aerialvla.formats.inputs`), which
the closed loop builds its steps with; a baseline has none and flies with the evaluation's defaults.

The implementations import this interface and nothing here imports them: the factory that builds
one from a command-line spec is `aerialvla.eval.registry.load_policy`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from aerialvla.formats.traveluav.layout import SceneObjectSpec
from aerialvla.kernel.errors import AerialVLAError

if TYPE_CHECKING:
    from aerialvla.formats.inputs import InputSettings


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
        from aerialvla.kernel.mosaic import decode_jpeg_rgb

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
