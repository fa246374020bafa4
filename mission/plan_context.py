"""What the planner's strategies share (``mission.plan``'s internals): the planning context
(area and fleet in ENU metres, options, free space for transits), a strategy's unpackaged
result, lane directions and cell order, predicted route times (seconds from launch), the
balancing constants, and the forked worker pool of the independent searches."""

from __future__ import annotations

import math
import multiprocessing
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import shapely
from shapely.geometry import Point
from shapely.geometry.base import BaseGeometry

from mission.area import Area
from mission.cells import Cell
from mission.model import CoverageReport, LegKind, Route, TourReport
from mission.recipes import Fleet, VehicleSpec
from mission.sweep import RouteDraft
from mission.timing import segment_times
from mission.transit import FreeSpace

if TYPE_CHECKING:
    from mission.plan import PlanOptions


@dataclass
class PlanContext:
    """One planning run's inputs and caches: area and fleet, home (ENU metres), sidelap, free
    space for paths inside the scan zone and outside the no-fly zones, each vehicle's climb
    time (s), the options; and the switches ``mission.plan`` sets while it completes the
    coverage (spur size, sparing connectors, split tops met)."""

    area: Area
    fleet: Fleet
    vehicles: list[VehicleSpec]
    home_en: np.ndarray
    sidelap: float
    inside: FreeSpace
    outside: FreeSpace
    climb_s: np.ndarray
    opts: PlanOptions
    spur_fraction: float = math.inf
    connector_share: float = 0.0
    """Connectors scan next to lane ends whose wedge reaches beyond this × the scan width
    (``build_route``'s ``connector_wedge_share``)."""
    meet_split_tops: bool = False
    """The regions strategy's fills meet top lanes split between vehicles
    (``FillStyle.meet_split_tops``); tried where a plan sweeps too much twice."""
    layouts: dict[float, tuple] = field(default_factory=dict)
    """The regions strategy's lane layouts by key (the lane direction in radians, + 2π for
    its cells swept from the lowest up): sweep frame, cells, cell order, home in the sweep
    frame, siblings. They depend on the area and home only, so every search reuses them."""
    plain_fills: dict[tuple, tuple] = field(default_factory=dict)
    """Balanced fills without offsets by ``plan_regions._fill_key``: every search of the
    regions strategy (again with spurs inline, with split tops met) screens the same fills."""


@dataclass
class Candidate:
    """A finished strategy result before packaging: exact routes and their bookkeeping."""

    strategy: str
    routes: list[Route]
    strips: list[list[BaseGeometry]]
    subregions: list[BaseGeometry]
    tour: TourReport | None
    notes: list[str]
    subregion_finish: list[dict[int, float]]
    respur: Callable[[float, tuple[CoverageReport, float] | None], list[Route]] | None = None
    """The same routes with lane-end wedge spurs of a given size (× scan width) flown after
    each vehicle's lanes (None: the strategy re-plans with inline spurs instead)."""
    runners_up: list[Candidate] = field(default_factory=list)
    """Other lane directions' best plans, completed too (``plan._complete_plan``): how a plan's
    coverage is completed (wedge work after the lanes, re-balanced) moves its time to the
    target coverage by more than the estimate that ranked them tells apart."""


def lane_angles(geom: BaseGeometry, opts: PlanOptions, full_turn: bool) -> list[float]:
    """Lane directions to try (radians): a regular fan plus the area's hull edge directions."""
    if opts.sweep_angle_deg is not None:
        base = [math.radians(opts.sweep_angle_deg)]
    else:
        base = list(np.radians(np.arange(0.0, 180.0, opts.angle_step_deg)))
        hull = np.asarray(geom.convex_hull.exterior.coords)
        edges = np.diff(hull, axis=0)
        lengths = np.linalg.norm(edges, axis=1)
        for k in np.argsort(lengths)[::-1][:6]:
            base.append(math.atan2(edges[k, 1], edges[k, 0]) % math.pi)
    if full_turn:
        base = base + [a + math.pi for a in base]
    uniq: list[float] = []
    for a in base:
        if all(abs((a - b + math.pi) % (2 * math.pi) - math.pi) > 1e-3 for b in uniq):
            uniq.append(a % (2 * math.pi))
    return uniq


