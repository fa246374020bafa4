"""``mission fly --resume DIR`` (issue 7): the orchestrator is killed (kill -9) mid-mission, the
simulated vehicles fly on, and a new orchestrator finishes the same mission from the journal."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from fleetctl.journal import JOURNAL_NAME, Journal, read_journal
from tests.fleetctl.test_fly_cli import (
    _fakevehicles_of,
    _fleet_of,
    _fly,
    _small_area,
    _truth_coverage,
    _truth_rows,
)

SPEEDUP = 5.0  # a scan of ~50 wall s: the resumed run (seconds to start) finds them flying


def _resume(out: Path, *extra: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "fleetctl", "mission", "fly", "--resume", str(out), *extra],
        capture_output=True,
        text=True,
        timeout=300,
    )


@pytest.mark.slow
def test_kill_9_mid_mission_then_resume_finishes_it(tmp_path: Path) -> None:
    """Three vehicles of a signing fleet at 5x; uav5 crashes at 10 % coverage and its work
    is re-planned onto the others. Once that is journaled and the coverage is past 15 %, the
    orchestrator is killed with SIGKILL. The vehicles fly on (their missions are on board);
    two seconds later ``--resume`` attaches to them, rebuilds the flight from the journal
    (tracks, missions, the re-plan) and watches them to their landings (one that landed
    meanwhile is closed as done): the report covers the whole mission (≥ 95 %, in ground
    truth too), every vehicle in the air was flown on, and nothing is left running."""
    area = _small_area(tmp_path / "area.geojson")
    key = tmp_path / "fleet.key"  # a signing fleet: the resumed run signs with the same key
    key.write_bytes(os.urandom(32))
    fleet = _fleet_of(tmp_path / "fleet.yaml", "uav3", "uav4", "uav5",
                      extra=f"\nsigning: {{key_file: {key}}}\n")  # fmt: skip
    out = tmp_path / "out"
    proc = _fly(tmp_path, "--json", "--sim-fault", "uav5:crash@0.1", area=area, fleet=fleet,
                speedup=SPEEDUP)  # fmt: skip
    assert proc.stdout is not None
    coverage_at_kill = 0.0
    deadline = time.monotonic() + 120.0
    for line in proc.stdout:
        event = json.loads(line)
        if event.get("event") != "state" or (event.get("coverage") or 0.0) < 0.15:
            continue
        if any(kind == "replan" for kind, _ in read_journal(out).records):
            coverage_at_kill = event["coverage"]
            break
        assert time.monotonic() < deadline, "no re-plan after uav5's crash"
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=10)
    proc.stdout.close()
    assert proc.stderr is not None
    proc.stderr.close()
    assert 0.15 <= coverage_at_kill < 0.9
    assert not (out / "report.json").exists()  # the killed run wrote no report
    assert _fakevehicles_of(tmp_path), "the simulators died with the orchestrator"
    before = read_journal(out)
    time.sleep(2.0)

    run = _resume(out, "--json")
    assert "Traceback" not in run.stderr, run.stderr[-3000:]
    assert run.returncode == 0, run.stderr[-3000:]
    events = [json.loads(line) for line in run.stdout.splitlines()]
    resumed = next(e for e in events if e["event"] == "resumed")
    flown_on = set(resumed["flying"])  # uav5 crashed (known lost); one may have landed by then
    assert flown_on and flown_on <= {"uav3", "uav4"}, resumed
    # the live view counts the items flown before the restart as done (the items before the
    # one it flies to), not only those whose MISSION_ITEM_REACHED this run saw
    states = [e["vehicles"] for e in events if e["event"] == "state"]
    for vid in flown_on:
        furthest = max(state[vid]["mission_seq"] for state in states)
        assert max(state[vid]["reached"] for state in states) >= furthest - 1, vid
    report = json.loads((out / "report.json").read_text())
    assert report["status"] == "completed", report
    assert report["coverage"] >= 0.95
    assert [r["cause"] for r in report["replans"]] == ["uav5 lost"], report["replans"]
    by_id = {v["id"]: v for v in report["vehicles"]}
    for vid in ("uav3", "uav4"):
        v = by_id[vid]
        assert v["completed"] and not v["lost"], v["events"]
        # its history before the crash is kept: what was flown counts
        assert v["events"][: len(before.events[vid])] == before.events[vid]
        if vid in flown_on:
            assert any("after the orchestrator's restart" in e for e in v["events"]), v["events"]
            assert v["items_reached"] == v["items"], v
        else:  # it landed, its mission done, before the resumed run attached
            assert "landed while the orchestrator was down" in v["events"], v["events"]
    assert by_id["uav5"]["lost"], by_id["uav5"]["events"]
    journal = read_journal(out)
    kinds = [k for k, _ in journal.records]
    assert kinds == ["replan", "resumed", "end"], kinds
    for vid in flown_on:  # the track goes on in the same journal
        assert len(journal.samples[vid]) > len(before.samples[vid]) + 20, vid
    # ground truth: the area is covered; everyone but the crashed one ended disarmed
    assert _truth_coverage(out, area, fleet) >= 0.95
    for sysid, rows in _truth_rows(out).items():
        assert rows[-1]["armed"] == "0" or rows[-1]["crashed"] == "1", (sysid, rows[-1])
    assert not _fakevehicles_of(tmp_path), "a simulator outlived the resumed mission"
    assert report["link"]["unsigned_dropped"] == 0  # the simulators sign, as the fleet says
    # resumed again, there is nothing left to do
    again = _resume(out)
    assert again.returncode == 2
    assert again.stderr.startswith("error: ") and "ended already" in again.stderr


def test_resume_refuses_a_directory_without_a_journal(tmp_path: Path) -> None:
    run = _resume(tmp_path)
    assert run.returncode == 2, run.stderr
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), run.stderr
    assert "no mission journal" in lines[0]


def test_resume_takes_everything_else_from_the_journal(tmp_path: Path) -> None:
    run = _resume(tmp_path, "--area", "a.geojson", "--speedup", "4")
    assert run.returncode == 2
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1, run.stderr
    assert "drop --area, --speedup" in lines[0], lines[0]


def test_resume_refuses_a_journal_that_is_not_resumable(tmp_path: Path) -> None:
    journal = Journal(tmp_path / JOURNAL_NAME)
    journal.inputs({"note": "not made by mission fly"})
    journal.close()
    run = _resume(tmp_path)
    assert run.returncode == 2
    assert "lacks area_text, fleet_text, options" in run.stderr, run.stderr


def test_resume_refuses_a_journal_with_malformed_options(tmp_path: Path) -> None:
    journal = Journal(tmp_path / JOURNAL_NAME)
    journal.inputs({"area_text": "{}", "fleet_text": "", "options": '{"sim": true}'})
    journal.close()
    run = _resume(tmp_path)
    assert run.returncode == 2
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and "options are malformed" in lines[0], run.stderr


def test_mission_fly_without_its_inputs_names_what_is_missing(tmp_path: Path) -> None:
    run = subprocess.run(
        [sys.executable, "-m", "fleetctl", "mission", "fly", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert run.returncode == 2
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and "missing --area, --fleet" in lines[0], run.stderr
