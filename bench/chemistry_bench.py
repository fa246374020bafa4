"""Chemistry in flight: the loop's CPU per vehicle, and the crossing flight's figures.

Run from the repository root (after ``pip install -e '.[test]'``):

    .venv/bin/python bench/chemistry_bench.py           # CPU for 10/50/100 vehicles + flight
    .venv/bin/python bench/chemistry_bench.py --quick   # CPU only

Part A (CPU, issue 5 deliverable 6 with issue 4's target of ≤ 1 % of a core per vehicle): the
real ``fleetctl.flight_chemistry.ChemistryPilot`` of ``mission fly`` ticks over N = 10, 50, 100
vehicles whose telemetry states (``VehicleState``, filled as the telemetry client fills them)
place them over a 2 km × 2 km area in the 5 altitude layers of the default fleet YAML, flying
their missions at 12 m/s. Setpoints go to ``Vehicle`` objects whose links have no address (they
are dropped, as ``VehicleLink.send`` does before a vehicle is heard), so only the loop's own work
is measured: snapshot, conflict prediction, priority, straying, candidate selection. Two cases:
``spread`` (random positions and headings: the few pairs of a layer that happen to be on a
collision course correct, the common case) and ``stress`` (one vehicle in ten put 25 m ahead of
another of its layer, head-on: the pair's yielder corrects each tick). CPU = process time per
tick × the loop rate (8 Hz of vehicle time at 1×) / N, in % of one core per vehicle.

Part B (the in-flight target): the crossing scenario of ``tests/fleetctl/test_fly_chemistry.py``
(two PX4 fakevehicles on crossing scan legs in one layer) flown through ``fly_mission`` with
the chemistry (speedup 10, as the test) and without it (speedup 20): ground-truth closest
approach at mission altitude outside the launch zone, the corrections (duration against the
bound, resumed item, setpoint rate in vehicle time), both missions completed.

Prints a table per part, PASS/FAIL per target, and finally one JSON line with every figure.
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import json
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav
from rich.console import Console
from rich.table import Table

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from fleetctl.autopilots import Px4  # noqa: E402
from fleetctl.client.command import CommandClient  # noqa: E402
from fleetctl.client.telemetry import VehicleState  # noqa: E402
from fleetctl.corrections import ChemistryConfig  # noqa: E402
from fleetctl.flight_chemistry import ChemistryLog, ChemistryPilot  # noqa: E402
from fleetctl.link import MavNetwork, VehicleLink  # noqa: E402
from fleetctl.runner import VehicleFlight  # noqa: E402
from mission.model import Plan  # noqa: E402

TICKS = 400


class _PackingEndpoint:
    """A link endpoint that packs every message (the cost of sending) and drops it."""

    def __init__(self) -> None:
        self.codec = mav.MAVLink(None, srcSystem=255, srcComponent=190)
        self.sent = 0

    def send(self, msg: object, addr: object, link_id: int = 0) -> bool:
        msg.pack(self.codec)  # type: ignore[attr-defined]
        self.sent += 1
        return True


class _BenchVehicle:
    """What the loop reads and calls of a ``fleetctl.vehicle.Vehicle``: its telemetry state,
    its autopilot, a link whose messages are packed and dropped, a command client."""

    def __init__(self, network: MavNetwork, sysid: int, endpoint: _PackingEndpoint) -> None:
        self.state = VehicleState()
        self.autopilot = Px4()
        self.link = VehicleLink(network, sysid, endpoint)  # type: ignore[arg-type]
        self.commands = CommandClient(self.link)


def _plan_for(n: int, base: Plan) -> Plan:
    vps = [
        dataclasses.replace(
            base.vehicles[i % len(base.vehicles)],
            vehicle=dataclasses.replace(base.vehicles[i % len(base.vehicles)].vehicle, id=f"v{i}"),
        )
        for i in range(n)
    ]
    return dataclasses.replace(base, vehicles=tuple(vps))


def cpu_case(n: int, base: Plan, stress: bool) -> dict[str, float]:
    rng = np.random.default_rng(n)
    the_plan = _plan_for(n, base)
    network = MavNetwork()
    endpoint = _PackingEndpoint()
    vehicles = {
        vp.vehicle.id: _BenchVehicle(network, i + 1, endpoint)
        for i, vp in enumerate(the_plan.vehicles)
    }
    frame = the_plan.area.frame
    east = rng.uniform(-1000, 1000, n)
    north = rng.uniform(100, 2100, n)
    heading = rng.uniform(0, 2 * math.pi, n)
    if stress:  # one vehicle in ten: 25 m ahead of the next one of its layer, head-on
        for k in range(0, n - 5, 10):
            east[k] = east[k + 5] + 25 * math.cos(heading[k + 5])
            north[k] = north[k + 5] + 25 * math.sin(heading[k + 5])
            heading[k] = heading[k + 5] + math.pi
    lon, lat = frame.to_lonlat(east, north)
    records = {}
    for i, (vid, v) in enumerate(vehicles.items()):
        s = v.state
        s.lat_deg, s.lon_deg = float(lat[i]), float(lon[i])
        s.rel_alt_m = 40.0 + 3.0 * (i % 5)
        s.vel_ned_mps = (12 * math.sin(heading[i]), 12 * math.cos(heading[i]), 0.0)
        s.armed, s.landed_state = True, 2
        s.mode_role, s.mission_seq, s.time_boot_ms = "mission", 3, 100_000
        rec = VehicleFlight(vid, i + 1)
        rec.seq_points = {2: 1, 3: 2, 4: 3}
        rec.scan_seqs = frozenset({3})
        rec.altitude_m = s.rel_alt_m
        rec.armed_at_s = 0.0
        records[vid] = rec
    config = ChemistryConfig()
    log = ChemistryLog(config)
    pilot = ChemistryPilot(the_plan, vehicles, records, config, log)  # type: ignore[arg-type]

    async def run() -> float:
        for _ in range(20):  # warm up; the corrections of the stress case start here
            pilot.tick()
        t0 = time.process_time()
        for _ in range(TICKS):
            pilot.tick()
        spent = time.process_time() - t0
        for act in pilot.active.values():
            if act.task is not None:
                act.task.cancel()
        return spent

    spent = asyncio.run(run())
    per_tick = spent / TICKS
    return {
        "vehicles": n,
        "case": "stress" if stress else "spread",
        "correcting": len(pilot.active),
        "tick_ms": round(1000 * per_tick, 3),
        "cpu_per_vehicle_pct": round(100 * per_tick * config.rate_hz / n, 4),
    }


def flight_case(work: Path, chemistry: bool) -> dict[str, object]:
    from fleetctl.fly import fly_mission
    from tests.fleetctl.test_fly_chemistry import (
        _home,
        _min_separation,
        _truth_tracks,
        crossing_plan,
    )

    the_plan = crossing_plan()
    out = work / ("chem" if chemistry else "nochem")
    config = ChemistryConfig() if chemistry else None
    t0 = time.monotonic()
    code = asyncio.run(
        fly_mission(
            the_plan,
            out,
            sim=True,
            speedup=10 if chemistry else 20,
            target_coverage=0.95,
            console=Console(file=open("/dev/null", "w"), width=200),  # noqa: SIM115
            chemistry=config,
        )
    )
    report = json.loads((out / "report.json").read_text())
    sep = _min_separation(_truth_tracks(out, the_plan), _home(the_plan))
    chem = report["chemistry"]
    corrections = chem.get("corrections", [])
    return {
        "chemistry": chemistry,
        "exit": code,
        "wall_s": round(time.monotonic() - t0, 1),
        "completed": all(v["completed"] for v in report["vehicles"]),
        "truth_min_separation_m": round(sep, 2),
        "corrections": len(corrections),
        "max_duration_s": max((c["duration_s"] or 0 for c in corrections), default=None),
        "bound_s": ChemistryConfig().max_correction_s,
        "resumed_at_item": all(c["resumed_seq"] == c["seq"] for c in corrections)
        if corrections
        else None,
        "min_setpoint_rate_hz": min(
            (c["setpoint_rate_hz"] or 0 for c in corrections), default=None
        ),
        "mean_tick_ms": chem.get("mean_tick_ms"),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="CPU part only")
    args = parser.parse_args()
    console = Console(width=170)
    from tests.fleetctl.test_fly_chemistry import crossing_plan

    base = crossing_plan()
    rows = [cpu_case(n, base, stress) for n in (10, 50, 100) for stress in (False, True)]
    table = Table(title="chemistry loop CPU (1×, 8 Hz of vehicle time)")
    for col in ("vehicles", "case", "correcting", "tick ms", "% core / vehicle"):
        table.add_column(col)
    for r in rows:
        table.add_row(
            str(r["vehicles"]), r["case"], str(r["correcting"]), f"{r['tick_ms']:.3f}",
            f"{r['cpu_per_vehicle_pct']:.4f}",
        )  # fmt: skip
    console.print(table)
    worst = max(r["cpu_per_vehicle_pct"] for r in rows if r["vehicles"] == 100)
    results: dict[str, object] = {"cpu": rows, "cpu_100_worst_pct_per_vehicle": worst}
    verdict = "PASS" if worst <= 1.0 else "FAIL"
    console.print(
        f"{verdict} chemistry loop ≤ 1 % of a core per vehicle at 100 vehicles ({worst:.4f} %)"
    )
    if not args.quick:
        with tempfile.TemporaryDirectory(prefix="chemistry_bench_") as tmp:
            flights = [flight_case(Path(tmp), True), flight_case(Path(tmp), False)]
        ft = Table(title="crossing flight (2 PX4 fakevehicles, 10x / 20x, safety radius 20 m)")
        for col in flights[0]:
            ft.add_column(col)
        for f in flights:
            ft.add_row(*(str(v) for v in f.values()))
        console.print(ft)
        on, off = flights
        radius = ChemistryConfig().safety_radius_m
        checks = {
            "separation kept with the chemistry (truth)": on["truth_min_separation_m"] >= radius,
            "lost without it (truth)": off["truth_min_separation_m"] < radius,
            "both missions completed": bool(on["completed"]),
            "no correction beyond its bound": on["max_duration_s"] is not None
            and on["max_duration_s"] <= on["bound_s"],
            "resumed at the item": bool(on["resumed_at_item"]),
            "setpoints ≥ 5 Hz": (on["min_setpoint_rate_hz"] or 0) >= 5.0,
        }
        for name, ok in checks.items():
            console.print(f"{'PASS' if ok else 'FAIL'} {name}")
        results["flights"] = flights
        results["checks"] = checks
    print(json.dumps(results, default=str))


if __name__ == "__main__":
    main()
