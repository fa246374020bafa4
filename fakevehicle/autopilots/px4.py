"""PX4 (v1.15-era multicopter) as seen on the wire.

custom_mode = main_mode << 16 | sub_mode << 24 (``px4_custom_mode.h``); mission items start at
seq 0; the vehicle pulls items with MISSION_REQUEST_INT, re-requests every 250 ms and gives up
after 5 s; after the last item it holds in AUTO_LOITER; OFFBOARD needs a setpoint stream first
and falls back to Hold when it stops for COM_OF_LOSS_T (1 s); RTL climbs to RTL_RETURN_ALT,
returns, lands and disarms (COM_DISARM_LAND).
"""

from __future__ import annotations

import math
from typing import ClassVar

from pymavlink.dialects.v20 import ardupilotmega as mav

from fakevehicle.autopilots.base import (
    HOLD,
    INT32,
    LAND,
    MANUAL,
    MISSION,
    RTL,
    SETPOINT,
    TAKEOFF,
    MissionQuirks,
    ParamDef,
    Profile,
    nan_or,
)


def _px4_mode(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


_MAIN_AUTO = 4

# Mavlink::send_autopilot_capabilities(): MISSION_FLOAT|PARAM_FLOAT|MISSION_INT|COMMAND_INT|
# PARAM_ENCODE_BYTEWISE|FTP|SET_ATTITUDE_TARGET|SET_POSITION_TARGET_LOCAL_NED|FLIGHT_TERMINATION|
# MAVLINK2|MISSION_FENCE|MISSION_RALLY
_CAPS = 0xE8FF


class Px4Profile(Profile):
    name = "px4"
    mav_autopilot = mav.MAV_AUTOPILOT_PX4
    modes: ClassVar[dict[str, int]] = {
        "MANUAL": _px4_mode(1),
        "ALTCTL": _px4_mode(2),
        "POSCTL": _px4_mode(3),
        "AUTO_READY": _px4_mode(_MAIN_AUTO, 1),
        "AUTO_TAKEOFF": _px4_mode(_MAIN_AUTO, 2),
        "AUTO_LOITER": _px4_mode(_MAIN_AUTO, 3),
        "AUTO_MISSION": _px4_mode(_MAIN_AUTO, 4),
        "AUTO_RTL": _px4_mode(_MAIN_AUTO, 5),
        "AUTO_LAND": _px4_mode(_MAIN_AUTO, 6),
        "ACRO": _px4_mode(5),
        "OFFBOARD": _px4_mode(6),
        "STABILIZED": _px4_mode(7),
    }
    behaviours: ClassVar[dict[str, str]] = {
        "AUTO_READY": HOLD,
        "AUTO_LOITER": HOLD,
        "POSCTL": HOLD,
        "ALTCTL": HOLD,
        "AUTO_TAKEOFF": TAKEOFF,
        "AUTO_MISSION": MISSION,
        "AUTO_RTL": RTL,
        "AUTO_LAND": LAND,
        "OFFBOARD": SETPOINT,
        "MANUAL": MANUAL,
        "STABILIZED": MANUAL,
        "ACRO": MANUAL,
    }
    boot_mode = "AUTO_LOITER"
    hold_mode = "AUTO_LOITER"
    mission_mode = "AUTO_MISSION"
    rtl_mode = "AUTO_RTL"
    land_mode = "AUTO_LAND"
    takeoff_mode = "AUTO_TAKEOFF"
    setpoint_mode = "OFFBOARD"
    sysid_param = "MAV_SYS_ID"
    refused = mav.MAV_RESULT_TEMPORARILY_REJECTED
    force_arm_magic = 21196.0
    texts: ClassVar[dict[str, str]] = {
        "ready": "Ready for takeoff!",
        "armed": "Armed by external command",
        "disarmed": "Disarmed by external command",
        "not_booted": "System not ready",
        "no_gps": "No valid global position estimate",
        "battery_low": "Battery low",
        "safety_switch": "Press safety button first",
        "no_mission": "no mission",
        "takeoff_disarmed": "Takeoff denied: vehicle not armed",
        "upload_timeout": "Operation timeout",
    }
    params_bytewise = True
    reached_repeats = 10
    mission = MissionQuirks(
        home_is_seq0=False,
        request_int=True,
        rerequest_s=0.25,
        upload_timeout_s=5.0,
        max_items=2000,
    )
    capabilities = _CAPS
    flight_sw_version = (1 << 24) | (15 << 16) | (4 << 8) | 255  # 1.15.4 release
    param_defs: ClassVar[dict[str, ParamDef]] = {
        "MAV_SYS_ID": ParamDef(1, INT32),
        "MIS_TAKEOFF_ALT": ParamDef(2.5),
        "MPC_XY_CRUISE": ParamDef(5.0),
        "MPC_XY_VEL_MAX": ParamDef(12.0),
        "MPC_Z_VEL_MAX_UP": ParamDef(3.0),
        "MPC_Z_VEL_MAX_DN": ParamDef(1.5),
        "MPC_ACC_HOR": ParamDef(3.0),
        "MPC_LAND_SPEED": ParamDef(0.7),
        "MPC_LAND_ALT2": ParamDef(5.0),
        "NAV_ACC_RAD": ParamDef(10.0),
        "RTL_RETURN_ALT": ParamDef(60.0),
        "RTL_DESCEND_ALT": ParamDef(30.0),
        "RTL_LAND_DELAY": ParamDef(0.0),
        "COM_OF_LOSS_T": ParamDef(1.0),
        "COM_OBL_RC_ACT": ParamDef(0, INT32),
        "COM_DISARM_LAND": ParamDef(2.0),
        "COM_DISARM_PRFLT": ParamDef(10.0),
        "COM_LOW_BAT_ACT": ParamDef(3, INT32),  # stock 0 (warn); swarms set 3 (RTL)
        "COM_DL_LOSS_T": ParamDef(10, INT32),
        "NAV_DLL_ACT": ParamDef(0, INT32),
        "BAT_LOW_THR": ParamDef(0.15),
        "BAT_CRIT_THR": ParamDef(0.07),
        "BAT_EMERGEN_THR": ParamDef(0.05),
        "GF_ACTION": ParamDef(2, INT32),
        "SYS_AUTOSTART": ParamDef(4001, INT32),
    }
    # mavlink_main.cpp configure_streams_to_default(), MAVLINK_MODE_NORMAL (UDP GCS link)
    default_rates_hz: ClassVar[dict[int, float]] = {
        mav.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
        mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
        mav.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0,
        mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5.0,
        mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 1.0,
        mav.MAVLINK_MSG_ID_ATTITUDE: 15.0,
        mav.MAVLINK_MSG_ID_VFR_HUD: 4.0,
        mav.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
        mav.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
        mav.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
        mav.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
    }

    def mission_current_fields(
        self,
        current: int,
        state: int,
        total: int,
        in_mission: bool,
        flying_auto: bool,
        armed: bool,
    ) -> tuple[int, int, int]:
        # mission_mode 1 active (mission, takeoff, land), 2 suspended; total 65535 = no mission
        return current, (total if total else 65535), (1 if in_mission or flying_auto else 2)

    def decode_set_mode(self, base_mode: float, p2: float, p3: float) -> str | None:
        if not int(nan_or(base_mode, 0)) & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return None
        main, sub = int(nan_or(p2, 0)), int(nan_or(p3, 0))
        if main == _MAIN_AUTO and sub == 0:
            sub = 3  # AUTO without a sub mode: PX4 goes to Hold
        want = _px4_mode(main, sub if main == _MAIN_AUTO else 0)
        return self.mode_name(want)

    def decode_custom_mode(self, base_mode: int, custom_mode: int) -> str | None:
        main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
        return self.decode_set_mode(float(base_mode), float(main), float(sub))

    def base_mode(self, mode: str, armed: bool, guided_active: bool = True) -> int:
        flags = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if mode in ("MANUAL", "ACRO"):
            flags |= mav.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        elif mode in ("ALTCTL", "POSCTL", "STABILIZED"):
            flags |= mav.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | mav.MAV_MODE_FLAG_STABILIZE_ENABLED
        else:
            flags |= (
                mav.MAV_MODE_FLAG_AUTO_ENABLED
                | mav.MAV_MODE_FLAG_GUIDED_ENABLED
                | mav.MAV_MODE_FLAG_STABILIZE_ENABLED
            )
        if armed:
            flags |= mav.MAV_MODE_FLAG_SAFETY_ARMED
        return flags

    def system_status(self, *, booted: bool, armed: bool, airborne: bool, failsafe: bool) -> int:
        if not booted:
            return mav.MAV_STATE_BOOT
        if failsafe:
            return mav.MAV_STATE_CRITICAL
        return mav.MAV_STATE_ACTIVE if armed else mav.MAV_STATE_STANDBY

    def arm_refused_texts(self, reasons: list[str]) -> list[tuple[int, str]]:
        texts = [(mav.MAV_SEVERITY_CRITICAL, f"Preflight Fail: {r}") for r in reasons]
        return [
            *texts,
            (mav.MAV_SEVERITY_CRITICAL, "Arming denied: Resolve system health failures first"),
        ]

    def mode_refused_text(self, mode: str, why: str) -> str:
        return f"Switching to {mode} is currently not possible: {why}"

    def takeoff_altitude_m(self, params: dict[str, float], p7: float, home_alt_m: float) -> float:
        # PX4 NAV_TAKEOFF param7 is AMSL; NaN means MIS_TAKEOFF_ALT above home
        if math.isfinite(p7):
            return max(p7 - home_alt_m, 1.0)
        return max(params["MIS_TAKEOFF_ALT"], 1.0)

    def after_takeoff_mode(self, current: str) -> str:
        return "AUTO_LOITER" if current == "AUTO_TAKEOFF" else current

    def cruise_speed_mps(self, params: dict[str, float]) -> float:
        return min(params["MPC_XY_CRUISE"], params["MPC_XY_VEL_MAX"])

    def acceptance_radius_m(self, params: dict[str, float]) -> float:
        return params["NAV_ACC_RAD"]

    def climb_descent_mps(self, params: dict[str, float]) -> tuple[float, float]:
        return params["MPC_Z_VEL_MAX_UP"], params["MPC_Z_VEL_MAX_DN"]

    def land_speed_mps(self, params: dict[str, float], height_m: float) -> float:
        if height_m > params["MPC_LAND_ALT2"]:
            return params["MPC_Z_VEL_MAX_DN"]
        return params["MPC_LAND_SPEED"]

    def rtl_height_m(self, params: dict[str, float]) -> float:
        return params["RTL_RETURN_ALT"]

    def rtl_loiter_s(self, params: dict[str, float]) -> float:
        return max(params["RTL_LAND_DELAY"], 0.0)

    def disarm_after_landing_s(self, params: dict[str, float]) -> float:
        return params["COM_DISARM_LAND"]

    def preflight_disarm_s(self, params: dict[str, float]) -> float:
        return params["COM_DISARM_PRFLT"]

    def setpoint_timeout_s(self, params: dict[str, float]) -> float:
        return max(params["COM_OF_LOSS_T"], 0.05)

    def setpoint_needs_stream(self) -> bool:
        return True

    def setpoint_loss_mode(self) -> str | None:
        # COM_OBL_RC_ACT 0 (default) = position mode; without RC PX4 ends in Hold
        return "AUTO_LOITER"

    def low_battery_action(self, params: dict[str, float], fraction: float) -> str | None:
        act = int(params["COM_LOW_BAT_ACT"])
        if fraction <= params["BAT_EMERGEN_THR"]:
            return "land"
        if fraction <= params["BAT_CRIT_THR"]:
            return {0: None, 1: None, 2: "land", 3: "rtl"}.get(act)
        if fraction <= params["BAT_LOW_THR"]:
            return "rtl" if act == 3 else None
        return None

    def gcs_loss_failsafe(self, params: dict[str, float]) -> tuple[float, str] | None:
        action = {1: "hold", 2: "rtl", 3: "land"}.get(int(params["NAV_DLL_ACT"]))
        return None if action is None else (params["COM_DL_LOSS_T"], action)

    def fence_action(self, params: dict[str, float]) -> str | None:
        return {0: None, 1: None, 2: "hold", 3: "rtl", 4: "land", 5: "land"}.get(
            int(params["GF_ACTION"])
        )
