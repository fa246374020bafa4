"""Command microservice: COMMAND_LONG / COMMAND_INT → vehicle action → COMMAND_ACK.

Every command addressed to this system (or broadcast, target 0) is answered with one
COMMAND_ACK carrying the command id and the sender as target, never IN_PROGRESS. As on the
real stacks there is no de-duplication: a resend (``confirmation`` > 0) is executed and
acknowledged again; every command here is idempotent (arming an armed vehicle, entering the
current mode, taking off while climbing are ACCEPTED without a second effect). Commands the vehicle
does not know are UNSUPPORTED; DO_REPOSITION sent as COMMAND_LONG is UNSUPPORTED on ArduPilot
(it needs the frame of COMMAND_INT). The legacy SET_MODE message changes the mode without an
ACK.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import ardupilotmega as mav

if TYPE_CHECKING:
    from fakevehicle.node import VehicleNode

_INT_GLOBAL_FRAMES = {
    mav.MAV_FRAME_GLOBAL: False,
    mav.MAV_FRAME_GLOBAL_INT: False,
    mav.MAV_FRAME_GLOBAL_RELATIVE_ALT: True,
    mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: True,
    mav.MAV_FRAME_GLOBAL_TERRAIN_ALT: True,
    mav.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT: True,
}


class _Cmd:
    """The fields of COMMAND_LONG and COMMAND_INT in one shape (x/y in degrees)."""

    __slots__ = ("command", "frame", "is_int", "p", "src")

    def __init__(self, msg: Any, is_int: bool) -> None:
        self.command = msg.command
        self.is_int = is_int
        self.src = (msg.get_srcSystem(), msg.get_srcComponent())
        if is_int:
            self.frame = msg.frame
            self.p = (
                msg.param1,
                msg.param2,
                msg.param3,
                msg.param4,
                msg.x / 1e7,
                msg.y / 1e7,
                msg.z,
            )
        else:
            self.frame = mav.MAV_FRAME_GLOBAL
            self.p = (
                msg.param1,
                msg.param2,
                msg.param3,
                msg.param4,
                msg.param5,
                msg.param6,
                msg.param7,
            )


class CommandService:
    """Executes commands on the vehicle and acknowledges them."""

    name = "command"

    def __init__(self, node: VehicleNode) -> None:
        self.node = node
        self.v = node.vehicle
        self.table: dict[int, Callable[[_Cmd], int | None]] = {
            mav.MAV_CMD_COMPONENT_ARM_DISARM: self.arm_disarm,
            mav.MAV_CMD_NAV_TAKEOFF: self.takeoff,
            mav.MAV_CMD_NAV_LAND: self.land,
            mav.MAV_CMD_NAV_RETURN_TO_LAUNCH: self.rtl,
            mav.MAV_CMD_DO_SET_MODE: self.set_mode,
            mav.MAV_CMD_MISSION_START: self.mission_start,
            mav.MAV_CMD_DO_CHANGE_SPEED: self.change_speed,
            mav.MAV_CMD_DO_SET_HOME: self.set_home,
            mav.MAV_CMD_DO_REPOSITION: self.reposition,
            mav.MAV_CMD_DO_SET_MISSION_CURRENT: self.set_mission_current,
            mav.MAV_CMD_SET_MESSAGE_INTERVAL: self.set_message_interval,
            mav.MAV_CMD_GET_MESSAGE_INTERVAL: self.get_message_interval,
            mav.MAV_CMD_REQUEST_MESSAGE: self.request_message,
            mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self.request_capabilities,
            mav.MAV_CMD_GET_HOME_POSITION: self.get_home,
            mav.MAV_CMD_NAV_LOITER_UNLIM: self.hold,
            mav.MAV_CMD_DO_PAUSE_CONTINUE: self.pause_continue,
        }

    def handlers(self) -> dict[str, Callable[[Any], None]]:
        return {
            "COMMAND_LONG": lambda m: self.on_command(m, False),
            "COMMAND_INT": lambda m: self.on_command(m, True),
            "SET_MODE": self.on_set_mode_message,
        }

    @property
    def t(self) -> float:
        return self.node.clock.now_s()

    @property
    def wall(self) -> float:
        return self.node.clock.wall_s()

    # ---------------------------------------------------------------------------- dispatch
    def on_command(self, msg: Any, is_int: bool) -> None:
        cmd = _Cmd(msg, is_int)
        handler = self.table.get(cmd.command)
        try:
            result = mav.MAV_RESULT_UNSUPPORTED if handler is None else handler(cmd)
        except (ValueError, OverflowError, TypeError):
            result = mav.MAV_RESULT_DENIED  # NaN or absurd parameters
        if result is None:
            result = mav.MAV_RESULT_ACCEPTED
        self._ack(cmd, result)

    def _ack(self, cmd: _Cmd, result: int) -> None:
        self.node.send(self.node.mav.command_ack_encode(cmd.command, result, 0, 0, *cmd.src))

    def on_set_mode_message(self, msg: Any) -> None:
        mode = self.v.profile.decode_custom_mode(msg.base_mode, msg.custom_mode)
        if mode is not None:
            self.v.set_mode(mode, self.t, self.wall)

    # ---------------------------------------------------------------------------- commands
    def arm_disarm(self, c: _Cmd) -> int:
        p1, p2 = c.p[0], c.p[1]
        force = p2 == self.v.profile.force_arm_magic
        if p1 == 1:
            return self.v.arm(self.t, self.wall, force=force)
        if p1 == 0:
            return self.v.disarm(self.t, force=force)
        return self.v.profile.bad_arm_param_result

    def takeoff(self, c: _Cmd) -> int:
        return self.v.takeoff(c.p[6], self.t, self.wall)

    def land(self, c: _Cmd) -> int:
        return self.v.land(self.t)

    def rtl(self, c: _Cmd) -> int:
        return self.v.return_to_launch(self.t)

    def hold(self, c: _Cmd) -> int:
        return self.v.set_mode(self.v.profile.hold_mode, self.t, self.wall)

    def pause_continue(self, c: _Cmd) -> int:
        if c.p[0] == 0:
            return self.v.set_mode(self.v.profile.hold_mode, self.t, self.wall)
        return self.v.set_mode(self.v.profile.mission_mode, self.t, self.wall)

    def set_mode(self, c: _Cmd) -> int:
        mode = self.v.profile.decode_set_mode(c.p[0], c.p[1], c.p[2])
        if mode is None:
            custom_enabled = int(c.p[0]) & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            if not custom_enabled:
                return mav.MAV_RESULT_DENIED
            text = self.v.profile.text("no_such_mode", mode=int(c.p[1]))
            if text:
                self.node.statustext(mav.MAV_SEVERITY_WARNING, text)
            return self.v.profile.unknown_mode_result
        return self.v.set_mode(mode, self.t, self.wall)

    def mission_start(self, c: _Cmd) -> int:
        first = int(c.p[0]) if math.isfinite(c.p[0]) else 0
        return self.v.mission_start(first, self.t, self.wall)

    def change_speed(self, c: _Cmd) -> int:
        return self.v.change_speed(c.p[1])

    def _position(self, c: _Cmd) -> tuple[float, float, float | None] | None:
        lat, lon, alt = c.p[4], c.p[5], c.p[6]
        if not (math.isfinite(lat) and math.isfinite(lon)):
            return None
        if c.is_int and c.frame not in _INT_GLOBAL_FRAMES:
            raise ValueError("unsupported frame")
        if math.isfinite(alt) and _INT_GLOBAL_FRAMES.get(c.frame, False):
            alt = alt + self.v.home_geodetic()[2]
        return lat, lon, alt if math.isfinite(alt) else None

    def set_home(self, c: _Cmd) -> int:
        if c.p[0] == 1:
            return self.v.set_home(None, None, None)
        pos = self._position(c)
        if pos is None:
            return mav.MAV_RESULT_DENIED
        return self.v.set_home(*pos)

    def reposition(self, c: _Cmd) -> int:
        if not c.is_int and self.v.profile.reposition_needs_command_int:
            return mav.MAV_RESULT_UNSUPPORTED
        pos = self._position(c)
        if pos is None:
            return mav.MAV_RESULT_DENIED
        if math.isfinite(c.p[0]) and c.p[0] > 0:
            self.v.change_speed(c.p[0])
        return self.v.reposition(pos[0], pos[1], pos[2], self.t)

    def set_mission_current(self, c: _Cmd) -> int:
        seq = int(c.p[0]) if math.isfinite(c.p[0]) else -1
        return (
            mav.MAV_RESULT_ACCEPTED if self.v.executor.set_current(seq) else mav.MAV_RESULT_DENIED
        )

    # ------------------------------------------------------------------ telemetry requests
    def set_message_interval(self, c: _Cmd) -> int:
        return self.node.service("telemetry").set_interval(int(c.p[0]), c.p[1])

    def get_message_interval(self, c: _Cmd) -> int:
        telemetry = self.node.service("telemetry")
        msg_id = int(c.p[0])
        if msg_id not in telemetry.streamable:
            return mav.MAV_RESULT_FAILED
        self.node.send(
            self.node.mav.message_interval_encode(msg_id, telemetry.get_interval_us(msg_id))
        )
        return mav.MAV_RESULT_ACCEPTED

    def request_message(self, c: _Cmd) -> int:
        msg_id = int(c.p[0])
        if msg_id in self.v.profile.silent_requests:
            return mav.MAV_RESULT_ACCEPTED  # e.g. CAMERA_INFORMATION without a camera
        if msg_id == mav.MAVLINK_MSG_ID_PARAM_VALUE:
            return mav.MAV_RESULT_FAILED
        sent = self.node.service("telemetry").send_now(msg_id)
        return mav.MAV_RESULT_ACCEPTED if sent else mav.MAV_RESULT_FAILED

    def request_capabilities(self, c: _Cmd) -> int:
        self.node.service("telemetry").send_now(mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        return mav.MAV_RESULT_ACCEPTED

    def get_home(self, c: _Cmd) -> int:
        sent = self.node.service("telemetry").send_now(mav.MAVLINK_MSG_ID_HOME_POSITION)
        return mav.MAV_RESULT_ACCEPTED if sent else mav.MAV_RESULT_FAILED