def cell_sweep_order(
    cells: list[Cell], start_sw: np.ndarray, first: int | None = None
) -> list[int]:
    """Cells in sweep order: first the one nearest the start (or ``first``), then always a
    cell touching the last one swept (lowest first: the fill sweeps bottom to top), else the
    nearest."""
    polys = np.array([c.polygon() for c in cells], dtype=object)
    boxes = np.array([p.bounds for p in polys]).reshape(-1, 4)
    left = list(range(len(cells)))
    start = Point(start_sw)
    to_start = shapely.distance(polys, start)
    if first is None:
        first = min(left, key=lambda c: (to_start[c], cells[c].y_lo))
    order = [first]
    left.remove(first)
    while left:
        last = order[-1]
        # Polygon distances cost; the gap between bounding boxes bounds them from below,
        # so only cells whose boxes are near enough are measured (same choice).
        idx = np.array(left)
        b = boxes[idx]
        dx = np.maximum(np.maximum(b[:, 0] - boxes[last, 2], boxes[last, 0] - b[:, 2]), 0.0)
        dy = np.maximum(np.maximum(b[:, 1] - boxes[last, 3], boxes[last, 1] - b[:, 3]), 0.0)
        bound = np.hypot(dx, dy)
        near = bound < 1e-3
        measured = shapely.distance(polys[last], polys[idx[near]]).tolist()
        gap = dict(zip(idx[near].tolist(), measured, strict=True))
        touching = [c for c in left if c in gap and gap[c] < 1e-3]
        if touching:
            c = min(touching, key=lambda c: (cells[c].y_lo, cells[c].centroid[0]))
        else:
            for k in np.argsort(bound, kind="stable").tolist():
                if gap and bound[k] > min(gap.values()):
                    break
                if left[k] not in gap:
                    gap[left[k]] = float(shapely.distance(polys[left[k]], polys[last]))
            c = min((c for c in left if c in gap), key=lambda c: gap[c])
        order.append(c)
        left.remove(c)
    return order


def cruise_speeds(kinds: list[LegKind], vehicle: VehicleSpec) -> np.ndarray:
    """Cruise speed per segment: transits at the vehicle's maximum speed (nothing is scanned
    there, so the sensor's speed limit does not apply), everything else at its scan speed."""
    transit = np.array([k == LegKind.TRANSIT for k in kinds], dtype=bool)
    return np.where(transit, max(vehicle.max_speed_mps, vehicle.speed_mps), vehicle.speed_mps)


def timed_route(draft: RouteDraft, vehicle: VehicleSpec, climb_s: float) -> Route:
    """Attach predicted segment times (seconds from launch) to a drafted route."""
    pts = np.array(draft.points) if draft.points else np.zeros((0, 2))
    speeds = cruise_speeds(draft.kinds, vehicle)
    dt = segment_times(pts, vehicle, speeds) if len(pts) >= 2 else np.zeros(0)
    t_end = climb_s + np.cumsum(dt)
    t_start = t_end - dt
    return Route(
        points_en=pts,
        kinds=tuple(draft.kinds),
        scanning=np.array(draft.scanning, dtype=bool),
        strip_index=np.array(draft.piece, dtype=int),
        t_start_s=t_start,
        t_end_s=t_end,
        speeds_mps=speeds,
    )


MAX_BALANCE_ITERATIONS = 8
BALANCED_SPREAD = 0.02
"""Balancing stops once the vehicles' predicted finishing times agree within this fraction."""


def feedback_share(iteration: int) -> float:
    """Share of the exact-minus-estimate error fed back per balancing pass: all of it at
    first, then half (the fill is piecewise, so full feedback can oscillate)."""
    return 1.0 if iteration == 0 else 0.5


def ends_spread(ends: np.ndarray) -> float:
    return float((ends.max() - ends.min()) / ends.max()) if len(ends) and ends.max() > 0 else 0.0


def draft_end_times(ctx: PlanContext, drafts: list[RouteDraft], first: int = 0) -> list[float]:
    """Exact time (s from launch) at the end of each draft (vehicle stopping there);
    ``drafts[k]`` belongs to vehicle ``first + k``."""
    out = []
    for i, d in enumerate(drafts, start=first):
        pts = np.array(d.points) if d.points else np.zeros((0, 2))
        speeds = cruise_speeds(d.kinds, ctx.vehicles[i])
        out.append(float(ctx.climb_s[i] + segment_times(pts, ctx.vehicles[i], speeds).sum()))
    return out


_FORK_STATE: tuple | None = None
"""The workers' inputs (the screens' and refinements' ctx, cache and fills; the completions'
ctx, candidates, plans and start time): set in the parent just before the fork, inherited."""


def fork_state() -> tuple:
    """The inputs ``fork_map`` handed its workers (called in a worker)."""
    assert _FORK_STATE is not None
    return _FORK_STATE


def fork_map(fn: Callable, keys: list, workers: int, state: tuple) -> list:
    """``[fn(k) for k in keys]`` in ``workers`` forked processes that inherit ``state``
    (the same arithmetic as in this process, results in the order of ``keys``)."""
    global _FORK_STATE
    _FORK_STATE = state
    try:
        mp = multiprocessing.get_context("fork")
        with ProcessPoolExecutor(max_workers=min(workers, len(keys)), mp_context=mp) as pool:
            return list(pool.map(fn, keys, chunksize=1))
    finally:
        _FORK_STATE = None
