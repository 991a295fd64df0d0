"""The TravelUAV layout's names and constants, and the records its reader and writers share.

    <root>/<Map>/<uuid>/log/NNNNNN.json           one per 0.1 s log tick
    <root>/<Map>/<uuid>/<camera>/NNNNNN.png        RGB, every 5th tick
    <root>/<Map>/<uuid>/<camera>_depth/NNNNNN.png  uint8 depth, value = d / 100 * 255 (`depth`)
    <root>/<Map>/<uuid>/mark.json, object_description.json
    <root>/<Map>/<uuid>/scene_objects.json        this toolkit's addition: every object the episode spawned
    <root>/<Map>/<uuid>/expert_labels.json        this toolkit's addition (DAgger rounds)
    <root>/<Map>/<uuid>/merged_data.json          the benchmark's trajectory summary (split files point at it)
    split files: trainset.json, seen_valset.json, unseen_valset.json (`splits`)
"""

from __future__ import annotations

from dataclasses import dataclass

CAMERAS = ("frontcamera", "leftcamera", "rightcamera", "rearcamera", "downcamera")
DEPTH_SUFFIX = "_depth"
LOG_DIR = "log"
MARK_FILE = "mark.json"
DESCRIPTION_FILE = "object_description.json"
SCENE_FILE = "scene_objects.json"
MERGED_FILE = "merged_data.json"
# Our addition to the layout (DAgger rounds): the expert's label for every image frame's state.
EXPERT_LABELS_FILE = "expert_labels.json"
EXPERT_LABELS_FORMAT = "aerialvla-expert-labels"
EXPERT_LABELS_VERSION = 1
LOG_PERIOD_S = 0.1  # implied by the dataset's folder name "replay_data_log0.1_image0.5" (unverified)
IMAGE_EVERY = 5  # an image frame every 5th log tick: one action step is one image step


@dataclass(frozen=True)
class SceneObjectSpec:
    """One object spawned for an episode (the target or a distractor), as the recording stores it."""

    name: str
    asset: str
    position: tuple[float, float, float]  # NED metres
    orientation: tuple[float, float, float, float]  # (x, y, z, w)
    scale: tuple[float, float, float]
    is_target: bool = False


@dataclass(frozen=True)
class ExpertLabel:
    """The expert's answer for the state of one image frame: the action to the next image step
    (dx forward m, dz down m, dpsi rad, in the heading frame of the frame's pose) or LAND, and
    who flew that step ("expert" or "policy")."""

    tick: int
    action: tuple[float, float, float]
    land: bool
    actor: str


def depth_dir(camera: str) -> str:
    return camera + DEPTH_SUFFIX


def image_step_s(log_period_s: float = LOG_PERIOD_S) -> float:
    """Seconds between two image frames (and the span of one action): IMAGE_EVERY log periods."""
    return IMAGE_EVERY * log_period_s
