"""The scripted expert pilot: plans a route and flies it like a (seeded) human would.

Phases: take-off (vertical climb; the turn towards the route starts after a reaction delay),
cruise (straight at the next corner of the planned legs at one altitude, aiming at the corner
after it once within a short lookahead; yaw = direction of flight, so the yaw rate is 0 on
straight legs), approach (brake to a stop above the landing spot), hover, descent (turning to face
the target after a reaction delay) and landing. Everything is driven by
`Multirotor.move_by_velocity` in 0.1 s commands.

Human-like variation (seeded): cruise speed, altitude, climb and descent rates, hover time, and a
reaction delay at every planned turn: the pilot keeps flying straight for 0.5-2 s past the planned
corner before turning (shortened where flying on would break the clearance). Those frames are what
the paper's geometry filter is about: target to the side, flying straight through open space
(dropped), or flying straight because a building is beside (kept as an evasion).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from aerialvla.kernel import fdlibm
from aerialvla.kernel.geometry import vec_dot, vec_norm, wrap_angle
from aerialvla.sim.planner import NoPathError, plan_path
from aerialvla.sim.vehicle import MAX_DEGREE_OF_FREEDOM, TICK_NS, Multirotor, VehicleState
from aerialvla.sim.world import World

DETOUR_FACTOR = 1.5  # a cruise longer than this times the direct distance (+ DETOUR_SLACK_M) ...
DETOUR_SLACK_M = 20.0
CLIMB_STEP_M = 8.0  # ... makes the pilot re-plan this much higher, up to its ceiling
CLEARANCE_M = 4.0  # kept from every obstacle on cruise legs
COLUMN_CLEARANCE_M = 2.0  # around the slow vertical take-off and landing columns
GRID_RES_M = 2.0  # planner cell
# 1/s: position error -> velocity command; with the vehicle's 0.25 s velocity lag this is
# critically damped (no overshoot of the cruise altitude or the landing spot).
GAIN = 1.0
CONTROL_S = 0.1  # one velocity command per log tick
IMAGE_TICKS = 5  # the recording ends on an image tick, so the last image shows the landed drone
BRAKE_ACCEL = 2.0  # m/s^2 the pilot plans to brake with (the vehicle can do 4)
MIN_CORNER_SPEED = 1.5  # m/s through sharp corners
LAND_HEIGHT = 1.0  # m above ground where the descent hands over to land()
ALIGN_TOLERANCE = math.radians(15.0)  # heading error below which the pilot starts to cruise
FLY_OUT_MIN_FRACTION = 0.3  # of the cruise speed, flying out low (`PilotProfile.fly_out`)
FLY_OUT_LOOKAHEAD_S = 2.0  # the way ahead that must be clear at the current height, in s of flight ...
FLY_OUT_MIN_LOOKAHEAD_M = 5.0  # ... and at least this far
CORNER_MARGIN_M = 2.0  # the climb-out stops this short of the first corner
MAX_FLIGHT_S = 900.0


@dataclass(frozen=True)
class PilotProfile:
    """Ranges a pilot's choices are drawn from (uniformly)."""

    speed: tuple[float, float] = (3.0, 8.0)  # cruise, m/s
    altitude: tuple[float, float] = (10.0, 40.0)  # cruise, m above ground
    climb_rate: tuple[float, float] = (1.5, 3.0)  # m/s
    descent_rate: tuple[float, float] = (1.5, 3.0)  # m/s
    reaction_delay: tuple[float, float] = (0.5, 2.0)  # s flown straight past a planned turn
    hover: tuple[float, float] = (0.3, 1.5)  # s above the landing spot before descending
    ceiling: float = 40.0  # m: the highest a pilot climbs to get over a long detour
    # Pilot-like take-off: once the nose points along the first leg and the way ahead is clear at
    # the current height, fly out while still climbing, so the distance to the target falls from
    # the first seconds (a vertical climb makes it grow). Off: climb straight up to cruise level.
    fly_out: bool = False
    # End hovering this high (m) above the landing spot, the terminal frame (LAND) in the air, as a
    # closed loop ends at the landing decision; None: descend until touchdown.
    end_hover_m: float | None = None


