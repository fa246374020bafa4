"""Telemetry, client side: request the streams a stack needs and keep the vehicle's state.

``VehicleState`` is what the runner, the live view and the reports read: WGS84 position
(degrees, metres AMSL and above home), NED velocity (m/s), heading (degrees), armed, mode,
landed state, battery, GPS, home, mission progress, the vehicle's own clock (time_boot_ms,
simulated time under a fakevehicle ``--speedup``) and the latest warnings.
``TelemetryClient.request_streams`` asks for each message with MAV_CMD_SET_MESSAGE_INTERVAL
(ArduCopter sends nothing until asked); a refused request is recorded, not fatal.
"""

from __future__ import annotations

import contextlib
import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav

from fleetctl.autopilots.base import MISSION, Autopilot
from fleetctl.client.command import CommandClient, CommandError
from fleetctl.link import VehicleLink

__all__ = ["TelemetryClient", "VehicleState"]


@dataclass
class VehicleState:
    """The latest known state of one vehicle (NaN / None until reported)."""

    lat_deg: float = math.nan
    lon_deg: float = math.nan
    alt_amsl_m: float = math.nan
    rel_alt_m: float = math.nan
    vel_ned_mps: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    heading_deg: float = math.nan
    armed: bool = False
    # vehicle seconds (time_boot_ms of the latest sample) when a HEARTBEAT first showed it
    # armed, None while disarmed: when it armed, however late the ARM's ACK came
    armed_since_s: float | None = None
    custom_mode: int | None = None
    mode: str = "?"
    mode_role: str | None = None
    system_status: int | None = None
    landed_state: int = mav.MAV_LANDED_STATE_UNDEFINED
    battery_remaining_pct: float = math.nan
    battery_voltage_v: float = math.nan
    gps_fix_type: int = 0
    satellites: int = 0
    prearm_ok: bool = False
    global_position_ok: bool = False
    home: tuple[float, float, float] | None = None  # lat deg, lon deg, alt m AMSL
    mission_seq: int = -1
    mission_total: int = 0
    mission_state: int = 0
    reached: list[int] = field(default_factory=list)  # MISSION_ITEM_REACHED seqs, first time each
    max_mission_seq: int = -1  # highest MISSION_CURRENT seq while armed in the mission mode
    time_boot_ms: int = 0
    warnings: deque[str] = field(default_factory=lambda: deque(maxlen=20))

    @property
    def in_air(self) -> bool:
        return self.landed_state in (
            mav.MAV_LANDED_STATE_IN_AIR,
            mav.MAV_LANDED_STATE_TAKEOFF,
            mav.MAV_LANDED_STATE_LANDING,
        )

    @property
    def vehicle_time_s(self) -> float:
        """The vehicle's clock (seconds since its boot) from the latest timestamped message."""
        return self.time_boot_ms / 1000.0


