"""The expert lands where the demonstration ended (at least LAND_HOVER_M up) and climbs the
action's whole dz range per step on a vertical leg, so no image step of its take-off is at the
height it lands at (a one-frame policy could not tell a take-off from a landing there)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest
from evalkit import TINY

from aerialvla.eval.episodes import select_episodes
from aerialvla.eval.expert import LAND_HOVER_M, VERTICAL_STEP_M, ExpertPolicy
from aerialvla.policy import Episode
from aerialvla.sim.simulate import EpisodeProfile, simulate


def first_episode(tmp_path: Path, profile: EpisodeProfile) -> Episode:
    simulate(tmp_path, ["LowTown"], 1, 41, 1, progress=False, profile=profile, splits=("train",))
    [s] = select_episodes(tmp_path, splits=["train"])
    return Episode(episode_id=s.episode_id, map_name=s.map_name, split=s.split, difficulty=s.difficulty,
                   description=s.description, preset="paper", seed=0, target=s.target.position, scene=s.scene,
                   reference_path=s.gt_positions)


@pytest.mark.parametrize("end_hover_m", [None, 2.8])
def test_the_plan_ends_where_the_demonstration_ended_and_take_off_steps_are_whole(tmp_path: Path,
                                                                                end_hover_m: float | None) -> None:
    episode = first_episode(tmp_path, replace(TINY, pilot=replace(TINY.pilot, end_hover_m=end_hover_m)))
    end_z = episode.reference_path[-1][2]
    assert (end_z > -0.1) if end_hover_m is None else (-3.0 < end_z < -2.6)  # touchdown / hovering 2.8 m up
    expert = ExpertPolicy(preset="paper")
    expert.reset(episode)
    start = episode.reference_path[0]
    (dx, dz, _), land = expert.label(start, (0.0, 0.0, 0.0, 1.0))
    assert not land and dx == 0.0 and dz == -VERTICAL_STEP_M == -5.0  # the take-off climbs 5 m, not 4
    assert expert.plan[-1, 2] == min(end_z, -LAND_HOVER_M)  # NED: at least 1 m up, else the demo's own hover
