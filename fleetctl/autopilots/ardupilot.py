"""ArduCopter: custom_mode is the mode number; streams are off until asked; seq 0 is home."""

from __future__ import annotations

from typing import ClassVar

from pymavlink.dialects.v20 import ardupilotmega as mav

from fleetctl.autopilots.base import GUIDED, HOLD, LAND, MISSION, RTL, Autopilot
from fleetctl.client.command import CommandClient
from fleetctl.client.params import ParamsClient

_MODES = {
    0: "STABILIZE",
    1: "ACRO",
    2: "ALT_HOLD",
    3: "AUTO",
    4: "GUIDED",
    5: "LOITER",
    6: "RTL",
    7: "CIRCLE",
    9: "LAND",
    11: "DRIFT",
    13: "SPORT",
    16: "POSHOLD",
    17: "BRAKE",
    21: "SMART_RTL",
}
_ROLES = {HOLD: 5, MISSION: 3, RTL: 6, LAND: 9, GUIDED: 4}


class ArduPilot(Autopilot):
    name = "ardupilot"
    home_is_seq0 = True
    force_arm_magic = 2989.0
    # GUIDED accepts setpoints after the switch; a velocity is held GUID_TIMEOUT (3 s), then
    # the vehicle brakes and holds
    setpoints_before_guided = 0
    setpoint_timeout_s = 3.0
    # Copter streams nothing by default: ask for everything fleetctl reads
    streams_hz: ClassVar[dict[int, float]] = {
        mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5.0,
        mav.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
        mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
        mav.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
        mav.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
        mav.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
        mav.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0,
        mav.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
    }

    def mode_params(self, role: str) -> tuple[float, float, float]:
        return float(mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(_ROLES[role]), 0.0

    def mode_name(self, custom_mode: int) -> str:
        return _MODES.get(custom_mode, f"MODE({custom_mode})")

    def mode_role(self, custom_mode: int) -> str | None:
        return next((role for role, number in _ROLES.items() if number == custom_mode), None)

    async def takeoff(
        self, commands: CommandClient, params: ParamsClient, height_m: float, home_amsl_m: float
    ) -> None:
        await self.set_mode(commands, GUIDED)  # NAV_TAKEOFF only works in GUIDED
        await commands.long(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, height_m)

    async def start_mission(self, commands: CommandClient) -> None:
        await self.set_mode(commands, MISSION)
        await commands.long(mav.MAV_CMD_MISSION_START, 0, 0)

    async def set_return_altitude(self, params: ParamsClient, height_m: float) -> None:
        # RTL_ALT is in centimetres (0: return at the current altitude)
        await params.set("RTL_ALT", float(round(height_m * 100.0)), mav.MAV_PARAM_TYPE_INT32)

    async def enable_fence(self, params: ParamsClient) -> None:
        # FENCE_TYPE: polygon only (4); Copter's default 7 adds a 300 m circle around home
        # (FENCE_RADIUS) and a 100 m ceiling, which a large area would breach
        await params.set("FENCE_TYPE", 4.0, mav.MAV_PARAM_TYPE_INT8)
        await params.set("FENCE_ENABLE", 1.0, mav.MAV_PARAM_TYPE_INT8)
