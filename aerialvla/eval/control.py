"""Executing one decoded action (dx, dz, dpsi) through the AirSim client: the two control modes.

The action is in the heading frame of the pose the policy saw (dx forward, dz down, dpsi yaw
change), the frame the labels were computed in (`aerialvla.kernel.actions.body_offsets`).

- `paper` (default, the paper's): the offset as one velocity command at SPEED_M_S along
  (dx, dz), duration = distance / speed, with free yaw (MaxDegreeOfFreedom, the heading turning to
  yaw + dpsi meanwhile). A turn the move is too short for is finished with rotateToYaw after it.
  A pure turn (dx = dz = 0) is rotateToYaw alone.
- `release` (the released code's): rotate to the new yaw first; move along (dx, dz) in the new
  heading only when |dpsi| < RELEASE_TURN_LIMIT_RAD, else change altitude only; brake 0.5 s.

Each step records SAMPLES_PER_STEP state samples, as the benchmark's loop does (it logs five per
step): paper splits its move into five equal commands (one command's motion: same setpoint), release
samples after the turn, after each third of the move and after the brake. A step stops at the
first sample that carries a new collision; the loop pads the step to five samples.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from aerialvla.eval.client import AirSimLink, Sample
from aerialvla.kernel.geometry import wrap_angle, yaw_of

CONTROL_MODES = ("paper", "release")
SPEED_M_S = 1.0
SAMPLES_PER_STEP = 5
RELEASE_TURN_LIMIT_RAD = 0.25
BRAKE_S = 0.5
YAW_DONE_RAD = 1e-3  # a paper move that leaves more of its turn than this is followed by rotateToYaw


def execute(link: AirSimLink, mode: str, action: tuple[float, float, float], start: Sample,
            is_collision: Callable[[Sample], bool]) -> list[Sample]:
    """Fly `action` from `start`; the samples taken (SAMPLES_PER_STEP, fewer after a collision)."""
    if mode == "paper":
        return _paper(link, action, start, is_collision)
    if mode == "release":
        return _release(link, action, start, is_collision)
    raise ValueError(f"unknown control mode {mode!r}; choose one of {', '.join(CONTROL_MODES)}")


class _Steps:
    """Issue motion calls, sampling after each, until a collision stops the step."""

    def __init__(self, link: AirSimLink, is_collision: Callable[[Sample], bool]) -> None:
        self.link, self.is_collision, self.samples = link, is_collision, []

    @property
    def stopped(self) -> bool:
        return bool(self.samples) and self.is_collision(self.samples[-1])

    def then(self, motion: Callable[[], None] | None) -> None:
        if self.stopped:
            return
        if motion is not None:
            motion()
        self.samples.append(self.link.sample())


def _paper(link: AirSimLink, action: tuple[float, float, float], start: Sample,
           is_collision: Callable[[Sample], bool]) -> list[Sample]:
    dx, dz, dpsi = action
    yaw0 = yaw_of(start.orientation)
    yaw1 = yaw0 + dpsi
    steps = _Steps(link, is_collision)
    distance = math.hypot(dx, dz)
    if distance == 0.0:
        for k in range(1, SAMPLES_PER_STEP + 1):
            steps.then(lambda k=k: link.rotate_to(yaw0 + dpsi * k / SAMPLES_PER_STEP))
        return steps.samples
    v = SPEED_M_S / distance
    vx, vy, vz = math.cos(yaw0) * dx * v, math.sin(yaw0) * dx * v, dz * v
    slice_s = distance / SPEED_M_S / SAMPLES_PER_STEP
    for _ in range(SAMPLES_PER_STEP):
        steps.then(lambda: link.move(vx, vy, vz, slice_s, yaw1))
    if not steps.stopped and abs(wrap_angle(yaw1 - yaw_of(steps.samples[-1].orientation))) > YAW_DONE_RAD:
        link.rotate_to(yaw1)  # the turn outlasted the move: finish it, the step's last sample after it
        steps.samples[-1] = link.sample()
    return steps.samples


def _release(link: AirSimLink, action: tuple[float, float, float], start: Sample,
             is_collision: Callable[[Sample], bool]) -> list[Sample]:
    dx, dz, dpsi = action
    yaw1 = yaw_of(start.orientation) + dpsi
    steps = _Steps(link, is_collision)
    steps.then((lambda: link.rotate_to(yaw1)) if dpsi != 0.0 else None)
    if abs(dpsi) < RELEASE_TURN_LIMIT_RAD:
        distance = math.hypot(dx, dz)
        direction = (math.cos(yaw1) * dx, math.sin(yaw1) * dx, dz)
    else:
        distance = abs(dz)
        direction = (0.0, 0.0, dz)
    moves = SAMPLES_PER_STEP - 2
    if distance > 0.0:
        vx, vy, vz = (c * SPEED_M_S / distance for c in direction)
        for _ in range(moves):
            steps.then(lambda: link.move(vx, vy, vz, distance / SPEED_M_S / moves, yaw1))
    else:
        for _ in range(moves):
            steps.then(None)
    steps.then(lambda: link.move(0.0, 0.0, 0.0, BRAKE_S, yaw1))
    return steps.samples
