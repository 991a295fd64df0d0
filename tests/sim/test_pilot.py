import dataclasses
import math

import numpy as np
import pytest

from aerialvla.kernel.geometry import yaw_of
from aerialvla.sim.pilot import IMAGE_TICKS, Expert, Pilot, PilotProfile, city_altitude_cap, delayed_route
from aerialvla.sim.vehicle import Multirotor
from aerialvla.sim.world import Box, World

GREY = (120, 120, 120)
PILOT = Pilot(speed=6.0, altitude=15.0, climb_rate=3.0, descent_rate=3.0, takeoff_delay=1.0, hover=0.5,
              reaction_delay=(1.5, 1.5), ceiling=15.0)


def corner_world() -> World:
    """A tall block the route must go round: start south-west, landing spot north-east of it."""
    block = Box((-30, -30, -40), (30, 30, 0), GREY, "block", 1)
    return World(name="T", seed=0, style="city", half_extent=150.0, static=[block])


def fly(world, pilot, start, spot, yaw=0.0, seed=0, target=None):
    expert = Expert(world, pilot, np.random.default_rng(seed))
    plan = expert.plan(start, spot)
    return expert.fly(Multirotor(world, start, yaw=yaw), plan, target)


def test_expert_takes_off_cruises_and_lands_on_the_spot():
    w = corner_world()
    start, spot = np.array([-50.0, -50.0, 0.0]), np.array([50.0, 50.0, 0.0])
    f = fly(w, PILOT, start, spot, yaw=math.pi)
    assert f.outcome == "landed" and f.collision is None
    assert np.linalg.norm(f.final_position - spot) < 0.5
    ticks = [t.tick for t in f.ticks]
    assert ticks == list(range(len(ticks))) and ticks[-1] % IMAGE_TICKS == 0
    assert f.ticks[0].state.landed and f.ticks[-1].state.landed
    z = np.array([t.state.position[2] for t in f.ticks])
    assert z.min() == pytest.approx(-15.0, abs=0.5)
    speed = np.array([np.hypot(*t.state.linear_velocity[:2]) for t in f.ticks])
    assert speed.max() == pytest.approx(6.0, abs=0.05)
    # The take-off reaction delay: the heading is held for the first second of the climb.
    yaws = np.array([yaw_of(t.state.orientation) for t in f.ticks])
    assert np.all(np.abs(np.array([math.remainder(y - math.pi, 2 * math.pi) for y in yaws[:10]])) < 1e-9)
    assert w.clearance(np.array([t.state.position for t in f.ticks])).min() > 1.0


def test_a_fly_out_pilot_leaves_the_column_while_climbing_and_ends_hovering_above_the_spot():
    w = corner_world()
    start, spot = np.array([-50.0, -50.0, 0.0]), np.array([50.0, 50.0, 0.0])
    pilot = dataclasses.replace(PILOT, fly_out=True, end_hover_m=3.0)
    f = fly(w, pilot, start, spot, yaw=math.pi)
    assert f.outcome == "hovering" and f.collision is None
    last = f.ticks[-1].state
    assert not last.landed and last.position[2] == pytest.approx(-3.0, abs=0.25)
    assert np.linalg.norm(last.position[:2] - spot[:2]) < 0.5 and f.ticks[-1].tick % IMAGE_TICKS == 0
    z = np.array([t.state.position[2] for t in f.ticks])
    xy = np.array([t.state.position[:2] for t in f.ticks])
    below_cruise = z > -14.5
    climbing = below_cruise & (np.arange(len(z)) < int(np.argmin(z)))
    # Out along the first leg before cruise level: at least 5 m from the column while still low.
    assert np.linalg.norm(xy[climbing] - start[:2], axis=1).max() > 5.0
    # The climb's straight-up twin stays on the column until cruise level.
    g = fly(w, PILOT, start, spot, yaw=math.pi)
    gz = np.array([t.state.position[2] for t in g.ticks])
    gxy = np.array([t.state.position[:2] for t in g.ticks])
    g_climb = (gz > -14.5) & (np.arange(len(gz)) < int(np.argmin(gz)))
    assert np.linalg.norm(gxy[g_climb] - start[:2], axis=1).max() < 0.5
    assert w.clearance(np.array([t.state.position for t in f.ticks])).min() > 1.0
    # The distance to the landing spot falls within 8 image steps (the no-progress window is 9).
    d = np.linalg.norm(np.array([t.state.position for t in f.ticks if t.tick % IMAGE_TICKS == 0]) - spot, axis=1)
    assert int(np.nonzero(np.diff(d) < 0)[0][0]) + 1 <= 8


def test_yaw_is_constant_on_straight_legs_and_follows_the_flight_direction():
    w = corner_world()
    f = fly(w, PILOT, np.array([-50.0, -50.0, 0.0]), np.array([50.0, 50.0, 0.0]))
    yaws = np.unwrap([yaw_of(t.state.orientation) for t in f.ticks])
    rate = np.abs(np.diff(yaws)) / 0.1
    v = np.array([t.state.linear_velocity[:2] for t in f.ticks])
    cruising = np.hypot(v[:, 0], v[:, 1]) > 5.9  # at full cruise speed, i.e. on a straight leg
    assert cruising.sum() > 50
    # Straight (yaw rate ~0) except for the few ticks of the one shallow corner taken at full
    # speed (16 degrees at the 90 deg/s yaw limit: under 0.2 s) and the decaying settle after it.
    r = rate[cruising[1:]]
    assert (r > 0.02).sum() <= 3 and np.median(r) < 1e-9
    heading = np.arctan2(v[cruising, 1], v[cruising, 0])
    err = np.array([math.remainder(a - b, 2 * math.pi) for a, b in zip(heading, yaws[cruising])])
    # the velocity settles on the new heading within 0.6 s of that corner (velocity time constant)
    assert (np.abs(err) > math.radians(2)).sum() <= 6 and np.median(np.abs(err)) < 1e-9