@dataclass(frozen=True)
class Pilot:
    """One pilot's drawn choices for one episode."""

    speed: float
    altitude: float
    climb_rate: float
    descent_rate: float
    takeoff_delay: float
    hover: float
    reaction_delay: tuple[float, float]  # range for the per-turn draws during the flight
    ceiling: float  # highest cruise altitude: the profile's, or the city cap
    fly_out: bool = False  # the profile's (not drawn)
    end_hover_m: float | None = None  # the profile's (not drawn)

    @staticmethod
    def draw(profile: PilotProfile, rng: np.random.Generator, *, altitude_cap: float | None = None) -> Pilot:
        lo, hi = profile.altitude
        ceiling = profile.ceiling
        if altitude_cap is not None:
            hi = max(lo, min(hi, altitude_cap))
            ceiling = hi
        return Pilot(
            speed=float(rng.uniform(*profile.speed)),
            altitude=float(rng.uniform(lo, hi)),
            climb_rate=float(rng.uniform(*profile.climb_rate)),
            descent_rate=float(rng.uniform(*profile.descent_rate)),
            takeoff_delay=float(rng.uniform(*profile.reaction_delay)),
            hover=float(rng.uniform(*profile.hover)),
            reaction_delay=profile.reaction_delay,
            ceiling=max(ceiling, hi),
            fly_out=profile.fly_out,
            end_hover_m=profile.end_hover_m,
        )


def city_altitude_cap(world: World, centre: NDArray, *, radius: float = 100.0, margin: float = 5.0) -> float | None:
    """In a city the pilot flies between the buildings: below the median height of the tall ones
    (>= 20 m) within `radius` of `centre` (footprint overlap), less a margin. None elsewhere or
    when no tall building is near."""
    if world.style != "city":
        return None
    lo, hi = np.asarray(centre[:2]) - radius, np.asarray(centre[:2]) + radius
    heights = [
        -ob[-1]
        for ob in world.obstacles_2d()
        if ob[0] == "box" and ob[1] < hi[0] and ob[3] > lo[0] and ob[2] < hi[1] and ob[4] > lo[1] and -ob[-1] >= 20.0
    ]
    return float(np.median(heights)) - margin if heights else None


@dataclass
class TickSample:
    """What the recorder logs at one 10 Hz tick."""

    tick: int
    state: VehicleState
    imu: dict


@dataclass
class Flight:
    ticks: list[TickSample]
    plan: NDArray[np.float64]  # the planner's polyline (K, 3)
    flown_route: NDArray[np.float64]  # cruise vertices after the reaction-delay overshoots (M, 2)
    outcome: str  # "landed" | "hovering" (ended above the spot: `end_hover_m`) | "collision" | "timeout"
    collision: str | None = None
    reaction_delays: list[float] = field(default_factory=list)  # s, drawn per planned turn
    overshoots_m: list[float] = field(default_factory=list)  # flown past each turn (clearance-limited)

    @property
    def final_position(self) -> NDArray[np.float64]:
        return self.ticks[-1].state.position

    @property
    def path_length(self) -> float:
        """Flown length summed over all log positions (the benchmark's ground-truth path length)."""
        p = np.array([t.state.position for t in self.ticks])
        return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


def segment_clear(world: World, a: NDArray, b: NDArray, z: float, clearance: float, step: float = 0.5) -> bool:
    n = max(2, int(math.ceil(vec_norm(b - a) / step)) + 1)
    t = np.linspace(0.0, 1.0, n)[:, None]
    pts = np.column_stack([a * (1 - t) + b * t, np.full(n, z)])
    return bool((world.clearance(pts) >= clearance).all())


