"""The expert lands where the demonstration ended (at least LAND_HOVER_M up) and climbs the
action's whole dz range per step on a vertical leg, so no image step of its take-off is at the
height it lands at (a one-frame policy could not tell a take-off from a landing there); after
that first step it flies out while climbing, so a vertical move in the air is a descent."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from evalkit import TINY

from aerialvla.eval.episodes import select_episodes
from aerialvla.eval.expert import (FLY_OUT_RUN_PER_RISE, LAND_HOVER_M, STEP_M, TURN_IN_PLACE_DEG, VERTICAL_STEP_M,
                                  ExpertPolicy)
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


def test_the_take_off_climbs_one_step_then_flies_out_onto_the_first_leg(tmp_path: Path) -> None:
    episode = first_episode(tmp_path, TINY)
    expert = ExpertPolicy(preset="paper")
    expert.reset(episode)
    start = np.asarray(episode.reference_path[0], dtype=np.float64)
    expert.label(tuple(start), (0.0, 0.0, 0.0, 1.0))
    plan = expert.plan
    assert plan[1].tolist() == [start[0], start[1], start[2] - VERTICAL_STEP_M]  # one vertical step
    run = float(np.hypot(*(plan[2, :2] - start[:2])))
    rise = float(plan[1, 2] - plan[2, 2])
    assert plan[2, 2] == -expert.altitude and any(run / rise == pytest.approx(r) for r in FLY_OUT_RUN_PER_RISE)
    # the join lies on the first cruise leg: the climb-out ends heading where the cruise goes
    leg, out = plan[3, :2] - plan[2, :2], plan[2, :2] - start[:2]
    assert abs(float(leg[0] * out[1] - leg[1] * out[0])) < 1e-6 * float(np.hypot(*leg) * np.hypot(*out))
    # on the climb-out, facing along it, the label moves forward and up by the leg's slope
    heading = math.atan2(out[1], out[0])
    (dx, dz, dpsi), land = expert.label(tuple(plan[1]), (0.0, 0.0, math.sin(heading / 2), math.cos(heading / 2)))
    assert not land and abs(dpsi) < 1e-9
    assert dx == pytest.approx(min(STEP_M, VERTICAL_STEP_M * run / rise))
    assert -dz == pytest.approx(dx * rise / run)


def test_a_blocked_climb_out_keeps_the_vertical_column(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    episode = first_episode(tmp_path, TINY)
    expert = ExpertPolicy(preset="paper")
    expert.reset(episode)
    monkeypatch.setattr(expert.world, "clearance", lambda points: np.zeros(len(points)))
    start = np.asarray(episode.reference_path[0], dtype=np.float64)
    plan = expert._make_plan(start, airborne=False)
    assert plan is not None and plan[1, :2].tolist() == start[:2].tolist() and plan[1, 2] == -expert.altitude


@pytest.mark.parametrize("off_deg", [30.0, -45.0, 90.0, 150.0])
def test_a_turn_within_the_forward_sectors_moves_while_turning(tmp_path: Path, off_deg: float) -> None:
    """On the first cruise leg with the nose off_deg off it: beyond TURN_IN_PLACE_DEG a turn in place,
    within it forward by the aim point's distance along the nose, turning by the whole error."""
    episode = first_episode(tmp_path, TINY)
    expert = ExpertPolicy(preset="paper")
    expert.reset(episode)
    expert.label(tuple(episode.reference_path[0]), (0.0, 0.0, 0.0, 1.0))
    a, b = expert.plan[2], expert.plan[3]  # the first cruise leg (here to above the goal), level
    assert a[2] == b[2] and float(np.hypot(*(b - a)[:2])) > 1.02 * STEP_M / 0.99
    along = math.atan2(b[1] - a[1], b[0] - a[0])
    yaw = along - math.radians(off_deg)  # the leg lies off_deg to the right of the nose
    p = a + (b - a) * 0.01
    expert.k = 2  # on that leg (as `_advance` would have it after flying there)
    (dx, dz, dpsi), land = expert.label(tuple(p), (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)))
    assert not land and dz == pytest.approx(0.0, abs=1e-9)
    assert dpsi == pytest.approx(math.radians(off_deg), abs=0.02)  # the aim point is STEP_M ahead on the leg
    if abs(off_deg) > TURN_IN_PLACE_DEG:
        assert dx == 0.0
    else:
        assert dx == pytest.approx(STEP_M * math.cos(dpsi), rel=1e-6)
