"""``mission fly --sim --sim-fault``: parsing, and a crash that leaves the others flying."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from fleetctl.sim_faults import SimFault, SimFaultError, parse_sim_fault
from tests.fleetctl.test_fly_cli import FLEET, _fly, _small_area, _truth_coverage, _truth_rows

IDS = ("uav1", "uav2", "uav3")


@pytest.mark.parametrize(
    ("text", "want"),
    [
        ("uav3:crash@0.3", SimFault("uav3", "crash", 0.3)),
        ("uav1:battery@0", SimFault("uav1", "battery", 0.0)),
        (" uav2:linkcut=20@0.5 ", SimFault("uav2", "linkcut", 0.5, 20.0)),
        ("uav2:linkcut=2.5@1", SimFault("uav2", "linkcut", 1.0, 2.5)),
    ],
)
def test_parse(text: str, want: SimFault) -> None:
    assert parse_sim_fault(text, IDS) == want
    assert parse_sim_fault(want.label, IDS) == want


@pytest.mark.parametrize(
    ("text", "reason"),
    [
        ("uav3crash@0.3", "expected VEHICLE:KIND@PROGRESS"),
        ("uav9:crash@0.3", "no vehicle 'uav9' in the fleet (uav1, uav2, uav3)"),
        ("uav1:boom@0.3", "unknown kind 'boom'"),
        ("uav1:linkcut@0.3", "linkcut needs SECONDS"),
        ("uav1:linkcut=-4@0.3", "linkcut needs SECONDS"),
        ("uav1:linkcut=nan@0.3", "linkcut needs SECONDS"),
        ("uav1:crash=3@0.3", "crash takes no value"),
        ("uav1:crash@1.5", "PROGRESS must be a coverage fraction"),
        ("uav1:crash@x", "PROGRESS must be a coverage fraction"),
    ],
)
def test_parse_errors_name_the_flag_and_the_fix(text: str, reason: str) -> None:
    with pytest.raises(SimFaultError) as err:
        parse_sim_fault(text, IDS)
    message = str(err.value)
    assert message.startswith(f"--sim-fault {text!r}: ") and reason in message
    assert "\n" not in message


def _cli(tmp_path: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "fleetctl", "mission", "fly", "--area",
         str(_small_area(tmp_path / "area.geojson")), "--fleet", str(FLEET), "--out",
         str(tmp_path / "out"), *args],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip


@pytest.mark.parametrize(
    ("args", "reason"),
    [
        (("--sim-fault", "uav1:crash@0.3"), "--sim-fault needs --sim"),
        (("--sim", "--sim-fault", "uav1:crash@2"), "PROGRESS must be a coverage fraction"),
        (("--sim", "--sim-fault", "uav9:crash@0.3"), "no vehicle 'uav9' in the fleet"),
    ],
)
def test_bad_sim_fault_is_one_line_exit_2(tmp_path: Path, args: tuple, reason: str) -> None:
    proc = _cli(tmp_path, *args)
    assert proc.returncode == 2, proc.stderr[-2000:]
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and reason in lines[0], lines
    assert not (tmp_path / "out").exists()  # nothing was planned, written or started


@pytest.mark.slow
def test_crash_and_low_battery_are_replanned_in_flight(tmp_path: Path) -> None:
    """uav3 crashes at 30 % coverage and uav2's battery fails at 60 %: each time the others get
    new missions in the air, and the mission still covers the target (ground truth too). At
    5x: the small area's scan lasts a minute and a half (18 wall s: at 10x the faults, fired
    from coverage measured every quarter second on a busy machine, came late, once the others
    had landed), and a crash is known 30 vehicle s (6 wall s) after it."""
    area = _small_area(tmp_path / "area.geojson")
    proc = _fly(tmp_path, "--json", "--sim-fault", "uav3:crash@0.3", "--sim-fault",
                "uav2:battery@0.6", area=area, speedup=5)  # fmt: skip
    stdout, err = proc.communicate(timeout=300)
    assert "Traceback" not in err
    out = tmp_path / "out"
    report = json.loads((out / "report.json").read_text())
    events = [json.loads(line) for line in stdout.splitlines() if line.startswith("{")]
    fired = sorted((e["fault"], e["error"]) for e in events if e["event"] == "sim_fault")
    assert fired == [("uav2:battery@0.6", None), ("uav3:crash@0.3", None)]
    by_id = {v["id"]: v for v in report["vehicles"]}
    assert by_id["uav3"]["lost"] and not by_id["uav3"]["completed"]
    assert any(e.startswith("lost: nothing heard") for e in by_id["uav3"]["events"])
    assert by_id["uav2"]["low_battery"] and not by_id["uav2"]["lost"]
    assert any(e.startswith("low battery (") for e in by_id["uav2"]["events"])
    # two re-plans, each flown by some of the others (new missions swapped in the air)
    causes = sorted(r["cause"] for r in report["replans"])
    assert causes == ["uav2 low battery", "uav3 lost"], report["replans"]
    for replan in report["replans"]:
        assert replan["error"] is None, replan
        # a vehicle that crashed a moment before may be given work: its swap fails, and its
        # work goes on to the others in the next re-plan
        flown = set(replan["vehicles"]) - set(replan["failed"])
        assert flown and not flown & {"uav2", "uav3"}, replan
        assert set(replan["failed"]) <= {"uav3"}, replan
    assert not by_id["uav2"]["completed"]  # sent home with its work left to the others

    def flew_new_mission(v: dict) -> bool:
        return any(e.startswith("new mission after") and "not flown" not in e for e in v["events"])

    swapped = [k for k, v in by_id.items() if flew_new_mission(v)]
    assert swapped and all(by_id[k]["completed"] for k in swapped), swapped
    # The target, 95 %, from telemetry and by ground truth: 97.4 to 99.1 % and 99.0 to
    # 99.8 % over four runs. (Before the re-planner kept a wide vehicle's lane pieces that
    # nobody else covers, and the raster counted what a footprint sweeps in a bend, the
    # telemetry read 89 to 94 %.)
    assert report["status"] == "completed", err[-2000:]
    assert proc.returncode == 0, err[-2000:]
    assert report["coverage"] >= 0.95
    assert _truth_coverage(out, area, FLEET) >= 0.95
    rows = _truth_rows(out)
    assert rows[3][-1]["crashed"] == "1"
    assert all(r[-1]["armed"] == "0" for sysid, r in rows.items() if sysid != 3)
