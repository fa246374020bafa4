"""``fleetctl fleet status`` as an operator runs it: subprocess, real sockets, fakevehicles."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import yaml

from tests.fakevehicle.conftest import FakeVehicleProcess, free_udp_ports

ROOT = Path(__file__).resolve().parents[2]
HOME = (50.4501, 30.5234)  # configs/fleet_homogeneous5.yaml


def _small_fleet(path: Path, vehicles: list[dict[str, str]]) -> Path:
    """The homogeneous fleet's home and recipe with only ``vehicles``."""
    fleet = yaml.safe_load((ROOT / "configs" / "fleet_homogeneous5.yaml").read_text())
    fleet["vehicles"] = [{"recipe": "survey", **v} for v in vehicles]
    path.write_text(yaml.safe_dump(fleet, sort_keys=False))
    return path


def _status(*args: str, timeout_s: float = 60.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "fleetctl", "fleet", "status", *args],
        capture_output=True,
        text=True,
        timeout=timeout_s,
    )


def test_sim_fleet_is_ready_with_link_figures(tmp_path: Path) -> None:
    fleet = _small_fleet(
        tmp_path / "fleet.yaml",
        [
            {"id": "quad-px4", "connection": "udpin://127.0.0.1:14541", "autopilot": "px4"},
            {"id": "quad-ap", "connection": "udpin://127.0.0.1:14542", "autopilot": "ardupilot"},
        ],
    )
    run = _status("--sim", "--fleet", str(fleet), "--json")
    assert run.returncode == 0, run.stderr[-2000:]
    status = json.loads(run.stdout)
    assert status["ready"] is True
    rows = status["vehicles"]
    assert [r["vehicle_id"] for r in rows] == ["quad-px4", "quad-ap"]
    assert [r["sysid"] for r in rows] == [1, 2]
    assert [r["autopilot"] for r in rows] == ["px4", "ardupilot"]
    for r in rows:
        assert r["ready"] and r["problems"] == [], r
        assert r["armed"] is False and r["gps_fix_type"] >= 3 and r["battery_pct"] > 90
        assert abs(r["lat_deg"] - HOME[0]) < 1e-3 and abs(r["lon_deg"] - HOME[1]) < 1e-3
        assert 0 < r["rtt_s"] < 0.1 and r["loss"] == 0.0
        assert 0 <= r["heartbeat_age_s"] < 2.5


def test_silent_vehicle_is_a_no_heartbeat_row_and_exit_3(tmp_path: Path) -> None:
    port = free_udp_ports(1)  # nothing sends to it
    fleet = _small_fleet(
        tmp_path / "fleet.yaml", [{"id": "ghost", "connection": f"udpin://127.0.0.1:{port}"}]
    )
    run = _status("--fleet", str(fleet), "--timeout", "1", "--json")
    assert run.returncode == 3, run.stderr[-2000:]
    (row,) = json.loads(run.stdout)["vehicles"]
    assert row["vehicle_id"] == "ghost" and row["sysid"] is None and not row["ready"]
    assert any("no heartbeat" in p for p in row["problems"])


def test_missing_fleet_file_is_one_line_and_exit_2(tmp_path: Path) -> None:
    run = _status("--fleet", str(tmp_path / "nope.yaml"))
    assert run.returncode == 2
    assert run.stdout == ""
    assert run.stderr.startswith("error: ") and run.stderr.strip().count("\n") == 0
    assert "nope.yaml" in run.stderr and "Traceback" not in run.stderr


def test_vehicles_behind_one_port_are_told_apart_by_sysid(tmp_path: Path) -> None:
    """A router setup: two vehicles on one UDP port, the fleet names each one's system id."""
    port = free_udp_ports(1)
    proc = FakeVehicleProcess(
        ["--connect", f"udp://127.0.0.1:{port}", "--same-port", "--speedup", "5"], count=2
    )
    try:
        fleet = _small_fleet(
            tmp_path / "fleet.yaml",
            [
                {"id": "b", "connection": f"udpin://127.0.0.1:{port}", "sysid": 2},
                {"id": "a", "connection": f"udpin://127.0.0.1:{port}", "sysid": 1},
            ],
        )
        run = _status("--fleet", str(fleet), "--json")
    finally:
        proc.stop()
    assert run.returncode == 0, run.stderr[-2000:]
    rows = json.loads(run.stdout)["vehicles"]
    assert [(r["vehicle_id"], r["sysid"], r["ready"]) for r in rows] == [
        ("b", 2, True),
        ("a", 1, True),
    ]
