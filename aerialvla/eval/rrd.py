"""A Rerun recording of one closed-loop episode (`--rrd`): what the policy saw and did, step by step.

Entities (one "step" timeline, the policy step; static data logged once):
    episode/summary        the episode, the policy, how it ended (markdown, static)
    episode/target         the target (static), episode/start (static)
    episode/path           the flown path so far (every logged sample up to the step)
    episode/drone          the pose at the step
    episode/mosaic         the 224x224 mosaic the policy saw (JPEG)
    episode/prompt         the prompt text; episode/action the policy's text and its decoding
"""

from __future__ import annotations

from pathlib import Path

import rerun as rr

from aerialvla.eval.episodes import EpisodeSource
from aerialvla.eval.loop import Flight
from aerialvla.kernel.actions import action_text
from pipeline.atomic import write_atomic

APP_ID = "aerialvla-eval"
TARGET_COLOUR = (200, 0, 200)
PATH_COLOUR = (30, 120, 255)
ROOT = "episode"


def write_episode_rrd(path: Path, episode: EpisodeSource, flight: Flight, policy: str) -> Path:
    def writer(tmp: Path) -> None:
        rec = rr.RecordingStream(APP_ID, recording_id=f"{policy}/{episode.episode_id}")
        rec.save(tmp)
        _log(rec, episode, flight, policy)
        rec.flush()
        rec.disconnect()

    write_atomic(Path(path), writer)
    return Path(path)


def _log(rec: rr.RecordingStream, e: EpisodeSource, f: Flight, policy: str) -> None:
    summary = (f"# {policy} on {e.episode_id}\n\nsplit {e.split}, {e.difficulty} "
               f"(ground-truth path {e.gt_path_length:.1f} m), target {e.target.name} ({e.target.asset})\n\n"
               f"ended: **{f.termination}** {f.detail} after {len(f.steps)} steps; success {f.success}, "
               f"oracle {f.oracle}, final distance to the target {f.final_distance:.1f} m\n\n"
               f"description: {e.description}")
    rec.log(f"{ROOT}/summary", rr.TextDocument(summary, media_type=rr.MediaType.MARKDOWN), static=True)
    rec.log(f"{ROOT}/target", rr.Points3D([e.target.position], colors=[TARGET_COLOUR], radii=[2.0],
                                          labels=["target"]), static=True)
    rec.log(f"{ROOT}/start", rr.Points3D([e.start_position], colors=[(40, 170, 40)], radii=[1.0], labels=["start"]),
            static=True)
    positions = [s.position for s in f.samples]
    for s in f.steps:
        rec.set_time("step", sequence=s.step)
        here = positions[s.log_index]
        rec.log(f"{ROOT}/drone", rr.Points3D([here], colors=[PATH_COLOUR], radii=[0.8]))
        rec.log(f"{ROOT}/path", rr.LineStrips3D([positions[:s.log_index + 1]], colors=[PATH_COLOUR], radii=[0.2]))
        if s.mosaic is not None:
            rec.log(f"{ROOT}/mosaic", rr.EncodedImage(contents=s.mosaic, media_type="image/jpeg"))
        rec.log(f"{ROOT}/prompt", rr.TextLog(s.prompt))
        decoded = "unparsable (no-op)" if s.bins is None and not s.land else ("LAND" if s.land else action_text(s.bins, False))
        rec.log(f"{ROOT}/action", rr.TextLog(f"{s.text!r} -> {decoded}"))
    rec.set_time("step", sequence=len(f.steps))
    rec.log(f"{ROOT}/path", rr.LineStrips3D([positions], colors=[PATH_COLOUR], radii=[0.2]))
    rec.log(f"{ROOT}/drone", rr.Points3D([positions[-1]], colors=[PATH_COLOUR], radii=[0.8]))
