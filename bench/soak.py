"""Soak: 20 simulated vehicles through hours of missions with random faults; leaks measured.

Run from the repository root (after installing the package):

    .venv/bin/python bench/soak.py            # 6 missions of 20 vehicles at 8x (~20 minutes)
    .venv/bin/python bench/soak.py --quick    # 3 missions
    .venv/bin/python bench/soak.py --missions 20 --speedup 8 --seed 7

This process is the orchestrator. It flies the missions one after the other in one event loop,
each with ``fleetctl.fly.fly_mission(sim=True)`` as ``mission fly --sim --chemistry`` does:
20 vehicles (the five recipes of ``configs/fleet_heterogeneous5.yaml`` repeated, ids v001…, one
fakevehicle process), a rectangle 150 m north-east of home sized for ``--mission-s`` simulated
seconds of scanning, every link 5 % lossy both ways, in-flight re-planning and chemistry on.
Each mission draws its faults from ``--seed`` (``fleetctl.sim_faults``, fired as the measured
coverage grows): one vehicle crashes, one loses its battery, two have loss bursts (link cuts of
4-8 vehicle s, under the lost threshold: they fly on), one has a long cut (90 vehicle s: it is
lost, its work re-planned, and it is sent home when heard again).

After every mission (``gc.collect()`` first) the bench reads, in this process:

- RSS (``VmRSS`` of /proc/self/status) and the interpreter's allocated blocks;
- asyncio tasks still alive in the loop (the bench's own excluded);
- open file descriptors, and how many are sockets;
- child processes still running (the simulators must be stopped).

The first mission is the warm-up (imports, caches, the planner's first use). From the second to
the last, the bound is: RSS grows by at most ``RSS_BOUND_MB`` in all, and by no more than
``RSS_SLOPE_BOUND_MB`` per mission (least squares); no task, descriptor, socket or child more
than after the warm-up. Each mission's coverage, exit code, status, faults fired and simulated
duration are in the table. The last line is one JSON object with the figures.
"""

from __future__ import annotations

import argparse
import asyncio
import gc
import json
import math
import os
import random
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console
from rich.table import Table

from fleetctl.corrections import ChemistryConfig
from fleetctl.fly import fly_mission
from fleetctl.sim_faults import SimFault
from fleetctl.sim_link import parse_sim_link
from mission.area import build_area, parse_geojson_polygons
from mission.model import Plan
from mission.plan import PlanOptions, plan
from mission.recipes import Fleet

sys.path.insert(0, str(Path(__file__).resolve().parent))
from fly_bench import generated_fleet

VEHICLES = 20
LINK = "loss=0.05"
TARGET_COVERAGE = 0.95
RSS_BOUND_MB = 40.0  # total RSS growth allowed after the warm-up mission
RSS_SLOPE_BOUND_MB = 4.0  # RSS growth per mission allowed (least-squares slope)
_PER_MISSION = ("mission", "exit_code", "status", "coverage", "rss_mb", "tasks", "fds",
                "sockets", "children", "simulated_s", "faults")  # fmt: skip
LONG_CUT_S = 90.0  # vehicle s: longer than the runner's lost threshold (30 s)


def sized_area(fleet: Fleet, mission_s: float) -> dict[str, Any]:
    """A square 150 m north-east of home that ``fleet`` scans in about ``mission_s`` s
    (its capacity Σ wᵢ·vᵢ, at 70 % efficiency); GeoJSON, WGS84 lon/lat."""
    rate = sum(v.scan_width_m * v.speed_mps for v in fleet.vehicles)
    side = math.sqrt(0.7 * rate * mission_s)
    lon0, lat0 = fleet.home_lonlat
    d_lat = 1 / 111_132
    d_lon = 1 / (111_132 * math.cos(math.radians(lat0)))
    x0, y0 = lon0 + 150 * d_lon, lat0 + 150 * d_lat
    x1, y1 = x0 + side * d_lon, y0 + side * d_lat
    ring = [[x0, y0], [x1, y0], [x1, y1], [x0, y1], [x0, y0]]
    return {"type": "Polygon", "coordinates": [ring]}


def make_plan(fleet: Fleet, area_geojson: dict[str, Any]) -> Plan:
    """The plan ``mission fly`` makes (its default options)."""
    polygons = parse_geojson_polygons(json.dumps(area_geojson), "soak area", role="area")
    area = build_area(polygons, None, source="soak area", reference_lonlat=fleet.home_lonlat)
    return plan(area, fleet, PlanOptions(target_coverage=TARGET_COVERAGE, seed=0))