def delayed_route(
    world: World, route: NDArray, z: float, delays_m: list[float], clearance: float
) -> tuple[NDArray, list[float]]:
    """Move every interior vertex of `route` (M, 2) forward along its incoming leg by the pilot's
    overshoot, as far (of delays_m[i], then 2/3, 1/3 of it) as keeps `clearance` on both new legs
    and stays short of the next vertex. Returns the new route and the overshoots used (m)."""
    pts = [route[0]]
    used = []
    for i in range(1, len(route) - 1):
        prev, cur, nxt = pts[-1], route[i], route[i + 1]
        leg_in = cur - prev
        u = leg_in / max(vec_norm(leg_in), 1e-9)
        d_max = min(delays_m[i - 1], 0.6 * vec_norm(nxt - cur))
        chosen = 0.0
        for d in (d_max, d_max * 2 / 3, d_max / 3):
            p = cur + u * d
            if d > 0.5 and segment_clear(world, cur, p, z, clearance) and segment_clear(world, p, nxt, z, clearance):
                chosen = d
                break
        pts.append(cur + u * chosen)
        used.append(chosen)
    pts.append(route[-1])
    return np.array(pts), used


class _Follower:
    """Arc-length bookkeeping of a 2D polyline: projection, aim points, the braking speed limit."""

    def __init__(self, pts: NDArray, cruise: float) -> None:
        self.pts = pts
        seg = np.diff(pts, axis=0)
        self.seg_len = np.linalg.norm(seg, axis=1)
        self.s = np.concatenate([[0.0], np.cumsum(self.seg_len)])
        self.total = float(self.s[-1])
        self.cruise = cruise
        self.seg_i = 0
        corner_speed = []
        for i in range(1, len(pts) - 1):
            a, b = seg[i - 1], seg[i]
            cosang = float(vec_dot(a, b) / max(self.seg_len[i - 1] * self.seg_len[i], 1e-12))
            turn = fdlibm.acos(max(-1.0, min(1.0, cosang)))
            corner_speed.append(cruise if turn < math.radians(15) else max(MIN_CORNER_SPEED, cruise * fdlibm.cos(turn)))
        self.corner_speed = corner_speed

    def project(self, xy: NDArray) -> float:
        """Arc length of the nearest point, searching the current and next two segments only
        (progress never goes back to an earlier leg)."""
        best_s, best_d, best_i = None, math.inf, self.seg_i
        for i in range(self.seg_i, min(self.seg_i + 3, len(self.seg_len))):
            a, L = self.pts[i], self.seg_len[i]
            t = 0.0 if L == 0 else float(np.clip(vec_dot(xy - a, self.pts[i + 1] - a) / (L * L), 0.0, 1.0))
            d = vec_norm(a + t * (self.pts[i + 1] - a) - xy)
            if d < best_d - 1e-9:
                best_s, best_d, best_i = self.s[i] + t * L, d, i
        self.seg_i = best_i
        return float(best_s)

    def aim_at(self, s: float) -> NDArray:
        """The vertex ending the leg that holds the point `s` along the route: the pilot flies
        straight at the next corner and turns for the one after once within the lookahead."""
        i = int(np.searchsorted(self.s, min(s, self.total), side="left"))
        return self.pts[max(1, min(i, len(self.pts) - 1))]

    def speed_limit(self, s: float) -> float:
        v = min(self.cruise, math.sqrt(2.0 * BRAKE_ACCEL * max(self.total - s, 0.0)))
        for k, vc in enumerate(self.corner_speed):
            sk = self.s[k + 1]
            if sk >= s:
                v = min(v, math.sqrt(vc * vc + 2.0 * BRAKE_ACCEL * (sk - s)))
        return v


