"""Preflight against simulated fleets: ready fleets pass, and problems name the vehicle."""

from __future__ import annotations

import asyncio
import dataclasses
import subprocess
import sys
from pathlib import Path

import pytest

from fleetctl.link import MavNetwork
from fleetctl.preflight import FleetMember, PreflightRow, run_preflight
from fleetctl.sim import SimFleet, physics_of
from fleetctl.vehicle import Vehicle
from mission.recipes import parse_fleet

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def _fleet(autopilot: str = "px4"):
    fleet = parse_fleet((CONFIGS / "fleet_heterogeneous5.yaml").read_text(), "hetero5")
    vehicles = tuple(dataclasses.replace(v, autopilot=autopilot) for v in fleet.vehicles[:3])
    return dataclasses.replace(fleet, vehicles=vehicles)


async def _preflight(
    fleet, work: Path, per_vehicle=None, extra=(), timeout_s=8.0, duplicate=False
) -> list[PreflightRow]:
    sim = await SimFleet.start(fleet, work, speedup=5, per_vehicle=per_vehicle, extra_flags=extra)
    intruder = None
    network = MavNetwork()
    try:
        for v in sim.vehicles:
            await network.open(v.connection)
        if duplicate:  # a second vehicle with system id 2, sending to vehicle 2's port
            port = sim.vehicles[1].connection.rsplit(":", 1)[1]
            intruder = subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "fakevehicle",
                    "--first-sysid",
                    "2",
                    "--connect",
                    f"udp://127.0.0.1:{port}",
                    "--home",
                    "50.4502,30.5234,0",
                ],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
        members = [
            FleetMember(v.vehicle_id, v.sysid, 600.0, spec.endurance_s, v.autopilot)
            for v, spec in zip(sim.vehicles, fleet.vehicles, strict=True)
        ]
        if intruder is not None:  # a loaded machine can take seconds to start the process
            deadline = asyncio.get_running_loop().time() + 60.0
            while network.vehicles.get(2) is None or network.vehicles[2].recent_sources() < 2:
                assert intruder.poll() is None, "the intruder fakevehicle exited"
                assert asyncio.get_running_loop().time() < deadline, "intruder never heard"
                await asyncio.sleep(0.2)
        vehicles: dict[int, Vehicle] = {}
        return await run_preflight(network, members, vehicles, timeout_s=timeout_s)
    finally:
        await network.close()
        await sim.stop()
        if intruder is not None:
            intruder.terminate()
            intruder.wait()


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_ready_fleet_passes(tmp_path: Path, autopilot: str) -> None:
    rows = asyncio.run(_preflight(_fleet(autopilot), tmp_path))
    assert [r.ok for r in rows] == [True, True, True], [r.problems for r in rows]
    assert {r.autopilot for r in rows} == {autopilot}
    assert all(r.battery_pct == pytest.approx(100, abs=1) for r in rows)


def test_no_gps_fix_names_the_vehicle(tmp_path: Path) -> None:
    fleet = _fleet()
    blind = fleet.vehicles[1].id
    rows = asyncio.run(_preflight(fleet, tmp_path, per_vehicle={blind: {"gps_lock_s": 1e5}}))
    bad = [r for r in rows if not r.ok]
    assert [r.vehicle_id for r in bad] == [blind]
    assert any("no GPS fix" in p for p in bad[0].problems)
    assert any("pre-arm" in p for p in bad[0].problems)


def test_duplicate_system_id_is_refused(tmp_path: Path) -> None:
    rows = asyncio.run(_preflight(_fleet(), tmp_path, duplicate=True, timeout_s=6.0))
    bad = {r.sysid: r for r in rows if not r.ok}
    assert 2 in bad and any("duplicate id" in p for p in bad[2].problems)


def test_missing_vehicle_and_short_battery(tmp_path: Path) -> None:
    fleet = _fleet()

    async def run() -> list[PreflightRow]:
        sim = await SimFleet.start(fleet, tmp_path, speedup=5)
        network = MavNetwork()
        try:
            for v in sim.vehicles:
                await network.open(v.connection)
            spec = fleet.vehicles[0]
            members = [
                FleetMember(spec.id, 1, spec.endurance_s * 0.9, spec.endurance_s),  # too long
                FleetMember("ghost", 9, 60.0, 1000.0),  # nobody has sysid 9
            ]
            return await run_preflight(network, members, {}, timeout_s=5.0)
        finally:
            await network.close()
            await sim.stop()

    rows = asyncio.run(run())
    assert any("battery" in p and "needed" in p for p in rows[0].problems)
    assert rows[1].problems == ("no heartbeat (not connected)",)


def test_physics_follow_the_recipe() -> None:
    spec = _fleet().vehicles[0]
    physics = physics_of(spec)
    assert physics["max_speed_mps"] == spec.max_speed_mps
    # at cruise speed the fake draws the recipe's cruise power, so its battery lasts the endurance
    power = physics["hover_power_w"] + physics["drag_power_w_per_mps2"] * spec.speed_mps**2
    assert power == pytest.approx(spec.cruise_power_w)
    assert physics["battery_wh"] * 3600 / power == pytest.approx(spec.endurance_s)
