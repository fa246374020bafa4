"""Mission execution: walks the stored mission items while the vehicle is in its mission mode.

Per item: NAV_TAKEOFF climbs over the current position; NAV_WAYPOINT flies to the point and
counts as reached inside the acceptance radius (param2, else the stack default), holding
param1 seconds; a waypoint that is only passed through keeps a corner speed that depends on
the turn to the next leg, so zigzag lanes are flown without full stops; NAV_LOITER_* hold;
NAV_LAND descends; NAV_RETURN_TO_LAUNCH runs the RTL phases; DO_CHANGE_SPEED sets the cruise
speed; DO_JUMP repeats; DO_SET_HOME moves home; other DO/CONDITION items (camera, gimbal) pass.
Every completed item is announced with MISSION_ITEM_REACHED (ArduPilot: navigation items only)
and MISSION_CURRENT. At the end the vehicle stays in its mission mode and hovers over the last
point (both stacks; mission_state COMPLETE), unless the profile's ``after_mission_mode`` says
otherwise.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from fakevehicle.missionitems import NAV_COMMANDS, NAV_LOITERS, NAV_WAYPOINT_LIKE, StoredItem

if TYPE_CHECKING:
    from fakevehicle.vehicle import Vehicle

_LOOKAHEAD_MIN_M = 3.0  # the leg-following aim point is at least this far ahead, metres
_LOOKAHEAD_S = 0.8  # ... and this many seconds of flight ahead

MISSION_STATE_NO_MISSION = 1
MISSION_STATE_NOT_STARTED = 2
MISSION_STATE_ACTIVE = 3
MISSION_STATE_PAUSED = 4
MISSION_STATE_COMPLETE = 5


class MissionExecutor:
    """Mission progress of one vehicle (current item, item phase, DO_JUMP counters)."""

    def __init__(self, vehicle: Vehicle) -> None:
        self.v = vehicle
        self.current = 0
        self.state = MISSION_STATE_NO_MISSION
        self._phase = ""
        self._phase_t = 0.0
        self._target: np.ndarray | None = None  # current item's position (world NED)
        self._next_target: np.ndarray | None = None  # the next waypoint, if flown through
        self._jumps: dict[int, int] = {}  # DO_JUMP seq -> jumps done
        self._jump_to: int | None = None
        self._leg_start: np.ndarray | None = None  # where the current leg begins (world NED)
        self._last_nav_target: np.ndarray | None = None

    # --------------------------------------------------------------------------- queries
    @property
    def items(self) -> list[StoredItem]:
        return self.v.plans[mav.MAV_MISSION_TYPE_MISSION]

    @property
    def first_seq(self) -> int:
        return 1 if self.v.profile.mission.home_is_seq0 else 0

    def has_items(self) -> bool:
        return len(self.items) > self.first_seq

    def total(self) -> int:
        """MISSION_CURRENT.total: items excluding ArduPilot's home."""
        return max(len(self.items) - self.first_seq, 0)

    # ------------------------------------------------------------------------ lifecycle
    def reset(self) -> None:
        self.current = self.first_seq
        self.state = MISSION_STATE_NOT_STARTED if self.has_items() else MISSION_STATE_NO_MISSION
        self._phase = ""
        self._target = None
        self._last_nav_target = None
        self._jumps.clear()

    def set_current(self, seq: int) -> bool:
        if not self.first_seq <= seq < len(self.items):
            return False
        self.current = seq
        self._phase = ""
        self._target = None
        if self.state == MISSION_STATE_COMPLETE:
            self.state = MISSION_STATE_NOT_STARTED
        self.v.events.mission_current()
        return True

    def on_enter(self, t: float) -> None:
        if not self.has_items():
            self.state = MISSION_STATE_NO_MISSION
            return
        if self.state == MISSION_STATE_COMPLETE:
            self.current = self.first_seq  # a finished mission restarts from the top
            self._jumps.clear()
        self.state = MISSION_STATE_ACTIVE
        self._phase = ""
        self._target = None
        self._last_nav_target = None  # resume from where the vehicle is
        text = self.v.profile.text("mission_enter", seq=self.current)
        if text:
            self.v.events.statustext(mav.MAV_SEVERITY_INFO, text)

    def on_leave(self) -> None:
        if self.state == MISSION_STATE_ACTIVE:
            self.state = self.v.profile.paused_mission_state

    # ---------------------------------------------------------------------------- stepping
    def step(self, t: float, wall: float) -> None:
        v = self.v
        if self.state != MISSION_STATE_ACTIVE or self.current >= len(self.items):
            v.hold_here()
            return
        for _ in range(8):  # DO items complete instantly; bounded so a DO_JUMP loop cannot spin
            item = self.items[self.current]
            if item.command in NAV_COMMANDS:
                if not self._run_nav(item, t):
                    return
                self._advance(item, t)
                if self.state != MISSION_STATE_ACTIVE:
                    return
                continue
            self._run_do(item)
            self._advance(item, t)
            if self.state != MISSION_STATE_ACTIVE:
                return
        v.hold_here()

    def _advance(self, item: StoredItem, t: float) -> None:
        v = self.v
        if item.command in NAV_COMMANDS or v.profile.mission.reached_for_do_items:
            v.events.item_reached(item.seq)
        nxt = self.current + 1
        jumped = self._jump_to
        if jumped is not None:
            nxt, self._jump_to = jumped, None
        if item.command in NAV_WAYPOINT_LIKE and self._target is not None:
            self._last_nav_target = self._target  # the next leg starts here
        elif item.command in NAV_COMMANDS:
            self._last_nav_target = None
        self._phase = ""
        self._target = None
        if nxt >= len(self.items):
            self.state = MISSION_STATE_COMPLETE
            self.current = len(self.items) - 1
            for text in v.profile.waypoint_texts(item.seq, None):
                v.events.statustext(mav.MAV_SEVERITY_INFO, text)
            v.events.mission_current()
            after = v.profile.after_mission_mode(v.mode)
            if after != v.mode:
                v._enter_mode(after, t)
            return
        if item.command in NAV_COMMANDS:
            for text in v.profile.waypoint_texts(item.seq, nxt):
                v.events.statustext(mav.MAV_SEVERITY_INFO, text)
        self.current = nxt
        v.events.mission_current()

    # ----------------------------------------------------------------------------- items
    def _item_ned(self, item: StoredItem) -> np.ndarray:
        """Target of a positional item in world NED (lat/lon 0,0 = the current position)."""
        v = self.v
        home = v.home_ned
        if item.has_position:
            ned = v.frame.to_ned(item.lat_deg, item.lon_deg, 0.0)
        else:
            ned = v.pos_ned.copy()
        if item.frame == mav.MAV_FRAME_MISSION or not math.isfinite(item.z):
            ned[2] = v.pos_ned[2]
        elif item.alt_is_relative:
            ned[2] = home[2] - item.z
        else:
            ned[2] = v.frame.alt0_m - item.z
        ned[2] = min(ned[2], 0.0)  # never below the (flat) ground
        return ned

    def _acceptance_m(self, item: StoredItem) -> float:
        radius = item.param2 if item.command in NAV_WAYPOINT_LIKE else 0.0
        if math.isfinite(radius) and radius > 0:
            return radius
        return self.v.profile.acceptance_radius_m(self.v.params)

    def _pass_through_next(self, item: StoredItem) -> np.ndarray | None:
        """The next waypoint's position if ``item`` is flown through (no stop), else None."""
        if item.command not in NAV_WAYPOINT_LIKE or (
            math.isfinite(item.param1) and item.param1 > 0
        ):
            return None
        nxt = next(
            (it for it in self.items[self.current + 1 :] if it.command in NAV_COMMANDS), None
        )
        if nxt is None or nxt.command not in NAV_WAYPOINT_LIKE:
            return None
        return self._item_ned(nxt)

    def _corner_speed(self, target: np.ndarray) -> float:
        """Speed kept when passing the target: full on a straight line, zero on a U-turn."""
        nxt = self._next_target
        if nxt is None:
            return 0.0
        # plain floats: this runs every physics step of every vehicle
        pn, pe = float(self.v.pos_ned[0]), float(self.v.pos_ned[1])
        tn, te = float(target[0]), float(target[1])
        an, ae = tn - pn, te - pe
        bn, be = float(nxt[0]) - tn, float(nxt[1]) - te
        na, nb = math.hypot(an, ae), math.hypot(bn, be)
        if na < 1e-3 or nb < 1e-3:
            return 0.0
        cos_turn = (an * bn + ae * be) / (na * nb)
        factor = ((1.0 + cos_turn) / 2.0) ** 2
        return factor * float(self.v.world.cruise_mps[self.v.i])

    def _run_nav(self, item: StoredItem, t: float) -> bool:
        """Fly the navigation item; True once it is complete."""
        v = self.v
        cmd = item.command
        if self._target is None:
            self._target = self._item_ned(item)
            self._next_target = self._pass_through_next(item)
            self._leg_start = self._last_nav_target
            self._phase = "go"
        target = self._target
        if cmd == mav.MAV_CMD_NAV_TAKEOFF:
            height = max(v.home_ned[2] - target[2], 1.0)
            if self._phase == "go":
                v._start_takeoff(height, t)
                self._phase = "climb"
            v.climb_out(t)
            if v.takeoff_reached():
                v._phase = ""
                v.landed_state = mav.MAV_LANDED_STATE_IN_AIR
                return True
            return False
        landing = cmd in (mav.MAV_CMD_NAV_RETURN_TO_LAUNCH, mav.MAV_CMD_NAV_LAND)
        if landing and self._phase == "down":
            if not v.airborne:
                return True  # touched down: the item is complete (disarming follows)
        elif not v.airborne:
            if v.profile.mission.takes_off_in_mission:  # PX4 climbs before the first waypoint
                height = max(v.params["MIS_TAKEOFF_ALT"], v.home_ned[2] - target[2])
                v._start_takeoff(height, t)
                self._phase = "auto-takeoff"
            else:
                v.world.ctrl[v.i] = 0  # ArduCopter needs a NAV_TAKEOFF to leave the ground
                return False
        if self._phase == "auto-takeoff":
            v.climb_out(t)
            if v.takeoff_reached():
                v._phase = ""
                v.landed_state = mav.MAV_LANDED_STATE_IN_AIR
                self._phase = "go"
            return False
        if cmd == mav.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self._phase = "down"
            v.run_rtl_phases(t)
            return False
        if cmd == mav.MAV_CMD_NAV_LAND:
            if self._phase == "go":
                v.fly_to(np.array([target[0], target[1], v.pos_ned[2]]))
                if math.hypot(*(v.pos_ned[:2] - target[:2])) < 1.0:
                    self._phase = "down"
                    v._phase = "land"
                    v._hold_ned = np.array([target[0], target[1], v.pos_ned[2]])
                return False
            v._descend()
            return False
        if cmd == mav.MAV_CMD_NAV_DELAY:
            v.hold_here()
            if self._phase == "go":
                self._phase, self._phase_t = "wait", t
            return t - self._phase_t >= max(item.param1 if math.isfinite(item.param1) else 0, 0)
        # waypoints and loiters
        if self._phase == "go":
            accept = self._acceptance_m(item)
            self._follow_leg(target, accept)
            pos = v.pos_ned
            dist_h = math.hypot(float(pos[0] - target[0]), float(pos[1] - target[1]))
            dist_v = abs(float(pos[2] - target[2]))
            if dist_h <= accept and dist_v <= max(2.0, accept):
                self._phase, self._phase_t = "hold", t
            else:
                return False
        v.fly_to(target)
        hold = item.param1 if math.isfinite(item.param1) else 0.0
        if cmd == mav.MAV_CMD_NAV_LOITER_UNLIM:
            return False
        if cmd == mav.MAV_CMD_NAV_LOITER_TURNS:
            radius = abs(item.param3) if math.isfinite(item.param3) and item.param3 else 30.0
            hold = max(hold, 0.0) * 2 * math.pi * radius / max(float(v.world.cruise_mps[v.i]), 1.0)
        elif cmd not in NAV_LOITERS and cmd not in NAV_WAYPOINT_LIKE:
            hold = 0.0
        return t - self._phase_t >= max(hold, 0.0)

    def _follow_leg(self, target: np.ndarray, accept_m: float) -> None:
        """Fly along the line from the previous waypoint to ``target``, as autopilots do
        (PX4 and ArduPilot track the leg, they do not head straight at the waypoint): aim at a
        point a little ahead on the line and brake for the waypoint itself."""
        v = self.v
        start = self._leg_start
        pass_speed = self._corner_speed(target)
        if start is None:
            v.fly_to(target, pass_speed)
            return
        # plain floats: this runs every physics step of every vehicle
        sn, se = float(start[0]), float(start[1])
        tn, te = float(target[0]), float(target[1])
        dn, de = tn - sn, te - se
        length = math.hypot(dn, de)
        if length < 1.0:
            v.fly_to(target, pass_speed)
            return
        un, ue = dn / length, de / length
        pos, vel = v.pos_ned, v.vel_ned
        pn, pe = float(pos[0]), float(pos[1])
        rn, re = pn - sn, pe - se
        along = min(max(rn * un + re * ue, 0.0), length)
        cross = abs(un * re - ue * rn)
        to_target = math.hypot(tn - pn, te - pe)
        if along >= length - 1e-6 or cross > accept_m:
            # overshot the waypoint (a turn too tight for the speed) or far off the line:
            # come back and stop there, as the stacks do, instead of circling it at speed
            pass_speed = 0.0
        speed = math.hypot(float(vel[0]), float(vel[1]))
        ahead = min(along + max(_LOOKAHEAD_MIN_M, _LOOKAHEAD_S * speed), length)
        carrot = target.copy()
        carrot[0] = sn + un * ahead
        carrot[1] = se + ue * ahead
        v.fly_to(carrot, pass_speed, path_remaining_m=max(length - along, to_target))

    def _run_do(self, item: StoredItem) -> None:
        v = self.v
        cmd = item.command
        if cmd == mav.MAV_CMD_DO_CHANGE_SPEED:
            v.change_speed(item.param2)
        elif cmd == mav.MAV_CMD_DO_SET_HOME:
            if item.param1 == 1 or not item.has_position:
                v.set_home(None, None, None)
            else:
                alt = item.z if not item.alt_is_relative else v.home_geodetic()[2] + item.z
                v.set_home(item.lat_deg, item.lon_deg, alt)
        elif cmd == mav.MAV_CMD_DO_JUMP:
            target = int(item.param1) if math.isfinite(item.param1) else -1
            repeat = int(item.param2) if math.isfinite(item.param2) else 0
            done = self._jumps.get(item.seq, 0)
            if self.first_seq <= target < len(self.items) and (repeat < 0 or done < repeat):
                self._jumps[item.seq] = done + 1
                self._jump_to = target
