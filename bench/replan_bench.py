"""Re-planning benchmark: latency of ``mission.replan.replan`` and the cost of losing drones.

Run from the repository root (after ``pip install -e .``):

    .venv/bin/python bench/replan_bench.py            # both fleets (about a minute)
    .venv/bin/python bench/replan_bench.py --quick    # only the 5-drone pentagon

Each scenario plans the mission with ``mission.plan.plan`` (not timed here; see plan_bench),
flies it exactly as predicted to 30 % of its scanning time (``progress_at``) and applies
events to that state:

- latency: wall time from the event to the new routes (``replan``), best of ``--repeat``
  runs per event (other jobs on the machine only ever slow a run down); the median and the
  worst over the events are the figures. 5 drones: configs/pentagon.geojson (1.0 km²) with
  configs/fleet_heterogeneous5.yaml; 50 drones: configs/district_25km2.geojson with
  configs/fleet_50.yaml (planned with the regions strategy in one process, to keep the
  benchmark short).
- cost of losing k of 5 drones at 30 %: for every choice of k lost vehicles (k = 1, 2),
  the predicted time from the loss until the survivors finish scanning, over the ideal
  time = remaining area / Σ survivors' (scan width × speed) (no transits, no turns, no
  sidelap). For scale, ``plan_overhead`` is the same ratio for the original plan without
  any loss (its remaining scan time / remaining area over everyone's capability),
  ``vs_plan`` = cost / plan_overhead (the re-plan's overhead over the plan's own on the same
  remaining work: 1.0 means the survivors lose no more to turns, transits and sidelap than
  the original plan did), and ``vs_no_loss`` is the time with the loss over the time
  without it. ``target_cost`` is the time from the loss until the whole area has the
  target coverage (95 %, rastered as below: the mission time of issue 2's definition) over
  the same ideal, and ``plan_target_overhead`` the original plan's (its time to the target
  from the loss moment, over remaining area / everyone's capability). The coverage reached
  is rastered by ``evaluate_coverage`` over the whole scan zone: what was flown before the
  loss plus the new routes (and the unchanged missions).

Ends with ONE JSON line of every figure.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from rich import box
from rich.console import Console
from rich.table import Table
from shapely.affinity import scale
from shapely.geometry import Point

from mission.area import Area, build_area, parse_geojson_polygons
from mission.coverage import evaluate_coverage
from mission.model import Plan, Route
from mission.plan import PlanOptions, plan
from mission.recipes import Fleet, parse_fleet
from mission.replan import (
    AreaChanged,
    LowBattery,
    MissionState,
    NoFlyZoneAdded,
    VehicleJoined,
    VehicleLost,
    position_at,
    progress_at,
    replan,
    route_prefix,
    state_from_plan,
)

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
PROGRESS = 0.3
TARGET_LATENCY_S = {5: 0.2, 50: 1.0}
TARGET_COVERAGE = 0.95
TARGET_COST = 1.2


def load(area_file: str, fleet_file: str) -> tuple[Area, Fleet]:
    fleet = parse_fleet((CONFIGS / fleet_file).read_text(encoding="utf-8"), fleet_file)
    area_ll = parse_geojson_polygons((CONFIGS / area_file).read_text(encoding="utf-8"), area_file)
    area = build_area(area_ll, source=area_file, reference_lonlat=fleet.home_lonlat)
    return area, fleet


def mission_at(p: Plan) -> tuple[float, MissionState]:
    now = PROGRESS * p.scan_complete_s
    covered, positions = progress_at(p, now)
    return now, state_from_plan(p, covered, positions, now)


def events(p: Plan, state: MissionState, now: float) -> list[tuple[str, Any]]:
    """A spread of events: losses, a low battery, a join, a zone ahead of a vehicle, the
    area grown and shrunk by 10 % about its centroid."""
    ids = [vp.vehicle.id for vp in p.vehicles]
    pick = ids if len(ids) <= 5 else ids[:: max(len(ids) // 4, 1)][:4]
    out: list[tuple[str, Any]] = [(f"lost {i}", VehicleLost(i)) for i in pick]
    out.append((f"low battery {ids[1]}", LowBattery(ids[1])))
    vp = p.vehicles[0]
    ahead = position_at(vp.route, now + 60.0)
    radius = 0.03 * np.sqrt(p.area.area_m2)
    zone = Point(ahead).buffer(radius)
    if not any(zone.buffer(5.0).contains(Point(v.position_en)) for v in state.vehicles):
        out.append(("no-fly zone added", NoFlyZoneAdded(zone)))
    c = p.area.boundary_en.centroid
    out.append(("area grown 10 %", AreaChanged(scale(p.area.boundary_en, 1.1, 1.1, origin=c))))
    out.append(("area shrunk 10 %", AreaChanged(scale(p.area.boundary_en, 0.9, 0.9, origin=c))))
    spec = p.vehicles[0].vehicle.with_params(id="joiner")
    out.append(("vehicle joined", VehicleJoined(spec, tuple(state.home_en), airborne=False)))
    return out


def latency(p: Plan, repeat: int) -> list[dict[str, Any]]:
    now, state = mission_at(p)
    rows = []
    for name, ev in events(p, state, now):
        best = float("inf")
        for _ in range(repeat):
            t0 = time.perf_counter()
            res = replan(state, ev)
            best = min(best, time.perf_counter() - t0)
        rows.append(
            {
                "event": name,
                "scope": res.scope,
                "replanned": len(res.routes),
                "unchanged": len(res.unchanged),
                "latency_ms": round(best * 1000, 1),
                "finish_s": round(res.predicted_finish_s, 1),
            }
        )
    return rows


def _shift(route: Route, dt: float) -> Route:
    return Route(
        route.points_en, route.kinds, route.scanning, route.strip_index,
        route.t_start_s + dt, route.t_end_s + dt, route.speeds_mps,
    )  # fmt: skip


def loss_cost(p: Plan, k: int) -> list[dict[str, Any]]:
    now, state = mission_at(p)
    ids = [vp.vehicle.id for vp in p.vehicles]
    specs = {vp.vehicle.id: vp.vehicle for vp in p.vehicles}
    rows = []
    for lost in itertools.combinations(ids, k):
        s = state
        routes: dict[str, Route] = {}
        unchanged: set[str] = set()
        for vid in lost:
            res = replan(s, VehicleLost(vid))
            s = res.state
            routes.update(res.routes)
            unchanged = set(res.unchanged)
        survivors = [i for i in ids if i not in lost]
        capability = sum(specs[i].scan_width_m * specs[i].speed_mps for i in survivors)
        everyone = sum(specs[i].scan_width_m * specs[i].speed_mps for i in ids)
        remaining = res.remaining_en.area
        ideal = remaining / capability
        no_loss = max(vp.scan_end_s for vp in p.vehicles) - now
        flown = []
        for vp in p.vehicles:
            vid = vp.vehicle.id
            w = vp.vehicle.scan_width_m
            if vid in unchanged:
                flown.append((vp.route, w))
                continue
            flown.append((route_prefix(vp.route, now), w))
            if vid in routes and vid not in lost:
                flown.append((_shift(routes[vid], now), w))
        cov = evaluate_coverage(p.area.scan_en, flown, target_coverage=TARGET_COVERAGE)
        to_target = cov.time_to_target_s - now
        plan_to_target = p.predicted_mission_time_s - now
        rows.append(
            {
                "lost": "+".join(lost),
                "finish_s": round(res.predicted_finish_s, 1),
                "ideal_s": round(ideal, 1),
                "cost": round(res.predicted_finish_s / ideal, 3),
                "plan_overhead": round(no_loss / (remaining / everyone), 3),
                "vs_plan": round(
                    res.predicted_finish_s / ideal / (no_loss / (remaining / everyone)), 3
                ),
                "vs_no_loss": round(res.predicted_finish_s / no_loss, 3),
                "to_target_s": round(to_target, 1),
                "target_cost": round(to_target / ideal, 3),
                "plan_target_overhead": round(plan_to_target / (remaining / everyone), 3),
                "coverage": round(cov.coverage, 4),
            }
        )
    return rows


def _table(title: str, rows: list[dict[str, Any]]) -> Table:
    t = Table(title=title, box=box.SIMPLE)
    for key in rows[0]:
        t.add_column(key, justify="left" if key in ("event", "lost", "scope") else "right")
    for r in rows:
        t.add_row(*(str(v) for v in r.values()))
    return t


def _summary(rows: list[dict[str, Any]], key: str) -> dict[str, float]:
    vals = [r[key] for r in rows]
    return {"median": round(statistics.median(vals), 3), "worst": round(max(vals), 3)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="only the 5-drone pentagon")
    ap.add_argument("--repeat", type=int, default=3, help="runs per event (best is kept)")
    args = ap.parse_args(argv)
    console = Console(width=140)
    figures: dict[str, Any] = {"progress": PROGRESS, "repeat": args.repeat}
    checks = []

    area, fleet = load("pentagon.geojson", "fleet_heterogeneous5.yaml")
    p5 = plan(area, fleet)
    lat5 = latency(p5, args.repeat)
    console.print(_table("re-plan latency, 5 drones, pentagon 1.0 km²", lat5))
    figures["latency_5_ms"] = _summary(lat5, "latency_ms")
    checks.append(
        ("5 drones: worst re-plan ≤ 200 ms", figures["latency_5_ms"]["worst"], 200.0, "<=")
    )
    for k in (1, 2):
        rows = loss_cost(p5, k)
        console.print(_table(f"losing {k} of 5 at {PROGRESS:.0%} of the scan", rows))
        figures[f"lose_{k}_of_5"] = {
            "cost": _summary(rows, "cost"),
            "vs_no_loss": _summary(rows, "vs_no_loss"),
            "plan_overhead": _summary(rows, "plan_overhead"),
            "vs_plan": _summary(rows, "vs_plan"),
            "target_cost": _summary(rows, "target_cost"),
            "plan_target_overhead": _summary(rows, "plan_target_overhead"),
            "coverage_min": min(r["coverage"] for r in rows),
        }
        if k == 2:
            # issue 6's cost target, as read: the re-plan adds at most 20 % to what the plan
            # itself needs for the same remaining work (vs_plan). Against the bare ideal (no
            # sidelap, turns or transits) the plan alone needs ``plan_overhead`` (about
            # 1.2 on the pentagon) before any loss, so those two figures are shown for scale
            worst_vs_plan = _summary(rows, "vs_plan")["worst"]
            checks.append(
                ("lose 2 of 5: worst cost ≤ 1.2 × the plan's own", worst_vs_plan, TARGET_COST, "<=")
            )
            worst_cost = _summary(rows, "cost")["worst"]
            checks.append(
                (
                    "(scale) lose 2 of 5: worst cost ≤ 1.2 × bare ideal",
                    worst_cost,
                    TARGET_COST,
                    "<=",
                )
            )
            worst_t = _summary(rows, "target_cost")["worst"]
            checks.append(
                ("(scale) lose 2 of 5: until 95 % ≤ 1.2 × bare ideal", worst_t, TARGET_COST, "<=")
            )
            worst_cov = figures["lose_2_of_5"]["coverage_min"]
            checks.append(("lose 2 of 5: min coverage ≥ 95 %", worst_cov, TARGET_COVERAGE, ">="))

    if not args.quick:
        area, fleet = load("district_25km2.geojson", "fleet_50.yaml")
        t0 = time.perf_counter()
        p50 = plan(area, fleet, PlanOptions(strategy="regions"))
        figures["plan_50_s"] = round(time.perf_counter() - t0, 1)
        lat50 = latency(p50, max(1, args.repeat - 1))
        title = f"re-plan latency, 50 drones, district {area.area_m2 / 1e6:.1f} km²"
        console.print(_table(title, lat50))
        figures["latency_50_ms"] = _summary(lat50, "latency_ms")
        worst = figures["latency_50_ms"]["worst"]
        checks.append(("50 drones: worst re-plan ≤ 1 s", worst, 1000.0, "<="))

    results = []
    t = Table(title="targets", box=box.SIMPLE)
    for col in ("target", "value", "pass"):
        t.add_column(col)
    for name, value, limit, sense in checks:
        ok = value >= limit if sense == ">=" else value <= limit
        results.append({"target": name, "value": value, "pass": ok})
        t.add_row(name, str(value), "yes" if ok else "NO")
    console.print(t)
    figures["targets"] = results
    figures["loadavg_1min"] = round(os.getloadavg()[0], 2)
    print(json.dumps(figures, ensure_ascii=False))
    return 0


if __name__ == "__main__":
    sys.exit(main())
