"""Where a plan's time goes: per-vehicle accounting up to the predicted mission time.

Run from the repository root (after ``pip install -e .``):

    .venv/bin/python bench/plan_breakdown.py campus_with_hole+no_fly fleet_homogeneous5
    .venv/bin/python bench/plan_breakdown.py pentagon fleet_heterogeneous5 --png /tmp/p.png

Areas are ``plan_bench.AREAS`` names, fleets the ``configs/*.yaml`` stems. The plan is
``mission.plan.plan()`` with the default options (``--workers`` as in plan_bench).

Only the flight before the predicted mission time T (launch until the target coverage) counts,
since only it sets the efficiency. Per vehicle, in seconds before T:

- climb: the vertical climb to the mission altitude;
- entry: the transit from launch to the vehicle's first scanning segment;
- lane: lanes as if flown at scan speed all along (length / scan speed);
- ramps: the rest of the lane time (braking into and accelerating out of the lane ends);
- connector: connectors between lanes and wedge spurs;
- mid transit: transits after the first scanning segment (around holes, no-fly zones, to spurs).

It then lists every mid-mission transit before T of 3 s or more (ENU metres), and with
``--png`` draws each vehicle's route (lanes solid, transits dashed) over the area.

``--accel-scale K`` plans as if every vehicle accelerated K times as hard (m/s²): a what-if,
not a flyable plan. Lane ends, connectors and corners are what acceleration bounds, so a large
K (say 100) shows what the same area and fleet would reach if turning cost next to nothing,
against the same lower bound (which does not depend on acceleration).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from plan_bench import AREAS, load_area, load_fleet  # bench/ is the script's directory

from mission.model import LegKind, Plan, Route, VehiclePlan
from mission.plan import PlanOptions, plan
from mission.recipes import Fleet

_LISTED_TRANSIT_S = 3.0
"""Mid-mission transits shorter than this (seconds) are not listed."""


@dataclass
class Account:
    """Seconds of one vehicle's flight before the mission time, by kind (module docstring)."""

    climb: float = 0.0
    entry: float = 0.0
    lane: float = 0.0
    ramps: float = 0.0
    connector: float = 0.0
    mid_transit: float = 0.0
    transits: list[str] = field(default_factory=list)
    """Mid-mission transits of ``_LISTED_TRANSIT_S`` or more: start time, from → to, duration."""


def account(vp: VehiclePlan, until_s: float) -> Account:
    """The flight of ``vp`` before ``until_s`` (seconds from launch) by kind."""
    r = vp.route
    out = Account(climb=float(r.t_start_s[0]) if r.segment_count else 0.0)
    scanning = np.flatnonzero(r.scanning)
    if not len(scanning):
        return out
    first = int(scanning[0])
    length = np.linalg.norm(np.diff(r.points_en, axis=0), axis=1)
    run: list[int] = []  # the mid-mission transit being flown (segment indices)
    for k, kind in enumerate(r.kinds):
        t0, t1 = float(r.t_start_s[k]), float(r.t_end_s[k])
        if t0 >= until_s:
            break
        dt = min(t1, until_s) - t0
        if kind != LegKind.TRANSIT or k < first:
            _list_transit(out, r, run)
            run = []
        if k < first:
            out.entry += dt
        elif kind == LegKind.LANE:
            ideal = length[k] * dt / max(t1 - t0, 1e-9) / vp.vehicle.speed_mps
            out.lane += ideal
            out.ramps += dt - ideal
        elif kind == LegKind.CONNECTOR:
            out.connector += dt
        else:
            out.mid_transit += dt
            run.append(k)
    _list_transit(out, r, run)
    return out


def _list_transit(out: Account, r: Route, run: list[int]) -> None:
    """Note the transit over segments ``run`` of ``r`` if it lasts ``_LISTED_TRANSIT_S``."""
    if not run:
        return
    t0, t1 = float(r.t_start_s[run[0]]), float(r.t_end_s[run[-1]])
    if t1 - t0 >= _LISTED_TRANSIT_S:
        a, b = r.points_en[run[0]].round(), r.points_en[run[-1] + 1].round()
        out.transits.append(f"{t0:.0f} s: {a.tolist()} → {b.tolist()} {t1 - t0:.1f} s")


