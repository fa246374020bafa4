"""``mission fly --sim --sim-link``: a mission over bad radios on every link (issue 7).

30 % of the packets lost each way, 200 ms of latency, 5 % duplicated and 5 % reordered on every
link of the heterogeneous fleet's two widest vehicles (180 m x 120 m): every request is retried
often enough to get through (the retries follow each link's measured loss), stale telemetry
is dropped, the chemistry leaves the vehicles to their missions on links that bad, and the
mission completes with >= 95 % coverage from telemetry and by ground truth. At 20x (the
latency is wall time: 4 s of vehicle time here); most of the wall time is the mission
transfers, item by item over the bad links.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.fleetctl.test_cli import assert_one_line_error, run_cli
from tests.fleetctl.test_fly_cli import FLEET, _fleet_of, _fly, _small_area, _truth_coverage

LINK = "loss=0.3,latency=0.2,dup=0.05,reorder=0.05"


@pytest.mark.slow
def test_mission_completes_over_lossy_slow_duplicating_reordering_links(tmp_path: Path) -> None:
    # the two widest vehicles over a small area: a few items each (the transfers, item by
    # item over these links, take most of the wall time)
    area = _small_area(tmp_path / "area.geojson", east_m=180.0, north_m=120.0)
    fleet = _fleet_of(tmp_path / "fleet.yaml", "uav4", "uav5")
    proc = _fly(tmp_path, "--json", "--sim-link", LINK, area=area, fleet=fleet, speedup=20)
    stdout, err = proc.communicate(timeout=400)
    assert "Traceback" not in err
    out = tmp_path / "out"
    report = json.loads((out / "report.json").read_text())
    assert report["status"] == "completed", err[-2000:]
    assert proc.returncode == 0
    assert report["coverage"] >= 0.95
    assert _truth_coverage(out, area, fleet) >= 0.95
    assert report["retransmissions"] > 0
    assert all(v["completed"] for v in report["vehicles"]), [
        (v["id"], v["events"]) for v in report["vehicles"] if not v["completed"]
    ]
    events = [json.loads(line) for line in stdout.splitlines() if line.startswith("{")]
    # the links were measured as bad as they are (loss from sequence gaps, duplicates and
    # reordering not counted as lost)
    last = next(e for e in reversed(events) if e["event"] == "state")
    losses = [v["loss"] for v in last["vehicles"].values()]
    assert all(0.2 < loss < 0.4 for loss in losses), losses


@pytest.mark.parametrize(
    ("spec", "words"),
    [
        ("loss=0.3,latency", ("'latency' is not KEY=VALUE",)),
        ("loss=1.5", ("loss = '1.5' must be a number in [0, 0.95]",)),
        ("jitter=-1", ("jitter = '-1'", "[0, 5] s")),
        ("drop=0.1", ("'drop=0.1' is not KEY=VALUE", "loss, latency, jitter, dup, reorder")),
    ],
)
def test_bad_sim_link_is_one_line_exit_2(tmp_path: Path, spec: str, words: tuple) -> None:
    area = _small_area(tmp_path / "area.geojson", east_m=220.0, north_m=160.0)
    args = ["mission", "fly", "--sim", "--area", area, "--fleet", FLEET, "--out", tmp_path / "o"]
    assert_one_line_error(run_cli(*args, "--sim-link", spec), "--sim-link", *words)
    assert not (tmp_path / "o").exists()
