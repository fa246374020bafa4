"""Link cuts in flight (issue 7): a short one is flown through, a long one loses the vehicle.

Missions live on the vehicles: a vehicle out of touch flies on, and fleetctl catches up when it
hears it again (its track's gap bridged by the waypoints it passed). Silent longer than the
lost time, its work goes to the others; heard again, it is sent home, or, where its fleet entry
says ``on_reappear: rejoin``, it takes a share of what is left. Three vehicles at 8x over the
small area, faults from ``--sim-fault linkcut`` (wall-clock cuts in the simulators).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from fleetctl.journal import read_journal
from tests.fleetctl.test_fly_cli import (
    _fleet_of,
    _fly,
    _metres,
    _small_area,
    _truth_coverage,
    _truth_rows,
)


@pytest.mark.slow
def test_link_cuts_short_flies_on_long_is_lost_then_sent_home_or_rejoins(tmp_path: Path) -> None:
    """Three vehicles at 8x (a vehicle is lost after 5 wall s of silence, 40 vehicle s): uav4's
    link is cut for 24 vehicle s (3 wall s): it flies its mission on, is heard again and
    completes. uav5's is cut for 60 vehicle s (7.5 wall s): it is lost, its work goes to the
    others, and when it is heard again it is sent home (ground truth: it lands at home).
    uav3's (``on_reappear: rejoin``) is cut as long, later: lost too, then heard again it
    takes a share of the work left and completes that."""
    area = _small_area(tmp_path / "area.geojson")
    fleet = _fleet_of(tmp_path / "fleet.yaml", "uav3", "uav4", "uav5")
    text = fleet.read_text()
    fleet.write_text(text.replace("{id: uav3,", "{id: uav3, on_reappear: rejoin,"))
    proc = _fly(tmp_path, "--json", "--sim-fault", "uav4:linkcut=24@0.15", "--sim-fault",
                "uav5:linkcut=60@0.1", "--sim-fault", "uav3:linkcut=60@0.3", area=area,
                fleet=fleet, speedup=8)  # fmt: skip
    _, err = proc.communicate(timeout=300)
    assert "Traceback" not in err
    out = tmp_path / "out"
    report = json.loads((out / "report.json").read_text())
    by_id = {v["id"]: v for v in report["vehicles"]}
    short, long_ = by_id["uav4"], by_id["uav5"]
    assert not short["lost"] and short["completed"], short["events"]
    assert any(e.startswith("link lost") for e in short["events"]), short["events"]
    assert any(e.startswith("link back") for e in short["events"]), short["events"]
    assert long_["lost"] and not long_["completed"], long_["events"]
    assert long_["reappeared_at_s"] is not None, long_["events"]
    assert any("after it was lost" in e and e.endswith("sent home") for e in long_["events"])
    # the end waits for it to land (the simulators would stop with it in the air)
    assert "landed and disarmed after it was sent home" in long_["events"], long_["events"]
    causes = [r["cause"] for r in report["replans"]]
    assert causes == ["uav5 lost", "uav3 lost", "uav3 back"], report["replans"]
    back = by_id["uav3"]
    assert back["rejoined_at_s"] is not None and not back["lost"], back["events"]
    assert any(e.startswith("rejoined") for e in back["events"]), back["events"]
    assert back["completed"], back["events"]
    assert "uav3" in report["replans"][2]["vehicles"], report["replans"]
    assert report["status"] == "completed", err[-2000:]
    # the journal holds what the report says, written as it happened
    journal = read_journal(out)
    for v in report["vehicles"]:
        assert journal.events[v["id"]] == v["events"], v["id"]
        swaps = [e for e in v["events"] if e.startswith("new mission after") and ": " in e]
        swaps = [e for e in swaps if "not flown" not in e]
        assert len(journal.missions[v["id"]]) == 1 + len(swaps), v["id"]
        assert journal.flags[v["id"]]["lost"] == v["lost"], v["id"]
        assert len(journal.samples[v["id"]]) > 100, v["id"]
    assert [k for k, _ in journal.records] == ["replan"] * 3 + ["end"], journal.records
    assert proc.returncode == 0, err[-2000:]
    assert _truth_coverage(out, area, fleet) >= 0.95
    # uav5 turned home when it was heard again (its mission's own RTL would come much later)
    truth = _truth_rows(out)
    rtl_at = next(float(r["t"]) for r in truth[3] if "RTL" in r["mode"])
    assert abs(rtl_at - long_["reappeared_at_s"]) < 10.0, (rtl_at, long_["reappeared_at_s"])
    # everyone ends landed and disarmed at home
    for sysid, rows in truth.items():
        first, last = rows[0], rows[-1]
        assert last["armed"] == "0" and float(last["alt"]) < 0.5, sysid
        start = _metres(float(first["lat"]), float(first["lon"]))
        assert abs(_metres(float(last["lat"]), float(last["lon"])) - start) < 10, sysid
