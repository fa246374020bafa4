"""A flying vehicle gets a new mission and flies it without landing (both stacks, fakevehicle)."""

from __future__ import annotations

import asyncio
import csv
import dataclasses
import math
from pathlib import Path

import pytest

from fleetctl.autopilots.base import HOLD
from fleetctl.client.mission import upload, with_home_seq0
from fleetctl.link import MavNetwork
from fleetctl.mission_items import (
    change_speed_item,
    return_to_launch_item,
    takeoff_item,
    waypoint_item,
)
from fleetctl.mission_swap import SwapError, first_waypoint_seq, swap_mission
from fleetctl.preflight import FleetMember, run_preflight
from fleetctl.sim import SimFleet
from fleetctl.vehicle import Vehicle
from mission.recipes import parse_fleet

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
SPEEDUP = 20
ALT_M = 30.0
M_LAT = 1 / 111_132  # degrees of latitude per metre


def _at(home: tuple[float, float], north_m: float, east_m: float) -> tuple[float, float]:
    lat, lon = home
    return lat + north_m * M_LAT, lon + east_m * M_LAT / math.cos(math.radians(lat))


def _mission(home: tuple[float, float], points_ne: list[tuple[float, float]]) -> list:
    return [
        takeoff_item(*home, ALT_M),
        change_speed_item(10.0),
        *(waypoint_item(*_at(home, n, e), ALT_M, acceptance_radius_m=3.0) for n, e in points_ne),
        return_to_launch_item(),
    ]


def _truth(path: Path) -> list[dict[str, float]]:
    rows = []
    for row in csv.DictReader(path.open()):
        rows.append({k: float(row[k]) for k in ("t", "lat", "lon", "alt", "armed")})
    return rows


@pytest.mark.slow
@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_swap_in_flight_flies_the_new_mission_without_landing(
    autopilot: str, tmp_path: Path
) -> None:
    fleet = parse_fleet((CONFIGS / "fleet_heterogeneous5.yaml").read_text(), "hetero5")
    fleet = dataclasses.replace(
        fleet, vehicles=(dataclasses.replace(fleet.vehicles[0], autopilot=autopilot),)
    )
    home = (fleet.home_lat_deg, fleet.home_lon_deg)
    old = _mission(home, [(300, 0), (900, 0)])  # due north
    new = _mission(home, [(300, 250), (100, 250)])  # then east and back south

    async def run() -> tuple[int, int]:
        sim = await SimFleet.start(fleet, tmp_path, speedup=SPEEDUP)
        network = MavNetwork()
        try:
            v = sim.vehicles[0]
            await network.open(v.connection)
            by_sysid: dict[int, Vehicle] = {}
            members = [FleetMember(v.vehicle_id, v.sysid, 300.0, 1500.0, v.autopilot)]
            rows = await run_preflight(network, members, by_sysid, timeout_s=15)
            assert all(r.ok for r in rows), [r.problems for r in rows]
            vehicle = by_sysid[v.sysid]
            with pytest.raises(SwapError, match="not in the air"):
                await swap_mission(vehicle, new)
            items = old
            if vehicle.autopilot.home_is_seq0:
                items = with_home_seq0(old, *vehicle.state.home)
            await upload(vehicle.link, items)
            await vehicle.set_mode(HOLD)
            await vehicle.arm()
            await vehicle.start_mission()
            # swap once it flies the old mission's second leg (north, towards 900 m)
            second_leg = first_waypoint_seq(items) + 1
            await vehicle.wait_until(lambda s: s.mission_seq == second_leg, 60, "second leg")
            result = await swap_mission(vehicle, new)
            last = len(result.items) - 1
            await vehicle.wait_until(lambda s: s.mission_seq == last, 60, "the new RTL")
            await vehicle.wait_until(lambda s: not s.armed, 60, "landed")
            return result.resumed_seq, first_waypoint_seq(result.items)
        finally:
            await network.close()
            await sim.stop()

    resumed, first = asyncio.run(asyncio.wait_for(run(), 180))
    assert resumed == first
    truth = _truth(sim_truth(tmp_path))
    lat0, lon0 = truth[0]["lat"], truth[0]["lon"]

    def ne(row: dict[str, float]) -> tuple[float, float]:
        north = (row["lat"] - lat0) / M_LAT
        east = (row["lon"] - lon0) / M_LAT * math.cos(math.radians(lat0))
        return north, east

    flown = [(ne(r), r["alt"], r["armed"]) for r in truth]
    # it never flew the old mission's far leg, and it reached both new waypoints
    assert max(p[0][0] for p in flown) < 500
    for target in [(300, 250), (100, 250)]:
        gap = min(math.dist(p[0], target) for p in flown)
        assert gap < 10, (target, gap)
    # airborne throughout: from its takeoff until the new mission's last waypoint
    took_off = next(i for i, p in enumerate(flown) if p[1] > ALT_M - 1)
    reached = next(i for i, p in enumerate(flown) if math.dist(p[0], (100, 250)) < 10)
    assert min(p[1] for p in flown[took_off:reached]) > ALT_M - 3
    assert flown[-1][2] == 0 and math.dist(flown[-1][0], (0, 0)) < 10


def sim_truth(work: Path) -> Path:
    (path,) = work.glob("truth_*.csv")
    return path