class Expert:
    """Plans with `plan_path` and flies the plan on a Multirotor; records every 10 Hz tick."""

    def __init__(
        self,
        world: World,
        pilot: Pilot,
        rng: np.random.Generator,
        *,
        clearance: float = CLEARANCE_M,
        column_clearance: float = COLUMN_CLEARANCE_M,
        grid_res: float = GRID_RES_M,
    ) -> None:
        self.world, self.pilot, self.rng = world, pilot, rng
        self.clearance, self.column_clearance, self.grid_res = clearance, column_clearance, grid_res

    def plan(self, start: NDArray, goal: NDArray) -> NDArray[np.float64]:
        """Plan at the pilot's altitude; where that means a long detour (a forest, a row of
        houses), climb in CLIMB_STEP_M steps up to the ceiling and take the first short enough
        plan (or the last one). Raises NoPathError when no altitude gives a path."""
        limit = DETOUR_FACTOR * vec_norm(np.subtract(goal, start)[:2]) + DETOUR_SLACK_M
        altitude, best, best_len = self.pilot.altitude, None, math.inf
        while True:
            try:
                plan = plan_path(self.world, start, goal, altitude=altitude, clearance=self.clearance,
                                 grid_res=self.grid_res, column_clearance=self.column_clearance)
                length = float(np.linalg.norm(np.diff(plan[1:-1, :2], axis=0), axis=1).sum())
                if length <= limit:
                    return plan
                if length < best_len:
                    best, best_len = plan, length
            except NoPathError:
                pass
            if altitude + CLIMB_STEP_M > self.pilot.ceiling:
                if best is None:
                    raise NoPathError(f"no path at {self.pilot.altitude:.1f}-{altitude:.1f} m altitude")
                return best
            altitude += CLIMB_STEP_M

    def fly(self, vehicle: Multirotor, plan: NDArray, target: NDArray | None = None) -> Flight:
        """Fly `plan` (from `Expert.plan`) from the vehicle's current (landed) state; with a
        `target` the pilot turns to face it above the landing spot."""
        p = self.pilot
        z_cruise = float(plan[1, 2])
        route = plan[1:-1, :2]
        delays = [float(self.rng.uniform(*p.reaction_delay)) for _ in range(max(len(route) - 2, 0))]
        face_delay = float(self.rng.uniform(*p.reaction_delay))
        spot = plan[-1]
        face = None
        if target is not None and float(np.hypot(*(np.asarray(target)[:2] - spot[:2]))) > 0.5:
            face = fdlibm.atan2(target[1] - spot[1], target[0] - spot[0])
        route, used = delayed_route(self.world, route, z_cruise, [d * p.speed for d in delays], self.clearance)
        ticks = [TickSample(vehicle.state.time_ns // TICK_NS, vehicle.state, vehicle.imu())]

        def on_tick(state: VehicleState) -> None:
            ticks.append(TickSample(state.time_ns // TICK_NS, state, vehicle.imu()))

        vehicle.on_tick = on_tick
        flight = Flight(ticks, plan, route, "landed" if p.end_hover_m is None else "hovering",
                        reaction_delays=delays, overshoots_m=used)
        try:
            self._climb(vehicle, route, z_cruise)
            self._cruise(vehicle, route, z_cruise)
            self._descend(vehicle, spot, z_cruise, face, face_delay)
        except _Abort as abort:
            flight.outcome, flight.collision = abort.outcome, abort.collision
        finally:
            vehicle.on_tick = None
        return flight

    # ---------------------------------------------------------------- phases

    def _command(self, vehicle: Multirotor, v: NDArray, yaw: float | None) -> None:
        yaw_mode = (True, 0.0) if yaw is None else (False, math.degrees(yaw))
        vehicle.move_by_velocity(v, CONTROL_S, frame="world", drivetrain=MAX_DEGREE_OF_FREEDOM, yaw_mode=yaw_mode)
        s = vehicle.state
        if s.collision is not None:
            raise _Abort("collision", s.collision.object_name)
        if s.time_ns > MAX_FLIGHT_S * 1e9:
            raise _Abort("timeout")

    def _climb(self, vehicle: Multirotor, route: NDArray, z_cruise: float) -> None:
        p = self.pilot
        d = route[1] - route[0]
        heading = fdlibm.atan2(d[1], d[0])
        t0 = vehicle.state.time_ns
        while True:
            s = vehicle.state
            yaw = heading if (s.time_ns - t0) * 1e-9 >= p.takeoff_delay else None
            err = z_cruise - s.position[2]
            aligned = yaw is not None and abs(wrap_angle(heading - vehicle.yaw)) < ALIGN_TOLERANCE
            if abs(err) < 0.5 and aligned:
                return
            vh = GAIN * (route[0] - s.position[:2])  # stay on the climb column
            if p.fly_out and aligned:
                vh = self._fly_out_velocity(s, route, z_cruise)
            vz = float(np.clip(GAIN * err, -p.climb_rate, p.climb_rate))
            self._command(vehicle, np.array([vh[0], vh[1], vz]), yaw)

    def _fly_out_velocity(self, s: VehicleState, route: NDArray, z_cruise: float) -> NDArray:
        """Horizontal velocity while climbing out along the first leg: speeding up with the height
        gained (FLY_OUT_MIN_FRACTION of the cruise speed at first), held on the leg's line, and
        braked to a hover when the way ahead at the current height is not clear or the climb would
        reach the first corner before cruise level (the cruise phase turns there)."""
        xy, z = s.position[:2], float(s.position[2])
        leg = route[1] - route[0]
        length = vec_norm(leg)
        u = leg / max(length, 1e-9)
        along = vec_dot(xy - route[0], u)
        off_line = (xy - route[0]) - along * u
        frac = float(np.clip(z / z_cruise, FLY_OUT_MIN_FRACTION, 1.0)) if z_cruise < 0 else 1.0
        speed = self.pilot.speed * frac
        ahead = max(FLY_OUT_LOOKAHEAD_S * speed, FLY_OUT_MIN_LOOKAHEAD_M)
        clear = (along + ahead < length - CORNER_MARGIN_M
                 and segment_clear(self.world, xy, xy + u * ahead, z, self.clearance))
        return (u * speed if clear else np.zeros(2)) - GAIN * off_line

    def _cruise(self, vehicle: Multirotor, route: NDArray, z_cruise: float) -> None:
        follow = _Follower(route, self.pilot.speed)
        yaw = vehicle.yaw
        while True:
            s = vehicle.state
            xy = s.position[:2]
            speed = float(np.hypot(*s.linear_velocity[:2]))
            arc = follow.project(xy)
            to_end = vec_norm(route[-1] - xy)
            if to_end < 0.5 and speed < 0.5:
                return
            aim = follow.aim_at(arc + max(2.0, 0.5 * speed))
            delta = aim - xy
            dist = vec_norm(delta)
            v = min(follow.speed_limit(arc), GAIN * to_end + 0.2) if dist > 1e-6 else 0.0
            vh = delta / max(dist, 1e-9) * v
            if v > 0.5:
                yaw = fdlibm.atan2(vh[1], vh[0])
            vz = float(np.clip(GAIN * (z_cruise - s.position[2]), -2.0, 2.0))
            self._command(vehicle, np.array([vh[0], vh[1], vz]), yaw)

    def _descend(self, vehicle: Multirotor, spot: NDArray, z_cruise: float, face: float | None,
                 face_delay: float) -> None:
        """Hover, then descend onto the spot; `face_delay` s after arriving the pilot turns to face
        the target (heading `face`), as a pilot looking for it with the front camera would."""
        p = self.pilot
        floor = LAND_HEIGHT if p.end_hover_m is None else p.end_hover_m
        arrived = vehicle.state.time_ns
        while True:
            s = vehicle.state
            elapsed = (s.time_ns - arrived) * 1e-9
            if elapsed >= p.hover - 1e-9 and s.position[2] >= -floor:
                break
            yaw = face if face is not None and elapsed >= face_delay else vehicle.yaw
            hold = GAIN * (spot[:2] - s.position[:2])
            if elapsed < p.hover - 1e-9:
                vz = GAIN * (z_cruise - s.position[2])
            else:
                vz = min(p.descent_rate, GAIN * (-s.position[2] - floor) + 0.7)
            self._command(vehicle, np.array([hold[0], hold[1], vz]), yaw)
        if p.end_hover_m is not None:
            # Hold the hover up to an image tick at least one tick later: the last image shows it.
            end = vehicle.state.time_ns // TICK_NS + 1
            end += -end % IMAGE_TICKS
            while vehicle.state.time_ns // TICK_NS < end:
                self._command(vehicle, np.zeros(3), vehicle.yaw)
            return
        vehicle.land()
        if not vehicle.state.landed:
            raise _Abort("collision" if vehicle.state.collision else "timeout",
                         vehicle.state.collision.object_name if vehicle.state.collision else None)
        # Rest until an image tick at least one tick after touchdown.
        tick = vehicle.state.time_ns // TICK_NS + 1
        tick += -tick % IMAGE_TICKS
        vehicle.advance((tick * TICK_NS - vehicle.state.time_ns) * 1e-9)


class _Abort(Exception):
    def __init__(self, outcome: str, collision: str | None = None) -> None:
        super().__init__(outcome)
        self.outcome, self.collision = outcome, collision
