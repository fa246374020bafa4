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
from shapely import LineString, unary_union

from mission.area import build_area, parse_geojson_polygons
from mission.recipes import parse_fleet

ROOT = Path(__file__).resolve().parents[2]
FLEET = ROOT / "configs" / "fleet_heterogeneous5.yaml"
PENTAGON = ROOT / "configs" / "pentagon.geojson"
HOME = (50.4501, 30.5234)


def _small_area(path: Path, east_m: float = 300.0, north_m: float = 220.0) -> Path:
    """A 300 m × 220 m rectangle (or ``east_m`` × ``north_m``) 150 m north-east of the fleet's
    home."""
    d_lat, d_lon = 1 / 111_132, 1 / (111_132 * math.cos(math.radians(HOME[0])))
    x0, y0 = HOME[1] + 150 * d_lon, HOME[0] + 150 * d_lat
    x1, y1 = x0 + east_m * d_lon, y0 + north_m * d_lat
    ring = [[x0, y0], [x1, y0], [x1, y1], [x0, y1], [x0, y0]]
    path.write_text(json.dumps({"type": "Polygon", "coordinates": [ring]}))
    return path


def _fleet_of(path: Path, *ids: str, extra: str = "") -> Path:
    """The heterogeneous fleet file with only the vehicles ``ids`` (and ``extra`` lines)."""
    lines = FLEET.read_text().splitlines(True)
    kept = [ln for ln in lines if "{id: uav" not in ln or any(f"id: {i}," in ln for i in ids)]
    path.write_text("".join(kept) + extra)
    return path


