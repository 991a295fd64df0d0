"""One closed-loop episode: observe, ask the policy, decode, fly, until a termination.

Each step: the front and down views (simGetImages, PNG) -> the curation's mosaic JPEG
(`mosaic_jpeg` on the curation's PNG decoder's arrays, at the policy's input settings:
`loop_settings`); the hint from the current pose and the target (`hint_at`) and the prompt
(`build_prompt`) with the episode's seeded description; the policy's text, parsed with the labels'
codec (`parse_action_text`, `dequantize`); the action flown by the control mode
(`control.execute`), five state samples logged.

Rules (evaluation.md, aerialvla.md), and where they differ from the benchmark's loop:
- landing: LAND in the text, or an action within one bin of zero on every axis
  (`actions.is_near_zero`); the episode ends at the landing decision (the benchmark's stop comes
  from a detector and a far stop does not end its episode); success = landing within SUCCESS_M
  (3D, inclusive) of the target;
- an unparsable text is a no-op step (five copies of the current state), counted;
- terminations: MAX_STEPS policy steps; collision = the simulator's own collision flag (new since
  the episode started; the benchmark uses depth heuristics instead); stuck = less than STUCK_M of
  horizontal motion over STUCK_STEPS steps; no progress = the per-step distance to the target
  (start included) not decreasing anywhere in its last PROGRESS_SAMPLES entries (the benchmark's
  rule: ties are no progress);
- oracle = some logged position strictly within SUCCESS_M of the target (the benchmark tests the
  commanded waypoints instead); a success is an oracle success too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from aerialvla.eval.client import AirSimLink, Sample
from aerialvla.eval.control import SAMPLES_PER_STEP, execute
from aerialvla.eval.episodes import EpisodeSource
from aerialvla.formats.inputs import InputSettings
from aerialvla.formats.traveluav.png import decode_png
from aerialvla.kernel.actions import dequantize, is_near_zero, parse_action_text, preset
from aerialvla.kernel.errors import PolicyFailure, SimulatorError
from aerialvla.kernel.hints import hint_at
from aerialvla.kernel.mosaic import mosaic_jpeg
from aerialvla.kernel.prompt import build_prompt
from aerialvla.policy import Episode, Observation, Policy

MAX_STEPS = 200
SUCCESS_M = 20.0
STUCK_STEPS, STUCK_M = 15, 0.05
PROGRESS_SAMPLES = 10


@dataclass(frozen=True)
class LoopSettings:
    control: str = "paper"
    preset: str = "paper"
    mosaic_size: int = 224
    mosaic_mode: str = "direct"
    mosaic_quality: int = 95
    max_steps: int = MAX_STEPS


def loop_settings(inputs: InputSettings, *, control: str = "paper", max_steps: int = MAX_STEPS) -> LoopSettings:
    """The loop of a policy flying with `inputs`: their mosaic, their action preset."""
    return LoopSettings(control=control, preset=inputs.preset, mosaic_size=inputs.mosaic_size,
                        mosaic_mode=inputs.mosaic_mode, mosaic_quality=inputs.mosaic_quality, max_steps=max_steps)


@dataclass(frozen=True)
class StepRecord:
    step: int
    log_index: int  # the log sample (and images) the policy saw
    hint: str
    prompt: str
    text: str  # the policy's output as given
    bins: tuple[int, int, int] | None
    land: bool  # the landing decision (LAND, or near zero)
    mosaic: bytes | None  # kept only when asked (Rerun recordings)


@dataclass
class Flight:
    samples: list[Sample]  # log index -> sample; index 0 is the start
    images: dict[int, tuple[bytes, bytes]]  # log index -> (front PNG, down PNG)
    steps: list[StepRecord] = field(default_factory=list)
    termination: str = "step_limit"
    detail: str = ""
    target: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @property
    def landed(self) -> bool:
        return self.termination == "landed"

    def distances(self) -> np.ndarray:
        p = np.array([s.position for s in self.samples], dtype=np.float64)
        return np.linalg.norm(p - np.asarray(self.target, dtype=np.float64), axis=1)

    @property
    def final_distance(self) -> float:
        return float(self.distances()[-1])

    @property
    def success(self) -> bool:
        return self.landed and self.final_distance <= SUCCESS_M

    @property
    def oracle(self) -> bool:
        return self.success or bool((self.distances() < SUCCESS_M).any())

    @property
    def unparsable(self) -> int:
        return sum(1 for s in self.steps if s.bins is None and not s.land)


def policy_episode(source: EpisodeSource, settings: LoopSettings, seed: int, privileged: bool) -> Episode:
    extra = {}
    if privileged:
        extra = dict(target=source.target.position, scene=source.scene, reference_path=source.gt_positions)
    return Episode(episode_id=source.episode_id, map_name=source.map_name, split=source.split,
                   difficulty=source.difficulty, description=source.description, preset=settings.preset, seed=seed,
                   **extra)


def fly(link: AirSimLink, policy: Policy, source: EpisodeSource, settings: LoopSettings, seed: int, *,
        keep_mosaics: bool = False) -> Flight:
    """Fly one episode: spawn its scene, run the steps, destroy the scene again."""
    start = link.start_episode(source.start_position, source.start_orientation, source.scene)
    try:
        flight = _run(link, policy, source, settings, seed, start, keep_mosaics)
    except BaseException:
        try:  # best effort: the caller replaces a server that cannot clean up
            link.end_episode()
        except SimulatorError:
            pass
        raise
    link.end_episode()
    return flight


def _run(link: AirSimLink, policy: Policy, source: EpisodeSource, settings: LoopSettings, seed: int,
         start: Sample, keep_mosaics: bool) -> Flight:
    space = preset(settings.preset)
    target = source.target.position
    flight = Flight(samples=[start], images={0: link.images()}, target=target)
    t0 = start.time_ns

    def is_collision(s: Sample) -> bool:
        return s.collided and s.collision_time_ns > t0

    policy.reset(policy_episode(source, settings, seed, policy.privileged))
    step_positions = [start.position]
    step_distances = [math.dist(start.position, target)]
    for step in range(settings.max_steps):
        index = len(flight.samples) - 1
        now = flight.samples[index]
        front, down = flight.images[index]
        jpeg = mosaic_jpeg(decode_png(front), decode_png(down), size=settings.mosaic_size,
                           mode=settings.mosaic_mode, quality=settings.mosaic_quality)  # type: ignore[arg-type]
        _, _, hint = hint_at(now.position, now.orientation, target)
        prompt = build_prompt(hint, source.description)
        obs = Observation(step=step, image_jpeg=jpeg, prompt=prompt, hint=hint,
                          **(dict(position=now.position, orientation=now.orientation, target=target)
                             if policy.privileged else {}))
        try:
            text = policy.act(obs)
        except Exception as e:  # noqa: BLE001 - a policy bug ends this episode, not the evaluation
            raise PolicyFailure(f"policy {policy.name} raised at step {step}: {type(e).__name__}: {e}") from e
        bins, land = parse_action_text(text) if isinstance(text, str) else (None, False)
        land = land or (bins is not None and is_near_zero(bins, space))
        flight.steps.append(StepRecord(step, index, hint, prompt, text if isinstance(text, str) else repr(text),
                                       bins, land, jpeg if keep_mosaics else None))
        if land:
            flight.termination = "landed"
            return flight
        if bins is None:
            taken = [link.sample()]
        else:
            dx, dz, dpsi = (float(v) for v in dequantize(bins, space))
            taken = execute(link, settings.control, (dx, dz, dpsi), now, is_collision)
        taken += [taken[-1]] * (SAMPLES_PER_STEP - len(taken))
        flight.samples.extend(taken)
        flight.images[len(flight.samples) - 1] = link.images()
        last = taken[-1]
        step_positions.append(last.position)
        step_distances.append(math.dist(last.position, target))
        if is_collision(last):
            flight.termination, flight.detail = "collision", last.collision_object
            return flight
        if len(step_positions) > STUCK_STEPS and math.dist(last.position[:2], step_positions[-1 - STUCK_STEPS][:2]) < STUCK_M:
            flight.termination = "stuck"
            return flight
        recent = step_distances[-PROGRESS_SAMPLES:]
        if len(recent) == PROGRESS_SAMPLES and not any(b < a for a, b in zip(recent, recent[1:])):
            flight.termination = "no_progress"
            return flight
    flight.termination = "step_limit"
    return flight
