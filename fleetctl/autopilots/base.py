"""The interface of an autopilot behaviour (see ``px4.py`` and ``ardupilot.py``)."""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import TYPE_CHECKING, ClassVar

from pymavlink.dialects.v20 import ardupilotmega as mav

if TYPE_CHECKING:
    from fleetctl.client.command import CommandClient
    from fleetctl.client.params import ParamsClient

# the modes fleetctl needs, by role
HOLD = "hold"
MISSION = "mission"
RTL = "rtl"
LAND = "land"
GUIDED = "guided"  # PX4 OFFBOARD / ArduPilot GUIDED


class Autopilot(ABC):
    """What a ground station must do differently per flight stack."""

    name: ClassVar[str]
    home_is_seq0: ClassVar[bool] = False  # ArduPilot: mission seq 0 is home, flown from 1
    force_arm_magic: ClassVar[float]
    # MAVLink message id -> Hz, requested with SET_MESSAGE_INTERVAL after connecting
    streams_hz: ClassVar[dict[int, float]]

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