def test_pilot_turns_to_face_the_target_over_the_landing_spot():
    w = corner_world()
    spot, target = np.array([50.0, 50.0, 0.0]), np.array([50.0, 44.0, 0.0])  # target due west of the spot
    f = fly(w, PILOT, np.array([-50.0, -50.0, 0.0]), spot, target=target)
    assert f.outcome == "landed"
    assert yaw_of(f.ticks[-1].state.orientation) == pytest.approx(-math.pi / 2, abs=1e-9)
    without = fly(w, PILOT, np.array([-50.0, -50.0, 0.0]), spot)
    assert abs(yaw_of(without.ticks[-1].state.orientation) + math.pi / 2) > 0.5  # kept the last leg's heading


def test_reaction_delay_flies_straight_past_the_planned_corner():
    w = corner_world()
    route = np.array([[-50.0, -50.0], [-50.0, 50.0], [50.0, 50.0]])  # north, then east at the corner
    new, used = delayed_route(w, route, -15.0, [9.0], clearance=4.0)
    assert used == [9.0]
    np.testing.assert_allclose(new, [[-50, -50], [-50, 59], [50, 50]])
    # Next to a wall the overshoot is cut to what keeps the clearance (2/3, 1/3 of it, or nothing).
    wall = World(name="T", seed=0, style="city", half_extent=150.0,
                 static=[Box((-30, -30, -40), (30, 30, 0), GREY, "b", 1), Box((-60, 54, -40), (60, 70, 0), GREY, "w", 2)])
    route = np.array([[-50.0, -50.0], [-50.0, 45.0], [50.0, 45.0]])
    _, used = delayed_route(wall, route, -15.0, [9.0], clearance=4.0)
    assert used == [3.0]  # 45 + 9 or 45 + 6 would come within 4 m of the wall at y = 54


def test_same_seed_same_flight():
    w = corner_world()
    start, spot = np.array([-50.0, -50.0, 0.0]), np.array([50.0, 50.0, 0.0])
    rng = np.random.default_rng(3)
    pilot = Pilot.draw(PilotProfile(), rng)
    a = fly(w, pilot, start, spot, seed=7)
    b = fly(w, pilot, start, spot, seed=7)
    assert len(a.ticks) == len(b.ticks)
    assert all(np.array_equal(x.state.position, y.state.position) for x, y in zip(a.ticks, b.ticks))
    assert a.reaction_delays == b.reaction_delays


def test_pilot_draws_stay_in_the_profile_and_the_city_cap_applies():
    rng = np.random.default_rng(0)
    for _ in range(50):
        p = Pilot.draw(PilotProfile(), rng, altitude_cap=18.0)
        assert 3.0 <= p.speed <= 8.0 and 10.0 <= p.altitude <= 18.0 and 0.5 <= p.takeoff_delay <= 2.0
    w = corner_world()  # one 40 m block: cap = 40 - 5
    assert city_altitude_cap(w, np.array([-50.0, -50, 0])) == 35.0
    park = World(name="P", seed=0, style="park", half_extent=150.0, static=w.static)
    assert city_altitude_cap(park, np.array([-50.0, -50, 0])) is None


def fly_real(map_name, seed, index, profile):
    from aerialvla.sim.recorder import fly_episode
    from aerialvla.sim.simulate import prepare_attempt

    world, spec, rng = prepare_attempt(map_name, seed, index, 0, profile)
    return fly_episode(world, spec, rng)


def test_two_short_episodes_on_real_maps_land_near_the_target():
    from aerialvla.sim.simulate import QUICK_PROFILE

    for map_name in ("CityBlocks", "ForestPark"):
        result, flight = fly_real(map_name, 9, 0, QUICK_PROFILE)
        assert result.ok and flight.outcome == "landed" and flight.collision is None
        assert result.landing_error_m <= 12.0  # landing spot: 2-6 m beyond the target's footprint radius


@pytest.mark.slow
def test_expert_success_over_36_episodes_on_every_map_style():
    from aerialvla.sim.maps import DEFAULT_MAPS
    from aerialvla.sim.simulate import EpisodeProfile

    results = [fly_real(m, 2024, i, EpisodeProfile())[0] for m in DEFAULT_MAPS for i in range(12)]
    ok = [r for r in results if r.ok]
    assert len(ok) >= 35, [r.reason for r in results if not r.ok]  # >= 95% of 36 (first attempts only)
    assert not any(r.reason and r.reason.startswith("collision") for r in results)
    assert all(r.landing_error_m <= 20.0 for r in ok)
    lengths = [r.path_length_m for r in ok]
    assert min(lengths) < 250.0 < max(lengths)  # both easy and hard episodes
