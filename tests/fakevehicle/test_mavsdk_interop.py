"""Acceptance: the real MAVSDK (``mavsdk`` 4.x wheel, C++ core) flies fakevehicle, both stacks.

Connect; health ok (global position, home, armable); upload a 20-item mission and download it
back identical; arm; take off; start the mission and watch progress to completion; offboard
velocity control moves the vehicle as commanded; return to launch; landed and disarmed; the
ground-truth log agrees with the telemetry MAVSDK saw. ArduCopter streams nothing until asked,
so on that stack the test asks through MAVSDK's ``set_rate_*`` (SET_MESSAGE_INTERVAL), as a
ground station must with a real ArduPilot.
"""

from __future__ import annotations

import asyncio
import csv
import math
import time
from pathlib import Path

import pytest
from mavsdk import Autopilot
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.mission_raw import MissionItem, MissionRawAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw
from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState, TelemetryAsync

from tests.fakevehicle.conftest import FakeVehicleProcess, free_udp_ports

pytestmark = pytest.mark.slow

SPEEDUP = 10
HOME = (47.397742, 8.545594, 488.0)
M_PER_DEG_LAT = 111_132.0


def _lawnmower(count: int, first_seq: int, frame: int) -> list[MissionItem]:
    """``count`` waypoints of a zigzag north of home, 15 m above home, from ``first_seq``."""
    lat0, lon0, _ = HOME
    m_per_deg_lon = M_PER_DEG_LAT * math.cos(math.radians(lat0))
    items = []
    for k in range(count):
        north = 10.0 + 8.0 * (k // 2)
        east = 25.0 if (k // 2) % 2 == (k % 2) else 0.0
        lat = lat0 + north / M_PER_DEG_LAT
        lon = lon0 + east / m_per_deg_lon
        seq = first_seq + k
        items.append(
            MissionItem(
                seq,
                frame,
                16,
                1 if seq == 0 else 0,
                1,
                0.0,
                0.0,
                0.0,
                float("nan"),
                round(lat * 1e7),
                round(lon * 1e7),
                15.0,
                0,
            )
        )
    return items


def _mission(autopilot: str) -> list[MissionItem]:
    if autopilot == "px4":
        return _lawnmower(20, 0, 6)  # GLOBAL_RELATIVE_ALT_INT
    lat, lon, alt = HOME
    home = MissionItem(
        0, 0, 16, 1, 1, 0.0, 0.0, 0.0, 0.0, round(lat * 1e7), round(lon * 1e7), alt, 0
    )
    return [home, *_lawnmower(19, 1, 3)]  # ArduPilot: seq 0 is home; it stores frame 3


def _same(a: MissionItem, b: MissionItem, autopilot: str) -> bool:
    def fields(m: MissionItem) -> tuple:
        params = tuple(
            0.0 if math.isnan(p) else round(p, 4) for p in (m.param1, m.param2, m.param3, m.param4)
        )
        current = m.current if autopilot == "px4" else 0  # ArduPilot downloads current=0
        return (
            m.seq,
            m.frame,
            m.command,
            current,
            m.autocontinue,
            params,
            m.x,
            m.y,
            round(m.z, 2),
            m.mission_type,
        )

    return fields(a) == fields(b)


async def _until(predicate, timeout_s: float, what: str, poll_s: float = 0.1):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = await predicate()
        if value:
            return value
        await asyncio.sleep(poll_s)
    pytest.fail(f"timed out after {timeout_s} s waiting for {what}")


async def _fly(autopilot: str, truth_path: Path) -> dict:
    port = free_udp_ports(1)
    proc = FakeVehicleProcess(
        [
            "--autopilot",
            autopilot,
            "--connect",
            f"udp://127.0.0.1:{port}",
            "--speedup",
            str(SPEEDUP),
            "--truth-log",
            str(truth_path),
            "--home",
            ",".join(str(x) for x in HOME),
        ]
    )
    mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    seen: dict = {}
    try:
        await mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await mavsdk.first_autopilot(timeout_s=10.0)
        assert system is not None, "MAVSDK found no autopilot"
        tel, action = TelemetryAsync(system), ActionAsync(system)
        mission, offboard = MissionRawAsync(system), OffboardAsync(system)
        seen["autopilot_type"] = await system.autopilot_type()
        if autopilot == "ardupilot":
            await tel.set_rate_position(5.0)
            await tel.set_rate_health(2.0)
            await tel.set_rate_in_air(2.0)
            await tel.set_rate_home(1.0)

        async def healthy():
            h = await tel.health()
            return h.is_global_position_ok and h.is_home_position_ok and h.is_armable

        await _until(healthy, 15.0, "health ok (global position, home, armable)")
        home = await tel.home()
        assert abs(home.latitude_deg - HOME[0]) < 1e-5 and abs(home.longitude_deg - HOME[1]) < 1e-5

        items = _mission(autopilot)
        await mission.upload_mission(items)
        back = await mission.download_mission()
        assert len(back) == len(items) == 20
        diffs = [(a, b) for a, b in zip(items, back, strict=True) if not _same(a, b, autopilot)]
        assert not diffs, f"download differs from upload: {diffs[:2]}"

        await action.set_takeoff_altitude(10.0)
        await action.arm()
        await _until(tel.armed, 5.0, "armed")
        await action.takeoff()

        async def climbed():
            return (await tel.position()).relative_altitude_m > 9.0 and await tel.in_air()

        await _until(climbed, 30.0, "takeoff to 10 m")

        await mission.start_mission()
        progress_seen = []

        async def finished():
            p = await mission.mission_progress()
            if not progress_seen or progress_seen[-1] != p.current:
                progress_seen.append(p.current)
            return await mission.is_mission_finished()

        await _until(finished, 90.0, "mission finished")
        final = await mission.mission_progress()
        assert final.current == final.total == 20
        assert progress_seen == sorted(progress_seen), f"progress went backwards: {progress_seen}"
        assert len(set(progress_seen)) >= 10, f"progress seen too coarsely: {progress_seen}"
        pos = await tel.position()
        last = items[-1]
        north_err = (pos.latitude_deg - last.x / 1e7) * M_PER_DEG_LAT
        assert abs(north_err) < 5.0 and abs(pos.relative_altitude_m - 15.0) < 2.0

        # offboard: 4 m/s east for 1.5 wall s = 15 simulated s
        start = await tel.position()
        await offboard.set_velocity_ned(VelocityNedYaw(0.0, 4.0, 0.0, 90.0))
        await offboard.start()
        await _until(lambda: _is_mode(tel, FlightMode.OFFBOARD), 3.0, "flight mode OFFBOARD")
        await asyncio.sleep(1.5)
        moved = await tel.position()
        await offboard.stop()
        m_per_deg_lon = M_PER_DEG_LAT * math.cos(math.radians(HOME[0]))
        east = (moved.longitude_deg - start.longitude_deg) * m_per_deg_lon
        north = (moved.latitude_deg - start.latitude_deg) * M_PER_DEG_LAT
        seen["offboard_east_m"] = east
        assert 30.0 < east < 90.0, f"offboard east velocity moved {east:.1f} m"
        assert abs(north) < 5.0, f"offboard drifted {north:.1f} m north"

        await action.return_to_launch()

        async def landed_and_disarmed():
            return not await tel.armed() and await tel.landed_state() == LandedState.ON_GROUND

        await _until(landed_and_disarmed, 60.0, "landed and disarmed after RTL")
        end = await tel.position()
        seen["end"] = (end.latitude_deg, end.longitude_deg, end.relative_altitude_m)
        assert abs(end.relative_altitude_m) < 0.5
        assert abs(end.latitude_deg - HOME[0]) * M_PER_DEG_LAT < 3.0
        assert abs(end.longitude_deg - HOME[1]) * m_per_deg_lon < 3.0
    finally:
        mavsdk.destroy()
        rc, _, err = proc.stop()
    assert rc == 0 and "Traceback" not in err, err
    return seen


async def _is_mode(tel: TelemetryAsync, mode: FlightMode) -> bool:
    return await tel.flight_mode() == mode


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_mavsdk_flies_fakevehicle(autopilot: str, tmp_path: Path) -> None:
    truth_path = tmp_path / "truth.csv"
    seen = asyncio.run(asyncio.wait_for(_fly(autopilot, truth_path), timeout=240))
    assert seen["autopilot_type"] == (Autopilot.PX4 if autopilot == "px4" else Autopilot.ARDUPILOT)

    # ground truth agrees with what MAVSDK saw at the end (no GPS noise configured)
    rows = list(csv.DictReader(truth_path.open()))
    assert len(rows) > 100
    last = rows[-1]
    lat, _, rel = seen["end"]
    assert abs(float(last["lat"]) - lat) * M_PER_DEG_LAT < 0.5
    assert abs(float(last["alt"]) - HOME[2] - rel) < 0.5
    assert last["armed"] == "0"
    times = [float(r["t"]) for r in rows]
    rate = (len(times) - 1) / (times[-1] - times[0])
    assert rate >= 9.5, f"truth log at {rate:.1f} Hz simulated"
