"""MAVLink 2 signing on fleetctl's side (``fleetctl.signing``), against signing fakevehicles.

fleetctl signs what it sends (the signing vehicles obey it: they refuse anything else) and
drops what comes in unsigned, wrongly signed or replayed: a spoofer on its port can neither
invent a vehicle nor move a real one. The fleet file's ``signing:`` names the key's file or
environment variable; a bad one is a one-line error before anything flies.
"""

from __future__ import annotations

import asyncio
import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from fleetctl.link import MavNetwork
from fleetctl.signing import SigningError, fleet_key
from fleetctl.vehicle import Vehicle
from mission.recipes import parse_fleet
from tests.fakevehicle.conftest import FakeVehicleProcess, free_udp_ports
from tests.fleetctl.test_fly_cli import FLEET, _fleet_of, _small_area
from tests.fleetctl.test_vehicle_link import _fly_and_return


def _frame(msg: mav.MAVLink_message, sysid: int, key: bytes | None = None) -> bytes:
    enc = mav.MAVLink(None, srcSystem=sysid, srcComponent=1)
    if key is not None:
        enc.signing.secret_key, enc.signing.sign_outgoing = key, True
    return bytes(msg.pack(enc))


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_signed_link_flies_and_drops_what_a_spoofer_sends(tmp_path: Path, autopilot: str) -> None:
    key = os.urandom(32)
    (tmp_path / "fleet.key").write_bytes(key)
    port = free_udp_ports(1)
    proc = FakeVehicleProcess(
        ["--connect", f"udp://127.0.0.1:{port}", "--autopilot", autopilot, "--speedup", "10",
         "--signing-key", str(tmp_path / "fleet.key")],
    )  # fmt: skip

    async def run() -> None:
        network = MavNetwork(signing_key=key)
        await network.open(f"udpin://127.0.0.1:{port}")
        spoofer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            assert not await network.wait_for_vehicles({1}, 10.0)
            vehicle = Vehicle.attach(network.vehicles[1])
            # a vehicle that does not exist, unsigned and with a key of its own; the real
            # vehicle's position, unsigned
            beat = mav.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3)
            spoofer.sendto(_frame(beat, 9), ("127.0.0.1", port))
            spoofer.sendto(_frame(beat, 9, os.urandom(32)), ("127.0.0.1", port))
            fake_position = mav.MAVLink_global_position_int_message(
                1, 10_000_000, 20_000_000, 500_000, 12_000, 0, 0, 0, 0
            )
            for _ in range(5):
                spoofer.sendto(_frame(fake_position, 1), ("127.0.0.1", port))
            await _fly_and_return(vehicle)  # every command signed, or it would be refused
            assert 9 not in network.vehicles
            assert network.unsigned_dropped[9] == 2 and network.unsigned_dropped[1] >= 5
            assert abs(vehicle.state.lat_deg - 1.0) > 10.0  # never moved to the fake position
            assert network.verifier is not None
            assert network.verifier.dropped["bad signature"] >= 1
        finally:
            spoofer.close()
            await network.close()

    try:
        asyncio.run(run())
    finally:
        _rc, _out, err = proc.stop()
        assert "Traceback" not in err


@pytest.mark.slow
def test_mission_fly_with_a_signing_fleet_from_the_environment(tmp_path: Path) -> None:
    """``signing: {key_env: NAME}``: fleetctl and its simulators sign with that key; the
    small-area mission of two vehicles completes (unsigned, their commands would be refused)."""
    fleet = _fleet_of(
        tmp_path / "fleet.yaml", "uav4", "uav5", extra="\nsigning: {key_env: TEST_FLEET_KEY}\n"
    )
    area = _small_area(tmp_path / "area.geojson", east_m=180.0, north_m=120.0)
    env = {**os.environ, "TEST_FLEET_KEY": os.urandom(32).hex()}
    proc = subprocess.run(
        [sys.executable, "-m", "fleetctl", "mission", "fly", "--sim", "--speedup", "20",
         "--area", str(area), "--fleet", str(fleet), "--out", str(tmp_path / "out")],
        capture_output=True, text=True, timeout=300, env=env,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert env["TEST_FLEET_KEY"] not in proc.stdout + proc.stderr  # never printed
    assert "completed: coverage" in proc.stdout


@pytest.mark.parametrize(
    ("signing", "env", "reason"),
    [
        ("{key_file: missing.key}", {}, "signing.key_file: cannot read"),
        ("{key_file: short.key}", {}, "holds no 32-byte key"),
        ("{key_env: NO_SUCH_KEY_VAR}", {}, "signing.key_env: NO_SUCH_KEY_VAR is not set"),
        ("{key_env: BAD_KEY_VAR}", {"BAD_KEY_VAR": "xyz"}, "is not 64 hex digits"),
    ],
)
def test_a_fleet_key_that_cannot_be_had_is_one_line(
    tmp_path: Path, signing: str, env: dict[str, str], reason: str, monkeypatch
) -> None:
    (tmp_path / "short.key").write_bytes(b"abc")
    path = tmp_path / "fleet.yaml"
    path.write_text(FLEET.read_text() + f"\nsigning: {signing}\n")
    for name, value in env.items():
        monkeypatch.setenv(name, value)
    fleet = parse_fleet(path.read_text(), str(path))
    with pytest.raises(SigningError) as err:
        fleet_key(fleet)
    assert reason in str(err.value) and "\n" not in str(err.value)
    # and from the command line: exit 2 before anything is planned
    proc = subprocess.run(
        [sys.executable, "-m", "fleetctl", "mission", "fly", "--sim", "--area",
         str(_small_area(tmp_path / "area.geojson")), "--fleet", str(path), "--out",
         str(tmp_path / "out")],
        capture_output=True, text=True, timeout=60, env={**os.environ, **env},
    )  # fmt: skip
    assert proc.returncode == 2 and reason in proc.stderr, proc.stderr
    assert proc.stderr.strip().count("\n") == 0 and not (tmp_path / "out").exists()


def test_fleet_status_of_a_signing_fleet_sees_every_vehicle_ready(tmp_path: Path) -> None:
    """``fleet status --sim`` signs too (the signing simulators answer nothing unsigned)."""
    (tmp_path / "fleet.key").write_text(os.urandom(32).hex())
    fleet = tmp_path / "fleet.yaml"
    fleet.write_text(FLEET.read_text() + "\nsigning: {key_file: fleet.key}\n")
    proc = subprocess.run(
        [sys.executable, "-m", "fleetctl", "fleet", "status", "--sim", "--fleet", str(fleet),
         "--json"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    rows = json.loads(proc.stdout)["vehicles"]
    assert len(rows) == 5 and all(r["ready"] for r in rows), rows
