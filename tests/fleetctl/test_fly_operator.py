"""The operator's decisions during ``mission fly``: arming refused, and Ctrl-C at a terminal.

Real fakevehicle processes and real sockets. Arming refusals come from fakevehicle's hardware
safety switch (``safety_on``): its SYS_STATUS health stays good, so preflight passes and only
the ARM command is refused, with the stack's own STATUSTEXT.
"""

from __future__ import annotations

import asyncio
import dataclasses
import io
import json
import os
import pty
import select
import sys
import time
from pathlib import Path

import pytest
from rich.console import Console

from fleetctl.fly import EXIT_INTERRUPTED, EXIT_PREFLIGHT, fly_mission
from mission.area import build_area, parse_geojson_polygons
from mission.model import Plan
from mission.plan import plan
from mission.recipes import parse_fleet
from tests.fleetctl.test_fly_cli import FLEET, _metres, _small_area, _truth_rows


def _three_vehicle_plan(tmp_path: Path, autopilot: str) -> tuple[Plan, object]:
    fleet = parse_fleet(FLEET.read_text(), "hetero5")
    fleet = dataclasses.replace(
        fleet,
        vehicles=tuple(dataclasses.replace(v, autopilot=autopilot) for v in fleet.vehicles[:3]),
    )
    area_path = _small_area(tmp_path / "area.geojson")
    area = build_area(
        parse_geojson_polygons(area_path.read_text(), "small"), reference_lonlat=fleet.home_lonlat
    )
    return plan(area, fleet), area


def _fly(tmp_path: Path, autopilot: str, policy: str) -> tuple[int, str, Plan]:
    the_plan, area = _three_vehicle_plan(tmp_path, autopilot)

    def replan(excluded: frozenset[str]) -> Plan:
        fleet = dataclasses.replace(
            the_plan.fleet,
            vehicles=tuple(v for v in the_plan.fleet.vehicles if v.id not in excluded),
        )
        return plan(area, fleet)  # type: ignore[arg-type]

    text = io.StringIO()
    code = asyncio.run(
        fly_mission(
            the_plan,
            tmp_path / "out",
            sim=True,
            speedup=20,
            target_coverage=0.95,
            console=Console(file=text, width=200),
            if_arm_refused=policy,
            replan=replan,
            sim_per_vehicle={"uav2": {"safety_on": True}},
        )
    )
    return code, text.getvalue(), the_plan


@pytest.mark.slow
def test_arm_refused_fly_without_it_replans_and_completes(tmp_path: Path) -> None:
    code, text, _ = _fly(tmp_path, "px4", "fly")
    assert code == 0, text
    assert "uav2 refused to arm" in text and "Press safety button first" in text
    assert "re-planning without uav2" in text
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert report["status"] == "completed"
    assert list(report["excluded_vehicles"]) == ["uav2"]
    assert "safety" in report["excluded_vehicles"]["uav2"]
    assert [v["id"] for v in report["vehicles"]] == ["uav1", "uav3"]
    assert all(v["completed"] for v in report["vehicles"])
    assert report["coverage"] >= 0.95  # the two others covered uav2's share too
    truth = _truth_rows(tmp_path / "out")
    assert all(row["armed"] == "0" for row in truth[2])  # uav2 never armed
    assert max(float(row["alt"]) for row in truth[1]) > 30  # the others flew


@pytest.mark.slow
def test_arm_refused_abort_flies_nothing(tmp_path: Path) -> None:
    code, text, _ = _fly(tmp_path, "ardupilot", "abort")
    assert code == EXIT_PREFLIGHT, text
    assert "uav2 refused to arm: Arm: Hardware safety switch" in text
    assert "nothing was flown" in text
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert report["status"] == "aborted" and report["excluded_vehicles"] == {}
    for sysid, rows in _truth_rows(tmp_path / "out").items():
        assert max(float(row["alt"]) for row in rows) < 1.0, sysid  # nobody left the ground
        assert rows[-1]["armed"] == "0", sysid  # and the armed ones were disarmed again


class _Terminal:
    """``fleetctl`` on a pseudo-terminal: what it prints, and keys typed at it."""

    def __init__(self, args: list[str]) -> None:
        self.pid, self.fd = pty.fork()
        if self.pid == 0:  # the child: fleetctl with the pty as its controlling terminal
            os.execv(sys.executable, [sys.executable, "-m", "fleetctl", *args])
        self.output = ""

    def read(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while (left := deadline - time.monotonic()) > 0:
            ready, _, _ = select.select([self.fd], [], [], left)
            if not ready:
                continue
            try:
                data = os.read(self.fd, 65536)
            except OSError:  # the child exited and closed the terminal
                return
            if not data:
                return
            self.output += data.decode(errors="replace")

    def wait_for(self, text: str, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while text not in self.output and time.monotonic() < deadline:
            self.read(0.2)
        assert text in self.output, self.output[-3000:]

    def type(self, keys: bytes) -> None:
        os.write(self.fd, keys)

    def exit_code(self, timeout_s: float) -> int:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.read(0.2)
            pid, status = os.waitpid(self.pid, os.WNOHANG)
            if pid:
                return os.waitstatus_to_exitcode(status)
        os.kill(self.pid, 9)
        raise AssertionError(f"fleetctl did not exit: {self.output[-3000:]}")


@pytest.mark.slow
def test_ctrl_c_at_a_terminal_asks_keep_then_land_all(tmp_path: Path) -> None:
    out = tmp_path / "out"
    term = _Terminal(
        [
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
            str(out),
        ]
    )
    term.wait_for("mission fly ·", 90)  # the live view: the flight has started
    term.wait_for("MISS", 60)  # a mission mode in the table: the missions are flying
    term.read(2.0)  # in the air by now (40 simulated s), on the way to the area
    term.type(b"\x03")  # Ctrl-C: the terminal sends SIGINT to fleetctl
    term.wait_for("the vehicles are still flying", 10)
    term.type(b"k\n")  # keep flying
    term.read(0.5)
    term.type(b"\x03")
    term.wait_for("land all where they are", 10)
    term.output = ""
    term.type(b"land\n")
    assert term.exit_code(120) == EXIT_INTERRUPTED
    assert "sent land" in term.output
    report = json.loads((out / "report.json").read_text())
    assert report["status"] == "interrupted"
    events = report["vehicles"][0]["events"]
    assert "operator after Ctrl-C: keep flying" in events
    assert "operator after Ctrl-C: land all where they are" in events
    far = 0
    for sysid, rows in _truth_rows(out).items():
        last = rows[-1]
        assert last["armed"] == "0" and float(last["alt"]) < 0.5, sysid  # landed, disarmed
        far += _metres(float(last["lat"]), float(last["lon"])) > 60
    assert far >= 1  # landed where they were, not at home
