"""ArduCopter (4.6/4.7) as seen on the wire (``shared/research/ardupilot_sitl_facts.md``).

custom_mode is the Copter mode number; base_mode is 81/89/217; streams are off until a GCS
asks (REQUEST_DATA_STREAM or SET_MESSAGE_INTERVAL); mission seq 0 is home; the vehicle pulls
items with MISSION_REQUEST, re-requests every 1 s and cancels after 8 s; after the last item it
stays in AUTO and hovers; GUIDED velocity targets are held for GUID_TIMEOUT (3 s), then the
vehicle stops; RTL keeps the mode after the auto-disarm.
"""

from __future__ import annotations

import math
from typing import ClassVar

from pymavlink.dialects.v20 import ardupilotmega as mav

from fakevehicle.autopilots.base import (
    HOLD,
    INT8,
    INT16,
    INT32,
    LAND,
    MANUAL,
    MISSION,
    RTL,
    SETPOINT,
    MissionQuirks,
    ParamDef,
    Profile,
    nan_or,
)

_CAPS = 0xFBEF  # observed on ArduCopter 4.7.0-dev: MISSION_INT, COMMAND_INT, FENCE, RALLY, ...


class ArduPilotProfile(Profile):
    name = "ardupilot"
    mav_autopilot = mav.MAV_AUTOPILOT_ARDUPILOTMEGA
    modes: ClassVar[dict[str, int]] = {
        "STABILIZE": 0,
        "ACRO": 1,
        "ALT_HOLD": 2,
        "AUTO": 3,
        "GUIDED": 4,
        "LOITER": 5,
        "RTL": 6,
        "CIRCLE": 7,
        "LAND": 9,
        "DRIFT": 11,
        "POSHOLD": 16,
        "BRAKE": 17,
        "SMART_RTL": 21,
    }
    behaviours: ClassVar[dict[str, str]] = {
        "STABILIZE": MANUAL,
        "ACRO": MANUAL,
        "ALT_HOLD": MANUAL,
        "DRIFT": MANUAL,
        "AUTO": MISSION,
        "GUIDED": SETPOINT,
        "LOITER": HOLD,
        "POSHOLD": HOLD,
        "BRAKE": HOLD,
        "CIRCLE": HOLD,
        "RTL": RTL,
        "SMART_RTL": RTL,
        "LAND": LAND,
    }
    position_modes = frozenset(
        {"AUTO", "GUIDED", "LOITER", "RTL", "CIRCLE", "LAND", "POSHOLD", "BRAKE", "SMART_RTL"}
    )
    boot_mode = "STABILIZE"
    hold_mode = "LOITER"
    mission_mode = "AUTO"
    rtl_mode = "RTL"
    land_mode = "LAND"
    takeoff_mode = "GUIDED"
    setpoint_mode = "GUIDED"
    sysid_param = "MAV_SYSID"
    refused = mav.MAV_RESULT_FAILED
    force_arm_magic = 2989.0
    texts: ClassVar[dict[str, str]] = {
        "ready": "ArduPilot Ready",
        "armed": "Arming motors",
        "disarmed": "Disarming motors",
        "not_booted": "Waiting for RC",
        "no_gps": "Need Position Estimate",
        "battery_low": "Battery 1 low",
        "unarmable_mode": "Mode not armable",
        "safety_switch": "Hardware safety switch",
        "no_mission": "init failed",
        "takeoff_disarmed": "",
        "mission_enter": "Mission: {seq} WP",
        "upload_while_booting": "Only 0 items are supported",
        "float_item": "got MISSION_ITEM; GCS should send MISSION_ITEM_INT",
        "float_request": "got MISSION_REQUEST; use MISSION_REQUEST_INT!",
        "plan_received": "Flight plan received",
        "upload_timeout": "Mission upload timeout",
        "no_such_mode": "No such mode {mode}",
    }
    unarmable_modes = frozenset({"AUTO", "RTL", "LAND", "SMART_RTL"})
    takeoff_needs_mode = "GUIDED"
    speed_change_needs_armed = True
    start_without_mission = mav.MAV_RESULT_FAILED
    reposition_needs_command_int = True
    reposition_by_setpoint = True
    bad_arm_param_result = mav.MAV_RESULT_UNSUPPORTED
    unknown_mode_result = mav.MAV_RESULT_FAILED
    paused_mission_state = 3  # ArduPilot keeps reporting ACTIVE
    extra_messages = frozenset({mav.MAVLINK_MSG_ID_EKF_STATUS_REPORT})
    min_interval_s = 0.0025  # SCHED_LOOP_RATE 400 Hz
    deny_too_fast = True
    vtol_state = mav.MAV_VTOL_STATE_MC
    param_index_by_name = 65535
    timesync_interval_s = 10.0
    takeoff_spool_s = 2.0  # observed ≈2 s from NAV_TAKEOFF to the climb (TKOFF_SLEW_TIME)
    silent_requests = frozenset({mav.MAVLINK_MSG_ID_CAMERA_INFORMATION})
    uid2_hex = "66616b6576656869636c6530303030303030"  # 'fakevehicle0000000' as hex
    mission = MissionQuirks(
        home_is_seq0=True,
        request_int=False,
        rerequest_s=1.0,
        upload_timeout_s=8.0,
        max_items=724,
        nack_ends_upload=False,
        ack_out_of_sequence=True,
        refuse_upload_while_booting=True,
        rewrite_download=True,
        clear_refused_in_mission=True,
        reached_for_do_items=False,
        takes_off_in_mission=False,
    )
    capabilities = _CAPS
    flight_sw_version = (4 << 24) | (6 << 16) | (2 << 8) | 255  # 4.6.2 official
    param_defs: ClassVar[dict[str, ParamDef]] = {
        "MAV_SYSID": ParamDef(1, INT16),
        "MAV_GCS_SYSID": ParamDef(255, INT16),
        "WPNAV_SPEED": ParamDef(1000.0),
        "WPNAV_SPEED_UP": ParamDef(250.0),
        "WPNAV_SPEED_DN": ParamDef(150.0),
        "WPNAV_ACCEL": ParamDef(250.0),
        "WPNAV_RADIUS": ParamDef(200.0),
        "RTL_ALT": ParamDef(1500, INT32),
        "RTL_ALT_FINAL": ParamDef(0, INT32),
        "RTL_LOIT_TIME": ParamDef(5000, INT32),
        "RTL_SPEED": ParamDef(0, INT16),
        "LAND_SPEED": ParamDef(50, INT16),
        "LAND_SPEED_HIGH": ParamDef(0, INT16),
        "LAND_ALT_LOW": ParamDef(1000, INT16),
        "DISARM_DELAY": ParamDef(10, INT8),
        "ARMING_CHECK": ParamDef(1, INT32),
        "FS_GCS_ENABLE": ParamDef(0, INT8),
        "FS_OPTIONS": ParamDef(16, INT32),
        "FS_GCS_TIMEOUT": ParamDef(5.0),
        "GUID_TIMEOUT": ParamDef(3.0),
        "TKOFF_SLEW_TIME": ParamDef(2.0),
        "BATT_FS_LOW_ACT": ParamDef(2, INT8),  # stock 0 (none); swarms set 2 (RTL)
        "BATT_FS_CRT_ACT": ParamDef(1, INT8),  # stock 0; 1 = land
        "BATT_LOW_MAH": ParamDef(0, INT32),
        "BATT_CAPACITY": ParamDef(3300, INT32),
        "FENCE_ENABLE": ParamDef(0, INT8),
        "FENCE_ACTION": ParamDef(1, INT8),
        "FENCE_MARGIN": ParamDef(2.0),
        "FENCE_TYPE": ParamDef(7, INT8),  # bits: 1 max altitude, 2 circle, 4 polygon
        "FENCE_RADIUS": ParamDef(300.0),
        "MIS_TOTAL": ParamDef(1, INT16),  # a fresh vehicle counts its home
        "MAV1_EXT_STAT": ParamDef(0, INT16),
        "MAV1_POSITION": ParamDef(0, INT16),
        "MAV1_EXTRA1": ParamDef(0, INT16),
        "MAV1_EXTRA2": ParamDef(0, INT16),
        "MAV1_EXTRA3": ParamDef(0, INT16),
    }
    default_rates_hz: ClassVar[dict[int, float]] = {}  # Copter: every stream rate defaults to 0

    # stream groups (REQUEST_DATA_STREAM) -> the messages we simulate in them
    stream_groups: ClassVar[dict[int, tuple[int, ...]]] = {
        mav.MAV_DATA_STREAM_EXTENDED_STATUS: (
            mav.MAVLINK_MSG_ID_SYS_STATUS,
            mav.MAVLINK_MSG_ID_MISSION_CURRENT,
            mav.MAVLINK_MSG_ID_GPS_RAW_INT,
            mav.MAVLINK_MSG_ID_NAV_CONTROLLER_OUTPUT,
        ),
        mav.MAV_DATA_STREAM_POSITION: (
            mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
            mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
        ),
        mav.MAV_DATA_STREAM_EXTRA1: (mav.MAVLINK_MSG_ID_ATTITUDE,),
        mav.MAV_DATA_STREAM_EXTRA2: (mav.MAVLINK_MSG_ID_VFR_HUD,),
        mav.MAV_DATA_STREAM_EXTRA3: (
            mav.MAVLINK_MSG_ID_SYSTEM_TIME,
            mav.MAVLINK_MSG_ID_BATTERY_STATUS,
            mav.MAVLINK_MSG_ID_EKF_STATUS_REPORT,
        ),
    }

    stream_group_params: ClassVar[dict[int, str]] = {
        mav.MAV_DATA_STREAM_EXTENDED_STATUS: "MAV1_EXT_STAT",
        mav.MAV_DATA_STREAM_POSITION: "MAV1_POSITION",
        mav.MAV_DATA_STREAM_EXTRA1: "MAV1_EXTRA1",
        mav.MAV_DATA_STREAM_EXTRA2: "MAV1_EXTRA2",
        mav.MAV_DATA_STREAM_EXTRA3: "MAV1_EXTRA3",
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
        # seq reads 0 until the mission starts, and again once it ended and the vehicle disarmed
        idle = state in (1, 2) or (state == 5 and not armed)
        return (0 if idle else current), total, int(in_mission)

    def param_banner(self) -> list[str]:
        major, minor = self.flight_sw_version >> 24, (self.flight_sw_version >> 16) & 0xFF
        return [f"ArduCopter V{major}.{minor}.2 (fakeveh)", self.uid2_hex, "Frame: QUAD/X"]

    def decode_set_mode(self, base_mode: float, p2: float, p3: float) -> str | None:
        if not int(nan_or(base_mode, 0)) & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return None
        return self.mode_name(int(nan_or(p2, -1)))

    def base_mode(self, mode: str, armed: bool, guided_active: bool = True) -> int:
        flags = (
            mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            | mav.MAV_MODE_FLAG_STABILIZE_ENABLED
            | mav.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        )
        if mode in self.position_modes and guided_active:  # the position controller runs
            flags |= mav.MAV_MODE_FLAG_GUIDED_ENABLED
        if armed:
            flags |= mav.MAV_MODE_FLAG_SAFETY_ARMED
        return flags

    def system_status(self, *, booted: bool, armed: bool, airborne: bool, failsafe: bool) -> int:
        if not booted:
            return mav.MAV_STATE_BOOT
        if failsafe:
            return mav.MAV_STATE_CRITICAL
        return mav.MAV_STATE_ACTIVE if airborne else mav.MAV_STATE_STANDBY

    def arm_refused_texts(self, reasons: list[str]) -> list[tuple[int, str]]:
        return [(mav.MAV_SEVERITY_CRITICAL, f"Arm: {r}") for r in reasons]

    def mode_refused_text(self, mode: str, why: str) -> str:
        return f"Mode change to {mode} failed: {why}"

    def waypoint_texts(self, seq: int, next_seq: int | None) -> list[str]:
        texts = [f"Reached command #{seq}"]
        if next_seq is not None:
            texts.append(f"Mission: {next_seq} WP")
        return texts

    def takeoff_altitude_m(self, params: dict[str, float], p7: float, home_alt_m: float) -> float:
        # ArduCopter NAV_TAKEOFF param7 is the height above home in metres
        return max(nan_or(p7, 0.0), 1.0) if math.isfinite(p7) and p7 > 0 else 1.0

    def cruise_speed_mps(self, params: dict[str, float]) -> float:
        return params["WPNAV_SPEED"] / 100.0

    def acceptance_radius_m(self, params: dict[str, float]) -> float:
        return max(params["WPNAV_RADIUS"] / 100.0, 0.05)

    def climb_descent_mps(self, params: dict[str, float]) -> tuple[float, float]:
        return params["WPNAV_SPEED_UP"] / 100.0, params["WPNAV_SPEED_DN"] / 100.0

    def land_speed_mps(self, params: dict[str, float], height_m: float) -> float:
        if height_m > params["LAND_ALT_LOW"] / 100.0:
            high = params["LAND_SPEED_HIGH"]
            return (high if high > 0 else params["WPNAV_SPEED_DN"]) / 100.0
        return params["LAND_SPEED"] / 100.0

    def rtl_height_m(self, params: dict[str, float]) -> float:
        return params["RTL_ALT"] / 100.0

    def rtl_loiter_s(self, params: dict[str, float]) -> float:
        return params["RTL_LOIT_TIME"] / 1000.0

    def disarm_after_landing_s(self, params: dict[str, float]) -> float:
        return 3.0  # land detector (1 s) + spool down, observed ≈3.2 s

    def preflight_disarm_s(self, params: dict[str, float]) -> float:
        return params["DISARM_DELAY"] if params["DISARM_DELAY"] > 0 else math.inf

    def setpoint_timeout_s(self, params: dict[str, float]) -> float:
        return max(params["GUID_TIMEOUT"], 0.1)

    def low_battery_action(self, params: dict[str, float], fraction: float) -> str | None:
        acts = {0: None, 1: "land", 2: "rtl", 3: "rtl", 4: "rtl", 5: "land"}
        if fraction <= 0.05:
            return acts.get(int(params["BATT_FS_CRT_ACT"]))
        if fraction <= 0.20:
            return acts.get(int(params["BATT_FS_LOW_ACT"]))
        return None

    def gcs_loss_failsafe(self, params: dict[str, float]) -> tuple[float, str] | None:
        action = {1: "rtl", 2: "rtl", 3: "rtl", 4: "rtl", 5: "land"}.get(
            int(params["FS_GCS_ENABLE"])
        )
        return None if action is None else (params["FS_GCS_TIMEOUT"], action)

    def fence_polygons_enforced(self, params: dict[str, float]) -> bool:
        return bool(int(params["FENCE_TYPE"]) & 4)

    def fence_circle_m(self, params: dict[str, float]) -> float | None:
        if int(params["FENCE_ENABLE"]) == 0 or not int(params["FENCE_TYPE"]) & 2:
            return None
        return float(params["FENCE_RADIUS"])

    def fence_action(self, params: dict[str, float]) -> str | None:
        if int(params["FENCE_ENABLE"]) == 0:
            return None
        return {0: None, 1: "rtl", 2: "hold", 3: "rtl", 4: "hold", 5: "land"}.get(
            int(params["FENCE_ACTION"])
        )