def random_faults(rng: random.Random, ids: list[str]) -> list[SimFault]:
    """One crash, one battery failure, two loss bursts, one long link cut: distinct vehicles,
    at random coverage fractions."""
    crash, battery, burst1, burst2, cut = rng.sample(ids, 5)
    at = [round(rng.uniform(0.1, 0.8), 2) for _ in range(5)]
    return [
        SimFault(crash, "crash", at[0]),
        SimFault(battery, "battery", at[1]),
        SimFault(burst1, "linkcut", at[2], round(rng.uniform(4.0, 8.0), 1)),
        SimFault(burst2, "linkcut", at[3], round(rng.uniform(4.0, 8.0), 1)),
        SimFault(cut, "linkcut", at[4], LONG_CUT_S),
    ]


def rss_mb() -> float:
    for line in Path("/proc/self/status").read_text(encoding="ascii").splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return math.nan


def open_fds() -> tuple[int, int]:
    """(open file descriptors, of which sockets) of this process."""
    fds = sockets = 0
    for fd in os.listdir("/proc/self/fd"):
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            continue  # the listing's own descriptor, closed meanwhile
        fds += 1
        sockets += target.startswith("socket:")
    return fds, sockets


def children() -> int:
    """Child processes of this one still running (zombies not counted)."""
    me = str(os.getpid())
    count = 0
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            stat = Path(f"/proc/{pid}/stat").read_text(encoding="ascii")
        except OSError:
            continue
        fields = stat.rsplit(")", 1)[1].split()
        if fields[1] == me and fields[0] != "Z":
            count += 1
    return count


def snapshot() -> dict[str, Any]:
    gc.collect()
    fds, sockets = open_fds()
    mine = asyncio.current_task()
    tasks = [t for t in asyncio.all_tasks() if t is not mine and not t.done()]
    return {
        "rss_mb": round(rss_mb(), 1),
        "blocks": sys.getallocatedblocks(),
        "tasks": len(tasks),
        "task_names": sorted(t.get_name() for t in tasks)[:10],
        "fds": fds,
        "sockets": sockets,
        "children": children(),
    }


async def soak(args: argparse.Namespace, work: Path, console: Console) -> dict[str, Any]:
    fleet = generated_fleet(VEHICLES, work)
    area = sized_area(fleet, args.mission_s)
    started = time.perf_counter()
    base_plan = make_plan(fleet, area)
    plan_s = time.perf_counter() - started
    ids = [v.id for v in fleet.vehicles]
    rng = random.Random(args.seed)
    link_flags = parse_sim_link(LINK).flags()
    quiet = Console(file=open(os.devnull, "w", encoding="utf-8"))  # noqa: SIM115 (process-long)
    missions: list[dict[str, Any]] = []
    before = snapshot()
    for k in range(args.missions):
        faults = random_faults(rng, ids)
        out = work / f"mission_{k + 1:02d}"
        t0 = time.perf_counter()
        code = await fly_mission(
            base_plan,
            out,
            sim=True,
            speedup=args.speedup,
            target_coverage=TARGET_COVERAGE,
            console=quiet,
            if_arm_refused="abort",
            sim_flags=link_flags,
            chemistry=ChemistryConfig(),
            sim_faults=faults,
        )
        wall = time.perf_counter() - t0
        report_path = out / "report.json"
        report = json.loads(report_path.read_text()) if report_path.exists() else {}
        snap = snapshot()
        row = {
            "mission": k + 1,
            "exit_code": code,
            "status": report.get("status"),
            "coverage": report.get("coverage"),
            "mission_time_s": report.get("mission_time_s"),
            "simulated_s": round(wall * args.speedup, 1),
            "wall_s": round(wall, 1),
            "faults": [f.label for f in faults],
            "replans": len(report.get("replans") or []),
            "lost": sum(1 for v in report.get("vehicles", []) if v.get("lost")),
            **snap,
        }
        missions.append(row)
        console.print(
            f"mission {k + 1}/{args.missions}: exit {code}, {row['status']}, coverage "
            f"{row['coverage']}, {row['wall_s']:.0f} wall s, RSS {snap['rss_mb']:.1f} MB, "
            f"tasks {snap['tasks']}, fds {snap['fds']} ({snap['sockets']} sockets), "
            f"children {snap['children']}"
        )
    return {"plan_s": round(plan_s, 1), "before": before, "missions": missions}


