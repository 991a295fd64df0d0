"""The privileged expert baseline: the embedded world's planner, flown through the action codec.

It proves that the action space, the codec and the control loop can succeed: it sees what no
learned policy may (the pose, the target, the episode's scene, the demonstration's path) and
answers with the same action text a trained policy would.

At the first step it plans with `sim.planner.plan_path` (the recorder's planner) from the start
pose to the demonstration's landing point, at the demonstration's cruise altitude (higher in
CLIMB_STEP_M steps where that altitude has no path), on its own copy of the map with the
episode's objects spawned as the server spawns them (`catalogue.object_from_asset`). Every step
it measures the current pose against the plan: it aims at a point STEP_M ahead on the current leg
(never cutting a corner: the leg ends at its corner) and turns towards it: in place when it is more
than TURN_IN_PLACE_RAD off its nose (the hint then says left, right or rear), else while moving
forward by that point's distance along the nose, as the demonstrations' pilot turns while flying (a
turn in place on a forward-left/right hint, whose sector a one-frame policy cannot tell apart,
oscillates between the two sides without moving); it quantizes the resulting (dx, dz, dpsi) with
the labels' codec.
When the pose has drifted more than OFF_PLAN_M from the plan it re-plans from the current pose
(at cruise level: `plan_path(..., start_column=False)`). The plan ends where the demonstration
ended, but at least LAND_HOVER_M above the ground, and answers LAND there: a demonstration that
ended hovering (the benchmark's pilot, 2.7-2.9 m up) is landed at its own height, below the first
image step of the take-off (which climbs VERTICAL_STEP_M), so no take-off frame shows the landing
height. Vertical legs move VERTICAL_STEP_M per step (the action's whole dz range). The take-off
flies out while climbing, as the demonstrations' pilot does: one vertical step off the ground, then
a straight climb onto the first leg (FLY_OUT_RUN_PER_RISE m forward per metre up, steeper where
that line is not clear, vertical where none is), so the only vertical moves in the air with
dx = 0 are the final descent's and a turn's. It flies the embedded world only (it needs the map's
geometry), so it cannot be evaluated against a real AirSim.
"""

from __future__ import annotations

import copy
import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from aerialvla.kernel.actions import LAND, action_text, preset as action_space, quantize
from aerialvla.kernel.geometry import world_to_heading, wrap_angle, yaw_of
from aerialvla.policy import Episode, Observation, Policy, PolicySpecError
from aerialvla.sim.catalogue import object_from_asset
from aerialvla.sim.maps import shared_world
from aerialvla.sim.pilot import CLEARANCE_M, CLIMB_STEP_M, COLUMN_CLEARANCE_M, GRID_RES_M
from aerialvla.sim.planner import NoPathError, plan_path
from aerialvla.sim.world import World

STEP_M = 4.0  # how far ahead on the leg each step aims (the demonstrations fly 2.5-4 m per image step)
VERTICAL_STEP_M = 5.0  # on a vertical leg: the action's whole dz range (a 5 m command flies about 4.8 m)
TURN_IN_PLACE_DEG = 60.0  # beyond this heading error (outside the forward hints' sectors) it turns in place
TURN_IN_PLACE_RAD = math.radians(TURN_IN_PLACE_DEG)
VERTICAL_M = 0.3  # a target point closer than this horizontally is a vertical move
REACH_M = 0.6  # a corner this close counts as reached
PASSED_M = 1.5  # a corner passed (beyond its perpendicular) this close counts as reached
OFF_PLAN_M = 3.0
LAND_HOVER_M = 1.0  # the plan ends at least this high (the recorder hands over to land() at 1 m)
EXTRA_CLIMBS = 3  # altitudes tried above the demonstration's before giving up
FACE_M = 0.5
FLY_OUT_RUN_PER_RISE = (1.6, 0.8, 0.4)  # climb-out slopes tried in order (horizontal m per m up)
FLY_OUT_MARGIN_M = 2.0  # the climb-out joins the first leg at least this short of its end


