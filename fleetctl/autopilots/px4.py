"""PX4: custom_mode = main << 16 | sub << 24; takeoff altitude from MIS_TAKEOFF_ALT."""

from __future__ import annotations

import math
from typing import ClassVar

from pymavlink.dialects.v20 import ardupilotmega as mav

from fleetctl.autopilots.base import GUIDED, HOLD, LAND, MISSION, RTL, Autopilot
from fleetctl.client.command import CommandClient
from fleetctl.client.params import ParamsClient

_AUTO = 4
_MODES = {
    (1, 0): "MANUAL",
    (2, 0): "ALTCTL",
    (3, 0): "POSCTL",
    (4, 1): "READY",
    (4, 2): "TAKEOFF",
    (4, 3): "HOLD",
    (4, 4): "MISSION",
    (4, 5): "RTL",
    (4, 6): "LAND",
    (4, 8): "FOLLOW",
    (4, 9): "PRECLAND",
    (5, 0): "ACRO",
    (6, 0): "OFFBOARD",
    (7, 0): "STABILIZED",
}
_ROLES = {HOLD: (_AUTO, 3), MISSION: (_AUTO, 4), RTL: (_AUTO, 5), LAND: (_AUTO, 6), GUIDED: (6, 0)}


class Px4(Autopilot):
    name = "px4"
    force_arm_magic = 21196.0
    # OFFBOARD is refused unless setpoints are already streaming; without them for
    # COM_OF_LOSS_T (default 1 s) it fails over to Hold
    setpoints_before_guided = 3
    setpoint_timeout_s = 1.0
    takes_off_when_armed_in_mission = True
    # PX4's default UDP streams already carry most of these; ask for what fleetctl relies on
    streams_hz: ClassVar[dict[int, float]] = {
        mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5.0,
        mav.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
        mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
        mav.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
        mav.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
        mav.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
        mav.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0,
    }
    # PX4's UDP GCS defaults stream ATTITUDE at 15 Hz and VFR_HUD at 4 Hz: 60 % of its traffic
    streams_off: ClassVar[tuple[int, ...]] = (
        mav.MAVLINK_MSG_ID_ATTITUDE,
        mav.MAVLINK_MSG_ID_VFR_HUD,
    )

    def mode_params(self, role: str) -> tuple[float, float, float]:
        main, sub = _ROLES[role]
        return float(mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(main), float(sub)

    def mode_name(self, custom_mode: int) -> str:
        main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
        return _MODES.get((main, sub if main == _AUTO else 0), f"MODE({main},{sub})")

    def mode_role(self, custom_mode: int) -> str | None:
        main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
        pair = (main, sub if main == _AUTO else 0)
        return next((role for role, want in _ROLES.items() if want == pair), None)

    async def takeoff(
        self, commands: CommandClient, params: ParamsClient, height_m: float, home_amsl_m: float
    ) -> None:
        await params.set("MIS_TAKEOFF_ALT", height_m, mav.MAV_PARAM_TYPE_REAL32)
        await commands.long(mav.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 7)

    async def start_mission(self, commands: CommandClient) -> None:
        await self.set_mode(commands, MISSION)

    async def set_return_altitude(self, params: ParamsClient, height_m: float) -> None:
        # RTL climbs to RTL_RETURN_ALT (default 60 m) unless already higher, then returns
        await params.set("RTL_RETURN_ALT", height_m, mav.MAV_PARAM_TYPE_REAL32)

    async def enable_fence(self, params: ParamsClient) -> None:
        # PX4 enforces an uploaded fence by itself; GF_ACTION (default Hold) is the breach action
        return None