def figures(result: dict[str, Any]) -> dict[str, Any]:
    rows = result["missions"]
    warm = rows[0]
    rest = rows[1:] or rows
    rss = np.array([r["rss_mb"] for r in rest])
    slope = float(np.polyfit(np.arange(len(rss)), rss, 1)[0]) if len(rss) > 1 else 0.0
    growth = float(rss.max() - warm["rss_mb"])

    def leaked(key: str) -> int:
        return max(r[key] for r in rest) - warm[key]

    out = {
        "missions": len(rows),
        "simulated_h": round(sum(r["simulated_s"] for r in rows) / 3600.0, 2),
        "completed": sum(1 for r in rows if r["status"] == "completed"),
        "coverage_min": min((r["coverage"] or 0.0) for r in rows),
        "rss_warm_mb": warm["rss_mb"],
        "rss_growth_mb": round(growth, 1),
        "rss_slope_mb_per_mission": round(slope, 2),
        "blocks_growth": max(r["blocks"] for r in rest) - warm["blocks"],
        "leaked_tasks": leaked("tasks"),
        "leaked_fds": leaked("fds"),
        "leaked_sockets": leaked("sockets"),
        "children_left": max(r["children"] for r in rows),
    }
    out["within_bounds"] = bool(
        growth <= RSS_BOUND_MB
        and slope <= RSS_SLOPE_BOUND_MB
        and out["leaked_tasks"] <= 0
        and out["leaked_fds"] <= 0
        and out["leaked_sockets"] <= 0
        and out["children_left"] == 0
    )
    return out


def print_table(console: Console, result: dict[str, Any]) -> None:
    table = Table(title="soak: one row per mission (after gc)")
    for col in ("#", "exit", "status", "coverage", "sim s", "wall s", "replans", "lost"):
        table.add_column(col, justify="right")
    for col in ("RSS MB", "blocks", "tasks", "fds", "sockets", "children"):
        table.add_column(col, justify="right")
    for r in result["missions"]:
        table.add_row(
            str(r["mission"]), str(r["exit_code"]), str(r["status"]),
            f"{r['coverage']:.3f}" if r["coverage"] is not None else "-",
            f"{r['simulated_s']:.0f}", f"{r['wall_s']:.0f}", str(r["replans"]), str(r["lost"]),
            f"{r['rss_mb']:.1f}", str(r["blocks"]), str(r["tasks"]), str(r["fds"]),
            str(r["sockets"]), str(r["children"]),
        )  # fmt: skip
    console.print(table)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="3 missions")
    parser.add_argument("--missions", type=int, help="missions to fly (default 6, quick 3)")
    parser.add_argument("--mission-s", type=float, default=600.0, help="scan s per mission")
    parser.add_argument("--speedup", type=float, default=8.0, help="simulation speedup")
    parser.add_argument("--seed", type=int, default=1, help="seed of the faults")
    parser.add_argument("--out", type=Path, help="keep every output here (default: temp dir)")
    args = parser.parse_args(argv)
    if args.missions is None:
        args.missions = 3 if args.quick else 6
    console = Console(highlight=False, width=None if sys.stdout.isatty() else 160)
    tmp = None
    if args.out is None:
        tmp = tempfile.TemporaryDirectory(prefix="soak_")
        work = Path(tmp.name)
    else:
        work = args.out.resolve()
        work.mkdir(parents=True, exist_ok=True)
    loadavg = Path("/proc/loadavg").read_text(encoding="ascii").split()[:3]
    console.print(
        f"[dim]{os.cpu_count()} CPUs, loadavg {loadavg}; {VEHICLES} vehicles, "
        f"{args.missions} missions at {args.speedup:g}x, seed {args.seed}; outputs in {work}[/dim]"
    )
    t0 = time.perf_counter()
    try:
        result = asyncio.run(soak(args, work, console))
    finally:
        if tmp is not None:
            tmp.cleanup()
    print_table(console, result)
    figs = figures(result)
    console.print(
        f"RSS after warm-up {figs['rss_warm_mb']:.1f} MB, then +{figs['rss_growth_mb']:.1f} MB "
        f"(bound {RSS_BOUND_MB:g}), {figs['rss_slope_mb_per_mission']:+.2f} MB per mission "
        f"(bound {RSS_SLOPE_BOUND_MB:g}); leaked tasks {figs['leaked_tasks']}, fds "
        f"{figs['leaked_fds']}, sockets {figs['leaked_sockets']}; children left "
        f"{figs['children_left']}: {'within bounds' if figs['within_bounds'] else 'OUT OF BOUNDS'}"
    )
    console.print(f"bench wall time {time.perf_counter() - t0:.1f} s, plan {result['plan_s']} s")
    line = {
        "bench": "soak",
        "quick": bool(args.quick),
        "vehicles": VEHICLES,
        "speedup": args.speedup,
        "seed": args.seed,
        "link": LINK,
        "plan_s": result["plan_s"],
        "rss_bound_mb": RSS_BOUND_MB,
        "rss_slope_bound_mb": RSS_SLOPE_BOUND_MB,
        **figs,
        "per_mission": [{k: r[k] for k in _PER_MISSION} for r in result["missions"]],
    }
    print(json.dumps(line, allow_nan=False))
    return 0 if figs["within_bounds"] else 1


if __name__ == "__main__":
    sys.exit(main())
