"""The flight loop through the unmodified cosysairsim client against the embedded server: the
landing rule, each termination at its exact step, the five samples per step, both control modes,
and the policy's view built exactly as the curation builds a frame."""

import math
from pathlib import Path

import pytest
from evalkit import TARGET, Script, one_building_world, source, yaw_deg

from aerialvla.eval.client import connect
from aerialvla.eval.episodes import select_episodes
from aerialvla.eval.loop import LoopSettings, fly
from aerialvla.formats.traveluav.png import decode_png
from aerialvla.formats.traveluav.reader import read_log_ticks, read_mark_target
from aerialvla.kernel.hints import hint_at
from aerialvla.kernel.mosaic import mosaic_jpeg
from aerialvla.kernel.prompt import build_prompt
from aerialvla.sim.maps import build_world
from aerialvla.sim.server import SimServer

PAPER = LoopSettings()


def positions(flight):
    return [s.position for s in flight.samples]


def test_a_collision_ends_the_episode_with_the_simulators_own_flag(link):
    # north at 10 m into the building whose south face is 20 m ahead: 3.98 m steps, the fifth hits it
    f = fly(link, Script(["78 49 49"]), source(), PAPER, seed=0)
    assert (f.termination, f.detail, len(f.steps)) == ("collision", "building_a", 5)
    assert len(f.samples) == 1 + 5 * 5 and sorted(f.images) == [0, 5, 10, 15, 20, 25]
    last = f.samples[-1]
    assert last.collided and last.position[0] < 20.0 - 0.5 + 1e-6  # stopped at its last free position
    assert not any(s.collided for s in f.samples[:20])
    assert not f.success and not f.landed


def test_no_progress_ends_after_nine_steps_without_approach(link):
    # turning in place keeps the distance: 10 per-step samples (the start and 9 steps), none smaller
    f = fly(link, Script(["00 49 70"]), source(), PAPER, seed=0)
    assert (f.termination, len(f.steps), len(f.samples)) == ("no_progress", 9, 46)
    assert {p for p in positions(f)} == {(0.0, 0.0, -10.0)}


def test_stuck_after_fifteen_steps_without_horizontal_motion(link):
    # straight down 0.204 m a step from 60 m: the distance shrinks (no "no progress"), the position does not move
    f = fly(link, Script(["00 51 49"]), source(start=(0.0, 0.0, -60.0)), PAPER, seed=0)
    assert (f.termination, len(f.steps)) == ("stuck", 15)
    xs = {p[:2] for p in positions(f)}
    assert xs == {(0.0, 0.0)} and positions(f)[-1][2] > -60.0 + 15 * 0.15


def test_the_step_limit(link):
    f = fly(link, Script(["20 49 49"]), source(), LoopSettings(max_steps=3), seed=0)
    assert (f.termination, len(f.steps), len(f.samples)) == ("step_limit", 3, 16)


def test_landing_ends_the_episode_and_succeeds_within_20_m(link):
    near = source(start=(45.0, 0.0, -10.0))  # 18.03 m from the car at (60, 0, 0)
    f = fly(link, Script(["12 49 49", "Action: 00 49 49 LAND"]), near, PAPER, seed=0)
    assert (f.termination, len(f.steps), len(f.samples)) == ("landed", 2, 6)
    assert f.steps[-1].land and f.success and f.oracle and f.final_distance < 20.0
    far = fly(link, Script(["00 49 49 LAND"]), source(), PAPER, seed=0)
    assert far.landed and not far.success and not far.oracle and len(far.samples) == 1  # 60.8 m away
    near_zero = fly(link, Script(["01 50 48"]), near, PAPER, seed=0)  # within one bin of 00 49 49 on every axis
    assert near_zero.landed and near_zero.steps[0].bins == (1, 50, 48) and near_zero.success


