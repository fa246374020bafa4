"""The in-flight re-planner hands an orphaned vehicle's work to the others (``InFlightReplanner``),
here over stand-in vehicles: their telemetry state is set by the test, their commands refused."""

from __future__ import annotations

import asyncio
import time
from dataclasses import dataclass, field

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from fleetctl.autopilots.base import HOLD, MISSION
from fleetctl.client.command import CommandError
from fleetctl.client.telemetry import VehicleState
from fleetctl.mission_items import build_mission_items
from fleetctl.replanning import InFlightReplanner, ReplanLog, ReplanRecord
from fleetctl.runner import assign_mission
from mission.replan import position_at
from tests.fleetctl.test_live_coverage import flown  # noqa: F401  (the fixture)


class _Link:
    """Heard from just now, whenever asked."""

    @property
    def last_heard_wall(self) -> float:
        return time.monotonic()

    @property
    def last_heartbeat_wall(self) -> float:
        return time.monotonic()


@dataclass
class _Autopilot:
    home_is_seq0: bool = False


@dataclass
class _Vehicle:
    """What the re-planner reads of a vehicle (its state, its link's freshness); every mode
    command is refused, so that no mission swap gets past its first step."""

    sysid: int
    state: VehicleState
    link: _Link = field(default_factory=_Link)
    autopilot: _Autopilot = field(default_factory=_Autopilot)
    modes_asked: list[str] = field(default_factory=list)

    async def set_mode(self, role: str) -> None:
        self.modes_asked.append(role)
        raise CommandError(self.sysid, mav.MAV_CMD_DO_SET_MODE, f"mode {role} refused")

    async def set_mode_seen(self, role: str, timeout_s: float, sent: bool = False) -> None:
        await self.set_mode(role)

    async def return_to_launch(self) -> None:
        self.modes_asked.append("rtl")


def _flying(plan, vp, sysid: int, at_s: float, **changes) -> _Vehicle:
    """A vehicle at its route's point ``at_s`` s in, in its mission mode, fresh."""
    e, n = position_at(vp.route, at_s)
    lon, lat = plan.area.frame.to_lonlat(e, n)
    state = VehicleState(
        lat_deg=float(np.ravel(lat)[0]),
        lon_deg=float(np.ravel(lon)[0]),
        armed=True,
        mode="AUTO",
        mode_role=MISSION,
        landed_state=mav.MAV_LANDED_STATE_IN_AIR,
        mission_seq=3,
        time_boot_ms=int((10.0 + at_s) * 1000),
    )
    for key, value in changes.items():
        setattr(state, key, value)
    return _Vehicle(sysid, state)


@pytest.mark.asyncio
async def test_work_of_a_vehicle_that_landed_before_its_turn_is_still_handed_over(flown):  # noqa: F811
    """A vehicle that left its mission (a fence breach: HOLD, then sent RTL) may land before the
    re-planner gets to it (the queue was busy with a slower swap): its work still goes to the
    others. Seen in bench/soak.py: ``PlanError: no active vehicle 'v008'``, its work lost."""
    p, flights = flown
    records = {f.vehicle_id: f for f in flights}
    vehicles = {}
    for k, vp in enumerate(p.vehicles):
        assign_mission(records[vp.vehicle.id], vp, build_mission_items(p, vp), 0)
        vehicles[vp.vehicle.id] = _flying(p, vp, k + 1, 0.3 * float(vp.scan_end_s))
    gone = p.vehicles[0].vehicle.id
    landed = vehicles[gone].state
    landed.armed, landed.mode, landed.mode_role = False, "HOLD", HOLD
    landed.landed_state = mav.MAV_LANDED_STATE_ON_GROUND
    records[gone].failsafe = True
    records[gone].landed_at_s = landed.vehicle_time_s

    replanner = InFlightReplanner(p, vehicles, records, speedup=20.0, log=ReplanLog())
    first: asyncio.Future[ReplanRecord] = asyncio.get_running_loop().create_future()

    def on_replanned(record: ReplanRecord) -> None:
        if not first.done():
            first.set_result(record)
            replanner.stop()  # the refused swaps' follow-ups are not this test's business

    replanner.on_replanned = on_replanned
    running = asyncio.create_task(replanner.run())
    replanner.notify(gone, "failsafe")
    record = await asyncio.wait_for(first, 30.0)
    await asyncio.wait_for(running, 10.0)
    assert record.error is None, record.error
    assert record.vehicles and gone not in record.vehicles
    assert set(record.failed) == set(record.vehicles)  # every swap refused at its hold
    assert any(HOLD in vehicles[v].modes_asked for v in record.vehicles)
