"""One simulated vehicle's flight logic: arming, modes, behaviours, failsafes, plans.

The vehicle owns row ``index`` of the shared ``World`` and writes only its control inputs
there; the world moves it. Everything stack-specific (mode names, parameter names, texts,
quirks) comes from its ``Profile``. Services call the public methods (``arm``, ``set_mode``,
``takeoff`` …), which return a MAV_RESULT, and read the public state for telemetry. Events
that a stack announces on its own (STATUSTEXT, MISSION_ITEM_REACHED, MISSION_CURRENT,
HOME_POSITION) go out through ``events``.

Times: ``t`` arguments are simulated seconds since boot, ``wall`` arguments wall seconds.
Positions are local NED metres of the world frame unless a name says lat/lon.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Protocol

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from fakevehicle.autopilots.base import (
    HOLD,
    LAND,
    MANUAL,
    MISSION,
    RTL,
    SETPOINT,
    TAKEOFF,
    Profile,
)
from fakevehicle.executor import MissionExecutor
from fakevehicle.fence import Geofence
from fakevehicle.geodesy import LocalFrame
from fakevehicle.missionitems import StoredItem, valid_position
from fakevehicle.world import CTRL_IDLE, CTRL_POSITION, CTRL_VELOCITY, World

ACCEPTED = mav.MAV_RESULT_ACCEPTED
DENIED = mav.MAV_RESULT_DENIED
FAILED = mav.MAV_RESULT_FAILED
TEMPORARILY_REJECTED = mav.MAV_RESULT_TEMPORARILY_REJECTED
UNSUPPORTED = mav.MAV_RESULT_UNSUPPORTED

_ON_GROUND_M = 0.05  # height below which a descending vehicle has touched down
_AIRBORNE_M = 0.5  # height above which a vehicle counts as flying
_MAX_SETPOINT_SPEED_MPS = 100.0
_MAX_SETPOINT_RANGE_M = 1.0e6


class Events(Protocol):
    """What the vehicle announces on its own (implemented by the vehicle's MAVLink node)."""

    def statustext(self, severity: int, text: str) -> None: ...

    def item_reached(self, seq: int) -> None: ...

    def mission_current(self) -> None: ...

    def home_position(self) -> None: ...


class SilentEvents:
    """Events that go nowhere: a vehicle before its MAVLink node is attached."""

    def statustext(self, severity: int, text: str) -> None:
        pass

    def item_reached(self, seq: int) -> None:
        pass

    def mission_current(self) -> None:
        pass

    def home_position(self) -> None:
        pass


class Setpoint:
    """The last offboard/guided setpoint: position and/or velocity (NED) and yaw."""

    __slots__ = ("pos_ned", "received_wall", "vel_ned", "yaw_rad")

    def __init__(
        self,
        pos_ned: np.ndarray | None,
        vel_ned: np.ndarray | None,
        yaw_rad: float | None,
        received_wall: float,
    ) -> None:
        self.pos_ned = pos_ned
        self.vel_ned = vel_ned
        self.yaw_rad = yaw_rad
        self.received_wall = received_wall


class Vehicle:
    """Flight logic of one vehicle (system id ``sysid``) in row ``index`` of ``world``."""

    def __init__(
        self,
        index: int,
        sysid: int,
        world: World,
        frame: LocalFrame,
        profile: Profile,
        events: Events | None = None,
        *,
        boot_s: float = 1.0,
        gps_lock_s: float = 3.0,
    ) -> None:
        self.i = index
        self.sysid = sysid
        self.world = world
        self.frame = frame
        self.profile = profile
        self.events: Events = events or SilentEvents()
        self.params: dict[str, float] = profile.initial_params(sysid)
        self.boot_s = boot_s
        self.gps_lock_s = gps_lock_s
        self.booted = False
        self.gps_ok = False
        self.mode = profile.boot_mode
        self.armed = False
        self.armed_at_s = 0.0
        self.was_airborne = False
        self.landed_and_disarmed = False  # auto-disarmed after a landing, no mode change since
        self.crashed = False
        self.failsafe: str | None = None
        self.landed_state = mav.MAV_LANDED_STATE_ON_GROUND
        self.origin_ned = world.pos_ned[index].copy()  # the vehicle's LOCAL_NED origin
        self.home_ned = world.pos_ned[index].copy()
        self.home_set = False
        self.yaw_rad = 0.0
        self.yaw_target_rad: float | None = None
        self.speed_override_mps: float | None = None
        self.plans: dict[int, list[StoredItem]] = {0: [], 1: [], 2: []}
        self.plan_ids = {0: 0, 1: 0, 2: 0}
        self.fence = Geofence([], frame)
        self.fence_breached = False
        self.safety_engaged = False  # hardware safety switch not pressed: arming refused
        self.executor = MissionExecutor(self)
        self.setpoint: Setpoint | None = None
        self._phase = ""  # phase of the current behaviour (takeoff/rtl/land)
        self._phase_t = 0.0
        self._hold_ned: np.ndarray | None = None
        self._touchdown_t: float | None = None
        self._rtl_down = 0.0  # NED down of the return leg, metres
        self._takeoff_down = 0.0  # NED down the current takeoff climbs to
        self._takeoff_t = 0.0  # simulated time the current takeoff was commanded
        self._battery_level = 0  # 0 ok, 1 low handled, 2 critical handled
        self._last_fence_check_t = -1.0
        self.last_gcs_heartbeat_wall: float | None = None
        self._link_lost = False

    # ================================================================== state for telemetry
    @property
    def pos_ned(self) -> np.ndarray:
        return self.world.pos_ned[self.i]

    @property
    def vel_ned(self) -> np.ndarray:
        return self.world.vel_ned[self.i]

    @property
    def height_m(self) -> float:
        """Height above the vehicle's home (flat ground), metres."""
        return float(self.home_ned[2] - self.world.pos_ned[self.i, 2])

    @property
    def agl_m(self) -> float:
        """Height above the (flat) ground, metres."""
        return float(-self.world.pos_ned[self.i, 2])

    @property
    def airborne(self) -> bool:
        return self.landed_state != mav.MAV_LANDED_STATE_ON_GROUND

    @property
    def behaviour(self) -> str:
        return self.profile.behaviour(self.mode)

    def home_geodetic(self) -> tuple[float, float, float]:
        lat, lon, alt = self.frame.to_geodetic(self.home_ned)
        return float(lat), float(lon), float(alt)

    def battery_fraction(self) -> float:
        return self.world.battery_fraction_of(self.i)

    def prearm_failures(self) -> list[str]:
        """Reasons arming is refused now, in the stack's words (empty = armable)."""
        reasons = []
        if not self.booted:
            reasons.append(self.profile.text("not_booted"))
        if not self.gps_ok:
            reasons.append(self.profile.text("no_gps"))
        if self.battery_fraction() < 0.10:
            reasons.append(self.profile.text("battery_low"))
        if self.crashed:
            reasons.append("Vehicle crashed")
        return reasons

    # ================================================================= commands (MAV_RESULT)
    def arm(self, t: float, wall: float, force: bool = False) -> int:
        if self.armed:
            return ACCEPTED
        reasons = [] if force else self.prearm_failures()
        if not force and self.safety_engaged:
            reasons.append(self.profile.text("safety_switch"))
        if not force and self.mode in self.profile.unarmable_modes:
            reasons.append(self.profile.text("unarmable_mode"))
        needs_stream = self.behaviour == SETPOINT and self.profile.setpoint_needs_stream()
        if not force and needs_stream and not self._setpoint_fresh(wall):
            reasons.append("Offboard setpoints not streaming")
        if reasons:
            for severity, text in self.profile.arm_refused_texts(reasons):
                self.events.statustext(severity, text)
            return self.profile.refused
        self.armed = True
        self.armed_at_s = t
        self.was_airborne = False
        self.world.powered[self.i] = True
        self.home_ned = self.pos_ned.copy()
        self.home_set = True
        self.events.home_position()
        self.events.statustext(mav.MAV_SEVERITY_INFO, self.profile.text("armed"))
        if self.behaviour == HOLD:
            self._hold_ned = None
        return ACCEPTED

    def disarm(self, t: float, force: bool = False, reason: str = "") -> int:
        if not self.armed:
            return ACCEPTED
        if self.airborne and not force:
            self.events.statustext(mav.MAV_SEVERITY_CRITICAL, "Disarming denied: not landed")
            return self.profile.refused
        self._disarm(reason or "Disarmed by external command")
        return ACCEPTED

    def _disarm(self, text: str) -> None:
        self.armed = False
        self.landed_and_disarmed = self.was_airborne and not self.airborne
        self.world.powered[self.i] = False
        self._touchdown_t = None
        if self.airborne:  # forced disarm in the air: the vehicle falls
            self.world.ctrl[self.i] = CTRL_IDLE
        self.events.statustext(mav.MAV_SEVERITY_INFO, self.profile.text("disarmed") or text)
        self.events.mission_current()  # ArduPilot's MISSION_CURRENT.seq returns to 0 here

    def set_mode(self, mode: str, t: float, wall: float) -> int:
        """Switch to ``mode`` (a profile mode name); MAV_RESULT."""
        if mode == self.mode:
            return ACCEPTED
        behaviour = self.profile.behaviour(mode)
        why = None
        if behaviour == SETPOINT and self.profile.setpoint_needs_stream():
            if not self._setpoint_fresh(wall):
                why = "no offboard signal"
        elif behaviour in (HOLD, MISSION, RTL, LAND, TAKEOFF) and not self.gps_ok and self.armed:
            why = "no position estimate"
        if behaviour == MISSION and self.armed and self.airborne and not self.executor.has_items():
            why = self.profile.text("no_mission")
        if why:
            self.events.statustext(
                mav.MAV_SEVERITY_WARNING, self.profile.mode_refused_text(mode, why)
            )
            return self.profile.refused
        self._enter_mode(mode, t)
        return ACCEPTED

    def _enter_mode(self, mode: str, t: float) -> None:
        previous_behaviour = self.behaviour
        self.mode = mode
        self.landed_and_disarmed = False
        behaviour = self.profile.behaviour(mode)
        self._phase = ""
        self._phase_t = t
        self._hold_ned = None
        if behaviour == MISSION:
            self.executor.on_enter(t)
        elif previous_behaviour == MISSION:
            self.executor.on_leave()
        if behaviour == SETPOINT and not self.profile.setpoint_needs_stream():
            # ArduPilot GUIDED: start by holding where we are until a target arrives
            self.setpoint = None
        self.events.mission_current()

    def takeoff(self, p7: float, t: float, wall: float) -> int:
        if not self.armed:
            text = self.profile.text("takeoff_disarmed")
            if text:
                self.events.statustext(mav.MAV_SEVERITY_WARNING, text)
            return self.profile.refused
        needs = self.profile.takeoff_needs_mode
        if (needs is not None and self.mode != needs) or not self.gps_ok:
            return self.profile.refused
        _, _, home_alt = self.home_geodetic()
        height = self.profile.takeoff_altitude_m(self.params, p7, home_alt)
        if self.mode != self.profile.takeoff_mode:
            self._enter_mode(self.profile.takeoff_mode, t)
        self._start_takeoff(height, t)
        return ACCEPTED

    def climb_out(self, t: float) -> None:
        """Fly the takeoff climb, after the motors' spool-up time on the ground."""
        assert self._hold_ned is not None
        if self.agl_m < _ON_GROUND_M and t - self._takeoff_t < self.profile.takeoff_spool_s:
            self.world.ctrl[self.i] = CTRL_IDLE
            return
        self.fly_to(self._hold_ned)

    def takeoff_reached(self) -> bool:
        """True once the current takeoff climb has reached its altitude."""
        return float(self.pos_ned[2]) <= self._takeoff_down + 0.3

    def _start_takeoff(self, height_m: float, t: float) -> None:
        self._phase = "takeoff"
        self._phase_t = t
        self._hold_ned = self.pos_ned.copy()
        self._hold_ned[2] = min(self.home_ned[2] - height_m, -1.0)  # at least 1 m up
        self._takeoff_down = float(self._hold_ned[2])
        self._takeoff_t = t
        if not self.airborne:
            self.landed_state = mav.MAV_LANDED_STATE_TAKEOFF

    def land(self, t: float) -> int:
        self._enter_mode(self.profile.land_mode, t)
        return ACCEPTED

    def return_to_launch(self, t: float) -> int:
        self._enter_mode(self.profile.rtl_mode, t)
        return ACCEPTED

    def change_speed(self, speed_mps: float) -> int:
        if not math.isfinite(speed_mps):
            return DENIED
        if speed_mps <= 0:  # -1: no change; -2 / 0: back to the default
            if speed_mps != -1:
                self.speed_override_mps = None
            return ACCEPTED
        if self.profile.speed_change_needs_armed and not self.armed:
            return FAILED
        self.speed_override_mps = min(speed_mps, float(self.world.max_speed_mps[self.i]))
        return ACCEPTED

    def set_home(self, lat: float | None, lon: float | None, alt: float | None) -> int:
        if lat is None or lon is None:
            self.home_ned = self.pos_ned.copy()
            self.home_ned[2] = max(self.home_ned[2], 0.0)
        else:
            if not valid_position(lat, lon, alt):
                return DENIED
            self.home_ned = self.frame.to_ned(lat, lon, alt if alt is not None else 0.0)
        self.home_set = True
        self.events.home_position()
        return ACCEPTED

    def reposition(self, lat: float, lon: float, alt: float | None, t: float) -> int:
        """Fly to a position and hold there (PX4 Hold / ArduPilot GUIDED target)."""
        if not valid_position(lat, lon, alt if alt is not None and math.isfinite(alt) else None):
            return DENIED
        if not self.armed or not self.airborne:
            return self.profile.refused
        target = self.frame.to_ned(lat, lon, alt if alt is not None else 0.0)
        if alt is None or not math.isfinite(alt):
            target[2] = self.pos_ned[2]
        if self.profile.reposition_by_setpoint:
            if self.mode != self.profile.setpoint_mode:
                self._enter_mode(self.profile.setpoint_mode, t)
            self.setpoint = Setpoint(target, None, None, math.inf)
        else:
            self._enter_mode(self.profile.hold_mode, t)
            self._hold_ned = target
        return ACCEPTED

    def mission_start(self, first: int, t: float, wall: float) -> int:
        if not self.executor.has_items():
            return self.profile.start_without_mission
        if first > 0:
            self.executor.set_current(first)
        return self.set_mode(self.profile.mission_mode, t, wall)

    # =================================================================== plans (missions)
    def replace_plan(self, mission_type: int, items: Sequence[StoredItem]) -> None:
        fence = Geofence(items, self.frame) if mission_type == mav.MAV_MISSION_TYPE_FENCE else None
        self.plans[mission_type] = list(items)
        self.plan_ids[mission_type] = (self.plan_ids[mission_type] + 1) & 0x7FFFFFFF or 1
        if mission_type == mav.MAV_MISSION_TYPE_MISSION:
            self.executor.reset()
            if "MIS_TOTAL" in self.params:
                self.params["MIS_TOTAL"] = float(max(len(items), 1))
        elif fence is not None:
            self.fence = fence
            self.fence_breached = False
        self.events.mission_current()

    # ========================================================================= setpoints
    def accept_setpoint(
        self,
        pos_ned: np.ndarray | None,
        vel_ned: np.ndarray | None,
        yaw_rad: float | None,
        wall: float,
    ) -> bool:
        """Store a setpoint (already in world NED); False if it is absurd and was ignored."""
        if pos_ned is None and vel_ned is None and yaw_rad is None:
            return False
        for v in (pos_ned, vel_ned):
            if v is not None and not np.all(np.isfinite(v)):
                return False
        if vel_ned is not None and float(np.linalg.norm(vel_ned)) > _MAX_SETPOINT_SPEED_MPS:
            return False
        if (
            pos_ned is not None
            and float(np.linalg.norm(pos_ned - self.pos_ned)) > _MAX_SETPOINT_RANGE_M
        ):
            return False
        if yaw_rad is not None and not math.isfinite(yaw_rad):
            yaw_rad = None
        self.setpoint = Setpoint(pos_ned, vel_ned, yaw_rad, wall)
        return True

    def _setpoint_fresh(self, wall: float) -> bool:
        sp = self.setpoint
        return sp is not None and wall - sp.received_wall <= self.profile.setpoint_timeout_s(
            self.params
        )

    # ============================================================================= update
    def update(self, t: float, dt: float, wall: float) -> None:
        """Advance the flight logic to simulated time ``t`` (called before each world step)."""
        if self.crashed:
            return
        if not self.booted and t >= self.boot_s:
            self.booted = True
            self.events.statustext(mav.MAV_SEVERITY_INFO, self.profile.text("ready"))
        if not self.gps_ok and t >= self.gps_lock_s:
            self.gps_ok = True
            if not self.home_set:
                self.home_ned = self.pos_ned.copy()
                self.home_set = True
                self.events.home_position()
        self._update_yaw(dt)
        self._apply_speed_limits()
        w = self.world
        behaviour = self.behaviour
        if not self.armed:
            w.ctrl[self.i] = CTRL_IDLE
            self._update_landed(t)
            return
        if behaviour == TAKEOFF or self._phase == "takeoff":
            self._run_takeoff(t)
        elif behaviour == MISSION:
            self.executor.step(t, wall)
        elif behaviour == RTL:
            self._run_rtl(t)
        elif behaviour == LAND:
            self._run_land(t)
        elif behaviour == SETPOINT:
            self._run_setpoint(t, wall)
        elif behaviour in (HOLD, MANUAL):
            self._run_hold()
        self._update_landed(t)
        self._check_failsafes(t, wall)

    # -------------------------------------------------------------------- helpers for flying
    def _apply_speed_limits(self) -> None:
        w, i = self.world, self.i
        cruise = self.speed_override_mps or self.profile.cruise_speed_mps(self.params)
        w.cruise_mps[i] = min(cruise, w.max_speed_mps[i])
        up, down = self.profile.climb_descent_mps(self.params)
        w.climb_mps[i] = min(up, w.max_climb_mps[i])
        w.descent_mps[i] = min(down, w.max_descent_mps[i])

    def fly_to(
        self,
        target_ned: np.ndarray,
        pass_speed_mps: float = 0.0,
        path_remaining_m: float = math.nan,
    ) -> None:
        """Position control toward ``target_ned``; see ``World`` for the speed arguments."""
        w, i = self.world, self.i
        w.ctrl[i] = CTRL_POSITION
        w.path_remaining_m[i] = path_remaining_m
        w.target_ned[i] = target_ned
        w.pass_speed_mps[i] = pass_speed_mps

    def hold_here(self) -> None:
        if self._hold_ned is None:
            self._hold_ned = self.pos_ned.copy()
        if not self.airborne:
            self.world.ctrl[self.i] = CTRL_IDLE
            return
        self.fly_to(self._hold_ned)

    def _run_hold(self) -> None:
        self.hold_here()

    def _update_yaw(self, dt: float) -> None:
        v = self.vel_ned
        target = self.yaw_target_rad
        if target is None and math.hypot(v[0], v[1]) > 1.0:
            target = math.atan2(v[1], v[0])
        if target is None:
            return
        diff = (target - self.yaw_rad + math.pi) % (2 * math.pi) - math.pi
        step = math.radians(90.0) * dt
        self.yaw_rad = (self.yaw_rad + max(-step, min(step, diff)) + math.pi) % (
            2 * math.pi
        ) - math.pi

    def _update_landed(self, t: float) -> None:
        h = self.agl_m
        w, i = self.world, self.i
        if not self.armed:
            if h <= _ON_GROUND_M:
                self.landed_state = mav.MAV_LANDED_STATE_ON_GROUND
            return
        climbing_out = self._phase == "takeoff"
        if self.landed_state == mav.MAV_LANDED_STATE_TAKEOFF and h > 1.0 and not climbing_out:
            self.landed_state = mav.MAV_LANDED_STATE_IN_AIR  # e.g. an offboard climb
        if h > _AIRBORNE_M:
            self.was_airborne = True
            self._touchdown_t = None
            if self.landed_state == mav.MAV_LANDED_STATE_ON_GROUND:
                self.landed_state = mav.MAV_LANDED_STATE_IN_AIR
        descending = w.ctrl[i] == CTRL_POSITION and w.target_ned[i, 2] > self.pos_ned[2] + 0.5
        if (
            descending
            and self._phase == "land"
            and self.landed_state == mav.MAV_LANDED_STATE_IN_AIR
        ):
            self.landed_state = mav.MAV_LANDED_STATE_LANDING
        if (
            self.was_airborne
            and h <= _ON_GROUND_M
            and self.landed_state != mav.MAV_LANDED_STATE_TAKEOFF
        ):
            if self.landed_state != mav.MAV_LANDED_STATE_ON_GROUND:
                self.landed_state = mav.MAV_LANDED_STATE_ON_GROUND
                self._touchdown_t = t
                w.pos_ned[i, 2] = 0.0  # on the (flat) ground
                self.events.statustext(mav.MAV_SEVERITY_INFO, "Landing detected")
            w.ctrl[i] = CTRL_IDLE
            if (
                self._touchdown_t is not None
                and t - self._touchdown_t >= self.profile.disarm_after_landing_s(self.params)
            ):
                self._disarm("Disarmed by landing")
            return
        if (
            not self.was_airborne
            and self.landed_state == mav.MAV_LANDED_STATE_ON_GROUND
            and t - self.armed_at_s >= self.profile.preflight_disarm_s(self.params)
        ):
            self._disarm("Disarmed by auto preflight disarming")

    # ---------------------------------------------------------------------------- takeoff
    def _run_takeoff(self, t: float) -> None:
        if self._phase != "takeoff":
            _, _, home_alt = self.home_geodetic()
            self._start_takeoff(self.profile.takeoff_altitude_m(self.params, math.nan, home_alt), t)
        self.climb_out(t)
        if self.takeoff_reached():
            self._phase = ""
            self.landed_state = mav.MAV_LANDED_STATE_IN_AIR
            self.events.statustext(mav.MAV_SEVERITY_INFO, "Takeoff complete")
            after = self.profile.after_takeoff_mode(self.mode)
            if after != self.mode:
                hold = self._hold_ned
                self._enter_mode(after, t)
                self._hold_ned = hold

    # -------------------------------------------------------------------------------- rtl
    def run_rtl_phases(self, t: float) -> None:
        """Climb to the return height, fly home, loiter, land (used by RTL and mission RTL)."""
        if not self.airborne:
            self.world.ctrl[self.i] = CTRL_IDLE
            return
        home = self.home_ned
        rtl_h = self.profile.rtl_height_m(self.params)
        if self._phase in ("", "takeoff"):
            self._phase = "climb"
            self._phase_t = t
            self._rtl_down = min(self.pos_ned[2], home[2] - rtl_h)
        if self._phase == "climb":
            target = self.pos_ned.copy()
            target[2] = self._rtl_down
            if self._hold_ned is None or self._hold_ned[2] != self._rtl_down:
                self._hold_ned = target
            self.fly_to(self._hold_ned)
            if abs(self.pos_ned[2] - self._rtl_down) < 0.5:
                self._phase = "return"
        if self._phase == "return":
            target = np.array([home[0], home[1], self._rtl_down])
            self.fly_to(target)
            if (
                math.hypot(*(self.pos_ned[:2] - home[:2]))
                < max(self.profile.acceptance_radius_m(self.params), 1.0)
                and float(np.linalg.norm(self.vel_ned)) < 0.5
            ):
                self._phase = "loiter"
                self._phase_t = t
        if self._phase == "loiter":
            self.fly_to(np.array([home[0], home[1], self._rtl_down]))
            if t - self._phase_t >= self.profile.rtl_loiter_s(self.params):
                self._phase = "land"
                self._hold_ned = np.array([home[0], home[1], self.pos_ned[2]])
        if self._phase == "land":
            self._descend()

    def _run_rtl(self, t: float) -> None:
        self.run_rtl_phases(t)

    # ------------------------------------------------------------------------------- land
    def _run_land(self, t: float) -> None:
        if not self.airborne:
            self.world.ctrl[self.i] = CTRL_IDLE
            return
        if self._phase != "land":
            self._phase = "land"
            self._hold_ned = self.pos_ned.copy()
        self._descend()

    def _descend(self) -> None:
        """Descend at the stack's landing speed over the hold point."""
        assert self._hold_ned is not None
        w, i = self.world, self.i
        speed = self.profile.land_speed_mps(self.params, self.agl_m)
        w.descent_mps[i] = min(speed, w.max_descent_mps[i])
        target = self._hold_ned.copy()
        target[2] = 1.0  # below the ground: keeps descending at that speed until touchdown
        self.fly_to(target)

    # --------------------------------------------------------------------------- setpoint
    def _run_setpoint(self, t: float, wall: float) -> None:
        sp = self.setpoint
        w, i = self.world, self.i
        lifts_off = sp is not None and (
            (sp.vel_ned is not None and sp.vel_ned[2] < 0)
            or (sp.pos_ned is not None and sp.pos_ned[2] < self.pos_ned[2] - 0.5)
        )
        if not self.airborne and not lifts_off:
            w.ctrl[i] = CTRL_IDLE
            return
        if sp is None:
            self.hold_here()
            return
        fresh = wall - sp.received_wall <= self.profile.setpoint_timeout_s(self.params)
        if not fresh:
            loss_mode = self.profile.setpoint_loss_mode()
            if loss_mode is not None:
                self.events.statustext(
                    mav.MAV_SEVERITY_CRITICAL, "Failsafe activated: offboard signal lost"
                )
                self.setpoint = None
                self._enter_mode(loss_mode, t)
                return
            if sp.pos_ned is None:  # ArduPilot: velocity target timed out, stop and hold
                self.setpoint = None
                self._hold_ned = None
                self._brake_then_hold()
                return
        if sp.yaw_rad is not None:
            self.yaw_target_rad = sp.yaw_rad
        if sp.pos_ned is not None:
            w.cruise_mps[i] = w.max_speed_mps[i]
            self.fly_to(sp.pos_ned)
        elif sp.vel_ned is not None:
            w.ctrl[i] = CTRL_VELOCITY
            w.target_vel_ned[i] = sp.vel_ned
            if not self.airborne and sp.vel_ned[2] < 0:
                self.landed_state = mav.MAV_LANDED_STATE_TAKEOFF

    def _brake_then_hold(self) -> None:
        w, i = self.world, self.i
        w.ctrl[i] = CTRL_VELOCITY
        w.target_vel_ned[i] = 0.0
        self.setpoint = Setpoint(None, np.zeros(3), None, math.inf)

    # -------------------------------------------------------------------------- failsafes
    def _check_failsafes(self, t: float, wall: float) -> None:
        if not self.airborne:
            return
        frac = self.battery_fraction()
        action = self.profile.low_battery_action(self.params, frac)
        level = 2 if frac <= 0.07 else 1
        if action is not None and level > self._battery_level:
            self._battery_level = level
            self.failsafe = "battery"
            which = "critical" if level == 2 else "low"
            self.events.statustext(
                mav.MAV_SEVERITY_CRITICAL,
                f"Failsafe: battery {which} ({frac * 100:.0f}%), {action.upper()}",
            )
            self._failsafe_action(action, t)
        circle_m = self.profile.fence_circle_m(self.params)
        fenced = not self.fence.empty or circle_m is not None
        if fenced and self.armed and t - self._last_fence_check_t >= 0.2:
            self._last_fence_check_t = t
            n, e = float(self.pos_ned[0]), float(self.pos_ned[1])
            breached = (
                not self.fence.empty
                and self.profile.fence_polygons_enforced(self.params)
                and self.fence.breached(n, e)
            )
            if circle_m is not None:
                home_n, home_e = float(self.home_ned[0]), float(self.home_ned[1])
                breached = breached or math.hypot(n - home_n, e - home_e) > circle_m
            if breached and not self.fence_breached:
                fence_action = self.profile.fence_action(self.params)
                self.events.statustext(mav.MAV_SEVERITY_CRITICAL, "Geofence breached")
                if fence_action is not None:
                    self.failsafe = "fence"
                    self._failsafe_action(fence_action, t)
            self.fence_breached = breached
        self._check_link(t, wall)

    def _check_link(self, t: float, wall: float) -> None:
        failsafe = self.profile.gcs_loss_failsafe(self.params)
        if failsafe is None or self.last_gcs_heartbeat_wall is None:
            return
        timeout, action = failsafe
        lost = wall - self.last_gcs_heartbeat_wall > timeout
        if lost and not self._link_lost:
            self._link_lost = True
            self.failsafe = "gcs"
            self.events.statustext(mav.MAV_SEVERITY_CRITICAL, "Failsafe: GCS connection lost")
            self._failsafe_action(action, t)
        elif not lost:
            self._link_lost = False

    def _failsafe_action(self, action: str, t: float) -> None:
        mode = {
            "rtl": self.profile.rtl_mode,
            "land": self.profile.land_mode,
            "hold": self.profile.hold_mode,
        }[action]
        if self.mode != mode or action == "hold":  # a hold stops here, even if already holding
            self._enter_mode(mode, t)

    # ------------------------------------------------------------------------------ faults
    def crash(self) -> None:
        """The vehicle falls and never talks again."""
        self.crashed = True
        self.world.alive[self.i] = False
        self.world.ctrl[self.i] = CTRL_IDLE

    def fail_battery(self) -> None:
        """Battery failure: the remaining energy drops to 3 %."""
        w = self.world
        w.energy_wh[self.i] = min(w.energy_wh[self.i], 0.03 * w.capacity_wh[self.i])
