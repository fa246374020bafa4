"""Planner efficiency over a corpus of seeded random areas, not only the three in configs/.

Run from the repository root (after ``pip install -e .``):

    .venv/bin/python bench/plan_corpus.py            # 16 areas × 2 fleets (a few minutes)
    .venv/bin/python bench/plan_corpus.py --quick    # 6 areas
    .venv/bin/python bench/plan_corpus.py --cases 40 --seed 3

Why: on one area a plan's time moves by ±2-3 % with any small change of the lane geometry
(campus × no-fly across lane directions 80-100°: efficiency 0.69-0.78 for the homogeneous
fleet, 0.74-0.80 for the heterogeneous one), so a planner change judged on the configs/ areas
alone is judged on noise. The mean over many areas is what a change does.

Each case is drawn from ``--seed`` and its index (the same cases on every run): a star-shaped
polygon of 0.5-1.6 km² (7-13 vertices, radii jittered 55-100 %, so concave notches occur),
with, independently, a lake hole (a 9-gon of radius 60-140 m inside it, half the cases) and a
no-fly rectangle (120-320 m × 80-220 m, any orientation, overlapping the area, half the
cases). Geometry is drawn in metres east/north of the fleet's home and placed 150-450 m from
it in a random direction; it then goes through ``build_area`` as a GeoJSON file would. The
fleets are configs/fleet_homogeneous5.yaml and fleet_heterogeneous5.yaml as they are.

Per case and fleet it runs ``mission.plan.plan()`` with the default options (``--workers``
as in plan_bench) and prints the efficiency (lower bound / predicted mission time, as
plan_bench), coverage and planning time; then per fleet the mean, minimum and the share of
cases at or above the issue's 0.80, and ends with ONE JSON line of those figures. Cases the
planner rejects (``MissionError``: e.g. a no-fly zone over home) are listed as skipped.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from pathlib import Path

import numpy as np
from rich import box
from rich.console import Console
from rich.table import Table
from shapely.geometry import Point, Polygon
from shapely.ops import unary_union

from mission.area import build_area
from mission.errors import MissionError
from mission.geo import LocalFrame
from mission.plan import PlanOptions, plan
from mission.recipes import Fleet, parse_fleet

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
FLEETS = ("fleet_homogeneous5", "fleet_heterogeneous5")
TARGET = 0.80
"""The issue's efficiency target for every 5-drone example."""


def random_case(seed: int, index: int) -> tuple[Polygon, Polygon | None, str]:
    """Case ``index`` of corpus ``seed``: (area with holes, no-fly zone or None, a short
    description); metres east/north of home."""
    rng = np.random.default_rng([seed, index])
    k = int(rng.integers(7, 14))
    angles = np.sort(rng.uniform(0, 2 * math.pi, k))
    target_m2 = rng.uniform(0.5e6, 1.6e6)
    radii = rng.uniform(0.55, 1.0, k)
    star = Polygon(np.column_stack([radii * np.cos(angles), radii * np.sin(angles)]))
    if not star.is_valid or star.area < 0.05:
        star = star.convex_hull
    scale = math.sqrt(target_m2 / star.area)
    r_out = scale * float(radii.max())
    bearing = rng.uniform(0, 2 * math.pi)
    centre = (r_out + rng.uniform(150, 450)) * np.array([math.cos(bearing), math.sin(bearing)])
    outline = Polygon(scale * np.asarray(star.exterior.coords) + centre)
    parts = []
    area = outline
    if rng.random() < 0.5:
        r = rng.uniform(60, 140)
        spot = _inner_point(rng, outline, r)
        if spot is not None:
            t = np.linspace(0, 2 * math.pi, 10)[:-1] + rng.uniform(0, 1)
            lake = Polygon(np.column_stack([spot[0] + r * np.cos(t), spot[1] + r * np.sin(t)]))
            area = outline.difference(lake)
            parts.append("lake")
    no_fly = None
    if rng.random() < 0.5:
        w, h = rng.uniform(120, 320), rng.uniform(80, 220)
        spot = _inner_point(rng, outline, 0.0)
        if spot is not None:
            a = rng.uniform(0, math.pi)
            u, v = np.array([math.cos(a), math.sin(a)]), np.array([-math.sin(a), math.cos(a)])
            corners = [spot + sx * w / 2 * u + sy * h / 2 * v for sx, sy in
                       ((-1, -1), (1, -1), (1, 1), (-1, 1))]  # fmt: skip
            no_fly = Polygon(corners)
            parts.append("no-fly")
    if not isinstance(area, Polygon):  # a lake cutting the area in two: keep the largest
        area = max(getattr(area, "geoms", [area]), key=lambda g: g.area)
    text = f"{outline.area / 1e6:.2f} km² {k}-gon" + "".join(f" +{p}" for p in parts)
    return area, no_fly, text


