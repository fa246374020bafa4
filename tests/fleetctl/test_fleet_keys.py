"""``fleetctl fleet keys``: the fleet's key made once and installed over MAVLink (SETUP_SIGNING).

Against a real fakevehicle process that keeps installed keys (``--signing-store``): the key is
made owner-only and never printed; each vehicle signs with it afterwards; a second run finds
it in place; after the simulator restarts, the vehicles still sign and a signed ``fleet
status`` sees them ready, while an attacker's unsigned, all-zero "turn signing off"
is refused.
"""

from __future__ import annotations

import json
import socket
import stat
import subprocess
import sys
import time
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mav

from tests.fakevehicle.conftest import FakeVehicleProcess, free_udp_ports
from tests.fleetctl.test_fly_cli import FLEET, HOME


def _fleet_file(tmp_path: Path, port: int, signing: str = "{key_file: fleet.key}") -> Path:
    text = FLEET.read_text().split("\nvehicles:")[0]
    text += (
        "\nvehicles:\n"
        f'  - {{id: uav1, recipe: scout, connection: "udpin://127.0.0.1:{port}"}}\n'
        f'  - {{id: uav2, recipe: heavy, connection: "udpin://127.0.0.1:{port + 1}"}}\n'
    )
    if signing:
        text += f"signing: {signing}\n"
    path = tmp_path / "fleet.yaml"
    path.write_text(text)
    return path


def _fleetctl(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "fleetctl", *args], capture_output=True, text=True, timeout=timeout
    )


def _fake(port: int, store: Path) -> FakeVehicleProcess:
    return FakeVehicleProcess(
        ["--connect", f"udp://127.0.0.1:{port}", "--speedup", "5",
         "--home", f"{HOME[0]},{HOME[1]},0", "--signing-store", str(store)],
        count=2,
    )  # fmt: skip


def _signed_heartbeats(port: int, seconds: float = 2.5) -> set[bool]:
    """Listening on the vehicle's port: for each HEARTBEAT, whether it is signed."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", port))
    sock.settimeout(0.2)
    parser = mav.MAVLink(None)
    parser.robust_parsing = True
    seen: set[bool] = set()
    deadline = time.monotonic() + seconds
    try:
        while time.monotonic() < deadline:
            try:
                data = sock.recv(2048)
            except TimeoutError:
                continue
            for msg in parser.parse_buffer(data) or []:
                if msg.get_type() == "HEARTBEAT":
                    seen.add(bool(bytes(msg.get_msgbuf())[2] & 0x01))
    finally:
        sock.close()
    return seen


def test_fleet_keys_installs_a_key_that_survives_a_restart(tmp_path: Path) -> None:
    port = free_udp_ports(2)
    fleet = _fleet_file(tmp_path, port)
    store = tmp_path / "autopilot-keys.txt"
    fake = _fake(port, store)
    try:
        first = _fleetctl("fleet", "keys", "--fleet", str(fleet))
        assert first.returncode == 0, first.stdout + first.stderr
        key_file = tmp_path / "fleet.key"
        key_hex = key_file.read_text().strip()
        assert len(bytes.fromhex(key_hex)) == 32
        assert stat.S_IMODE(key_file.stat().st_mode) == 0o600
        assert "made a new signing key" in first.stdout
        assert first.stdout.count("installed") == 2, first.stdout
        assert key_hex not in first.stdout + first.stderr
        again = _fleetctl("fleet", "keys", "--fleet", str(fleet))
        assert again.returncode == 0, again.stdout + again.stderr
        assert again.stdout.count("already signing with the key") == 2, again.stdout
        assert key_file.read_text().strip() == key_hex  # never overwritten
    finally:
        fake.stop()
    assert len(store.read_text().splitlines()) == 2
    assert stat.S_IMODE(store.stat().st_mode) == 0o600

    fake = _fake(port, store)  # a restart: the vehicles still hold the key
    try:
        vehicle_port = int(fake.ready_lines[0].split(" -> ")[0].rsplit(":", 1)[1])
        attacker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        enc = mav.MAVLink(None, srcSystem=255, srcComponent=190)
        off = enc.setup_signing_encode(1, 1, [0] * 32, 0)  # "turn signing off", unsigned
        attacker.sendto(bytes(off.pack(enc)), ("127.0.0.1", vehicle_port))
        attacker.close()
        assert _signed_heartbeats(port) == {True}
        status = _fleetctl("fleet", "status", "--fleet", str(fleet), "--json")
        assert status.returncode == 0, status.stdout + status.stderr
        rows = json.loads(status.stdout)["vehicles"]
        assert [r["ready"] for r in rows] == [True, True], rows
    finally:
        _rc, _out, err = fake.stop()
    assert "Traceback" not in err


def test_fleet_keys_without_a_signing_section_is_one_line(tmp_path: Path) -> None:
    fleet = _fleet_file(tmp_path, free_udp_ports(2), signing="")
    proc = _fleetctl("fleet", "keys", "--fleet", str(fleet))
    assert proc.returncode == 2 and "no signing: section" in proc.stderr, proc.stderr
    assert proc.stderr.strip().count("\n") == 0 and "Traceback" not in proc.stderr