class TelemetryClient:
    """Keeps ``state`` of one vehicle current from its messages."""

    def __init__(self, link: VehicleLink, autopilot: Autopilot) -> None:
        self.link = link
        self.autopilot = autopilot
        self.state = VehicleState()
        self.refused_streams: list[int] = []
        for msg_type, handler in {
            "HEARTBEAT": self._heartbeat,
            "GLOBAL_POSITION_INT": self._position,
            "SYS_STATUS": self._sys_status,
            "EXTENDED_SYS_STATE": self._extended,
            "BATTERY_STATUS": self._battery,
            "GPS_RAW_INT": self._gps,
            "HOME_POSITION": self._home,
            "MISSION_CURRENT": self._mission_current,
            "MISSION_ITEM_REACHED": self._reached,
            "STATUSTEXT": self._text,
            "SYSTEM_TIME": self._time,
            "ATTITUDE": self._time,
            "LOCAL_POSITION_NED": self._time,
        }.items():
            link.subscribe(msg_type, handler)

    async def request_streams(self, commands: CommandClient) -> None:
        """SET_MESSAGE_INTERVAL for every stream the autopilot behaviour names, and -1 (off)
        for the default streams fleetctl never reads."""
        intervals = {
            msg_id: 1e6 / hz if hz > 0 else -1.0
            for msg_id, hz in self.autopilot.stream_requests_hz().items()
        }
        for msg_id, interval_us in intervals.items():
            try:
                await commands.long(mav.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, interval_us)
            except CommandError:
                self.refused_streams.append(msg_id)
        with contextlib.suppress(CommandError):  # home once now, not at its slow stream rate
            await commands.long(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_HOME_POSITION)

    # ------------------------------------------------------------------------ handlers
    def _heartbeat(self, msg: Any) -> None:
        if msg.get_srcComponent() != self.link.compid:
            return
        s = self.state
        armed = bool(msg.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
        if armed and not s.armed:
            s.armed_since_s = s.vehicle_time_s
        elif not armed:
            s.armed_since_s = None
        s.armed = armed
        s.custom_mode = msg.custom_mode
        s.mode = self.autopilot.mode_name(msg.custom_mode)
        s.mode_role = self.autopilot.mode_role(msg.custom_mode)
        s.system_status = msg.system_status

    def _position(self, msg: Any) -> None:
        s = self.state
        s.lat_deg, s.lon_deg = msg.lat / 1e7, msg.lon / 1e7
        s.alt_amsl_m, s.rel_alt_m = msg.alt / 1000.0, msg.relative_alt / 1000.0
        s.vel_ned_mps = (msg.vx / 100.0, msg.vy / 100.0, msg.vz / 100.0)
        s.heading_deg = msg.hdg / 100.0 if msg.hdg != 65535 else math.nan
        self._time(msg)

    def _sys_status(self, msg: Any) -> None:
        s = self.state
        health, present = msg.onboard_control_sensors_health, msg.onboard_control_sensors_present
        gps = mav.MAV_SYS_STATUS_SENSOR_GPS
        s.global_position_ok = bool(health & present & gps)
        s.prearm_ok = bool(health & mav.MAV_SYS_STATUS_PREARM_CHECK)
        if msg.battery_remaining >= 0:
            s.battery_remaining_pct = float(msg.battery_remaining)
        if msg.voltage_battery != 65535:
            s.battery_voltage_v = msg.voltage_battery / 1000.0

    def _extended(self, msg: Any) -> None:
        if msg.landed_state != mav.MAV_LANDED_STATE_UNDEFINED:
            self.state.landed_state = msg.landed_state

    def _battery(self, msg: Any) -> None:
        if msg.battery_remaining >= 0:
            self.state.battery_remaining_pct = float(msg.battery_remaining)

    def _gps(self, msg: Any) -> None:
        self.state.gps_fix_type = msg.fix_type
        self.state.satellites = msg.satellites_visible

    def _home(self, msg: Any) -> None:
        self.state.home = (msg.latitude / 1e7, msg.longitude / 1e7, msg.altitude / 1000.0)

    def _mission_current(self, msg: Any) -> None:
        s = self.state
        s.mission_seq = msg.seq
        if s.armed and s.mode_role == MISSION:
            # every item before the current one is done: counts items whose
            # MISSION_ITEM_REACHED was lost on a lossy link
            s.max_mission_seq = max(s.max_mission_seq, msg.seq)
        s.mission_total = msg.total
        s.mission_state = msg.mission_state

    def _reached(self, msg: Any) -> None:
        if msg.seq not in self.state.reached:  # PX4 repeats the latest one at 1 Hz
            self.state.reached.append(msg.seq)

    def _text(self, msg: Any) -> None:
        if msg.severity <= mav.MAV_SEVERITY_WARNING:
            self.state.warnings.append(msg.text)

    def _time(self, msg: Any) -> None:
        boot_ms = getattr(msg, "time_boot_ms", None)
        if boot_ms is not None and boot_ms >= self.state.time_boot_ms:
            self.state.time_boot_ms = boot_ms
