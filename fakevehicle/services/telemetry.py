"""Telemetry streams: what each message says about the vehicle, and how often it is sent.

Streams start at the profile's default rates (PX4: its "normal" UDP set; ArduCopter: all off
until asked) and change with MAV_CMD_SET_MESSAGE_INTERVAL (−1 off, 0 default, else µs),
REQUEST_DATA_STREAM (ArduPilot stream groups, never acknowledged) and MAV_CMD_REQUEST_MESSAGE
(one message now, sent before the COMMAND_ACK). Intervals are in simulated seconds, as in SITL.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

if TYPE_CHECKING:
    from fakevehicle.node import VehicleNode

G = 9.80665
_BATTERY_CELLS = 4
_GPS_BIT = mav.MAV_SYS_STATUS_SENSOR_GPS
_PREARM_BIT = mav.MAV_SYS_STATUS_PREARM_CHECK
_SENSORS = (
    mav.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mav.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mav.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mav.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mav.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mav.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | mav.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mav.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mav.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mav.MAV_SYS_STATUS_AHRS
    | mav.MAV_SYS_STATUS_SENSOR_BATTERY
)


_MAX_INTERVAL_US = 2**31 - 1  # MESSAGE_INTERVAL.interval_us is an int32
MAX_STREAM_HZ = 20.0
"""Simulated Hz a stream is sent at, at most, whatever was asked (the autopilots accept up to
their loop rate, 400-500 Hz: at 20x, 10 000 messages a wall second of one stream)."""


def _u16(value: float) -> int:
    return int(min(max(value, 0), 65535))


class TelemetryService:
    """Periodic and on-request telemetry of one vehicle."""

    name = "telemetry"

    def __init__(self, node: VehicleNode) -> None:
        self.node = node
        self.v = node.vehicle
        self.encoders: dict[int, Callable[[], Any]] = {
            mav.MAVLINK_MSG_ID_SYS_STATUS: self.sys_status,
            mav.MAVLINK_MSG_ID_GPS_RAW_INT: self.gps_raw_int,
            mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self.global_position_int,
            mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self.local_position_ned,
            mav.MAVLINK_MSG_ID_ATTITUDE: self.attitude,
            mav.MAVLINK_MSG_ID_VFR_HUD: self.vfr_hud,
            mav.MAVLINK_MSG_ID_BATTERY_STATUS: self.battery_status,
            mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self.extended_sys_state,
            mav.MAVLINK_MSG_ID_HOME_POSITION: self.home_position,
            mav.MAVLINK_MSG_ID_MISSION_CURRENT: self.mission_current,
            mav.MAVLINK_MSG_ID_SYSTEM_TIME: self.system_time,
            mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self.autopilot_version,
            mav.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: self.gps_global_origin,
            mav.MAVLINK_MSG_ID_FLIGHT_INFORMATION: self.flight_information,
            mav.MAVLINK_MSG_ID_NAV_CONTROLLER_OUTPUT: self.nav_controller_output,
        }
        optional = {mav.MAVLINK_MSG_ID_EKF_STATUS_REPORT: self.ekf_status_report}
        for msg_id in self.v.profile.extra_messages:
            self.encoders[msg_id] = optional[msg_id]
        self.streamable = set(self.encoders) - {
            mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
            mav.MAVLINK_MSG_ID_FLIGHT_INFORMATION,
        }
        self.defaults = dict(self.v.profile.default_rates_hz)
        self.interval_s: dict[int, float] = {
            mid: 1.0 / hz for mid, hz in self.defaults.items() if hz > 0
        }
        self.next_due: dict[int, float] = {
            mid: node.phase * interval for mid, interval in self.interval_s.items()
        }
        self._last_tick_t = -math.inf  # simulated time of the previous tick
        # PX4 on a UDP link without a known partner broadcasts HEARTBEATs only: until a
        # ground station is heard, no stream goes out (``--quiet-until-gcs``)
        self.quiet_until_gcs = False

    def handlers(self) -> dict[str, Callable[[Any], None]]:
        return {"REQUEST_DATA_STREAM": self.on_request_data_stream}

    # ------------------------------------------------------------------------- scheduling
    def tick(self, t: float, wall: float) -> None:
        """Send the streams due by simulated time ``t`` (the end of a physics step). A stream
        faster than the step (ATTITUDE at 15 Hz, steps of 0.1 s) sends each message that came
        due within it, at most ``MAX_STREAM_HZ`` worth; one due before the step began (just
        requested) sends one and goes on from now."""
        if self.quiet_until_gcs and not self.node.peer_seen:
            return  # nobody to send to yet: each stream starts when one is heard
        last, self._last_tick_t = self._last_tick_t, t
        most = max(1, math.ceil((t - last) * MAX_STREAM_HZ)) if last > -math.inf else 1
        next_due = self.next_due
        for mid, interval in self.interval_s.items():
            due = next_due.get(mid, 0.0)
            if t < due:
                continue
            if due <= last:
                self.send_now(mid)
                next_due[mid] = t + interval
                continue
            sent = 0
            while due <= t and sent < most:
                self.send_now(mid)
                sent += 1
                due += interval
            next_due[mid] = due if due > t else t + interval

    def send_now(self, msg_id: int) -> bool:
        """Send one message now; False if this vehicle cannot supply it (yet)."""
        encoder = self.encoders.get(msg_id)
        if encoder is None:
            return False
        msg = encoder()
        if msg is None:
            return False
        self.node.send(msg)
        return True

    def set_interval(self, msg_id: int, interval_us: float) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL; returns MAV_RESULT."""
        if msg_id not in self.streamable or not math.isfinite(interval_us):
            self.node.statustext(mav.MAV_SEVERITY_INFO, f"No ap_message for mavlink id ({msg_id})")
            return mav.MAV_RESULT_DENIED
        if interval_us > _MAX_INTERVAL_US:  # MESSAGE_INTERVAL could not even report it
            return mav.MAV_RESULT_DENIED
        if interval_us < 0:
            self.interval_s.pop(msg_id, None)
            return mav.MAV_RESULT_ACCEPTED
        if interval_us == 0:
            hz = self.defaults.get(msg_id, 0.0)
            if hz > 0:
                self.interval_s[msg_id] = 1.0 / hz
            else:
                self.interval_s.pop(msg_id, None)
            return mav.MAV_RESULT_ACCEPTED
        interval = interval_us / 1e6
        fastest = self.v.profile.min_interval_s
        if interval < fastest:
            if self.v.profile.deny_too_fast:
                self.node.statustext(
                    mav.MAV_SEVERITY_WARNING, f"Requested rate for message ID {msg_id} too fast"
                )
                return mav.MAV_RESULT_DENIED
            interval = fastest
        self.interval_s[msg_id] = interval
        self.next_due[msg_id] = 0.0
        return mav.MAV_RESULT_ACCEPTED

    def get_interval_us(self, msg_id: int) -> int:
        interval = self.interval_s.get(msg_id)
        if msg_id not in self.streamable:
            return 0
        return -1 if interval is None else int(interval * 1e6)

    def start_all_groups(self, rate_hz: float) -> None:
        """Every stream group at ``rate_hz`` (ArduPilot with its SRn_/MAVn_ rates configured)."""
        for group_msgs in self.v.profile.stream_groups.values():
            for mid in group_msgs:
                self.interval_s[mid] = 1.0 / rate_hz
        self.interval_s.setdefault(mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 1.0 / rate_hz)

    def on_request_data_stream(self, msg: Any) -> None:
        groups = self.v.profile.stream_groups
        if not groups:
            return  # PX4 does not implement REQUEST_DATA_STREAM
        if msg.req_stream_id == mav.MAV_DATA_STREAM_ALL:
            chosen = list(groups)
        elif msg.req_stream_id in groups:
            chosen = [msg.req_stream_id]
        else:
            return
        rate = msg.req_message_rate if msg.start_stop else 0
        for group in chosen:
            param = self.v.profile.stream_group_params.get(group)
            if param is not None:  # the rate is stored, as in ArduPilot's MAVn_* params
                self.v.params[param] = float(rate)
            for mid in groups[group]:
                if rate > 0:
                    self.interval_s[mid] = 1.0 / min(rate, 50)
                    self.next_due[mid] = 0.0
                else:
                    self.interval_s.pop(mid, None)

    # --------------------------------------------------------------------------- encoders
    def _geo(self) -> tuple[float, float, float]:
        ned = self.v.world.reported_ned_of(self.v.i)
        lat, lon, alt = self.v.frame.to_geodetic(ned)
        return float(lat), float(lon), float(alt)

    def sys_status(self) -> Any:
        v = self.v
        present = _SENSORS | _GPS_BIT | _PREARM_BIT
        health = _SENSORS
        if v.gps_ok:
            health |= _GPS_BIT
        if not v.prearm_failures():
            health |= _PREARM_BIT
        if not v.armed:
            health &= ~(
                mav.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
                | mav.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
            )
        enabled = present
        frac = v.battery_fraction()
        volts, amps = self._battery_electrics(frac)
        drop = int(min(self.node.impair.loss * 10000, 10000))
        return self.node.mav.sys_status_encode(
            present,
            enabled,
            health,
            120,
            int(volts * 1000),
            int(amps * 100),
            round(frac * 100),
            drop,
            0,
            0,
            0,
            0,
            0,
        )

    def _battery_electrics(self, frac: float) -> tuple[float, float]:
        volts = _BATTERY_CELLS * (3.5 + 0.7 * frac)
        w, i = self.v.world, self.v.i
        if not (w.powered[i] and w.alive[i]):
            return volts, 0.0
        air = w.vel_ned[i, :2] - w.wind_ned[:2]
        power = w.hover_power_w[i] + w.drag_w[i] * float(air @ air)
        return volts, power / volts

    def gps_raw_int(self) -> Any:
        v = self.v
        lat, lon, alt = self._geo()
        vel = v.vel_ned
        ground = math.hypot(vel[0], vel[1])
        cog = (math.degrees(math.atan2(vel[1], vel[0])) % 360.0) if ground > 0.2 else 0.0
        fix = mav.GPS_FIX_TYPE_3D_FIX if v.gps_ok else mav.GPS_FIX_TYPE_NO_FIX
        sats = 12 if v.gps_ok else 3
        return self.node.mav.gps_raw_int_encode(
            self.node.clock.unix_us(),
            fix,
            round(lat * 1e7),
            round(lon * 1e7),
            int(alt * 1000),
            90 if v.gps_ok else 9999,
            130 if v.gps_ok else 9999,
            _u16(ground * 100),
            _u16(cog * 100),
            sats,
        )

    def global_position_int(self) -> Any:
        v = self.v
        if not v.gps_ok:
            return None
        lat, lon, alt = self._geo()
        vel = v.vel_ned
        home_alt = v.frame.alt0_m - float(v.home_ned[2])
        heading = int(math.degrees(v.yaw_rad) % 360.0 * 100)
        return self.node.mav.global_position_int_encode(
            self.node.clock.boot_ms(),
            round(lat * 1e7),
            round(lon * 1e7),
            int(alt * 1000),
            int((alt - home_alt) * 1000),
            int(vel[0] * 100),
            int(vel[1] * 100),
            int(vel[2] * 100),
            heading,
        )

    def local_position_ned(self) -> Any:
        v = self.v
        if not v.gps_ok:
            return None
        rel = v.world.reported_ned_of(v.i) - v.origin_ned
        vel = v.vel_ned
        return self.node.mav.local_position_ned_encode(
            self.node.clock.boot_ms(),
            float(rel[0]),
            float(rel[1]),
            float(rel[2]),
            float(vel[0]),
            float(vel[1]),
            float(vel[2]),
        )

    def attitude(self) -> Any:
        v = self.v
        acc = v.world.accel_ned[v.i]
        c, s = math.cos(v.yaw_rad), math.sin(v.yaw_rad)
        forward = acc[0] * c + acc[1] * s
        right = -acc[0] * s + acc[1] * c
        pitch = -math.atan2(forward, G)
        roll = math.atan2(right, G)
        return self.node.mav.attitude_encode(
            self.node.clock.boot_ms(), roll, pitch, v.yaw_rad, 0.0, 0.0, 0.0
        )

    def vfr_hud(self) -> Any:
        v = self.v
        w, i = v.world, v.i
        ground = float(np.hypot(*w.vel_ned[i, :2]))
        air = float(np.hypot(*(w.vel_ned[i, :2] - w.wind_ned[:2])))
        _, _, alt = self._geo()
        throttle = 0 if not w.powered[i] else int(min(100, 45 + 2 * air))
        heading = int(math.degrees(v.yaw_rad) % 360.0)
        return self.node.mav.vfr_hud_encode(
            air, ground, heading, throttle, alt, -float(w.vel_ned[i, 2])
        )

    def battery_status(self) -> Any:
        v = self.v
        frac = v.battery_fraction()
        volts, amps = self._battery_electrics(frac)
        used_wh = float(v.world.capacity_wh[v.i] - v.world.energy_wh[v.i])
        used_mah = int(used_wh / (_BATTERY_CELLS * 3.7) * 1000)
        cells = [int(volts * 1000)] + [65535] * 9
        return self.node.mav.battery_status_encode(
            0,
            mav.MAV_BATTERY_FUNCTION_ALL,
            mav.MAV_BATTERY_TYPE_LIPO,
            32767,
            cells,
            int(amps * 100),
            used_mah,
            int(used_wh * 36),
            round(frac * 100),
        )

    def extended_sys_state(self) -> Any:
        return self.node.mav.extended_sys_state_encode(
            self.v.profile.vtol_state, self.v.landed_state
        )

    def home_position(self) -> Any:
        v = self.v
        if not v.home_set:
            return None
        lat, lon, alt = v.home_geodetic()
        rel = v.home_ned - v.origin_ned
        return self.node.mav.home_position_encode(
            round(lat * 1e7),
            round(lon * 1e7),
            int(alt * 1000),
            float(rel[0]),
            float(rel[1]),
            float(rel[2]),
            [1.0, 0.0, 0.0, 0.0],
            0.0,
            0.0,
            0.0,
            self.node.clock.unix_us(),
        )

    def gps_global_origin(self) -> Any:
        v = self.v
        if not v.gps_ok:
            return None
        lat, lon, alt = v.frame.to_geodetic(v.origin_ned)
        return self.node.mav.gps_global_origin_encode(
            round(float(lat) * 1e7),
            round(float(lon) * 1e7),
            int(float(alt) * 1000),
            self.node.clock.unix_us(),
        )

    def mission_current(self) -> Any:
        v = self.v
        ex = v.executor
        seq, total, mode = v.profile.mission_current_fields(
            ex.current,
            ex.state,
            ex.total(),
            v.behaviour == "mission",
            v.behaviour in ("takeoff", "land"),
            v.armed,
        )
        return self.node.mav.mission_current_encode(seq, total, ex.state, mode)

    def ekf_status_report(self) -> Any:
        """ArduPilot's EKF summary: attitude, velocity and, with GPS, absolute position ok."""
        flags = (
            mav.EKF_ATTITUDE
            | mav.EKF_VELOCITY_HORIZ
            | mav.EKF_VELOCITY_VERT
            | mav.EKF_POS_HORIZ_REL
            | mav.EKF_POS_VERT_ABS
            | mav.EKF_PRED_POS_HORIZ_REL
        )
        if self.v.gps_ok:
            flags |= mav.EKF_POS_HORIZ_ABS | mav.EKF_PRED_POS_HORIZ_ABS
        return self.node.mav.ekf_status_report_encode(flags, 0.02, 0.01, 0.01, 0.03, 0.0, 0.0)

    def flight_information(self) -> Any:
        v, clock = self.v, self.node.clock
        armed_us = clock.unix_us() - int((clock.sim_s - v.armed_at_s) * 1e6) if v.armed else 0
        return self.node.mav.flight_information_encode(
            self.node.clock.boot_ms(), armed_us, armed_us if v.was_airborne else 0, v.sysid
        )

    def nav_controller_output(self) -> Any:
        """Where the position controller is heading: bearing and distance to its target."""
        w, i = self.v.world, self.v.i
        err = w.target_ned[i] - w.pos_ned[i]
        dist = float(np.hypot(err[0], err[1])) if w.ctrl[i] == 1 else 0.0
        bearing = int(math.degrees(math.atan2(err[1], err[0])) % 360) if dist > 0.1 else 0
        return self.node.mav.nav_controller_output_encode(
            0.0,
            0.0,
            bearing,
            bearing,
            min(int(dist), 65535),
            float(-err[2]) if dist else 0.0,
            0.0,
            0.0,
        )

    def system_time(self) -> Any:
        return self.node.mav.system_time_encode(
            self.node.clock.unix_us(), self.node.clock.boot_ms()
        )

    def autopilot_version(self) -> Any:
        p = self.v.profile
        custom = list(b"fakeveh0")
        uid2 = list(f"fakevehicle{self.v.sysid:07d}".encode()[:18])
        return self.node.mav.autopilot_version_encode(
            p.capabilities,
            p.flight_sw_version,
            0,
            0,
            0,
            custom,
            [0] * 8,
            [0] * 8,
            0,
            0,
            self.v.sysid,
            uid2,
        )