def _inner_point(rng: np.random.Generator, poly: Polygon, margin: float) -> np.ndarray | None:
    """A random point of ``poly`` at least ``margin`` metres inside it (None: none found)."""
    inner = poly.buffer(-margin) if margin > 0 else poly
    if inner.is_empty:
        return None
    x0, y0, x1, y1 = inner.bounds
    for _ in range(200):
        p = np.array([rng.uniform(x0, x1), rng.uniform(y0, y1)])
        if inner.contains(Point(float(p[0]), float(p[1]))):
            return p
    return None


def load_fleet(name: str) -> Fleet:
    path = CONFIGS / f"{name}.yaml"
    return parse_fleet(path.read_text(encoding="utf-8"), path.name)


def run_case(
    area_en: Polygon, no_fly_en: Polygon | None, fleet: Fleet, workers: int
) -> dict[str, float | str]:
    """Plan one case with ``fleet`` (geometry in metres east/north of its home)."""
    home = LocalFrame(fleet.home_lon_deg, fleet.home_lat_deg)
    area_ll = home.geometry_to_lonlat(area_en)
    no_fly_ll = None if no_fly_en is None else home.geometry_to_lonlat(unary_union([no_fly_en]))
    try:
        scan = build_area(
            area_ll, no_fly_ll, source="corpus area", reference_lonlat=fleet.home_lonlat,
            no_fly_source=None if no_fly_ll is None else "corpus no-fly zone",
        )  # fmt: skip
        t0 = time.perf_counter()
        p = plan(scan, fleet, PlanOptions(workers=workers))
        wall = time.perf_counter() - t0
    except MissionError as exc:
        return {"status": "skipped", "reason": str(exc)}
    return {
        "status": "ok",
        "efficiency": round(p.efficiency, 4),
        "coverage": round(p.coverage.coverage, 4),
        "time_s": round(p.predicted_mission_time_s, 1),
        "planning_s": round(wall, 2),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="6 cases instead of --cases")
    ap.add_argument("--cases", type=int, default=16)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args(argv)
    n = 6 if args.quick else args.cases
    fleets = {name: load_fleet(name) for name in FLEETS}
    console = Console(highlight=False, width=130)
    table = Table(box=box.SIMPLE, title=f"planner over {n} random areas (seed {args.seed})")
    table.add_column("case")
    table.add_column("area", no_wrap=True)
    for name in FLEETS:
        short = name.removeprefix("fleet_").replace("geneous", ".")
        table.add_column(f"{short} eff", justify="right")
        table.add_column(f"{short} cov", justify="right")
        table.add_column(f"{short} s", justify="right")
    results: dict[str, list[dict]] = {name: [] for name in FLEETS}
    t_start = time.perf_counter()
    for i in range(n):
        area_en, no_fly_en, text = random_case(args.seed, i)
        row = [str(i), text]
        for name, fleet in fleets.items():
            r = run_case(area_en, no_fly_en, fleet, args.workers)
            results[name].append(r)
            if r["status"] == "ok":
                row += [f"{r['efficiency']:.4f}", f"{r['coverage']:.4f}", f"{r['planning_s']:.1f}"]
            else:
                row += ["skipped", "", ""]
                console.print(f"case {i} {name}: skipped: {r['reason']}")
        table.add_row(*row)
    console.print(table)
    figures: dict[str, object] = {"bench": "plan_corpus", "seed": args.seed, "cases": n}
    for name in FLEETS:
        eff = np.array([r["efficiency"] for r in results[name] if r["status"] == "ok"])
        wall = np.array([r["planning_s"] for r in results[name] if r["status"] == "ok"])
        if not len(eff):
            continue
        summary = {
            "planned": len(eff),
            "mean_efficiency": round(float(eff.mean()), 4),
            "min_efficiency": round(float(eff.min()), 4),
            f"share_at_least_{TARGET:.2f}": round(float((eff >= TARGET).mean()), 3),
            "mean_planning_s": round(float(wall.mean()), 2),
            "max_planning_s": round(float(wall.max()), 2),
        }
        figures[name] = summary
        console.print(
            f"{name}: mean efficiency {summary['mean_efficiency']:.4f}, min "
            f"{summary['min_efficiency']:.4f}, {summary[f'share_at_least_{TARGET:.2f}']:.0%} of "
            f"{len(eff)} at ≥ {TARGET:.2f}; planning mean {summary['mean_planning_s']:.1f} s, "
            f"max {summary['max_planning_s']:.1f} s"
        )
    figures["wall_s"] = round(time.perf_counter() - t_start, 1)
    figures["load_avg_1m"] = round(os.getloadavg()[0], 2)
    print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
