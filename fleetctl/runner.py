"""The mission runner: upload → verify → arm → start → watch → landed, one task per vehicle.

``fly(plan, vehicles)`` flies a plan with vehicles that passed preflight (``vehicles`` maps
the plan's vehicle ids to attached ``Vehicle`` objects). Each vehicle's task uploads its
mission (with ArduPilot's home item at seq 0), downloads and verifies it, arms in its hold
mode, starts the mission (which takes off, scans and ends with RTL) and waits until the last
item is reached and the vehicle has landed and disarmed. The flown track is recorded from
GLOBAL_POSITION_INT with the vehicle's own clock (time_boot_ms: simulated seconds under a
fakevehicle ``--speedup``). If the flight is cancelled (Ctrl-C, SIGTERM, an error elsewhere),
every vehicle still in the air is sent RTL before the runner returns.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav
from pyproj import Geod

from fleetctl.autopilots.base import HOLD
from fleetctl.client.command import CommandError
from fleetctl.client.mission import download, upload, verify, with_home_seq0
from fleetctl.link import LinkTimeout
from fleetctl.mission_items import build_mission_items
from fleetctl.vehicle import Vehicle
from mission.model import Plan, VehiclePlan

__all__ = ["FlightError", "VehicleFlight", "fly"]

_GEOD = Geod(ellps="WGS84")
_WALL_MARGIN_S = 60.0  # wall seconds allowed beyond the plan's prediction


class FlightError(Exception):
    """A vehicle's mission could not be flown (upload refused, arming refused, ...)."""


@dataclass
class VehicleFlight:
    """What happened to one vehicle: events, track, items reached, times and energy."""

    vehicle_id: str
    sysid: int
    items: int = 0
    first_item_seq: int = 0
    retransmissions: int = 0
    events: list[str] = field(default_factory=list)
    track: list[tuple[float, float, float, float, int]] = field(default_factory=list)
    # (vehicle time s, lat deg, lon deg, alt above home m, current mission seq)
    armed_at_s: float | None = None
    landed_at_s: float | None = None
    battery_start_pct: float = math.nan
    battery_end_pct: float = math.nan
    completed: bool = False
    scan_seqs: frozenset[int] = frozenset()  # mission seqs whose incoming leg scans
    scan_width_m: float = 0.0

    def event(self, text: str) -> None:
        self.events.append(text)

    @property
    def distance_m(self) -> float:
        if len(self.track) < 2:
            return 0.0
        lons = [p[2] for p in self.track]
        lats = [p[1] for p in self.track]
        return float(_GEOD.line_length(lons, lats))

    @property
    def flight_time_s(self) -> float:
        if self.armed_at_s is None or self.landed_at_s is None:
            return math.nan
        return self.landed_at_s - self.armed_at_s


def scanning_seqs(items: list, vp: VehiclePlan, first_seq: int) -> frozenset[int]:
    """Mission seqs of the waypoints whose incoming leg is a scanning leg of the route.

    ``build_mission_items`` emits one NAV_WAYPOINT per route point after the first, in order,
    so the k-th waypoint (k = 1, 2, ...) ends route segment k - 1.
    """
    seqs = []
    k = 0
    for seq, item in enumerate(items):
        if seq < first_seq or item.command != mav.MAV_CMD_NAV_WAYPOINT:
            continue
        k += 1
        if k - 1 < len(vp.route.scanning) and vp.route.scanning[k - 1]:
            seqs.append(seq)
    return frozenset(seqs)


async def _fly_one(
    plan: Plan, vp: VehiclePlan, vehicle: Vehicle, record: VehicleFlight, speedup: float
) -> None:
    state = vehicle.state
    items = build_mission_items(plan, vp)
    if vehicle.autopilot.home_is_seq0:
        if state.home is None:
            raise FlightError(f"{record.vehicle_id}: home unknown, cannot build its mission")
        items = with_home_seq0(items, *state.home)
        record.first_item_seq = 1
    record.items = len(items)
    record.scan_seqs = scanning_seqs(items, vp, record.first_item_seq)
    record.scan_width_m = vp.vehicle.scan_width_m

    def on_position(msg: Any) -> None:
        record.track.append(
            (
                msg.time_boot_ms / 1000.0,
                msg.lat / 1e7,
                msg.lon / 1e7,
                msg.relative_alt / 1000.0,
                state.mission_seq,
            )
        )

    unsubscribe = vehicle.link.subscribe("GLOBAL_POSITION_INT", on_position)
    try:
        result = await upload(vehicle.link, items)
        record.retransmissions += result.retransmissions
        differences = verify(items, await download(vehicle.link), vehicle.autopilot)
        if differences:
            raise FlightError(
                f"{record.vehicle_id}: the vehicle holds a different mission: {differences[0]}"
            )
        record.event(f"mission of {len(items)} items uploaded and verified")
        await vehicle.set_mode(HOLD)
        await vehicle.arm()
        await vehicle.wait_until(lambda s: s.armed, 10.0, "armed")
        record.armed_at_s = state.vehicle_time_s
        record.battery_start_pct = state.battery_remaining_pct
        await vehicle.start_mission()
        record.event("mission started")
        last_seq = len(items) - 1
        budget_s = (vp.scan_end_s + vp.return_s) / max(speedup, 1e-3) * 1.5 + _WALL_MARGIN_S
        await vehicle.wait_until(
            lambda s: last_seq in s.reached or (s.armed is False and bool(s.reached)),
            budget_s,
            "the mission's last item",
        )
        await vehicle.wait_until(lambda s: not s.armed and not s.in_air, 120.0, "landed")
        record.landed_at_s = state.vehicle_time_s
        record.battery_end_pct = state.battery_remaining_pct
        record.completed = last_seq in state.reached
        record.event("landed and disarmed" + ("" if record.completed else " before the end"))
    finally:
        unsubscribe()
        record.retransmissions += vehicle.retransmissions


async def _return_all(vehicles: dict[str, Vehicle]) -> None:
    """RTL to every armed vehicle at once (best effort)."""

    async def rtl(v: Vehicle) -> None:
        if v.state.armed:
            with contextlib.suppress(CommandError, LinkTimeout):
                await v.return_to_launch()

    await asyncio.gather(*(rtl(v) for v in vehicles.values()))


async def fly(
    plan: Plan,
    vehicles: dict[str, Vehicle],
    speedup: float = 1.0,
    records: dict[str, VehicleFlight] | None = None,
) -> list[VehicleFlight]:
    """Fly ``plan``; one ``VehicleFlight`` per planned vehicle (raises on the first failure,
    after sending every vehicle in the air back to launch). Pass ``records`` to keep what was
    recorded when the flight is cancelled."""
    if records is None:
        records = {}
    for vp in plan.vehicles:
        vid = vp.vehicle.id
        records.setdefault(vid, VehicleFlight(vid, vehicles[vid].sysid))
    started = time.monotonic()
    try:
        async with asyncio.TaskGroup() as group:
            for vp in plan.vehicles:
                group.create_task(
                    _fly_one(plan, vp, vehicles[vp.vehicle.id], records[vp.vehicle.id], speedup),
                    name=f"fly-{vp.vehicle.id}",
                )
    except BaseException:
        await asyncio.shield(_return_all(vehicles))
        raise
    finally:
        for record in records.values():
            record.event(f"runner ended after {time.monotonic() - started:.1f} wall s")
    return list(records.values())
