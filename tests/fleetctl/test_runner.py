"""The runner flies a real plan on simulated vehicles: every item reached, all landed at home."""

from __future__ import annotations

import asyncio
import dataclasses
import json
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav
from pyproj import Geod

from fleetctl.client.mission import FENCE, download
from fleetctl.link import MavNetwork
from fleetctl.live_coverage import covered_geometry, measured_coverage
from fleetctl.preflight import FleetMember, run_preflight
from fleetctl.runner import VehicleFlight, fly
from fleetctl.sim import SimFleet
from fleetctl.vehicle import Vehicle
from mission.area import build_area, parse_geojson_polygons
from mission.geofence import plan_geofence
from mission.plan import plan
from mission.recipes import parse_fleet
from tests.fakevehicle.conftest import free_udp_ports

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
SPEEDUP = 20


def _small_area(lat: float, lon: float, width_m: float = 300.0, height_m: float = 220.0) -> str:
    """A ``width_m`` × ``height_m`` rectangle starting 150 m north-east of home (GeoJSON,
    lon/lat)."""
    d_lat, d_lon = 1 / 111_132, 1 / (111_132 * 0.637)
    x0, y0 = lon + 150 * d_lon, lat + 150 * d_lat
    ring = [
        [x0, y0],
        [x0 + width_m * d_lon, y0],
        [x0 + width_m * d_lon, y0 + height_m * d_lat],
        [x0, y0 + height_m * d_lat],
        [x0, y0],
    ]
    return json.dumps({"type": "Polygon", "coordinates": [ring]})


@pytest.mark.slow
@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_three_vehicles_fly_a_plan_end_to_end(autopilot: str, tmp_path: Path) -> None:
    fleet = parse_fleet((CONFIGS / "fleet_heterogeneous5.yaml").read_text(), "hetero5")
    fleet = dataclasses.replace(
        fleet,
        vehicles=tuple(dataclasses.replace(v, autopilot=autopilot) for v in fleet.vehicles[:3]),
    )
    area = build_area(
        parse_geojson_polygons(_small_area(fleet.home_lat_deg, fleet.home_lon_deg), "small"),
        reference_lonlat=fleet.home_lonlat,
    )
    the_plan = plan(area, fleet)

    async def run():
        sim = await SimFleet.start(fleet, tmp_path, speedup=SPEEDUP)
        network = MavNetwork()
        try:
            for v in sim.vehicles:
                await network.open(v.connection)
            by_sysid: dict[int, Vehicle] = {}
            members = [
                FleetMember(v.vehicle_id, v.sysid, 300.0, 1500.0, v.autopilot) for v in sim.vehicles
            ]
            rows = await run_preflight(network, members, by_sysid, timeout_s=15)
            assert all(r.ok for r in rows), [r.problems for r in rows]
            vehicles = {v.vehicle_id: by_sysid[v.sysid] for v in sim.vehicles}
            fence = plan_geofence(the_plan)
            flights = await asyncio.wait_for(
                fly(the_plan, vehicles, speedup=SPEEDUP, fence=fence), 240
            )
            # what each vehicle holds: the fence (enabled) and RTL at its own layer
            vertices = len(fence.inclusion_en.exterior.coords) - 1
            for vp in the_plan.vehicles:
                v = vehicles[vp.vehicle.id]
                held = await download(v.link, FENCE)
                assert len(held) == vertices + sum(
                    len(z.exterior.coords) - 1 for z in fence.exclusions_en
                )
                assert held[0].command == mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
                if autopilot == "ardupilot":
                    assert await v.params.get("FENCE_ENABLE") == 1
                    assert await v.params.get("FENCE_TYPE") == 4  # polygon, no 300 m circle
                    assert await v.params.get("RTL_ALT") == vp.vehicle.altitude_m * 100
                else:
                    assert await v.params.get("RTL_RETURN_ALT") == vp.vehicle.altitude_m
            return flights
        finally:
            await network.close()
            await sim.stop()

    flights = asyncio.run(run())
    measured = measured_coverage(the_plan, flights, 0.95)
    assert measured.coverage >= 0.95, measured.coverage  # the plan predicts >= 99.5 %
    # the covered geometry (what re-planning subtracts) agrees with the raster's coverage
    covered = covered_geometry(the_plan, flights)
    share = covered.intersection(area.scan_en).area / area.scan_en.area
    assert abs(share - measured.coverage) < 0.02, (share, measured.coverage)
    assert covered_geometry(the_plan, [VehicleFlight("nobody", 9)]).is_empty
    assert measured.time_to_target_s < 1.3 * the_plan.coverage.time_to_target_s
    geod = Geod(ellps="WGS84")
    for f, vp in zip(flights, the_plan.vehicles, strict=True):
        assert f.completed, f.events
        assert f.items >= 4 and f.distance_m > 100
        _, _, dist = geod.inv(
            fleet.home_lon_deg, fleet.home_lat_deg, f.track[-1][2], f.track[-1][1]
        )
        assert dist < 60, f"{f.vehicle_id} ended {dist:.0f} m from home"
        assert abs(f.track[-1][3]) < 0.5
        # each vehicle flew its own layer (3 m apart) and returned in it: no RTL climb above
        assert f.altitude_m == vp.vehicle.altitude_m == 40.0 + 3.0 * the_plan.vehicles.index(vp)
        assert max(p[3] for p in f.track) < f.altitude_m + 1.0
        # the vehicle's own clock: the flight took about what the plan predicted (scan + return;
        # the stacks' RTL climbs and slow final descents make it longer)
        predicted = vp.scan_end_s + vp.return_s
        assert 0.7 * predicted < f.flight_time_s < 2.0 * predicted, (f.flight_time_s, predicted)


