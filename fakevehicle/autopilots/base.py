"""What differs between flight stacks, behind one interface the vehicle and services use.

A profile names its modes (``custom_mode`` encoding), says which *behaviour* each mode runs
(hold, mission, rtl, land, takeoff, setpoint, manual), carries the stack's parameter set and
defaults, its default telemetry rates, its mission-protocol quirks and its STATUSTEXT wording.
The vehicle and the services never test ``if ardupilot``: they ask the profile.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import ClassVar

from pymavlink.dialects.v20 import ardupilotmega as mav

# behaviours a mode can run
HOLD = "hold"
MISSION = "mission"
RTL = "rtl"
LAND = "land"
TAKEOFF = "takeoff"
SETPOINT = "setpoint"  # PX4 OFFBOARD, ArduPilot GUIDED
MANUAL = "manual"  # no RC is simulated: holds position in the air, idles on the ground

REAL32 = mav.MAV_PARAM_TYPE_REAL32
INT32 = mav.MAV_PARAM_TYPE_INT32
INT16 = mav.MAV_PARAM_TYPE_INT16
INT8 = mav.MAV_PARAM_TYPE_INT8


@dataclass(frozen=True)
class ParamDef:
    """One autopilot parameter: default value and MAV_PARAM_TYPE."""

    default: float
    type: int = REAL32


@dataclass(frozen=True)
class MissionQuirks:
    """How the stack runs the mission (plan) protocol on the vehicle side."""

    home_is_seq0: bool  # ArduPilot: seq 0 is home, executed missions start at 1
    request_int: bool  # pull items with MISSION_REQUEST_INT (PX4) or MISSION_REQUEST (ArduPilot)
    rerequest_s: float  # re-send the current request after this much silence (wall s)
    upload_timeout_s: float  # abort an upload after this much silence (wall s)
    max_items: int  # storage per plan type
    nack_ends_upload: bool = True  # PX4; ArduPilot keeps re-requesting after an error ACK
    ack_out_of_sequence: bool = False  # ArduPilot answers an item ahead of time INVALID_SEQUENCE
    refuse_upload_while_booting: bool = False  # ArduPilot: NO_SPACE before it is ready
    rewrite_download: bool = False  # ArduPilot: non-INT frames, current 0, WAYPOINT param2 0
    clear_refused_in_mission: bool = False  # ArduPilot refuses CLEAR_ALL while flying AUTO
    reached_for_do_items: bool = True  # PX4 reports MISSION_ITEM_REACHED for every item
    takes_off_in_mission: bool = True  # PX4 climbs on its own before the first waypoint


class Profile(ABC):
    """Base class of the autopilot profiles (PX4, ArduPilot)."""

    name: ClassVar[str]
    mav_autopilot: ClassVar[int]
    modes: ClassVar[dict[str, int]]  # mode name -> custom_mode
    behaviours: ClassVar[dict[str, str]]  # mode name -> behaviour
    boot_mode: ClassVar[str]
    hold_mode: ClassVar[str]
    mission_mode: ClassVar[str]
    rtl_mode: ClassVar[str]
    land_mode: ClassVar[str]
    takeoff_mode: ClassVar[str]  # the mode NAV_TAKEOFF puts the vehicle in
    setpoint_mode: ClassVar[str]
    mission: ClassVar[MissionQuirks]
    param_defs: ClassVar[dict[str, ParamDef]]
    default_rates_hz: ClassVar[dict[int, float]]  # message id -> Hz on a fresh link
    capabilities: ClassVar[int]
    flight_sw_version: ClassVar[int]
    mav_type: ClassVar[int] = mav.MAV_TYPE_QUADROTOR
    sysid_param: ClassVar[str]
    refused: ClassVar[int]  # MAV_RESULT of an action refused in the current state
    force_arm_magic: ClassVar[float]  # COMPONENT_ARM_DISARM param2 that skips the checks
    texts: ClassVar[dict[str, str]]  # the stack's wording; "" = says nothing
    unarmable_modes: ClassVar[frozenset[str]] = frozenset()
    takeoff_needs_mode: ClassVar[str | None] = None  # ArduPilot: NAV_TAKEOFF only in GUIDED
    speed_change_needs_armed: ClassVar[bool] = False
    start_without_mission: ClassVar[int] = mav.MAV_RESULT_DENIED
    reposition_needs_command_int: ClassVar[bool] = False
    reposition_by_setpoint: ClassVar[bool] = False  # ArduPilot: a GUIDED target; PX4: Hold there
    bad_arm_param_result: ClassVar[int] = mav.MAV_RESULT_DENIED
    unknown_mode_result: ClassVar[int] = mav.MAV_RESULT_DENIED
    paused_mission_state: ClassVar[int] = 4  # MISSION_CURRENT state after leaving the mission
    extra_messages: ClassVar[frozenset[int]] = frozenset()  # stack-specific telemetry messages
    min_interval_s: ClassVar[float] = 0.002
    deny_too_fast: ClassVar[bool] = False  # ArduPilot DENIES a too-fast SET_MESSAGE_INTERVAL
    vtol_state: ClassVar[int] = mav.MAV_VTOL_STATE_UNDEFINED
    params_bytewise: ClassVar[bool] = False  # PX4 sends integer params bytewise
    param_index_by_name: ClassVar[int | None] = None  # ArduPilot answers by-name reads with 65535
    stream_groups: ClassVar[dict[int, tuple[int, ...]]] = {}  # REQUEST_DATA_STREAM groups
    stream_group_params: ClassVar[dict[int, str]] = {}  # group -> the param holding its rate
    timesync_interval_s: ClassVar[float] = 0.0  # ArduPilot sends TIMESYNC(tc1=0) every 10 s
    silent_requests: ClassVar[frozenset[int]] = frozenset()  # REQUEST_MESSAGE ids ACKed, unsent
    takeoff_spool_s: ClassVar[float] = 1.0  # motors spool up this long before the climb
    reached_repeats: ClassVar[int] = 0  # PX4 re-sends the last MISSION_ITEM_REACHED 10 times

    def text(self, key: str, **values: object) -> str:
        """The stack's wording for ``key`` (empty: the stack is silent)."""
        return self.texts.get(key, "").format(**values)

    def mission_current_fields(
        self,
        current: int,
        state: int,
        total: int,
        in_mission: bool,
        flying_auto: bool,
        armed: bool,
    ) -> tuple[int, int, int]:
        """(seq, total, mission_mode) as this stack fills MISSION_CURRENT."""
        return current, total, int(in_mission)

    def param_banner(self) -> list[str]:
        """STATUSTEXT lines sent on PARAM_REQUEST_LIST."""
        return []

    # ------------------------------------------------------------------ modes and identity
    def mode_name(self, custom_mode: int) -> str | None:
        for name, value in self.modes.items():
            if value == custom_mode:
                return name
        return None

    def behaviour(self, mode: str) -> str:
        return self.behaviours.get(mode, MANUAL)

    @abstractmethod
    def decode_set_mode(self, base_mode: float, p2: float, p3: float) -> str | None:
        """The mode a DO_SET_MODE (param1..3) asks for, or None if it names none."""

    def decode_custom_mode(self, base_mode: int, custom_mode: int) -> str | None:
        """The mode a SET_MODE message (base_mode, custom_mode) asks for."""
        if not base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return None
        return self.mode_name(custom_mode)

    @abstractmethod
    def base_mode(self, mode: str, armed: bool, guided_active: bool = True) -> int:
        """HEARTBEAT.base_mode; ``guided_active``: the position controller is running."""

    @abstractmethod
    def system_status(
        self, *, booted: bool, armed: bool, airborne: bool, failsafe: bool
    ) -> int: ...

    # ---------------------------------------------------------------------------- texts
    @abstractmethod
    def arm_refused_texts(self, reasons: list[str]) -> list[tuple[int, str]]: ...

    @abstractmethod
    def mode_refused_text(self, mode: str, why: str) -> str: ...

    def waypoint_texts(self, seq: int, next_seq: int | None) -> list[str]:
        return [] if next_seq is not None else ["Mission finished, loitering"]

    # ----------------------------------------------------------------------- behaviour
    @abstractmethod
    def takeoff_altitude_m(self, params: dict[str, float], p7: float, home_alt_m: float) -> float:
        """Takeoff height above home (m) for NAV_TAKEOFF with param7 = ``p7``."""

    def after_takeoff_mode(self, current: str) -> str:
        """The mode a finished NAV_TAKEOFF command leaves the vehicle in."""
        return current

    def after_mission_mode(self, current: str) -> str:
        """The mode after the last mission item completed."""
        return current

    @abstractmethod
    def cruise_speed_mps(self, params: dict[str, float]) -> float: ...

    @abstractmethod
    def acceptance_radius_m(self, params: dict[str, float]) -> float: ...

    @abstractmethod
    def climb_descent_mps(self, params: dict[str, float]) -> tuple[float, float]: ...

    @abstractmethod
    def land_speed_mps(self, params: dict[str, float], height_m: float) -> float: ...

    @abstractmethod
    def rtl_height_m(self, params: dict[str, float]) -> float: ...

    @abstractmethod
    def rtl_loiter_s(self, params: dict[str, float]) -> float: ...

    @abstractmethod
    def disarm_after_landing_s(self, params: dict[str, float]) -> float: ...

    @abstractmethod
    def preflight_disarm_s(self, params: dict[str, float]) -> float: ...

    @abstractmethod
    def setpoint_timeout_s(self, params: dict[str, float]) -> float:
        """Wall seconds without a setpoint before the setpoint mode gives up."""

    def setpoint_needs_stream(self) -> bool:
        """True if entering the setpoint mode needs setpoints to be streaming already (PX4)."""
        return False

    def setpoint_loss_mode(self) -> str | None:
        """Mode to switch to when setpoints stop (None: stop and hold in the same mode)."""
        return None

    @abstractmethod
    def low_battery_action(self, params: dict[str, float], fraction: float) -> str | None:
        """'rtl', 'land' or None for the battery ``fraction`` left."""

    @abstractmethod
    def gcs_loss_failsafe(self, params: dict[str, float]) -> tuple[float, str] | None:
        """(timeout wall s, 'rtl'/'land'/'hold') when GCS heartbeats stop, or None (off)."""

    @abstractmethod
    def fence_action(self, params: dict[str, float]) -> str | None:
        """'rtl', 'hold', 'land' or None (warn only) on a geofence breach."""

    def fence_polygons_enforced(self, params: dict[str, float]) -> bool:
        """Whether uploaded fence polygons count (ArduPilot: FENCE_TYPE bit 4)."""
        return True

    def fence_circle_m(self, params: dict[str, float]) -> float | None:
        """Radius (m) of a stack-side circular fence around home, or None."""
        return None

    def initial_params(self, sysid: int) -> dict[str, float]:
        values = {name: d.default for name, d in self.param_defs.items()}
        values[self.sysid_param] = float(sysid)
        return values


def nan_or(value: float, default: float) -> float:
    """``value`` unless it is NaN or infinite, else ``default``."""
    return value if math.isfinite(value) else default
