"""One vehicle as the orchestrator drives it: its link, its stack's behaviour and its clients.

``Vehicle.attach`` builds it once the vehicle's HEARTBEAT has arrived (the autopilot is read
from it unless the fleet config names one). The actions (arm, takeoff, mission start, RTL,
land) send the commands the stack needs and raise ``CommandDenied`` with the autopilot's reason;
``wait_until`` checks the effect in telemetry, since an ACCEPTED command only means "will try".
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable

from pymavlink.dialects.v20 import ardupilotmega as mav

from fleetctl.autopilots import Autopilot, autopilot_for
from fleetctl.autopilots.base import LAND, RTL
from fleetctl.client.command import CommandClient, CommandPolicy
from fleetctl.client.params import ParamsClient
from fleetctl.client.telemetry import TelemetryClient, VehicleState
from fleetctl.link import LinkTimeout, VehicleLink

__all__ = ["MODE_RESEND_S", "Vehicle"]

MODE_RESEND_S = 2.0
"""Wall seconds ``Vehicle.set_mode_seen`` waits for the HEARTBEAT to show a mode before it
sends the command again (HEARTBEATs come at 1 Hz of vehicle time: at 1x, one a wall second)."""


class Vehicle:
    """A connected vehicle: ``link``, ``autopilot``, clients and the telemetry ``state``."""

    def __init__(
        self, link: VehicleLink, autopilot: Autopilot, policy: CommandPolicy | None = None
    ):
        self.link = link
        self.autopilot = autopilot
        self.commands = CommandClient(link, policy)
        self.params = ParamsClient(link, bytewise=autopilot.name == "px4")
        self.telemetry = TelemetryClient(link, autopilot)

    @classmethod
    def attach(
        cls,
        link: VehicleLink,
        configured_autopilot: str = "auto",
        policy: CommandPolicy | None = None,
    ) -> Vehicle:
        """Wrap a link whose HEARTBEAT arrived; ``configured_autopilot``: auto/px4/ardupilot."""
        return cls(link, autopilot_for(link.autopilot, configured_autopilot), policy)

    @property
    def sysid(self) -> int:
        return self.link.sysid

    @property
    def state(self) -> VehicleState:
        return self.telemetry.state

    @property
    def retransmissions(self) -> int:
        return self.commands.retransmissions + self.params.retransmissions

    async def prepare(self) -> None:
        """Ask for the telemetry streams this stack needs."""
        await self.telemetry.request_streams(self.commands)

    async def wait_until(
        self, predicate: Callable[[VehicleState], bool], timeout_s: float, what: str
    ) -> None:
        """Wait (wall seconds) until ``predicate(state)``; LinkTimeout naming ``what``."""
        deadline = time.monotonic() + timeout_s
        while not predicate(self.state):
            if time.monotonic() >= deadline:
                raise LinkTimeout(f"vehicle {self.sysid}: {what} not seen within {timeout_s:g} s")
            await asyncio.sleep(0.05)

    async def arm(self, force: bool = False) -> None:
        magic = self.autopilot.force_arm_magic if force else 0.0
        await self.commands.long(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1, magic)

    async def disarm(self, force: bool = False) -> None:
        magic = self.autopilot.force_arm_magic if force else 0.0
        await self.commands.long(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, magic)

    async def takeoff(self, height_m: float) -> None:
        home_alt = self.state.home[2] if self.state.home else 0.0
        await self.autopilot.takeoff(self.commands, self.params, height_m, home_alt)

    async def set_mode(self, role: str) -> None:
        await self.autopilot.set_mode(self.commands, role)

    async def set_mode_seen(self, role: str, timeout_s: float, sent: bool = False) -> None:
        """Set the mode ``role`` (``sent``: its command was just accepted) and wait (wall s)
        until the vehicle reports it, sending the command again every ``MODE_RESEND_S`` until
        then: an ACK names only the command, so a late ACK of an earlier mode change may be
        taken for this one's while this one was lost (seen over a loaded 5 % loss link).
        LinkTimeout naming the mode if it is not seen within ``timeout_s``; CommandError if
        the vehicle refuses it (CommandSuperseded if a newer mode change was sent meanwhile:
        that one decides)."""
        deadline = time.monotonic() + timeout_s
        while True:
            if not sent:
                await self.set_mode(role)
            sent = False
            left = deadline - time.monotonic()
            try:
                await self.wait_until(
                    lambda s: s.mode_role == role, max(min(MODE_RESEND_S, left), 0.0), role
                )
                return
            except LinkTimeout:
                if time.monotonic() >= deadline:
                    raise LinkTimeout(
                        f"vehicle {self.sysid}: the {role} mode not seen within {timeout_s:g} s"
                    ) from None

    async def start_mission(self) -> None:
        await self.autopilot.start_mission(self.commands)

    async def return_to_launch(self) -> None:
        await self.autopilot.set_mode(self.commands, RTL)

    async def land(self) -> None:
        await self.autopilot.set_mode(self.commands, LAND)
