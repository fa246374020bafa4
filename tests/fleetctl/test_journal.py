"""The mission journal (``fleetctl.journal``): what is written is there after a kill -9."""

from __future__ import annotations

import math
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from fleetctl.journal import (
    COMMIT_S,
    Journal,
    JournalError,
    read_journal,
    route_from_json,
    route_to_json,
)
from fleetctl.mission_items import change_speed_item, return_to_launch_item, waypoint_item
from mission.model import LegKind, Route

ROUTE = Route(
    points_en=np.array([[0.0, 0.0], [100.0, 0.0], [100.0, 30.0], [0.0, 0.0]]),
    kinds=(LegKind("transit"), LegKind("lane"), LegKind("transit")),
    scanning=np.array([False, True, False]),
    strip_index=np.array([-1, 0, -1]),
    t_start_s=np.array([0.0, 10.0, 20.0]),
    t_end_s=np.array([10.0, 20.0, 32.5]),
    speeds_mps=np.array([12.0, 8.0, 12.0]),
)


def test_route_round_trip() -> None:
    back = route_from_json(route_to_json(ROUTE))
    assert back.kinds == ROUTE.kinds
    for name in ("points_en", "scanning", "strip_index", "t_start_s", "t_end_s", "speeds_mps"):
        assert np.array_equal(getattr(back, name), getattr(ROUTE, name)), name


def test_rows_written_before_a_kill_9_are_read_back(tmp_path: Path) -> None:
    """A process writes a mission, samples, events with flags, a record, then waits a commit
    period and kills itself with SIGKILL (no close, no flush): every row is read back, NaN and
    the mission items' fields intact."""
    path = tmp_path / "journal.sqlite"
    script = textwrap.dedent(
        f"""
        import math, os, signal, sys, time
        sys.path.insert(0, {str(Path(__file__).resolve().parents[2])!r})
        from fleetctl.journal import Journal
        from fleetctl.mission_items import change_speed_item, return_to_launch_item, waypoint_item
        from tests.fleetctl.test_journal import ROUTE
        j = Journal({str(path)!r})
        j.inputs({{"area_text": "{{}}", "options": "{{\\"sim\\": true}}"}})
        items = [change_speed_item(8.0), waypoint_item(50.45, 30.52, 40.0, acceptance_radius_m=2.0),
                 return_to_launch_item()]
        j.mission("uav1", 0, items, ROUTE, 0)
        for k in range(500):
            j.sample("uav1", (10.0 + 0.2 * k, 50.45, 30.52 + k * 1e-6, 40.0, 1, 0))
        j.event("uav1", "armed", {{"lost": False, "lost_at_s": math.nan}})
        j.event("uav1", "lost: nothing heard for 5.0 wall s", {{"lost": True, "lost_at_s": 42.5}})
        j.record("replan", {{"cause": "uav1 lost", "planning_s": math.nan}})
        time.sleep({COMMIT_S * 3})
        os.kill(os.getpid(), signal.SIGKILL)
        """
    )
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert proc.returncode == -9, proc.stderr
    j = read_journal(tmp_path)  # the directory holding it
    assert j.inputs == {"area_text": "{}", "options": '{"sim": true}'}
    (mission,) = j.missions["uav1"]
    sent = [
        change_speed_item(8.0),
        waypoint_item(50.45, 30.52, 40.0, acceptance_radius_m=2.0),
        return_to_launch_item(),
    ]
    assert [repr(i) for i in mission.items] == [repr(i) for i in sent]  # NaN params (yaw) too
    assert np.array_equal(mission.route.points_en, ROUTE.points_en)
    assert len(j.samples["uav1"]) == 500
    assert j.samples["uav1"][-1] == pytest.approx(
        (10.0 + 0.2 * 499, 50.45, 30.52 + 499e-6, 40.0, 1, 0)
    )
    assert j.events["uav1"] == ["armed", "lost: nothing heard for 5.0 wall s"]
    assert j.flags["uav1"] == {"lost": True, "lost_at_s": 42.5}
    ((kind, body),) = j.records
    assert kind == "replan" and body["cause"] == "uav1 lost" and math.isnan(body["planning_s"])


def test_a_journal_goes_on_in_the_same_file_and_bad_files_are_one_line(tmp_path: Path) -> None:
    first = Journal(tmp_path / "journal.sqlite")
    first.event("uav1", "armed")
    first.close()
    again = Journal(tmp_path / "journal.sqlite")  # e.g. a resumed run
    again.event("uav1", "mission started")
    again.close()
    assert read_journal(tmp_path).events == {"uav1": ["armed", "mission started"]}
    with pytest.raises(JournalError, match="no mission journal there"):
        read_journal(tmp_path / "nowhere")
    junk = tmp_path / "junk" / "journal.sqlite"
    junk.parent.mkdir()
    junk.write_bytes(b"not a database at all" * 100)
    with pytest.raises(JournalError, match="not a readable mission journal") as info:
        read_journal(junk)
    assert "\n" not in str(info.value)
    blocked = tmp_path / "file"
    blocked.write_text("")
    with pytest.raises(JournalError, match="cannot open the mission journal"):
        Journal(blocked / "journal.sqlite")
