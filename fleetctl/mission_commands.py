"""Operator commands from the MQTT bus, carried out on the flying mission; one reply each.

``MissionCommands.run(bus)`` takes the bus's validated commands (``operator_commands``) and
answers every one on the reply topic: accepted (with what was done) or rejected with a reason
in one line; a rejected command changes nothing.

=================== ====================================================================
command             what happens, and when the reply goes out
=================== ====================================================================
add_no_fly_zone     a global re-plan (``InFlightReplanner.submit``) around the zone and a
                    new fence; accepted once every new mission flies: from then on no
                    vehicle's mission enters the zone (one caught inside leaves it first)
remove_no_fly_zone  the zone (by ``zone_id``: one added by a command, or ``nofly-K``, the
                    K-th zone the mission started with) becomes scannable: a global re-plan
expand_area         the polygon joins the area: a global re-plan covers it
shrink_area         the polygon leaves the area: a global re-plan, nobody scans it after
abort               every vehicle returns to launch and the mission ends (accepted first)
rtl                 the vehicle returns to launch; its remaining work goes to the others
pause / resume      hold position (one vehicle or all) / continue the mission
=================== ====================================================================

Commands that change the missions are refused until the missions fly (after the uploads and
the arming), once they are over, and while a vehicle is paused (it would fly its old mission
on after the resume). Replies carry ``vehicle_time_s``: the vehicles' own clock
(seconds since their boot, the newest heard) when the reply was made, to line the reply up
with their logs. Frames: command polygons are WGS84 lon/lat, turned into the plan's ENU metres.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import Callable
from typing import Any

import shapely
from shapely.geometry import Polygon as ShapelyPolygon
from shapely.geometry.base import BaseGeometry

from fleetctl.autopilots.base import HOLD, MISSION
from fleetctl.bus import IncomingCommand, MissionBus
from fleetctl.client.command import CommandError
from fleetctl.link import LinkTimeout
from fleetctl.operator_commands import (
    Abort,
    AddNoFlyZone,
    ExpandArea,
    Pause,
    Polygon,
    RemoveNoFlyZone,
    Resume,
    Rtl,
    ShrinkArea,
)
from fleetctl.runner import FlightControl, VehicleFlight
from fleetctl.vehicle import Vehicle
from mission.area import Area
from mission.errors import PlanError
from mission.model import Plan
from mission.replan import AreaChanged, NoFlyZoneAdded, NoFlyZoneRemoved

__all__ = ["MissionCommands"]

_REPLAN_REPLY_S = 120.0  # wall s a change may take (re-plan and every swap) before giving up


class _Refused(Exception):
    """The command cannot be carried out; ``str()`` is the one-line reason."""


class MissionCommands:
    """Carries out operator commands on one flying mission (see the module docstring).

    ``control`` is the runner's (its re-planner appears once the missions fly);
    ``stop_all()`` returns every vehicle and ends the flight (the Ctrl-C path)."""

    def __init__(
        self,
        plan: Plan,
        vehicles: dict[str, Vehicle],
        records: dict[str, VehicleFlight],
        control: FlightControl,
        stop_all: Callable[[], None],
    ) -> None:
        self.plan = plan
        self.vehicles = vehicles
        self.records = records
        self.control = control
        self.stop_all = stop_all
        self.zones: dict[str, BaseGeometry] = {
            f"nofly-{k}": zone
            for k, zone in enumerate(shapely.get_parts(plan.area.no_fly_en), start=1)
            if not zone.is_empty
        }
        self.history: list[dict[str, Any]] = []  # every command as sent and its outcome
        self._tasks: set[asyncio.Task] = set()

    async def run(self, bus: MissionBus) -> None:
        """Answer the bus's commands until cancelled; each command runs in its own task (a
        re-plan's reply waits for its swaps, an abort must not wait behind it)."""
        try:
            async for incoming in bus.commands():
                task = asyncio.create_task(self._answer(incoming), name=f"cmd-{incoming.id}")
                self._tasks.add(task)
                task.add_done_callback(self._tasks.discard)
        finally:
            for task in list(self._tasks):
                task.cancel()
            for task in list(self._tasks):
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await task

    async def _answer(self, incoming: IncomingCommand) -> None:
        command = incoming.command
        entry: dict[str, Any] = {
            "id": incoming.id,
            "type": incoming.type,
            "received_at": round(incoming.received_at, 3),  # UNIX s
            **command.model_dump(exclude={"id", "type"}),  # zone, polygon, vehicle as sent
        }
        try:
            extra = await self.execute(command)
        except _Refused as exc:
            entry.update(accepted=False, reason=str(exc))
            incoming.reply(False, str(exc), vehicle_time_s=self._vehicle_time())
        except asyncio.CancelledError:
            incoming.reply(False, "the mission ended before the command was carried out")
            raise
        else:
            entry.update(accepted=True, **extra)
            incoming.reply(True, "", vehicle_time_s=self._vehicle_time(), **extra)
        self.history.append(entry)

    # --------------------------------------------------------------------------- commands
    async def execute(self, command: Any) -> dict[str, Any]:
        """Carry out one validated command; what to add to the reply. Raises _Refused."""
        if isinstance(command, Abort):
            self.stop_all()
            return {"action": "every vehicle sent RTL"}
        if isinstance(command, Rtl):
            return await self._rtl(command.vehicle)
        if isinstance(command, (Pause, Resume)):
            return await self._pause(command.vehicle, isinstance(command, Pause))
        if isinstance(command, AddNoFlyZone):
            if command.zone_id in self.zones:
                raise _Refused(f"no-fly zone {command.zone_id!r} exists; give a new zone_id")
            zone = self._to_en(command.polygon)
            extra = await self._change(
                f"no-fly zone {command.zone_id} added", lambda _area: NoFlyZoneAdded(zone)
            )
            self.zones[command.zone_id] = zone
            return extra
        if isinstance(command, RemoveNoFlyZone):
            zone = self.zones.get(command.zone_id)
            if zone is None:
                known = ", ".join(sorted(self.zones)) or "none"
                raise _Refused(f"no no-fly zone {command.zone_id!r} (known: {known})")
            extra = await self._change(
                f"no-fly zone {command.zone_id} removed", lambda _area: NoFlyZoneRemoved(zone)
            )
            del self.zones[command.zone_id]
            return extra
        if isinstance(command, ExpandArea):
            part = self._to_en(command.polygon)
            return await self._change("area expanded", lambda area: _expanded(area, part))
        if isinstance(command, ShrinkArea):
            part = self._to_en(command.polygon)
            return await self._change("area shrunk", lambda area: _shrunk(area, part))
        raise _Refused(f"command type {type(command).__name__} is not carried out here")

    async def _change(self, cause: str, make_event: Callable[[Area], Any]) -> dict[str, Any]:
        replanner = self.control.replanner
        if replanner is None:
            raise _Refused(
                "the missions are not flying (not started yet, over, or --no-replan); "
                "send it while they fly"
            )
        done = replanner.submit(cause, make_event)
        try:
            async with asyncio.timeout(_REPLAN_REPLY_S):
                record = await done
        except TimeoutError:
            raise _Refused(f"the re-plan took over {_REPLAN_REPLY_S:.0f} s") from None
        if record.error is not None:
            raise _Refused(f"{cause}: not done: {record.error}")
        flown = [v for v in record.vehicles if v not in record.failed]
        return {
            "replan": {
                "vehicles": flown,
                "failed": record.failed,
                "planning_s": _num(record.planning_s),
                "swap_s": _num(record.swap_s),
                "predicted_finish_s": _num(record.predicted_finish_s),
            }
        }

    def _vehicle(self, vehicle_id: str) -> tuple[Vehicle, VehicleFlight]:
        if vehicle_id not in self.vehicles:
            raise _Refused(
                f"no vehicle {vehicle_id!r} in this mission (vehicles: {', '.join(self.vehicles)})"
            )
        record = self.records.get(vehicle_id)
        vehicle = self.vehicles[vehicle_id]
        if record is None or record.armed_at_s is None:
            raise _Refused(f"{vehicle_id} is not flying yet; send it once the missions fly")
        if record.lost:
            raise _Refused(f"{vehicle_id} is lost (nothing heard); it cannot be commanded")
        if not (vehicle.state.armed and vehicle.state.in_air):
            raise _Refused(f"{vehicle_id} is not in the air")
        return vehicle, record

    async def _rtl(self, vehicle_id: str) -> dict[str, Any]:
        vehicle, record = self._vehicle(vehicle_id)
        if record.orphaned:
            raise _Refused(f"{vehicle_id} is already on its way home")
        replanner = self.control.replanner
        if replanner is not None and replanner.home_blocked(vehicle_id):
            # an RTL could take it through a no-fly zone: it holds, then flies a mission home
            # around them (the re-planner's; holding long, its watch asks again)
            record.recalled = True
            try:
                await vehicle.set_mode(HOLD)
            except (CommandError, LinkTimeout) as exc:
                record.recalled = False
                raise _Refused(f"{vehicle_id} did not hold to be sent home: {exc}") from None
            record.paused_at_wall = None
            record.event("sent home by the operator around the no-fly zones")
            replanner.notify(vehicle_id, "recalled")
            return {"action": f"{vehicle_id} sent home around the no-fly zones"}
        record.recalled = True  # first: its watch must not take the RTL for a failsafe
        try:
            await vehicle.return_to_launch()
        except (CommandError, LinkTimeout) as exc:
            record.recalled = False
            raise _Refused(f"{vehicle_id} did not take RTL: {exc}") from None
        record.paused_at_wall = None
        record.event("sent RTL by the operator; its remaining work goes to the others")
        if replanner is not None and not record.completed:
            replanner.notify(vehicle_id, "recalled")
        return {"action": f"{vehicle_id} sent RTL"}

    async def _pause(self, vehicle_id: str | None, pause: bool) -> dict[str, Any]:
        if vehicle_id is None:
            ids = [
                vid
                for vid, v in self.vehicles.items()
                if (r := self.records.get(vid)) is not None
                and r.armed_at_s is not None
                and not r.orphaned
                and v.state.armed
                and v.state.in_air
                and (r.paused_at_wall is None) == pause
            ]
            if not ids:
                raise _Refused(
                    "no vehicle is flying its mission" if pause else "no vehicle is paused"
                )
        else:
            _, record = self._vehicle(vehicle_id)
            if record.orphaned:
                raise _Refused(f"{vehicle_id} is on its way home; it keeps returning")
            if (record.paused_at_wall is not None) == pause:
                raise _Refused(f"{vehicle_id} is {'already' if pause else 'not'} paused")
            ids = [vehicle_id]
        results = await asyncio.gather(*(self._pause_one(vid, pause) for vid in ids))
        failed = {vid: why for vid, why in zip(ids, results, strict=True) if why}
        if len(failed) == len(ids):
            raise _Refused("; ".join(f"{vid}: {why}" for vid, why in failed.items()))
        done = [vid for vid in ids if vid not in failed]
        return {"vehicles": done, "failed": failed}

    async def _pause_one(self, vid: str, pause: bool) -> str:
        """Hold ``vid`` (the chemistry lets go first) or send it back to its mission; "" when
        done, else why not."""
        vehicle, record = self.vehicles[vid], self.records[vid]
        pilot = self.control.pilot
        if pause and pilot is not None:
            pilot.hand_over(vid)
        try:
            await vehicle.set_mode(HOLD if pause else MISSION)
        except (CommandError, LinkTimeout) as exc:
            if pause and pilot is not None and record.vp is not None:
                pilot.take_over(vid, record.vp)
            return f"did not take {'HOLD' if pause else 'the mission mode'}: {exc}"
        now = time.monotonic()
        if pause:
            record.paused_at_wall = now
            record.event("paused by the operator (holding)")
        else:
            paused_s = now - (record.paused_at_wall or now)
            record.paused_at_wall = None
            record.deadline_wall += paused_s  # the pause does not count against its mission
            if pilot is not None and record.vp is not None:
                pilot.take_over(vid, record.vp)
            record.event(f"resumed by the operator after {paused_s:.1f} wall s")
        return ""

    # --------------------------------------------------------------------------- helpers
    def _to_en(self, polygon: Polygon) -> BaseGeometry:
        lonlat = ShapelyPolygon(polygon.exterior_lonlat(), polygon.holes_lonlat())
        return self.plan.area.frame.geometry_to_en(lonlat)

    def _vehicle_time(self) -> float | None:
        times = [v.state.vehicle_time_s for v in self.vehicles.values()]
        times = [t for t in times if math.isfinite(t) and t > 0.0]
        return round(max(times), 3) if times else None


def _expanded(area: Area, part: BaseGeometry) -> AreaChanged:
    if part.difference(area.boundary_en.buffer(1e-6)).area < 1.0:
        raise PlanError("the polygon adds nothing to the area (it is inside it already)")
    return AreaChanged(area.boundary_en.union(part))


def _shrunk(area: Area, part: BaseGeometry) -> AreaChanged:
    if not part.intersects(area.boundary_en) or part.intersection(area.boundary_en).area < 1.0:
        raise PlanError("the polygon does not overlap the area: nothing to remove")
    left = area.boundary_en.difference(part)
    if left.is_empty or left.area < 1.0:
        raise PlanError("the polygon covers the whole area; send abort to end the mission")
    return AreaChanged(left)


def _num(x: float) -> float | None:
    return round(x, 3) if math.isfinite(x) else None
