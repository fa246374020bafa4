"""Re-attaching to vehicles after the orchestrator died (``fleetctl.resume``): each vehicle is
checked against the journal and put back on its mission, or sent home with its work handed
over; real fakevehicle processes over UDP, a real journal."""

from __future__ import annotations

import asyncio
import dataclasses
import json
from pathlib import Path

import pytest

from fleetctl.autopilots.base import HOLD, MISSION, RTL
from fleetctl.client.mission import upload
from fleetctl.journal import JOURNAL_NAME, Journal, flags_of, read_journal
from fleetctl.link import MavNetwork
from fleetctl.mission_items import build_mission_items
from fleetctl.preflight import FleetMember, run_preflight
from fleetctl.resume import check_same_plan, rebuild_records, reconcile, resumed_state
from fleetctl.runner import VehicleFlight
from fleetctl.sim import SimFleet
from fleetctl.vehicle import Vehicle
from mission.area import build_area, parse_geojson_polygons
from mission.model import Plan
from mission.plan import plan
from mission.recipes import parse_fleet
from tests.fleetctl.test_runner import CONFIGS, _small_area

SPEEDUP = 10


def _two_vehicle_plan() -> Plan:
    fleet = parse_fleet((CONFIGS / "fleet_heterogeneous5.yaml").read_text(), "hetero5")
    fleet = dataclasses.replace(
        fleet,
        vehicles=tuple(dataclasses.replace(v, autopilot="px4") for v in fleet.vehicles[:2]),
    )
    area = build_area(
        parse_geojson_polygons(_small_area(fleet.home_lat_deg, fleet.home_lon_deg), "small"),
        reference_lonlat=fleet.home_lonlat,
    )
    return plan(area, fleet)


@pytest.mark.slow
def test_a_holding_vehicle_flies_on_one_with_another_mission_is_sent_home(
    tmp_path: Path,
) -> None:
    """Both vehicles fly their missions when the "orchestrator" (this test) stops watching.
    The first is left holding (a swap's hold when the crash came): reconciled, it flies its
    journaled mission on from where it was. The second holds a mission the journal does not
    have (the crash came between a swap's upload and its journal row): it is sent home, and
    its work is to be handed over (unhandled, "failsafe")."""
    the_plan = _two_vehicle_plan()
    first, second = (vp.vehicle.id for vp in the_plan.vehicles)

    async def run() -> None:
        sim = await SimFleet.start(the_plan.fleet, tmp_path / "sim", speedup=SPEEDUP)
        network = MavNetwork()
        journal = Journal(tmp_path / JOURNAL_NAME)
        try:
            for v in sim.vehicles:
                await network.open(v.connection)
            by_sysid: dict[int, Vehicle] = {}
            members = [
                FleetMember(v.vehicle_id, v.sysid, 300.0, 1500.0, "px4") for v in sim.vehicles
            ]
            rows = await run_preflight(network, members, by_sysid, timeout_s=15)
            assert all(r.ok for r in rows), [r.problems for r in rows]
            vehicles = {v.vehicle_id: by_sysid[v.sysid] for v in sim.vehicles}
            journal.inputs({"vehicles": json.dumps(
                [{"id": v.vehicle_id, "sysid": v.sysid, "autopilot": None} for v in sim.vehicles]
            )})  # fmt: skip
            items = {vp.vehicle.id: build_mission_items(the_plan, vp) for vp in the_plan.vehicles}
            for vp in the_plan.vehicles:
                vid = vp.vehicle.id
                vehicle = vehicles[vid]
                await upload(vehicle.link, items[vid])
                journal.mission(vid, 0, items[vid], vp.route, 0)
                await vehicle.set_mode(HOLD)
                await vehicle.arm()
                await vehicle.start_mission()
                record = VehicleFlight(vid, vehicle.sysid, armed_at_s=1.0)
                journal.event(vid, "armed", flags_of(record))
                journal.event(vid, "mission started", flags_of(record))
            for vehicle in vehicles.values():
                await vehicle.wait_until(lambda s: s.in_air and s.mission_seq >= 2, 30.0, "flying")
            # the crash: nobody watches; the first holds, the second gets another mission
            await vehicles[first].set_mode_seen(HOLD, 5.0)
            other = build_mission_items(the_plan, the_plan.vehicles[0])
            await vehicles[second].set_mode_seen(HOLD, 5.0)
            await upload(vehicles[second].link, other)
            await vehicles[second].start_mission()
            held_at = vehicles[first].state.mission_seq
            await asyncio.to_thread(journal.close)
            contents = read_journal(tmp_path)
            check_same_plan(the_plan, contents, "journal")
            records = rebuild_records(the_plan, contents)
            assert records[first].missions and records[first].armed_at_s == 1.0
            assert resumed_state(the_plan, records) is None  # nobody flies a re-planned mission

            # a new orchestrator: new links, new Vehicle objects (fresh state)
            await network.close()
            fresh = MavNetwork()
            try:
                for v in sim.vehicles:
                    await fresh.open(v.connection)
                await fresh.wait_for_vehicles([v.sysid for v in sim.vehicles], 10.0)
                again = {
                    v.vehicle_id: Vehicle.attach(fresh.vehicles[v.sysid], "px4")
                    for v in sim.vehicles
                }
                found = await reconcile(the_plan, again, records, contents)
                assert sorted(found.flying) == sorted([first, second]), found
                assert found.starting == []
                assert found.replanning is not None
                assert found.replanning.unhandled == ((second, "failsafe"),)
                assert second not in found.replanning.handled
                await again[first].wait_until(lambda s: s.mode_role == MISSION, 10.0, "mission")
                assert again[first].state.mission_seq >= held_at
                await again[second].wait_until(lambda s: s.mode_role == RTL, 10.0, "RTL")
                assert records[second].failsafe and records[second].orphaned
                assert any("not the journal's" in e for e in records[second].events)
                assert any("put back on its mission" in e for e in records[first].events)
            finally:
                await fresh.close()
        finally:
            journal.close()
            await network.close()
            await sim.stop()

    asyncio.run(asyncio.wait_for(run(), 120))