class ExpertPolicy(Policy):
    name, privileged = "expert", True

    def __init__(self, *, preset: str) -> None:
        self.preset = preset
        self.space = action_space(preset)
        self.world: World | None = None
        self.plan: NDArray[np.float64] | None = None

    def describe(self) -> dict[str, Any]:
        return {**super().describe(), "step_m": STEP_M, "vertical_step_m": VERTICAL_STEP_M,
                "turn_in_place_deg": TURN_IN_PLACE_DEG, "off_plan_m": OFF_PLAN_M, "land_hover_m": LAND_HOVER_M,
                "fly_out_run_per_rise": list(FLY_OUT_RUN_PER_RISE), "fly_out_margin_m": FLY_OUT_MARGIN_M,
                "rule": "A* plan at the demonstration's cruise altitude to where it ended (at least "
                        "land_hover_m up), taking off one vertical step then climbing out onto the first leg "
                        "at the first clear slope; aim step_m ahead horizontally and vertical_step_m "
                        "vertically on the current leg, turning towards that point in place beyond "
                        "turn_in_place_deg, else while moving by its distance along the nose; LAND at the "
                        "plan's end"}

    def reset(self, episode: Episode) -> None:
        if episode.scene is None or episode.reference_path is None or episode.target is None:
            raise PolicySpecError("the expert is privileged: it needs the episode's scene, target and path")
        world = copy.deepcopy(shared_world(episode.map_name))
        for o in episode.scene:
            world.spawn_object(object_from_asset(o.name, o.asset, o.position, yaw_of(o.orientation)))
        ref = np.asarray(episode.reference_path, dtype=np.float64)
        self.world, self.target = world, np.asarray(episode.target, dtype=np.float64)
        self.goal = ref[-1].copy()
        self.altitude = float(max(-ref[:, 2].min(), 2.0 * LAND_HOVER_M))
        self.plan, self.k = None, 0

    # ------------------------------------------------------------------ planning

    def _make_plan(self, p: NDArray, *, airborne: bool) -> NDArray | None:
        # airborne (within 2 m of cruise, see `label`): at the current height, so the new plan does
        # not begin with a short vertical leg the drone may never be within REACH_M of
        altitude = float(-p[2]) if airborne else self.altitude
        for extra in range(EXTRA_CLIMBS + 1):
            try:
                plan = plan_path(self.world, p, self.goal, altitude=altitude + extra * CLIMB_STEP_M,
                                 clearance=CLEARANCE_M, grid_res=GRID_RES_M, column_clearance=COLUMN_CLEARANCE_M,
                                 start_column=not airborne)
            except NoPathError:
                continue
            plan[-1, 2] = min(self.goal[2], -LAND_HOVER_M)  # NED, ground plane z = 0
            return plan if airborne else self._fly_out(plan)
        return None

    def _fly_out(self, plan: NDArray) -> NDArray:
        """The take-off column [start, top, first corner, ...] with its top replaced by one vertical
        step and a straight climb to a point on the first leg, at the first slope whose line keeps
        CLEARANCE_M from everything; the plan unchanged when none does."""
        if len(plan) < 3:
            return plan
        start, top, corner = plan[0], plan[1], plan[2]
        step_up = start.copy()
        step_up[2] = max(top[2], start[2] - VERTICAL_STEP_M)
        rise = float(step_up[2] - top[2])
        leg = corner[:2] - top[:2]
        length = float(np.hypot(*leg))
        if rise <= 0.0 or length <= FLY_OUT_MARGIN_M:
            return plan
        for run_per_rise in FLY_OUT_RUN_PER_RISE:
            run = rise * run_per_rise
            if run > length - FLY_OUT_MARGIN_M:
                continue
            join = np.array([*(top[:2] + leg / length * run), top[2]])
            n = max(2, int(math.ceil(float(np.linalg.norm(join - step_up)) / 0.5)) + 1)
            line = step_up + (join - step_up) * np.linspace(0.0, 1.0, n)[:, None]
            if bool((self.world.clearance(line) >= CLEARANCE_M).all()):
                return np.vstack([start, step_up, join, plan[2:]])
        return plan

    def _segment(self, p: NDArray) -> tuple[NDArray, NDArray, float, float]:
        """The current leg (a, b), the projection parameter t (unclipped) and the distance to it."""
        a, b = self.plan[self.k], self.plan[self.k + 1]
        ab = b - a
        L2 = float(ab @ ab)
        t = float((p - a) @ ab / L2) if L2 > 0 else 1.0
        closest = a + ab * min(max(t, 0.0), 1.0)
        return a, b, t, float(np.linalg.norm(p - closest))

    def _advance(self, p: NDArray) -> None:
        while self.k < len(self.plan) - 1:
            _, b, t, _ = self._segment(p)
            d = float(np.linalg.norm(p - b))
            if d < REACH_M or (t >= 1.0 and d < PASSED_M):
                self.k += 1
            else:
                return

    # ------------------------------------------------------------------ acting

    def act(self, observation: Observation) -> str:
        if observation.position is None or observation.orientation is None:
            raise PolicySpecError("the expert is privileged: it needs the pose at every step")
        values, land = self.label(observation.position, observation.orientation)
        if land:
            return LAND
        bins, _, _ = quantize(list(values), self.space)
        return action_text(bins, False)

    def label(self, position: tuple[float, float, float], orientation: tuple[float, float, float, float]
              ) -> tuple[tuple[float, float, float], bool]:
        """The action (dx, dz, dpsi) in the heading frame of `position`, and whether to land; the
        plan follows every pose it is asked about, so a caller asks in flight order."""
        if self.world is None:
            raise PolicySpecError("the expert is privileged: it needs the episode's scene (reset first)")
        p = np.asarray(position, dtype=np.float64)
        yaw = yaw_of(orientation)
        if self.plan is None:
            self.plan = self._make_plan(p, airborne=False)
            if self.plan is None:
                raise NoPathError(f"no path from the start to the landing point at {self.altitude:.1f} m and above")
        self._advance(p)
        if self.k < len(self.plan) - 1 and self._segment(p)[3] > OFF_PLAN_M and abs(p[2] + self.altitude) < 2.0:
            plan = self._make_plan(p, airborne=True)
            if plan is not None:
                self.plan, self.k = plan, 0
                self._advance(p)
        if self.k >= len(self.plan) - 1:
            return (0.0, 0.0, 0.0), True
        a, b, t, _ = self._segment(p)
        run, rise = math.hypot(*(b - a)[:2]), abs(float(b[2] - a[2]))
        # a level leg advances STEP_M, a vertical one VERTICAL_STEP_M, a climb-out the less of both
        advance = min(STEP_M / run if run >= VERTICAL_M else math.inf,
                      VERTICAL_STEP_M / rise if rise > 0.0 else math.inf)
        carrot = a + (b - a) * min(1.0, max(t, 0.0) + advance)
        fx, fy, fz = world_to_heading(yaw, carrot - p)
        dz = float(np.clip(fz, -5.0, 5.0))
        h = math.hypot(fx, fy)
        if h < VERTICAL_M:
            return (0.0, dz, self._facing(p, yaw)), False
        err = math.atan2(fy, fx)
        if abs(err) > TURN_IN_PLACE_RAD:
            return (0.0, dz, err), False
        return (min(h * math.cos(err), 5.0), dz, err), False

    def _facing(self, p: NDArray, yaw: float) -> float:
        """On a vertical leg, turn towards the next horizontal leg (or, on the last, the target)."""
        for i in range(self.k + 1, len(self.plan) - 1):
            d = self.plan[i + 1, :2] - self.plan[i, :2]
            if float(np.hypot(*d)) > FACE_M:
                return float(wrap_angle(math.atan2(d[1], d[0]) - yaw))
        d = self.target[:2] - p[:2]
        return float(wrap_angle(math.atan2(d[1], d[0]) - yaw)) if float(np.hypot(*d)) > FACE_M else 0.0