def report(p: Plan, accounts: list[Account]) -> str:
    """The accounting table of plan ``p`` (``accounts``: its vehicles', in fleet order) and
    its listed transits, as text."""
    t = p.predicted_mission_time_s
    lines = [
        f"efficiency {p.efficiency:.4f}: mission time {t:.1f} s, lower bound "
        f"{p.lower_bound_time_s:.1f} s, coverage {p.coverage.coverage:.4f}; {'; '.join(p.notes)}",
        f"{'vehicle':8} {'climb':>6} {'entry':>6} {'lane':>6} {'ramps':>6} {'conn':>6} "
        f"{'mid tr':>6} {'scan end':>8}",
    ]
    for vp, a in zip(p.vehicles, accounts, strict=True):
        lines.append(
            f"{vp.vehicle.id:8} {a.climb:6.1f} {a.entry:6.1f} {a.lane:6.1f} {a.ramps:6.1f} "
            f"{a.connector:6.1f} {a.mid_transit:6.1f} {vp.scan_end_s:8.1f}"
        )
    mean = [np.mean([getattr(a, f) for a in accounts]) for f in
            ("climb", "entry", "lane", "ramps", "connector", "mid_transit")]  # fmt: skip
    lines.append(f"{'mean':8} " + " ".join(f"{m:6.1f}" for m in mean))
    for vp, a in zip(p.vehicles, accounts, strict=True):
        for line in a.transits:
            lines.append(f"  {vp.vehicle.id} transit at {line}")
    return "\n".join(lines)


def with_acceleration_scaled(fleet: Fleet, k: float) -> Fleet:
    """``fleet`` with every vehicle's acceleration (m/s²) multiplied by ``k``."""
    vehicles = tuple(dataclasses.replace(v, accel_mps2=v.accel_mps2 * k) for v in fleet.vehicles)
    return dataclasses.replace(fleet, vehicles=vehicles)


def draw(p: Plan, path: Path) -> None:
    """Each vehicle's route over the area (ENU metres): lanes solid, transits dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(11, 11))
    for geom, style in ((p.area.boundary_en, "k-"), (p.area.no_fly_en, "r-")):
        for poly in getattr(geom, "geoms", [geom]):
            if poly.is_empty:
                continue
            for ring in (poly.exterior, *poly.interiors):
                ax.plot(*ring.xy, style, lw=1)
    colours = plt.get_cmap("tab10").colors
    for i, vp in enumerate(p.vehicles):
        r = vp.route
        c = colours[i % len(colours)]
        for k, kind in enumerate(r.kinds):
            a, b = r.points_en[k], r.points_en[k + 1]
            transit = kind == LegKind.TRANSIT
            ax.plot([a[0], b[0]], [a[1], b[1]], "--" if transit else "-", color=c,
                    lw=0.6 if transit else 1.2)  # fmt: skip
        ax.plot([], [], color=c, label=f"{vp.vehicle.id}: scan end {vp.scan_end_s:.0f} s")
    ax.set_aspect("equal")
    ax.legend(loc="upper right")
    ax.set_title(f"efficiency {p.efficiency:.4f}, mission time {p.predicted_mission_time_s:.0f} s")
    fig.savefig(path, dpi=80)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("area", choices=[a.name for a in AREAS])
    ap.add_argument("fleet")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--png", type=Path, default=None, help="also draw the routes here")
    ap.add_argument(
        "--accel-scale", type=float, default=1.0,
        help="plan as if every vehicle accelerated this many times as hard (a what-if)",
    )  # fmt: skip
    args = ap.parse_args(argv)
    if args.accel_scale <= 0:
        ap.error(f"--accel-scale must be > 0, got {args.accel_scale}")
    case = next(a for a in AREAS if a.name == args.area)
    fleet = load_fleet(args.fleet)
    if args.accel_scale != 1.0:
        fleet = with_acceleration_scaled(fleet, args.accel_scale)
        print(f"what-if: every vehicle's acceleration × {args.accel_scale:g} (not flyable)")
    p = plan(load_area(case, fleet), fleet, PlanOptions(workers=args.workers))
    t = p.predicted_mission_time_s
    accounts = [account(vp, t) for vp in p.vehicles]
    print(report(p, accounts))
    if args.png is not None:
        draw(p, args.png)
    fields = ("climb", "entry", "lane", "ramps", "connector", "mid_transit")
    per_vehicle = {
        vp.vehicle.id: {f: round(getattr(a, f), 1) for f in fields}
        for vp, a in zip(p.vehicles, accounts, strict=True)
    }
    figures = {
        "bench": "plan_breakdown",
        "area": args.area,
        "fleet": args.fleet,
        "efficiency": round(p.efficiency, 4),
        "mission_time_s": round(t, 1),
        "lower_bound_s": round(p.lower_bound_time_s, 1),
        "accel_scale": args.accel_scale,
        "vehicles": per_vehicle,
    }
    print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