def _fly(
    tmp_path: Path,
    *extra: str,
    area: Path | None = None,
    fleet: Path = FLEET,
    speedup: float = 20.0,
) -> subprocess.Popen:
    if area is None:
        area = _small_area(tmp_path / "area.geojson")
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "fleetctl",
            "mission",
            "fly",
            "--sim",
            "--speedup",
            f"{speedup:g}",
            "--area",
            str(area),
            "--fleet",
            str(fleet),
            "--out",
            str(tmp_path / "out"),
            *extra,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _fakevehicles_of(tmp_path: Path) -> list[int]:
    """Running fakevehicle processes whose command line names ``tmp_path``."""
    pids = []
    for proc in Path("/proc").iterdir():
        try:
            cmd = (proc / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        if "fakevehicle" in cmd and str(tmp_path) in cmd:
            pids.append(int(proc.name))
    return pids


def _truth_rows(out: Path) -> dict[int, list[dict[str, str]]]:
    rows: dict[int, list[dict[str, str]]] = {}
    for path in (out / "sim").glob("truth_*.csv"):
        for row in csv.DictReader(path.open()):
            rows.setdefault(int(row["sysid"]), []).append(row)
    return rows


def _truth_coverage(out: Path, area_path: Path, fleet_path: Path) -> float:
    """Share of the area under some camera footprint in fakevehicle's ground truth: each
    vehicle's true track while at its mission altitude (the camera looks straight down),
    swept by its scan width. Computed in the planner's local frame (metres)."""
    fleet = parse_fleet(fleet_path.read_text(), "fleet")
    area = build_area(
        parse_geojson_polygons(area_path.read_text(), "area"), reference_lonlat=fleet.home_lonlat
    )
    swept = []
    for sysid, rows in _truth_rows(out).items():
        spec = fleet.vehicles[sysid - 1]  # --sim numbers the fleet 1..N in order
        alt = spec.altitude_or(fleet.altitude_m)
        run: list[tuple[float, float]] = []
        for row in [*rows, None]:
            at_altitude = row is not None and abs(float(row["alt"]) - fleet.home_alt_m - alt) < 3
            if at_altitude:
                e, n = area.frame.to_en(float(row["lon"]), float(row["lat"]))
                run.append((float(e), float(n)))
            elif len(run) > 1:
                swept.append(LineString(run).buffer(spec.scan_width_m / 2, cap_style="flat"))
                run = []
            else:
                run = []
    return unary_union(swept).intersection(area.scan_en).area / area.scan_en.area


def _check_acceptance(
    tmp_path: Path, proc: subprocess.Popen, area: Path, fleet: Path
) -> tuple[dict, list[dict]]:
    """The issue's acceptance criteria for a completed ``mission fly --sim --json``; the
    report and the JSON events."""
    stdout, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err[-2000:]
    out = tmp_path / "out"
    report = json.loads((out / "report.json").read_text())
    assert report["status"] == "completed"
    assert [v["completed"] for v in report["vehicles"]] == [True] * 5
    assert report["coverage"] >= 0.95  # measured from telemetry
    assert _truth_coverage(out, area, fleet) >= 0.95  # and from the simulators' ground truth
    predicted = report["predicted_mission_time_s"]
    assert abs(report["mission_time_s"] - predicted) <= 0.15 * predicted, report
    # every vehicle ends landed and disarmed at home (where it took off: a few metres apart)
    for sysid, rows in _truth_rows(out).items():
        first, last = rows[0], rows[-1]
        assert last["armed"] == "0" and float(last["alt"]) < 0.5, sysid
        dist = _metres(float(last["lat"]), float(last["lon"])) - _metres(
            float(first["lat"]), float(first["lon"])
        )
        assert abs(dist) < 10, (sysid, dist)
    events = [json.loads(line) for line in stdout.splitlines() if line.startswith("{")]
    assert events[0]["event"] == "preflight" and events[-1]["event"] == "report"
    # the live view's coverage, measured from telemetry during the flight, grows to the target
    live = [e["coverage"] for e in events if e["event"] == "state" and e["coverage"] is not None]
    assert live and live == sorted(live) and max(live) >= 0.9, live[-5:]
    home_item = 1 if "ardupilot" in fleet.name else 0  # ArduPilot's seq 0 is home
    for vehicle in report["vehicles"]:
        # reached or passed; on a lossy link the last item's one MISSION_ITEM_REACHED may be lost
        assert vehicle["items"] - home_item - 1 <= vehicle["items_reached"]
        assert vehicle["items_reached"] <= vehicle["items"] - home_item
    return report, events


@pytest.mark.slow
def test_acceptance_px4_pentagon_five_heterogeneous(tmp_path: Path) -> None:
    proc = _fly(tmp_path, "--json", area=PENTAGON)
    _check_acceptance(tmp_path, proc, PENTAGON, FLEET)
    assert (tmp_path / "out" / "heatmap.png").stat().st_size > 1000
    # the tlogs are standard: pymavlink reads them back
    tlog = mavutil.mavlink_connection(str(tmp_path / "out" / "tlogs" / "uav1.tlog"))
    kinds = set()
    while (msg := tlog.recv_match()) is not None:
        kinds.add(msg.get_type())
    assert {"HEARTBEAT", "GLOBAL_POSITION_INT", "MISSION_ITEM_INT", "COMMAND_ACK"} <= kinds


@pytest.mark.slow
def test_acceptance_ardupilot_pentagon_with_ten_percent_loss(tmp_path: Path) -> None:
    """ArduPilot profile (streams off until asked, home at seq 0, MISSION_START), 10 % of the
    packets lost both ways on every link: it completes, and the retransmissions are counted."""
    fleet = tmp_path / "fleet_ardupilot.yaml"
    fleet.write_text(
        FLEET.read_text().replace("connection:", "autopilot: ardupilot, connection:"),
        encoding="utf-8",
    )
    proc = _fly(tmp_path, "--json", "--sim-loss", "0.1", area=PENTAGON, fleet=fleet)
    report, events = _check_acceptance(tmp_path, proc, PENTAGON, fleet)
    assert report["retransmissions"] > 0
    assert sum(v["retransmissions"] for v in report["vehicles"]) == report["retransmissions"]
    assert [r["autopilot"] for r in events[0]["rows"]] == ["ardupilot"] * 5


def _metres(lat: float, lon: float) -> float:
    north = (lat - HOME[0]) * 111_132
    east = (lon - HOME[1]) * 111_132 * math.cos(math.radians(HOME[0]))
    return math.hypot(north, east)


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
    for sysid, rows in _truth_rows(out).items():
        row = rows[-1]
        assert row["armed"] == "0", sysid
        assert _metres(float(row["lat"]), float(row["lon"])) < 60, sysid


@pytest.mark.slow
@pytest.mark.parametrize(
    ("artifact", "when", "extra"),
    [
        ("sim/*.yaml", "while planning", ()),
        # half a second each way: preflight and the uploads take seconds, not a few tenths
        ("tlogs/*.tlog", "before takeoff", ("--sim-link", "latency=0.5")),
    ],
)
def test_sigint_before_takeoff_flies_nothing(
    tmp_path: Path, artifact: str, when: str, extra: tuple[str, ...]
) -> None:
    """Ctrl-C while the plan is made (the simulators booting meanwhile: their config is
    written) or in preflight (the links are up: their tlogs are open): nothing flies, the
    simulators stop, exit 130."""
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
            *extra,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not list((tmp_path / "out").glob(artifact)):
        time.sleep(0.05)  # (preflight waits for the GPS fix: 3 s at 1x)
    time.sleep(0.3)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err[-2000:]
    assert "Traceback" not in err and f"interrupted {when}: nothing was flown" in out + err
    assert not (tmp_path / "out" / "report.json").exists()
    time.sleep(0.5)
    assert not _fakevehicles_of(tmp_path), "a simulator outlived the command"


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