class _AckEater(asyncio.DatagramProtocol):
    """A UDP relay between a fakevehicle (which sends to ``vehicle_port``) and fleetctl
    (listening on ``gcs_port``) that drops every datagram from the vehicle carrying a
    COMMAND_ACK of ``command``."""

    def __init__(self, command: int) -> None:
        self.command = command
        self.parser = mav.MAVLink(None)
        self.vehicle_addr: tuple[str, int] | None = None
        self.vehicle_side: asyncio.DatagramTransport | None = None
        self.gcs_side: asyncio.DatagramTransport | None = None
        self.gcs_addr: tuple[str, int] = ("127.0.0.1", 0)
        self.eaten = 0

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.vehicle_addr = addr
        msgs = self.parser.parse_buffer(data) or []
        if any(m.get_type() == "COMMAND_ACK" and m.command == self.command for m in msgs):
            self.eaten += 1
            return
        if self.gcs_side is not None:
            self.gcs_side.sendto(data, self.gcs_addr)

    def to_vehicle(self, data: bytes) -> None:
        if self.vehicle_side is not None and self.vehicle_addr is not None:
            self.vehicle_side.sendto(data, self.vehicle_addr)


class _Back(asyncio.DatagramProtocol):
    """The relay's fleetctl side: what fleetctl sends goes on to the vehicle."""

    def __init__(self, relay: _AckEater) -> None:
        self.relay = relay

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.relay.to_vehicle(data)


@pytest.mark.slow
def test_a_mission_start_whose_every_ack_is_lost_still_flies(tmp_path: Path) -> None:
    """An ArduCopter starts its mission on the first MISSION_START, but none of its ACKs
    reaches fleetctl (a lossy link): the command gives up, the telemetry shows the vehicle
    flying its mission, and it completes (before, the whole fleet was sent home)."""
    fleet = parse_fleet((CONFIGS / "fleet_heterogeneous5.yaml").read_text(), "hetero5")
    fleet = dataclasses.replace(
        fleet, vehicles=(dataclasses.replace(fleet.vehicles[0], autopilot="ardupilot"),)
    )
    area = build_area(
        parse_geojson_polygons(
            _small_area(fleet.home_lat_deg, fleet.home_lon_deg, 120.0, 80.0), "small"
        ),
        reference_lonlat=fleet.home_lonlat,
    )
    the_plan = plan(area, fleet)

    async def run() -> tuple[list[VehicleFlight], int]:
        sim = await SimFleet.start(fleet, tmp_path, speedup=SPEEDUP)
        network = MavNetwork()
        loop = asyncio.get_running_loop()
        relay = _AckEater(mav.MAV_CMD_MISSION_START)
        (v,) = sim.vehicles
        vehicle_port = int(v.connection.rsplit(":", 1)[1])
        gcs_port = free_udp_ports(1)
        relay.gcs_addr = ("127.0.0.1", gcs_port)
        a, _ = await loop.create_datagram_endpoint(
            lambda: relay, local_addr=("127.0.0.1", vehicle_port)
        )
        relay.vehicle_side = a
        b, _ = await loop.create_datagram_endpoint(
            lambda: _Back(relay), local_addr=("127.0.0.1", 0)
        )
        relay.gcs_side = b
        try:
            await network.open(f"udpin://127.0.0.1:{gcs_port}")
            by_sysid: dict[int, Vehicle] = {}
            members = [FleetMember(v.vehicle_id, v.sysid, 300.0, 1500.0, v.autopilot)]
            rows = await run_preflight(network, members, by_sysid, timeout_s=15)
            assert all(r.ok for r in rows), [r.problems for r in rows]
            flights = await asyncio.wait_for(
                fly(the_plan, {v.vehicle_id: by_sysid[v.sysid]}, speedup=SPEEDUP), 240
            )
            return flights, relay.eaten
        finally:
            await network.close()
            a.close()
            b.close()
            await sim.stop()

    (flight,), eaten = asyncio.run(run())
    assert eaten >= 2  # the first MISSION_START and at least one retry were answered
    assert flight.completed, flight.events
    assert any("MISSION_START not acknowledged" in e for e in flight.events), flight.events
