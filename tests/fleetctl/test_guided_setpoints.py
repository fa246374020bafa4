"""The stack side of a chemistry correction on ArduPilot, against a real fakevehicle process:
GUIDED entered mid-mission, velocity setpoints (SET_POSITION_TARGET_LOCAL_NED, velocity only)
flown, GUID_TIMEOUT honoured when they stop, and the mission resumed at the item the vehicle was
flying to (DO_SET_MISSION_CURRENT, AUTO, no MISSION_START). The PX4 side (a setpoint stream
before OFFBOARD) is flown end to end in ``test_fly_chemistry``."""

from __future__ import annotations

import asyncio
import math
import time

import pytest

from fleetctl.autopilots.base import GUIDED, MISSION
from fleetctl.client.mission import upload, with_home_seq0
from fleetctl.flight_chemistry import _brake
from fleetctl.mission_items import return_to_launch_item, takeoff_item, waypoint_item
from tests.fleetctl.test_vehicle_link import _connect, _fake

SPEEDUP = 10.0


def _north_east(lat: float, lon: float, north_m: float, east_m: float) -> tuple[float, float]:
    return lat + north_m / 111_132.0, lon + east_m / (111_132.0 * math.cos(math.radians(lat)))


@pytest.mark.slow
def test_ardupilot_guided_velocity_then_resume_at_the_item() -> None:
    proc, port = _fake("--autopilot", "ardupilot", "--speedup", str(SPEEDUP))

    async def stream(vehicle, vel_ned, wall_s: float) -> int:
        sent = 0
        end = time.monotonic() + wall_s
        while time.monotonic() < end:
            sent += vehicle.autopilot.send_velocity(
                vehicle.link, vel_ned, vehicle.state.time_boot_ms
            )
            await asyncio.sleep(0.05)  # 20 Hz of wall time
        return sent

    async def run() -> dict:
        network, (vehicle,) = await _connect(port, {1})
        try:
            await vehicle.prepare()
            await vehicle.wait_until(
                lambda s: s.global_position_ok and s.prearm_ok and s.home is not None, 15, "ready"
            )
            lat, lon, _ = vehicle.state.home
            far = [_north_east(lat, lon, 400.0 * k, 0.0) for k in (1, 2)]
            items = [
                takeoff_item(lat, lon, 10.0),
                *(waypoint_item(a, b, 10.0, acceptance_radius_m=2.0) for a, b in far),
                return_to_launch_item(),
            ]
            await upload(vehicle.link, with_home_seq0(items, *vehicle.state.home))
            await vehicle.arm()
            await vehicle.wait_until(lambda s: s.armed, 5, "armed")
            await vehicle.start_mission()
            # flying to the first waypoint (seq 2: home 0, takeoff 1)
            await vehicle.wait_until(
                lambda s: s.mission_seq == 2 and s.rel_alt_m > 9.0, 30, "the first leg"
            )
            seen = {"seq": vehicle.state.mission_seq}
            sent = await stream(vehicle, (0.0, 4.0, 0.0), 0.1)  # ArduPilot needs none first
            await vehicle.autopilot.enter_guided(vehicle.commands)
            sent += await stream(vehicle, (0.0, 4.0, 0.0), 1.0)
            s = vehicle.state
            seen["mode"], seen["vel"], seen["sent"] = s.mode_role, s.vel_ned_mps, sent
            # the setpoints stop: held for GUID_TIMEOUT (3 wall s), then the vehicle brakes
            # and holds, still in GUIDED
            await asyncio.sleep(1.5)
            seen["held_vel"] = vehicle.state.vel_ned_mps
            await asyncio.sleep(2.5)
            seen["after_timeout"] = (vehicle.state.mode_role, vehicle.state.vel_ned_mps)
            # a correction that ends unresumed ends with a stop: the vehicle holds at once,
            # not after GUID_TIMEOUT (still flying east 1.5 wall s after the last setpoint,
            # above); west, back towards the leg it is resumed on below
            await stream(vehicle, (0.0, -4.0, 0.0), 1.0)
            seen["moving"] = vehicle.state.vel_ned_mps
            _brake(vehicle)
            await asyncio.sleep(1.0)
            seen["braked"] = vehicle.state.vel_ned_mps
            seen["reported"] = await vehicle.autopilot.resume_mission(vehicle.commands, seen["seq"])
            await vehicle.wait_until(lambda s: s.mode_role == MISSION, 5, "AUTO again")
            seen["resumed_seq"] = vehicle.state.mission_seq
            # and it flies on to that waypoint, due north
            await vehicle.wait_until(lambda s: s.vel_ned_mps[0] > 3.0, 10, "north again")
            seen["resumed_vel"] = vehicle.state.vel_ned_mps
            await vehicle.return_to_launch()
            return seen
        finally:
            await network.close()

    try:
        seen = asyncio.run(asyncio.wait_for(run(), 120))
    finally:
        rc, _, err = proc.stop()
    assert rc == 0 and "Traceback" not in err
    assert seen["mode"] == GUIDED and seen["sent"] > 10
    vn, ve, _ = seen["vel"]
    assert abs(ve - 4.0) < 0.5 and abs(vn) < 1.0, seen["vel"]  # east at 4 m/s, not north
    assert abs(seen["held_vel"][1] - 4.0) < 0.5, seen["held_vel"]  # GUID_TIMEOUT: still going
    role, vel = seen["after_timeout"]
    assert role == GUIDED and math.hypot(vel[0], vel[1]) < 0.5, seen["after_timeout"]
    assert abs(seen["moving"][1] + 4.0) < 0.5, seen["moving"]
    assert math.hypot(*seen["braked"][:2]) < 0.5, seen["braked"]
    assert seen["reported"] == seen["seq"] == seen["resumed_seq"] == 2
    assert abs(seen["resumed_vel"][1]) < 2.0, seen["resumed_vel"]
