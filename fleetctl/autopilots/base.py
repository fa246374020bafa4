"""The interface of an autopilot behaviour (see ``px4.py`` and ``ardupilot.py``)."""

from __future__ import annotations

import contextlib
from abc import ABC, abstractmethod
from typing import TYPE_CHECKING, ClassVar

from pymavlink.dialects.v20 import ardupilotmega as mav

from fleetctl.link import LinkTimeout

if TYPE_CHECKING:
    from fleetctl.client.command import CommandClient
    from fleetctl.client.params import ParamsClient
    from fleetctl.link import VehicleLink

# the modes fleetctl needs, by role
HOLD = "hold"
MISSION = "mission"
RTL = "rtl"
LAND = "land"
GUIDED = "guided"  # PX4 OFFBOARD / ArduPilot GUIDED

# SET_POSITION_TARGET_LOCAL_NED type_mask for velocity only: ignore position (1|2|4),
# acceleration (64|128|256), yaw (1024) and yaw rate (2048); 0xDC7 as ArduPilot's docs use
VELOCITY_ONLY_MASK = 0x0DC7


class Autopilot(ABC):
    """What a ground station must do differently per flight stack."""

    name: ClassVar[str]
    home_is_seq0: ClassVar[bool] = False  # ArduPilot: mission seq 0 is home, flown from 1
    force_arm_magic: ClassVar[float]
    # MAVLink message id -> Hz, requested with SET_MESSAGE_INTERVAL after connecting
    streams_hz: ClassVar[dict[int, float]]
    # streams the stack sends by default that fleetctl never reads: switched off (interval
    # -1), which spares the radio, the vehicle and this process (a fleet of hundreds)
    streams_off: ClassVar[tuple[int, ...]] = ()

    @classmethod
    def stream_requests_hz(cls) -> dict[int, float]:
        """What fleetctl asks of each stream after connecting: message id -> Hz, 0 = off."""
        return dict(cls.streams_hz) | dict.fromkeys(cls.streams_off, 0.0)

    @abstractmethod
    def mode_params(self, role: str) -> tuple[float, float, float]:
        """DO_SET_MODE param1..3 for a mode role (HOLD, MISSION, RTL, LAND, GUIDED)."""

    @abstractmethod
    def mode_name(self, custom_mode: int) -> str:
        """The stack's name of a HEARTBEAT custom_mode."""

    @abstractmethod
    def mode_role(self, custom_mode: int) -> str | None:
        """The role (HOLD, MISSION, ...) of a custom_mode, or None for other modes."""

    async def set_mode(self, commands: CommandClient, role: str) -> None:
        """Switch to the mode of ``role`` (DO_SET_MODE; raises CommandDenied)."""
        await commands.long(mav.MAV_CMD_DO_SET_MODE, *self.mode_params(role))

    # velocity setpoints that must be streaming before the guided mode is asked for
    setpoints_before_guided: ClassVar[int] = 0
    # wall seconds a velocity setpoint lasts on board without a new one (then the vehicle stops
    # or fails over); the stream must be much faster than this
    setpoint_timeout_s: ClassVar[float] = 1.0
    # armed in its mission mode, the vehicle takes off and flies the mission at once (PX4);
    # ArduPilot waits for MISSION_START
    takes_off_when_armed_in_mission: ClassVar[bool] = False

    def send_velocity(
        self, link: VehicleLink, vel_ned_mps: tuple[float, float, float], time_boot_ms: int
    ) -> bool:
        """One SET_POSITION_TARGET_LOCAL_NED velocity setpoint (north, east, down m/s), never
        acknowledged by either stack; False if the vehicle's address is not known."""
        vn, ve, vd = (float(x) for x in vel_ned_mps)
        msg = link.mav.set_position_target_local_ned_encode(
            time_boot_ms & 0xFFFFFFFF,
            link.sysid,
            link.compid,
            mav.MAV_FRAME_LOCAL_NED,
            VELOCITY_ONLY_MASK,
            0.0,
            0.0,
            0.0,
            vn,
            ve,
            vd,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
        )
        return link.send(msg)

    async def enter_guided(self, commands: CommandClient) -> None:
        """Switch to the velocity-setpoint mode (the caller streams setpoints already)."""
        await self.set_mode(commands, GUIDED)

    async def resume_mission(self, commands: CommandClient, seq: int) -> int | None:
        """Continue the uploaded mission at item ``seq`` (as uploaded: ArduPilot's home is 0):
        MAV_CMD_DO_SET_MISSION_CURRENT (ACKed, unlike MISSION_SET_CURRENT), then the mission
        mode, without MISSION_START (on ArduPilot that restarts from the first item). Returns
        the current item the vehicle reported (MISSION_CURRENT) before the mode change, None
        if it reported none within a second and a half."""
        link = commands.link
        reported: list[int] = []
        unsubscribe = link.subscribe("MISSION_CURRENT", lambda m: reported.append(m.seq))
        try:
            await commands.long(mav.MAV_CMD_DO_SET_MISSION_CURRENT, float(seq), 0.0)
            if not reported or reported[-1] != seq:
                with contextlib.suppress(LinkTimeout):
                    await link.wait_for("MISSION_CURRENT", 1.5, lambda m: m.seq == seq)
        finally:
            unsubscribe()
        await self.set_mode(commands, MISSION)
        return reported[-1] if reported else None

    @abstractmethod
    async def takeoff(
        self, commands: CommandClient, params: ParamsClient, height_m: float, home_amsl_m: float
    ) -> None:
        """Take off to ``height_m`` above home (the vehicle must be armed)."""

    @abstractmethod
    async def start_mission(self, commands: CommandClient) -> None: ...

    @abstractmethod
    async def set_return_altitude(self, params: ParamsClient, height_m: float) -> None:
        """Make RTL fly home at ``height_m`` above home (each vehicle in its own layer)."""

    @abstractmethod
    async def enable_fence(self, params: ParamsClient) -> None:
        """Enforce the uploaded polygon fence (the stack's breach action stays as set)."""