def test_an_unparsable_text_is_a_counted_no_op(link):
    f = fly(link, Script(["hello", "12 34", "00 49 49 LAND"]), source(), PAPER, seed=0)
    assert f.unparsable == 2 and [s.bins for s in f.steps] == [None, None, (0, 49, 49)]
    assert len(f.samples) == 11 and {p for p in positions(f)} == {(0.0, 0.0, -10.0)}


def test_oracle_is_a_flown_position_within_20_m(link):
    # north along y = 15 at 10 m: the car at (60, 0, 0) comes within sqrt(15^2 + 10^2) = 18.0 m, then recedes
    f = fly(link, Script(["78 49 49"]), source(start=(0.0, 15.0, -10.0)), PAPER, seed=0)
    assert f.termination == "no_progress" and f.oracle and not f.success
    assert min(f.distances()) < 20.0 < f.final_distance


def test_paper_moves_along_the_old_heading_while_turning_release_turns_first(link):
    # dz bin 00 = 5 m up, dpsi bin 80 = 80/98*2pi - pi = 1.988 rad; dx bin 78 = 3.98 m
    paper = fly(link, Script(["78 00 80", "00 49 49 LAND"]), source(), PAPER, seed=0)
    end = positions(paper)[-1]
    assert end[0] > 2.5 and abs(end[1]) < 1e-6 and end[2] < -10.0 - 3.0  # north (the old heading) and up
    assert yaw_deg(paper.samples[-1].orientation) == pytest.approx(math.degrees(80 / 98 * 2 * math.pi - math.pi), abs=1e-6)
    release = fly(link, Script(["78 00 80", "00 49 49 LAND"]), source(), LoopSettings(control="release"), seed=0)
    end = positions(release)[-1]
    # |dpsi| >= 0.25 rad: turn, then altitude only (no forward motion), then brake
    assert math.hypot(end[0], end[1]) < 1e-6 and end[2] == pytest.approx(-15.0, abs=0.3)
    assert yaw_deg(release.samples[1].orientation) == pytest.approx(math.degrees(80 / 98 * 2 * math.pi - math.pi), abs=1e-6)
    straight = fly(link, Script(["78 49 51", "00 49 49 LAND"]), source(), LoopSettings(control="release"), seed=0)
    end = positions(straight)[-1]
    assert end[0] > 3.0 and end[1] > 0.0  # a small turn (0.128 rad right) first, then forward in the new heading


def test_the_policy_sees_the_curations_mosaic_and_prompt(recorded_with_images: Path):
    [e] = select_episodes(recorded_with_images)
    traj = recorded_with_images / e.episode_id
    with SimServer(build_world(e.map_name), port=0) as server:
        server.start()
        link = connect(*server.address)
        policy = Script(["00 49 49 LAND"])
        fly(link, policy, e, PAPER, seed=0)
        link.close()
    [o] = policy.seen
    expected = mosaic_jpeg(decode_png((traj / "frontcamera" / "000000.png").read_bytes()),
                           decode_png((traj / "downcamera" / "000000.png").read_bytes()),
                           size=224, mode="direct", quality=95)
    assert o.image_jpeg == expected  # byte for byte: same scene spawned, same renderer, same decoder, same encoder
    first = read_log_ticks(traj)[0]
    name, target = read_mark_target(traj)
    _, _, hint = hint_at(first.position, first.orientation, target)
    assert o.hint == hint and o.prompt == build_prompt(hint, e.description)
    assert o.position is None and o.target is None  # not privileged
    assert e.target.name == name and TARGET != target


def test_the_airsim_1_8_1_client_flies_the_same_steps():
    pytest.importorskip("airsim")  # installed by hand (README); not in CI
    flights = []
    for client in ("cosysairsim", "airsim"):
        with SimServer(one_building_world(), port=0) as server:
            server.start()
            link = connect(*server.address, client=client)
            flights.append(fly(link, Script(["78 49 55", "40 40 45", "00 49 49 LAND"]), source(), PAPER, seed=0))
            link.close()
    a, b = flights
    assert a.samples == b.samples and a.images == b.images and len(a.samples) == 11
