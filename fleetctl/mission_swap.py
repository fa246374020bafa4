"""A new mission for a vehicle in flight, without landing it.

Both stacks accept a mission upload in the air, but what they do with the running mission
differs: PX4 resets its mission on an upload (and treats a TAKEOFF item in the air as a
waypoint), ArduPilot keeps the running command index into the new list. So the swap is the
same explicit sequence on both, each step verified:

1. the hold mode (PX4 AUTO_LOITER, ArduCopter LOITER): the vehicle stops where it is, its
   altitude held, instead of flying on into a mission that is being replaced;
2. upload the new mission (ArduPilot: with its home at seq 0) and verify it by download;
3. DO_SET_MISSION_CURRENT to the new mission's first waypoint (past its TAKEOFF and speed
   items: the vehicle is in the air), then the mission mode without MISSION_START (which on
   ArduPilot restarts from the first item): ``Autopilot.resume_mission``.

Each mode change waits for the HEARTBEAT to show it, and is sent again if it does not
(``Vehicle.set_mode_seen``): its ACK alone may be a late one of an earlier change.

A step that fails leaves the vehicle holding (safe: it hovers where it was) and raises
``SwapError`` naming the step; the caller decides (retry, RTL). Wall-clock waits only.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mav

from fleetctl.autopilots.base import HOLD, MISSION
from fleetctl.client.command import CommandError
from fleetctl.client.mission import MissionTransferError, download, upload, verify, with_home_seq0
from fleetctl.link import LinkTimeout
from fleetctl.mission_items import MissionItem
from fleetctl.vehicle import Vehicle

__all__ = ["SwapError", "SwapResult", "first_waypoint_seq", "swap_mission"]

_MODE_CONFIRM_S = 5.0  # wall seconds for the heartbeat to show the hold, then the mission mode


class SwapError(Exception):
    """The new mission could not be put in place; the vehicle is holding (if it heard us)."""


@dataclass(frozen=True)
class SwapResult:
    """What went up: the items as uploaded (with ArduPilot's home) and where flight resumed."""

    items: list[MissionItem]
    resumed_seq: int
    retransmissions: int


def first_waypoint_seq(items: Sequence[MissionItem]) -> int:
    """The seq of the first NAV_WAYPOINT of an uploaded list (where a flying vehicle resumes)."""
    for seq, item in enumerate(items):
        if item.command == mav.MAV_CMD_NAV_WAYPOINT and seq > 0:
            return seq
    raise ValueError("the mission has no waypoint after its first item")


async def swap_mission(vehicle: Vehicle, items: Sequence[MissionItem]) -> SwapResult:
    """Replace the mission of ``vehicle`` (in the air) with ``items`` (built as
    ``build_mission_items`` builds them: TAKEOFF, speed, waypoints, RTL) and fly it from its
    first waypoint. Raises ``SwapError``."""
    state = vehicle.state
    if not (state.armed and state.in_air):
        raise SwapError(f"vehicle {vehicle.sysid}: not in the air, nothing to swap")
    wire: list[MissionItem] = list(items)
    if vehicle.autopilot.home_is_seq0:
        if state.home is None:
            raise SwapError(f"vehicle {vehicle.sysid}: home unknown, cannot build its mission")
        wire = with_home_seq0(wire, *state.home)
    resume_at = first_waypoint_seq(wire)
    step = "hold"
    try:
        await vehicle.set_mode_seen(HOLD, _MODE_CONFIRM_S)
        step = "upload"
        result = await upload(vehicle.link, wire)
        step = "verify"
        differences = verify(wire, await download(vehicle.link), vehicle.autopilot)
        if differences:
            raise SwapError(
                f"vehicle {vehicle.sysid}: holds a different mission after the upload: "
                f"{differences[0]}; it is holding"
            )
        step = "resume"
        await vehicle.autopilot.resume_mission(vehicle.commands, resume_at)
        await vehicle.set_mode_seen(MISSION, _MODE_CONFIRM_S, sent=True)
    except (CommandError, LinkTimeout, MissionTransferError) as exc:
        raise SwapError(f"vehicle {vehicle.sysid}: mission swap failed at {step}: {exc}") from exc
    return SwapResult(wire, resume_at, result.retransmissions)
