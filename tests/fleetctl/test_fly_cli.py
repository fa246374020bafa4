"""``fleetctl mission fly --sim`` end to end, as an operator runs it (subprocess, real sockets)."""

from __future__ import annotations

import csv
import json
import math
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink import mavutil

ROOT = Path(__file__).resolve().parents[2]
FLEET = ROOT / "configs" / "fleet_heterogeneous5.yaml"
HOME = (50.4501, 30.5234)


def _small_area(path: Path) -> Path:
    """A 300 m × 220 m rectangle 150 m north-east of the fleet's home."""
    d_lat, d_lon = 1 / 111_132, 1 / (111_132 * math.cos(math.radians(HOME[0])))
    x0, y0 = HOME[1] + 150 * d_lon, HOME[0] + 150 * d_lat
    x1, y1 = x0 + 300 * d_lon, y0 + 220 * d_lat
    ring = [[x0, y0], [x1, y0], [x1, y1], [x0, y1], [x0, y0]]
    path.write_text(json.dumps({"type": "Polygon", "coordinates": [ring]}))
    return path


def _fly(tmp_path: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "fleetctl",
            "mission",
            "fly",
            "--sim",
            "--speedup",
            "20",
            "--area",
            str(_small_area(tmp_path / "area.geojson")),
            "--fleet",
            str(FLEET),
            "--out",
            str(tmp_path / "out"),
            *extra,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _last_truth(out: Path) -> dict[int, dict[str, str]]:
    last: dict[int, dict[str, str]] = {}
    for path in (out / "sim").glob("truth_*.csv"):
        for row in csv.DictReader(path.open()):
            last[int(row["sysid"])] = row
    return last


def _metres(lat: float, lon: float) -> float:
    north = (lat - HOME[0]) * 111_132
    east = (lon - HOME[1]) * 111_132 * math.cos(math.radians(HOME[0]))
    return math.hypot(north, east)


@pytest.mark.slow
def test_fly_sim_completes_and_reports(tmp_path: Path) -> None:
    proc = _fly(tmp_path, "--json")
    out, err = proc.communicate(timeout=240)
    assert proc.returncode == 0, err[-2000:]
    events = [json.loads(line) for line in out.splitlines() if line.startswith("{")]
    assert events[0]["event"] == "preflight" and events[-1]["event"] == "report"
    assert any(e["event"] == "state" for e in events)

    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert report["status"] == "completed"
    assert report["coverage"] >= 0.95
    assert abs(report["mission_time_s"] - report["predicted_mission_time_s"]) <= (
        0.15 * report["predicted_mission_time_s"]
    )
    assert [v["completed"] for v in report["vehicles"]] == [True] * 5
    assert (tmp_path / "out" / "heatmap.png").stat().st_size > 1000

    # every vehicle ends landed and disarmed at home (fakevehicle's ground truth)
    for sysid, row in _last_truth(tmp_path / "out").items():
        assert row["armed"] == "0", sysid
        assert float(row["alt"]) < 0.5 and _metres(float(row["lat"]), float(row["lon"])) < 60

    # the tlogs are standard: pymavlink reads them back
    tlog = mavutil.mavlink_connection(str(tmp_path / "out" / "tlogs" / "uav1.tlog"))
    kinds = set()
    while (msg := tlog.recv_match()) is not None:
        kinds.add(msg.get_type())
    assert {"HEARTBEAT", "GLOBAL_POSITION_INT", "MISSION_ITEM_INT", "COMMAND_ACK"} <= kinds


@pytest.mark.slow
def test_sigint_mid_flight_returns_everyone_and_exits_130(tmp_path: Path) -> None:
    proc = _fly(tmp_path)
    deadline = time.monotonic() + 60
    out = tmp_path / "out"
    while time.monotonic() < deadline and not list((out / "tlogs").glob("*.tlog")):
        time.sleep(0.2)
    time.sleep(4.0)  # in the air by now (80 simulated s)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=240)
    assert proc.returncode == 130, err[-2000:]
    assert "Traceback" not in err
    report = json.loads((out / "report.json").read_text())
    assert report["status"] == "interrupted"
    assert not all(v["completed"] for v in report["vehicles"])
    for sysid, row in _last_truth(out).items():
        assert row["armed"] == "0", sysid
        assert _metres(float(row["lat"]), float(row["lon"])) < 60, sysid


@pytest.mark.slow
def test_sigint_before_takeoff_flies_nothing(tmp_path: Path) -> None:
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "fleetctl",
            "mission",
            "fly",
            "--sim",
            "--area",
            str(_small_area(tmp_path / "area.geojson")),
            "--fleet",
            str(FLEET),
            "--out",
            str(tmp_path / "out"),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not list((tmp_path / "out" / "sim").glob("*.yaml")):
        time.sleep(0.05)  # the simulators are starting; preflight follows (GPS takes 3 s at 1x)
    time.sleep(0.5)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err[-2000:]
    assert "Traceback" not in err and "nothing was flown" in out + err
    assert not (tmp_path / "out" / "report.json").exists()


def test_fly_refuses_bad_input_in_one_line(tmp_path: Path) -> None:
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "fleetctl",
            "mission",
            "fly",
            "--area",
            str(tmp_path / "nope.json"),
            "--fleet",
            str(FLEET),
            "--out",
            str(tmp_path / "o"),
            "--speedup",
            "5",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert run.returncode == 2
    assert run.stderr.strip().count("\n") == 0 and "--sim" in run.stderr
