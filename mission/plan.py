"""The planner facade: ``plan(area, fleet, options) -> Plan``.

Two strategies, both ending in one boustrophedon route per vehicle (ENU metres):

* ``swarm`` — the paper's: KMeans subregions (made a true partition), visited by the whole
  swarm together in a greedy + 2-opt tour from the entry point; inside each subregion every
  vehicle gets a strip sized so that all of them finish it at the same predicted time
  (or, as in the paper, strips ∝ scan width: ``split="width"``).
* ``regions`` — beyond the paper: each vehicle gets its own capability-sized share of the whole
  area, laid out along one sweep direction (long lanes, few turns), far work to fast vehicles,
  shares sized by predicted time including its transit and turns.

``strategy="auto"`` plans both and keeps the one predicted to reach the target coverage first;
the other's time is reported in ``Plan.alternatives``.
"""

from __future__ import annotations

import math
import multiprocessing
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field, replace

import numpy as np
import shapely
from shapely.geometry import Point
from shapely.geometry.base import BaseGeometry
from shapely.ops import unary_union

from mission.allocate import (
    FillStyle,
    LanePiece,
    VehicleStart,
    balanced_fill,
    cell_siblings,
    split_fixed,
)
from mission.area import Area, check_home_clear
from mission.cells import Cell, SweepFrame, decompose
from mission.coverage import evaluate_coverage, unseen_area_along
from mission.errors import PlanError
from mission.model import (
    CoverageReport,
    LegKind,
    Plan,
    Route,
    Subregion,
    TourReport,
    VehiclePlan,
)
from mission.order import plan_tour
from mission.partition import exact_partition, kmeans_subregions
from mission.recipes import Fleet, VehicleSpec
from mission.sweep import (
    CONNECTOR_WEDGE_SHARE,
    WEDGE_SPUR_FRACTION,
    RouteDraft,
    build_route,
    fly_spur,
    orient_pieces,
    pieces_footprint,
    transit_length,
)
from mission.timing import lower_bound_time, segment_times, vertical_time
from mission.transit import FreeSpace

__all__ = ["SPLITS", "STRATEGIES", "PlanOptions", "plan"]

STRATEGIES = ("auto", "regions", "swarm")
SPLITS = ("time", "capability", "width")


@dataclass(frozen=True)
class PlanOptions:
    """Knobs of the planner (defaults are what ``fleetctl mission plan`` uses)."""

    target_coverage: float = 0.95
    """Fraction of P that counts as scanned (the paper: 95 %)."""
    strategy: str = "auto"
    split: str = "time"
    """time: equal predicted finishing times; capability: area ∝ w·v; width: the paper's ∝ w."""
    sidelap: float | None = None
    """Fraction of scan width shared by neighbouring lanes; None = the fleet's."""
    subregions: int | None = None
    """Number of KMeans subregions for the swarm strategy; None = number of vehicles."""
    sweep_angle_deg: float | None = None
    """Fix the lane direction (degrees counter-clockwise from east); None = optimise it."""
    angle_step_deg: float = 15.0
    refine_candidates: int = 3
    balance_iterations: int = 3
    seed: int = 0
    cell_m: float | None = None
    """Evaluation grid cell (m); None = smallest scan width / 4."""
    inset_m: float = 0.5
    """Lanes end this far inside the area boundary (metres)."""
    min_plan_coverage: float = 0.995
    """Plans first leave the small wedges at slanted lane ends; if the coverage falls below this,
    the strategy is planned again with boundary spurs over those wedges."""
    max_overlap_beyond_sidelap: float = 0.03
    """Where the coverage is completed (wedge spurs, scanning connectors), plans whose overlap
    (share of the area swept twice or more) exceeds the sidelap's own s / (1 − s) by more
    than this lose to ones within it that are as balanced and cover as much."""
    workers: int = 1
    """Processes for the independent lane-direction screens of the regions strategy (forked,
    POSIX only; 1 = all in this process). The plan is the same for any count."""


# --------------------------------------------------------------------------------- context


@dataclass
class _Context:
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
    """Balanced fills without offsets by ``_fill_key``: every search of the regions strategy
    (again with spurs inline, from home only, with split tops met) screens the same fills."""


@dataclass
class _Candidate:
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
    runners_up: list[_Candidate] = field(default_factory=list)
    """Other lane directions' best plans, completed too (``_complete_plan``): how a plan's
    coverage is completed (wedge work after the lanes, re-balanced) moves its time to the
    target coverage by more than the estimate that ranked them tells apart."""


def _candidate_angles(geom: BaseGeometry, opts: PlanOptions, full_turn: bool) -> list[float]:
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


def _cell_order(cells: list[Cell], start_sw: np.ndarray, first: int | None = None) -> list[int]:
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


def _speeds(kinds: list[LegKind], vehicle: VehicleSpec) -> np.ndarray:
    """Cruise speed per segment: transits at the vehicle's maximum speed (nothing is scanned
    there, so the sensor's speed limit does not apply), everything else at its scan speed."""
    transit = np.array([k == LegKind.TRANSIT for k in kinds], dtype=bool)
    return np.where(transit, max(vehicle.max_speed_mps, vehicle.speed_mps), vehicle.speed_mps)


def _finish_route(draft: RouteDraft, vehicle: VehicleSpec, climb_s: float) -> Route:
    """Attach predicted segment times (seconds from launch) to a drafted route."""
    pts = np.array(draft.points) if draft.points else np.zeros((0, 2))
    speeds = _speeds(draft.kinds, vehicle)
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


def _expected_target_time(routes: list[Route], widths: list[float], target: float) -> float:
    """Cheap estimate of the time to reach ``target`` coverage: each vehicle's swept area
    (scanning length × width) accrues linearly over its scanning span."""
    spans = []
    for r, w in zip(routes, widths, strict=True):
        idx = np.flatnonzero(r.scanning)
        if len(idx) == 0:
            continue
        lengths = np.linalg.norm(np.diff(r.points_en, axis=0), axis=1)[idx]
        spans.append((float(r.t_start_s[idx[0]]), float(r.t_end_s[idx[-1]]), lengths.sum() * w))
    if not spans:
        return math.inf
    s0, s1, amount = (np.array(x) for x in zip(*spans, strict=True))
    goal = target * amount.sum()
    lo, hi = float(s0.min()), float(s1.max())
    for _ in range(50):
        t = 0.5 * (lo + hi)
        done = (amount * np.clip((t - s0) / np.maximum(s1 - s0, 1e-9), 0, 1)).sum()
        lo, hi = (t, hi) if done < goal else (lo, t)
    return hi


_FILL_STYLES = (
    FillStyle(centre_last=True, reversible=True),
    FillStyle(centre_last=False, reversible=True),
    FillStyle(centre_last=True, reversible=False),
    FillStyle(centre_last=False, reversible=False),
)
_QUICK_MARGIN = 1.15
"""A quick swarm plan this much slower than the regions plan is not searched further."""
_MAX_BALANCE_ITERATIONS = 8
_BALANCED_SPREAD = 0.02
"""Balancing stops once the vehicles' predicted finishing times agree within this fraction."""


def _damping(iteration: int) -> float:
    """Share of the exact-minus-estimate error fed back per balancing pass: all of it at
    first, then half (the fill is piecewise, so full feedback can oscillate)."""
    return 1.0 if iteration == 0 else 0.5


def _spread(ends: np.ndarray) -> float:
    return float((ends.max() - ends.min()) / ends.max()) if len(ends) and ends.max() > 0 else 0.0


def _scan_end(route: Route) -> float:
    idx = np.flatnonzero(route.scanning)
    return float(route.t_end_s[idx[-1]]) if len(idx) else 0.0


# ------------------------------------------------------------------------ regions strategy


def _vehicle_orders(vehicles: list[VehicleSpec]) -> list[list[int]]:
    idx = list(range(len(vehicles)))
    orders = [
        sorted(idx, key=lambda i: (vehicles[i].speed_mps, vehicles[i].scan_width_m)),
        sorted(idx, key=lambda i: (-vehicles[i].speed_mps, vehicles[i].scan_width_m)),
        sorted(idx, key=lambda i: vehicles[i].scan_width_m),
        sorted(idx, key=lambda i: -vehicles[i].scan_width_m),
    ]
    # Slow vehicles in the middle of the stack, fast ones at both ends: suits an entry point
    # that faces the middle of the lanes' stack.
    by_speed = sorted(idx, key=lambda i: (vehicles[i].speed_mps, -vehicles[i].scan_width_m))
    for first_left in (True, False):
        left: list[int] = []
        right: list[int] = []
        for k, i in enumerate(by_speed):
            (left if (k % 2 == 0) == first_left else right).append(i)
        orders.append(left[::-1] + right)
    uniq: list[list[int]] = []
    for o in orders:
        if o not in uniq:
            uniq.append(o)
    return uniq


def _exact_routes(
    ctx: _Context,
    frame: SweepFrame,
    cells: list[Cell],
    pieces: list[list[LanePiece]],
    reversible: bool = True,
    *,
    deferred_spur_fraction: float | None = None,
    spur_budget: tuple[CoverageReport, float] | None = None,
) -> list[Route]:
    """Exact routes of the allocated pieces. ``deferred_spur_fraction``: wedge spurs of that
    size (× scan width) are swept after the lanes (``_dispatch_spurs``) instead of the
    context's inline ones. ``spur_budget`` = (coverage of the lanes alone, area wanted m²):
    only the spurs sweeping the most unseen area, until their sum reaches the area wanted."""
    defer = deferred_spur_fraction is not None
    fraction = deferred_spur_fraction if defer else ctx.spur_fraction
    home_sw = frame.to_sweep(ctx.home_en[None])[0]
    drafts = []
    spurs: list[list[tuple[np.ndarray, int]]] = []
    for i in range(len(ctx.vehicles)):
        if reversible:
            pieces[i] = orient_pieces(pieces[i], home_sw)
        own: list[tuple[np.ndarray, int]] = []
        end = None if defer else ctx.home_en
        draft = build_route(
            pieces[i], cells, frame, ctx.home_en, end, ctx.inside, ctx.outside,
            inset_m=ctx.opts.inset_m, wedge_spur_fraction=fraction,
            defer_spurs=own if defer else None, connector_wedge_share=ctx.connector_share,
        )  # fmt: skip
        drafts.append(draft)
        spurs.append(own)
    if defer and spur_budget is not None:
        spurs = _most_valuable(ctx, spurs, *spur_budget)
    if defer:
        _dispatch_spurs_best(ctx, drafts, spurs)
        for d in drafts:
            last = d.points[-1] if d.points else ctx.home_en  # no work: stays at home
            d.add(ctx.outside.path(last, ctx.home_en), LegKind.TRANSIT, False, -1)
    return [
        _finish_route(d, veh, ctx.climb_s[i])
        for i, (d, veh) in enumerate(zip(drafts, ctx.vehicles, strict=True))
    ]


def _most_valuable(
    ctx: _Context,
    spurs: list[list[tuple[np.ndarray, int]]],
    lanes_cov: CoverageReport,
    wanted_m2: float,
) -> list[list[tuple[np.ndarray, int]]]:
    """The spurs that sweep the most area the lanes leave unseen, best first, until they add
    up to ``wanted_m2`` (spurs that sweep nothing unseen are never kept)."""
    scored = []
    for i, own in enumerate(spurs):
        w = ctx.vehicles[i].scan_width_m
        for k, (sp, _) in enumerate(own):
            value = unseen_area_along(lanes_cov, sp, w)
            if value > 0:
                scored.append((value, i, k))
    scored.sort(reverse=True)
    keep: list[set[int]] = [set() for _ in spurs]
    total = 0.0
    for value, i, k in scored:
        if total >= wanted_m2:
            break
        keep[i].add(k)
        total += value
    return [[s for k, s in enumerate(own) if k in keep[i]] for i, own in enumerate(spurs)]


_SPUR_WIDTH_SHARE = 0.0
"""A spur laid along a vehicle's lanes may go to vehicles at least this share as wide."""


def _dispatch_spurs_best(
    ctx: _Context, drafts: list[RouteDraft], spurs: list[list[tuple[np.ndarray, int]]]
) -> None:
    """``_dispatch_spurs`` both ways (earliest finish first, longest spur first), keeping in
    ``drafts`` whichever finishes its last vehicle sooner (exact times). Wedges cluster
    where the area is ragged: taken earliest first, the vehicles working there keep most of
    them; longest first spreads them. Over bench/plan_corpus.py's 16 areas the homogeneous
    fleet's mean efficiency rose 0.7884 → 0.7927 (5 areas better, none worse); the
    heterogeneous fleet's plans stayed as they were."""
    other = [d.copy() for d in drafts]
    _dispatch_spurs(ctx, drafts, spurs)
    _dispatch_spurs(ctx, other, spurs, longest_first=True)
    busy = [i for i, d in enumerate(drafts) if d.points]
    if not busy:
        return

    def latest(ds: list[RouteDraft]) -> float:
        return max(_draft_times(ctx, [ds[i]], first=i)[0] for i in busy)

    if latest(other) < latest(drafts) - 1e-6:
        drafts[:] = other


_LONGEST_FIRST_WIDTH_RATIO = 1.25
"""Longest first, a spur goes only to vehicles within this ratio of the width it was laid
for: given to much wider ones, campus + no-fly × heterogeneous5 swept 3.4 % of its area
twice beyond the sidelap (the limit is 3 %)."""


def _dispatch_spurs(
    ctx: _Context,
    drafts: list[RouteDraft],
    spurs: list[list[tuple[np.ndarray, int]]],
    longest_first: bool = False,
) -> None:
    """Sweep the lane-end wedge spurs after the lanes, list-scheduled over the vehicles: each
    step gives the spur (either way round) to the vehicle that would finish it earliest, so
    the wedge work evens out the finishing times instead of adding to the busiest vehicle.
    A spur found along one vehicle's lanes goes only to vehicles at least
    ``_SPUR_WIDTH_SHARE`` as wide (it was laid for that footprint; 0: any). Times are
    estimated: straight transit at top speed and the spur at scan speed, each with one
    acceleration and one braking. ``longest_first``: each step
    takes the longest spur left (to the vehicle that would finish it earliest, among those
    within ``_LONGEST_FIRST_WIDTH_RATIO`` of its width), else the spur any vehicle would
    finish earliest."""
    n = len(ctx.vehicles)
    pool = [(sp, tag, i) for i in range(n) for sp, tag in spurs[i]]
    if not pool:
        return
    busy = [i for i in range(n) if drafts[i].points and np.any(drafts[i].scanning)]
    width = np.array([v.scan_width_m for v in ctx.vehicles])
    v_scan = np.array([v.speed_mps for v in ctx.vehicles])
    v_fast = np.array([max(v.max_speed_mps, v.speed_mps) for v in ctx.vehicles])
    acc = np.array([v.accel_mps2 for v in ctx.vehicles])
    t_free = np.array(_draft_times(ctx, drafts))
    pos = np.array([d.points[-1] if d.points else ctx.home_en for d in drafts])
    ends = np.array([[sp[0], sp[-1]] for sp, _, _ in pool])  # (P, 2 ends, 2)
    length = np.array([np.linalg.norm(np.diff(sp, axis=0), axis=1).sum() for sp, _, _ in pool])
    owner_w = np.array([width[o] for _, _, o in pool])
    left = np.ones(len(pool), dtype=bool)
    vb = np.array(busy)
    ok = width[vb][:, None] >= _SPUR_WIDTH_SHARE * owner_w[None, :] - 1e-9  # (B, P)
    if longest_first:
        ratio = _LONGEST_FIRST_WIDTH_RATIO
        wv = width[vb][:, None]
        ok &= (wv <= ratio * owner_w[None, :] + 1e-9) & (ratio * wv >= owner_w[None, :] - 1e-9)
    # Straight-line gaps are lower bounds of the transits (which go around holes): take the
    # best estimate, replace its gap by the real transit, until the best one is exact.
    extra = np.zeros((len(vb), len(pool), 2))
    exact = np.zeros((len(vb), len(pool), 2), dtype=bool)
    while left.any():
        gap = np.linalg.norm(ends[None, :, :, :] - pos[vb][:, None, None, :], axis=3)  # (B,P,2)
        take = left
        if longest_first:  # (its owner is always eligible: same width, busy)
            take = np.zeros_like(left)
            take[int(np.argmax(np.where(left, length, -1.0)))] = True
        while True:
            t = (
                t_free[vb][:, None, None]
                + (gap + extra) / v_fast[vb][:, None, None]
                + length[None, :, None] / v_scan[vb][:, None, None]
                + 2 * (v_fast[vb] + v_scan[vb])[:, None, None] / acc[vb][:, None, None]
            )
            t = np.where((ok & take[None, :])[:, :, None], t, np.inf)
            b, k, e = np.unravel_index(int(np.argmin(t)), t.shape)
            if exact[b, k, e]:
                break
            real = transit_length(ctx.inside, ctx.outside, pos[vb[b]], ends[k, e])
            extra[b, k, e] = max(real - gap[b, k, e], 0.0)
            exact[b, k, e] = True
        i = int(vb[b])
        sp, tag, _ = pool[k]
        path = sp[::-1] if e == 1 else sp
        fly_spur(drafts[i], path, tag, ctx.inside, ctx.outside)
        t_free[i] = _draft_times(ctx, drafts[i : i + 1], first=i)[0]
        pos[i] = path[-1]
        extra[b] = 0.0
        exact[b] = False
        left[k] = False


_FINALISTS = 3
"""Best plans (by the quick estimate) whose time to the target coverage is rastered exactly."""
_RESPUR_ITERATIONS = 6
"""Balancing passes with the wedge work fed back (each a fill and exact routes)."""
_RESPUR_GAIN = 0.3
"""Share of each vehicle's finishing-time error (wedge work included) fed back per pass. The
wedges go to whichever vehicle is free first, so a vehicle relieved of lanes for its wedges
draws others' wedges next pass: fed back in full, the finishing times swung 4-10 % apart
for six passes on the campus (homogeneous fleet); at 0.3 they settle within 2.5 %."""


def _best_by_coverage(ctx: _Context, finalists: list[tuple]) -> tuple:
    """Of the few best-scored plans, the one whose rastered time to the target coverage is
    the shortest (the estimate ranks close plans imperfectly)."""
    finalists = sorted(finalists, key=lambda f: f[0])[:_FINALISTS]
    widths = [v.scan_width_m for v in ctx.vehicles]

    def exact(f: tuple) -> tuple[bool, bool, float]:
        cov = evaluate_coverage(
            ctx.area.scan_en,
            list(zip(f[1], widths, strict=True)),
            target_coverage=ctx.opts.target_coverage,
            cell_m=ctx.opts.cell_m,
        )
        # Balanced first; then plans that reach the coverage wanted without spurs.
        return (f[0][0], cov.coverage < ctx.opts.min_plan_coverage, cov.time_to_target_s)

    return min(finalists, key=exact)


def _plan_regions(ctx: _Context) -> _Candidate:
    opts = ctx.opts
    scan = ctx.area.scan_en
    n = len(ctx.vehicles)
    # Per layout key: the lane direction (radians), + 2π for its alternative cell order.
    cache = ctx.layouts
    orders = _vehicle_orders(ctx.vehicles)

    # Balanced fills without offsets (``_fill_key``): the local search revisits orders, each
    # refinement starts from the fill its screen made, and later searches screen them again.
    fills = ctx.plain_fills

    def plain_fill(
        angle: float, vorder: list[int], style: FillStyle
    ) -> tuple[list[list[LanePiece]], np.ndarray, float]:
        return _plain_fill(ctx, cache, fills, angle, vorder, style)

    def screen(angle: float, vorder: list[int], style: FillStyle) -> float:
        _, cells, _, _, _ = cache[angle]
        if opts.split != "time":
            # Fixed splits do not balance; screen by lane count (fewest turns).
            return sum(c.y_hi - c.y_lo for c in cells)
        return plain_fill(angle, vorder, style)[2]

    def screen_all(jobs: list[tuple[float, list[int], FillStyle]]) -> list[float]:
        """``screen`` of each job; the fills it needs in ``opts.workers`` processes."""
        if opts.split == "time" and opts.workers > 1:
            keys = list(dict.fromkeys((a, tuple(v), st) for a, v, st in jobs))
            keys = [k for k in keys if _fill_key(ctx, *k) not in fills]
            if len(keys) > 1:
                fills.update(_fork_map(_screen_job, keys, opts.workers, (ctx, cache, fills)))
        return [screen(a, v, st) for a, v, st in jobs]

    # Stage 1: every direction with two representative vehicle orders; stage 2: all orders
    # for the best directions.
    first = []
    # Large fleets: a coarser fan of directions (each fill is proportionally dearer).
    fan = opts if n <= 10 else replace(opts, angle_step_deg=max(opts.angle_step_deg, 30.0))
    stage1 = orders[:1] + orders[-1:] if opts.split == "time" and n <= 10 else orders[:1]
    jobs: list[tuple[float, list[int], FillStyle]] = []
    for angle in _candidate_angles(scan, fan, full_turn=True):
        if angle in cache:  # laid out by an earlier search
            frame, cells, order, home_sw, siblings = cache[angle]
        else:
            frame = SweepFrame(angle)
            cells = decompose(frame.geometry_to_sweep(scan))
            if not cells:
                continue
            home_sw = frame.to_sweep(ctx.home_en[None])[0]
            order = _cell_order(cells, home_sw)
            siblings = cell_siblings(cells)
            cache[angle] = (frame, cells, order, home_sw, siblings)
        jobs += [(angle, vorder, FillStyle()) for vorder in stage1]
        # Where the direction cuts the area into several cells, the order from the cell
        # nearest home sweeps one way and comes back for the rest (a transit for someone):
        # also screen the cells swept from the lowest one up, keyed by angle + 2π.
        lowest = min(range(len(cells)), key=lambda c: (cells[c].y_lo, cells[c].centroid[0]))
        if order[0] != lowest:
            key = angle + 2 * math.pi
            if key not in cache:
                upward = _cell_order(cells, home_sw, first=lowest)
                cache[key] = (frame, cells, upward, home_sw, siblings)
            jobs += [(key, vorder, FillStyle()) for vorder in stage1]
    first = [(t, *job) for t, job in zip(screen_all(jobs), jobs, strict=True)]
    first.sort(key=lambda s: s[0])
    screened = list(first)
    if opts.split == "time":
        top_angles = []
        for _, angle, _, _ in first:
            if angle not in top_angles:
                top_angles.append(angle)
            if len(top_angles) == 4:
                break
        jobs = []
        for rank, angle in enumerate(top_angles):
            # The best two directions also try budgeting routes as laid (not reversible).
            styles = _FILL_STYLES if rank < 2 else _FILL_STYLES[:2]
            for k, vorder in enumerate(orders):
                for style in styles:
                    if style == FillStyle() and orders[k] in stage1:
                        continue  # screened in stage 1
                    jobs.append((angle, vorder, style))
        screened += [(t, *job) for t, job in zip(screen_all(jobs), jobs, strict=True)]
    if not screened:
        raise PlanError("the scan zone has no sweepable area; check the area and no-fly zones")
    screened.sort(key=lambda s: s[0])
    if opts.split == "time" and 2 < n <= 10:
        # Local search on the vehicle order from the best candidate of each of the best few
        # directions: the best of its neighbours (pairs swapped, one vehicle moved elsewhere)
        # while that helps. Every order it screens is a candidate (the screen ranks close
        # ones imperfectly: the refinement below picks among the best few).
        # The searches step together: one batch of screens per round (forked once).
        searching = _search_starts(screened)
        for _ in range(_ORDER_ROUNDS):
            batch = [
                (a, trial, st) for _, a, vo, st in searching for trial in _order_neighbours(vo)
            ]
            if not batch:
                break
            times = iter(screen_all(batch))
            screened += [(next(times), a, trial, st) for a, trial, st in batch]
            moved = []
            for t_best, angle, _, style in searching:
                mine = [c for c in screened[-len(batch) :] if c[1] == angle and c[3] == style]
                step = min(mine, key=lambda c: c[0])
                if step[0] < t_best - 0.5:
                    moved.append(step)
            searching = moved
        screened.sort(key=lambda s: s[0])
    # Refine the best few of each fill style (the screen's estimate can misjudge them).
    picked = []
    for style in _FILL_STYLES:
        distinct = {(c[1], tuple(c[2])): c for c in reversed(screened) if c[3] == style}
        ranked = sorted(distinct.values(), key=lambda s: s[0])
        picked += ranked[: max(opts.refine_candidates - 1, 1)]
    screened = sorted(picked, key=lambda s: s[0])
    jobs = [(angle, tuple(vorder), style) for _, angle, vorder, style in screened]
    if opts.workers > 1 and len(jobs) > 1 and opts.split == "time":
        # (Fixed splits refine in one pass each: not worth a fork.)
        refined = _fork_map(_refine_job, jobs, opts.workers, (ctx, cache, fills))
    else:
        refined = [_refine(ctx, cache, fills, *job) for job in jobs]
    finalists: list[tuple] = [f for batch in refined for f in batch]
    best = min(finalists, key=lambda f: f[0]) if finalists else None  # the first of the best
    assert best is not None
    chosen = _best_by_coverage(ctx, finalists) if n <= 10 else best
    cand = _regions_candidate(ctx, cache, chosen)
    if n <= _RUNNERS_UP_MAX_VEHICLES and opts.split == "time":
        seen = {chosen[3]}
        for f in sorted(finalists, key=lambda f: f[0]):
            if len(cand.runners_up) == _RUNNERS_UP:
                break
            if f[3] not in seen:
                seen.add(f[3])
                cand.runners_up.append(_regions_candidate(ctx, cache, f))
    return cand


_RUNNERS_UP = 1
"""Lane directions (layout keys) besides the chosen one whose best finalist is completed too."""
_RUNNERS_UP_MAX_VEHICLES = 10
"""Fleets up to this size complete runners-up (each completion costs about one refinement)."""


def _regions_candidate(ctx: _Context, cache: dict, finalist: tuple) -> _Candidate:
    """The regions plan of one finalist (score, routes, pieces, layout key, fill state):
    its claimed regions, notes and the ``respur`` that completes its coverage."""
    opts = ctx.opts
    n = len(ctx.vehicles)
    widths = [v.scan_width_m for v in ctx.vehicles]
    _, routes, pieces, angle, fill_state = finalist
    scan = ctx.area.scan_en
    frame, cells, order, home_sw, siblings = cache[angle]
    claims = [
        unary_union(pieces_footprint(pieces[i], cells, frame, opts.inset_m)) for i in range(n)
    ]
    regions = exact_partition(scan, claims)
    strips = [[g for g in getattr(r, "geoms", [r]) if not g.is_empty] for r in regions]
    finish = [{i: _scan_end(routes[i])} if pieces[i] else {} for i in range(n)]
    notes = [f"regions: lanes at {math.degrees(frame.angle_rad) % 180:.0f}° from east"]
    if angle >= 2 * math.pi:
        notes.append(f"regions: {_UPWARD_NOTE}, not from the one nearest home")
    kept = [list(p) for p in pieces]

    def respur(fraction: float, budget: tuple[CoverageReport, float] | None) -> list[Route]:
        """Routes with the wedges swept after the lanes; the lanes re-balanced (exact times
        with the wedge work fed back into the fill) until the vehicles finish together, or
        for ``_RESPUR_ITERATIONS`` passes: of those, the first to reach the target coverage
        (of those covering ``min_plan_coverage``, if any does)."""
        vorder, style, offsets, approx, t_fill = fill_state
        style = replace(style, meet_split_tops=ctx.meet_split_tops)
        starts = [VehicleStart(home_sw, float(ctx.climb_s[i])) for i in range(n)]
        offsets = offsets.copy()
        work = [list(p) for p in kept]
        chosen: tuple[tuple[bool, float], list[Route]] | None = None
        target = opts.target_coverage
        for it in range(_RESPUR_ITERATIONS if approx is not None else 1):
            rts = _exact_routes(
                ctx, frame, cells, work, it > 0 and style.reversible,
                deferred_spur_fraction=fraction, spur_budget=budget,
            )  # fmt: skip
            spread = _spread(np.array([_scan_end(r) for r, p in zip(rts, work, strict=True) if p]))
            # Covering enough, then the earliest time to the target coverage (rastered: the
            # wedges' share is what matters). Not the pass whose scans end closest together
            # (``_rank``).
            cov = evaluate_coverage(
                scan, list(zip(rts, widths, strict=True)), target_coverage=target,
                cell_m=opts.cell_m,
            )  # fmt: skip
            score = (cov.coverage < opts.min_plan_coverage, cov.time_to_target_s)
            if chosen is None or score < chosen[0]:
                chosen = (score, rts)
            if spread <= _BALANCED_SPREAD or approx is None:
                break
            for i in range(n):
                if work[i]:
                    offsets[i] += _RESPUR_GAIN * _damping(it) * (_scan_end(rts[i]) - approx[i])
            work, approx, t_fill = balanced_fill(
                cells, order, ctx.vehicles, vorder, starts,
                sidelap=ctx.sidelap, inset_m=opts.inset_m, offsets_s=offsets, style=style,
                siblings=siblings, t_hint=t_fill,
            )  # fmt: skip
        assert chosen is not None
        return chosen[1]

    return _Candidate("regions", routes, strips, regions, None, notes, finish, respur)


_UPWARD_NOTE = "cells swept from the lowest one up"

_ORDER_ROUNDS = 2
"""Improving moves the vehicle-order search makes from each start at most."""
_ORDER_STARTS = 3
"""Lane directions whose best screened candidate starts a vehicle-order search."""


def _search_starts(screened: list[tuple]) -> list[tuple]:
    """The best screened candidate (time, angle, order, style) of each of the
    ``_ORDER_STARTS`` best lane directions (``screened`` is sorted, best first)."""
    starts: list[tuple] = []
    for cand in screened:
        if all(cand[1] != s[1] for s in starts):
            starts.append(cand)
        if len(starts) == _ORDER_STARTS:
            break
    return starts


_MOVE_MAX_VEHICLES = 6
"""Up to this many vehicles the order search also moves single vehicles; beyond, it only
swaps pairs (moves add about n² more screens per step: 10 vehicles planned 2× slower)."""


def _order_neighbours(vorder: list[int]) -> list[list[int]]:
    """The vehicle orders one move away: two vehicles swapped, or (up to
    ``_MOVE_MAX_VEHICLES``) one moved to another place; without repeats."""
    n = len(vorder)
    out: dict[tuple[int, ...], None] = {}
    for a in range(n - 1):
        for b in range(a + 1, n):
            trial = list(vorder)
            trial[a], trial[b] = trial[b], trial[a]
            out[tuple(trial)] = None
    for i in range(n if n <= _MOVE_MAX_VEHICLES else 0):
        for j in range(n):
            if i != j:
                trial = list(vorder)
                trial.insert(j, trial.pop(i))
                out[tuple(trial)] = None
    out.pop(tuple(vorder), None)
    return [list(t) for t in out]


def _fill_key(
    ctx: _Context, angle: float, vorder: list[int] | tuple[int, ...], style: FillStyle
) -> tuple:
    """Key of a plain fill in ``_Context.plain_fills``: layout key, vehicle order, style and
    the context's ``meet_split_tops`` (which the fill's style takes on)."""
    return (angle, tuple(vorder), style, ctx.meet_split_tops)


def _plain_fill(
    ctx: _Context, cache: dict, fills: dict, angle: float, vorder: list[int], style: FillStyle
) -> tuple[list[list[LanePiece]], np.ndarray, float]:
    """The balanced fill without offsets of one lane direction, vehicle order and style,
    computed once (``fills``); the caller gets its own lists."""
    key = _fill_key(ctx, angle, vorder, style)
    if key not in fills:
        _, cells, order, home_sw, siblings = cache[angle]
        starts = [VehicleStart(home_sw, float(ctx.climb_s[i])) for i in range(len(ctx.vehicles))]
        fills[key] = balanced_fill(
            cells, order, ctx.vehicles, list(vorder), starts,
            sidelap=ctx.sidelap, inset_m=ctx.opts.inset_m, siblings=siblings,
            style=replace(style, meet_split_tops=ctx.meet_split_tops),
        )  # fmt: skip
    pieces, approx, t = fills[key]
    return [list(p) for p in pieces], approx.copy(), t


def _refine(
    ctx: _Context,
    cache: dict,
    fills: dict,
    angle: float,
    vorder: tuple[int, ...],
    style: FillStyle,
) -> list[tuple]:
    """Exact routes of one screened candidate, re-balanced with the exact times fed back
    into the fill; every pass is a finalist (score, routes, pieces, angle, fill state)."""
    opts = ctx.opts
    n = len(ctx.vehicles)
    widths = [v.scan_width_m for v in ctx.vehicles]
    vorder_l = list(vorder)
    frame, cells, order, home_sw, siblings = cache[angle]
    starts = [VehicleStart(home_sw, float(ctx.climb_s[i])) for i in range(n)]
    offsets = np.zeros(n)
    out: list[tuple] = []
    t_fill: float | None = None  # the last balanced fill's T (s): the next one's hint
    for it in range(_MAX_BALANCE_ITERATIONS if opts.split == "time" else 1):
        if opts.split == "time" and not offsets.any():
            pieces, approx, t_fill = _plain_fill(ctx, cache, fills, angle, vorder_l, style)
        elif opts.split == "time":
            pieces, approx, t_fill = balanced_fill(
                cells, order, ctx.vehicles, vorder_l, starts,
                sidelap=ctx.sidelap, inset_m=opts.inset_m, offsets_s=offsets, siblings=siblings,
                style=replace(style, meet_split_tops=ctx.meet_split_tops), t_hint=t_fill,
            )  # fmt: skip
        else:
            pieces = split_fixed(
                cells, order, ctx.vehicles, vorder_l, starts,
                mode=opts.split, sidelap=ctx.sidelap, inset_m=opts.inset_m,
            )  # fmt: skip
            approx = None
        routes = _exact_routes(ctx, frame, cells, pieces, style.reversible)
        ends = np.array([_scan_end(r) for r, p in zip(routes, pieces, strict=True) if p])
        # Prefer balanced plans: equal finishing times is the allocation's contract.
        score = (
            _spread(ends) > 2 * _BALANCED_SPREAD,
            _expected_target_time(routes, widths, opts.target_coverage),
        )
        # What a re-balance needs: how the pieces were filled (None for fixed splits).
        fill_state = (vorder_l, style, offsets.copy(), approx, t_fill)
        out.append((score, routes, [list(p) for p in pieces], angle, fill_state))
        if approx is None:
            break
        if it + 1 >= opts.balance_iterations and _spread(ends) <= _BALANCED_SPREAD:
            break
        for i in range(n):
            if pieces[i]:
                offsets[i] += _damping(it) * (_scan_end(routes[i]) - approx[i])
    return out


_FORK_STATE: tuple | None = None
"""A worker's inputs (ctx, cache, fills): set in the parent just before the fork, inherited."""


def _screen_job(key: tuple[float, tuple[int, ...], FillStyle]) -> tuple:
    assert _FORK_STATE is not None
    ctx, cache, fills = _FORK_STATE
    return _fill_key(ctx, *key), _plain_fill(ctx, cache, fills, *key)


def _refine_job(key: tuple[float, tuple[int, ...], FillStyle]) -> list[tuple]:
    assert _FORK_STATE is not None
    return _refine(*_FORK_STATE, *key)


def _fork_map(fn: Callable, keys: list, workers: int, state: tuple) -> list:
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


# -------------------------------------------------------------------------- swarm strategy


def _append_pieces(
    ctx: _Context,
    drafts: list[RouteDraft],
    frame: SweepFrame,
    cells: list[Cell],
    pieces: list[list[LanePiece]],
    pos_en: list[np.ndarray],
    piece_offsets: list[int],
) -> list[RouteDraft]:
    out = []
    for i in range(len(ctx.vehicles)):
        d = drafts[i].copy()
        if pieces[i]:
            pieces[i] = orient_pieces(pieces[i], frame.to_sweep(pos_en[i][None])[0])
            build_route(
                pieces[i], cells, frame, pos_en[i], None, ctx.inside, ctx.outside,
                inset_m=ctx.opts.inset_m, draft=d, piece_offset=piece_offsets[i],
                wedge_spur_fraction=ctx.spur_fraction, connector_wedge_share=ctx.connector_share,
            )  # fmt: skip
        out.append(d)
    return out


def _draft_times(ctx: _Context, drafts: list[RouteDraft], first: int = 0) -> list[float]:
    """Exact time (s from launch) at the end of each draft (vehicle stopping there);
    ``drafts[k]`` belongs to vehicle ``first + k``."""
    out = []
    for i, d in enumerate(drafts, start=first):
        pts = np.array(d.points) if d.points else np.zeros((0, 2))
        speeds = _speeds(d.kinds, ctx.vehicles[i])
        out.append(float(ctx.climb_s[i] + segment_times(pts, ctx.vehicles[i], speeds).sum()))
    return out


def _swarm_angles(region: BaseGeometry) -> list[float]:
    """A quick plan's lane directions: along the long side of the minimum rotated rectangle."""
    rect = np.asarray(region.minimum_rotated_rectangle.exterior.coords)
    edges = np.diff(rect[:3], axis=0)
    k = int(np.argmax(np.linalg.norm(edges, axis=1)))
    a = math.atan2(edges[k, 1], edges[k, 0]) % math.pi
    return [a]


def _spread_of(pieces: list[list[LanePiece]], times: list[float]) -> float:
    """Spread of the finishing times of the vehicles that have work."""
    return _spread(np.array([t for t, p in zip(times, pieces, strict=True) if p]))


def _balance_subregion(
    ctx: _Context,
    drafts: list[RouteDraft],
    frame: SweepFrame,
    cells: list[Cell],
    order: list[int],
    vorder: list[int],
    starts: list[VehicleStart],
    pieces: list[list[LanePiece]],
    approx: np.ndarray,
    new: list[RouteDraft],
    times: list[float],
    pos_en: list[np.ndarray],
    piece_count: list[int],
) -> tuple:
    """Feed the exact route times back into the fill until the vehicles finish the subregion
    together; returns the most balanced (spread, frame, cells, pieces, drafts, times)."""
    opts = ctx.opts
    n = len(ctx.vehicles)
    offsets = np.zeros(n)
    kept = (_spread_of(pieces, times), frame, cells, pieces, new, times)
    for it in range(1, _MAX_BALANCE_ITERATIONS):
        if it >= opts.balance_iterations and kept[0] <= _BALANCED_SPREAD:
            break
        for i in range(n):
            if pieces[i]:
                offsets[i] += _damping(it - 1) * (times[i] - approx[i])
        pieces, approx, _ = balanced_fill(
            cells, order, ctx.vehicles, vorder, starts,
            sidelap=ctx.sidelap, inset_m=opts.inset_m, offsets_s=offsets,
        )  # fmt: skip
        new = _append_pieces(ctx, drafts, frame, cells, pieces, pos_en, piece_count)
        times = _draft_times(ctx, new)
        if _spread_of(pieces, times) < kept[0]:
            kept = (_spread_of(pieces, times), frame, cells, pieces, new, times)
    return kept


def _plan_swarm(ctx: _Context, quick: bool = False) -> _Candidate:
    """The paper's strategy. ``quick``: one lane direction per subregion and one balancing
    pass, to estimate whether the full search is worth it."""
    opts = ctx.opts
    scan = ctx.area.scan_en
    n = len(ctx.vehicles)
    k = opts.subregions or n
    regions, hulls, _ = kmeans_subregions(scan, k, seed=opts.seed)
    centroids = np.array([np.asarray(r.centroid.coords[0]) for r in regions])
    tour = plan_tour(centroids, ctx.home_en)
    drafts = [RouteDraft([], [], [], []) for _ in range(n)]
    pos_en = [ctx.home_en.copy() for _ in range(n)]
    t_free = [float(c) for c in ctx.climb_s]
    moving = [False] * n
    strips: list[list[BaseGeometry]] = [[] for _ in range(n)]
    finish: list[dict[int, float]] = [{} for _ in range(n)]
    hull_overlap = sum(
        hulls[i].intersection(hulls[j]).area for i in range(len(hulls)) for j in range(i)
    )
    notes = [
        f"swarm: {len(regions)} subregions; the paper's hulls ∩ P overlapped by "
        f"{hull_overlap:.0f} m² and missed {scan.area - unary_union(hulls).area:.0f} m², "
        "fixed by the Voronoi partition"
    ]
    piece_count = [0] * n
    spans: list[dict[int, tuple[int, int]]] = [{} for _ in range(n)]
    for j in tour.improved_order:
        region = regions[j]
        angles = (
            _swarm_angles(region)
            if quick
            else _candidate_angles(region, replace(opts, angle_step_deg=45.0), True)
        )
        options = []
        for angle in angles:
            frame = SweepFrame(angle)
            cells = decompose(frame.geometry_to_sweep(region))
            if not cells:
                continue
            pos_sw = [frame.to_sweep(p[None])[0] for p in pos_en]
            mean_sw = np.mean(pos_sw, axis=0)
            order = _cell_order(cells, mean_sw)
            vorder = sorted(range(n), key=lambda i: (pos_sw[i][1], pos_sw[i][0]))
            starts = [VehicleStart(pos_sw[i], t_free[i], moving[i]) for i in range(n)]
            if opts.split == "time":
                pieces, approx, t = balanced_fill(
                    cells, order, ctx.vehicles, vorder, starts,
                    sidelap=ctx.sidelap, inset_m=opts.inset_m,
                )  # fmt: skip
            else:
                pieces = split_fixed(
                    cells, order, ctx.vehicles, vorder, starts,
                    mode=opts.split, sidelap=ctx.sidelap, inset_m=opts.inset_m,
                )  # fmt: skip
                approx = None
                t = sum(c.y_hi - c.y_lo for c in cells)
            # Prefer directions whose fill balances (the sequential fill can leave the last
            # vehicle short where lanes end awkwardly), then the earliest finish.
            unbalanced = (
                approx is not None
                and _spread(np.array([a for a, p in zip(approx, pieces, strict=True) if p]))
                > 2 * _BALANCED_SPREAD
            )
            options.append(((unbalanced, t), frame, cells, order, vorder, starts, pieces, approx))
        if not options:
            continue
        options.sort(key=lambda o: o[0])
        chosen = None
        for _, frame, cells, order, vorder, starts, pieces, approx in options[:3]:
            new = _append_pieces(ctx, drafts, frame, cells, pieces, pos_en, piece_count)
            times = _draft_times(ctx, new)
            result = (_spread_of(pieces, times), frame, cells, pieces, new, times)
            if approx is not None and not quick:
                result = _balance_subregion(
                    ctx, drafts, frame, cells, order, vorder, starts, pieces, approx, new,
                    times, pos_en, piece_count,
                )  # fmt: skip
            if chosen is None or result[0] < chosen[0]:
                chosen = result
            if chosen[0] <= 2 * _BALANCED_SPREAD or approx is None or quick:
                break
        assert chosen is not None
        _, frame, cells, pieces, new, times = chosen
        drafts = new
        for i in range(n):
            if pieces[i]:
                pos_en[i] = frame.to_en(pieces[i][-1].end[None])[0]
                t_free[i] = times[i]
                moving[i] = True
                strips[i].extend(pieces_footprint(pieces[i], cells, frame, opts.inset_m))
                spans[i][j] = (piece_count[i], piece_count[i] + len(pieces[i]))
                piece_count[i] += len(pieces[i])
    routes = []
    for i, veh in enumerate(ctx.vehicles):
        d = drafts[i]
        start = d.points[-1] if d.points else ctx.home_en
        if not d.points:
            d.add(np.array([ctx.home_en, ctx.home_en]), LegKind.TRANSIT, False, -1)
        else:
            d.add(ctx.outside.path(start, ctx.home_en), LegKind.TRANSIT, False, -1)
        routes.append(_finish_route(d, veh, ctx.climb_s[i]))
    # Re-time the subregion finishes on the final routes (corners at the joins included).
    for i in range(n):
        for j, (a, b) in spans[i].items():
            mask = (routes[i].strip_index >= a) & (routes[i].strip_index < b)
            finish[i][j] = float(routes[i].t_end_s[mask].max())
    return _Candidate("swarm", routes, strips, regions, tour, notes, finish)


# ---------------------------------------------------------------------------------- facade


def _package(ctx: _Context, cand: _Candidate, alternatives: dict[str, float], t0: float) -> Plan:
    cov = evaluate_coverage(
        ctx.area.scan_en,
        [(r, v.scan_width_m) for r, v in zip(cand.routes, ctx.vehicles, strict=True)],
        target_coverage=ctx.opts.target_coverage,
        cell_m=ctx.opts.cell_m,
    )
    vplans = []
    for i, veh in enumerate(ctx.vehicles):
        r = cand.routes[i]
        scan_end = _scan_end(r)
        flight_end = float(r.t_end_s[-1]) if r.segment_count else float(ctx.climb_s[i])
        land = vertical_time(veh.altitude_or(ctx.fleet.altitude_m), veh)
        total = flight_end + land
        area_i = float(unary_union(cand.strips[i]).area) if cand.strips[i] else 0.0
        vplans.append(
            VehiclePlan(
                vehicle=veh,
                route=r,
                strips=tuple(cand.strips[i]),
                area_m2=area_i,
                scan_end_s=scan_end,
                return_s=total - scan_end,
                energy_j=veh.cruise_power_w * total,
            )
        )
    order_rank = {}
    if cand.tour is not None:
        order_rank = {j: r for r, j in enumerate(cand.tour.improved_order)}
    subregions = tuple(
        Subregion(id=j, order=order_rank.get(j, j), polygon_en=g)
        for j, g in enumerate(cand.subregions)
        if not g.is_empty
    )
    lb = lower_bound_time(
        ctx.area.scan_en, tuple(ctx.home_en), tuple(ctx.vehicles), ctx.fleet.altitude_m
    )
    alternatives = dict(alternatives)
    alternatives[cand.strategy] = cov.time_to_target_s
    notes = list(cand.notes)
    idle = [v.vehicle.id for v in vplans if not np.any(v.route.scanning)]
    if idle:
        notes.append(f"no work for {', '.join(idle)}: the others finish sooner without them")
    return Plan(
        area=ctx.area,
        fleet=ctx.fleet,
        strategy=cand.strategy,
        subregions=subregions,
        tour=cand.tour,
        vehicles=tuple(vplans),
        coverage=cov,
        predicted_mission_time_s=cov.time_to_target_s,
        lower_bound_time_s=lb,
        alternatives=alternatives,
        planning_time_s=time.perf_counter() - t0,
        sidelap=ctx.sidelap,
        notes=tuple(notes),
        subregion_finish_s=tuple(cand.subregion_finish),
    )


def _context(area: Area, fleet: Fleet, opts: PlanOptions) -> _Context:
    if opts.strategy not in STRATEGIES:
        raise PlanError(
            f"unknown strategy {opts.strategy!r}; choose one of {', '.join(STRATEGIES)}"
        )
    if opts.split not in SPLITS:
        raise PlanError(f"unknown split {opts.split!r}; choose one of {', '.join(SPLITS)}")
    if not 0.0 < opts.target_coverage <= 1.0:
        raise PlanError(f"target coverage {opts.target_coverage} is outside (0, 1]; give e.g. 0.95")
    if opts.subregions is not None and opts.subregions < 1:
        raise PlanError(f"subregions = {opts.subregions}; give a count of at least 1")
    if opts.workers < 1:
        raise PlanError(f"workers = {opts.workers}; give a process count of at least 1")
    sidelap = fleet.sidelap if opts.sidelap is None else opts.sidelap
    if not 0.0 <= sidelap < 0.5:
        raise PlanError(f"sidelap {sidelap} is outside [0, 0.5); give e.g. 0.05")
    home_pt = check_home_clear(area, fleet)
    home = np.array([home_pt.x, home_pt.y])
    no_fly = area.no_fly_en
    vehicles = list(fleet.vehicles)
    climb = np.array([vertical_time(v.altitude_or(fleet.altitude_m), v) for v in vehicles])
    return _Context(
        area=area,
        fleet=fleet,
        vehicles=vehicles,
        home_en=home,
        sidelap=sidelap,
        inside=FreeSpace(area.scan_en),
        outside=FreeSpace(None, no_fly if not no_fly.is_empty else None),
        climb_s=climb,
        opts=opts,
    )


def _inline_spurs(
    ctx: _Context, make: Callable[[_Context], _Candidate], best: Plan, plans: list[Plan], t0: float
) -> Plan:
    """Plan the strategy again with boundary spurs flown where the wedges are, larger
    wedges first, while the coverage is short of ``min_plan_coverage``."""
    for fraction in (WEDGE_SPUR_FRACTION, WEDGE_SPUR_FRACTION / 3):
        if best.coverage.coverage >= ctx.opts.min_plan_coverage:
            break
        if any(p.predicted_mission_time_s <= best.predicted_mission_time_s for p in plans):
            # Spurs only add flight time: this strategy cannot win any more.
            best = replace(best, notes=(*best.notes, "not refined with coverage spurs"))
            break
        ctx.spur_fraction = fraction
        spurred = _package(ctx, make(ctx), {}, t0)
        if spurred.coverage.coverage > best.coverage.coverage:
            note = f"boundary spurs cover lane-end wedges over {fraction:.2g} scan widths"
            best = replace(spurred, notes=(*spurred.notes, note))
    ctx.spur_fraction = math.inf
    return best


_SPUR_SHARES = (1.1, 1.5, 2.0, 3.0, 4.0, math.inf)
"""Multiples of the missing coverage the deferred wedge spurs are chosen to add, tried in
turn (inf: every wedge over a third of a scan width). Each step adds spur work to every
vehicle; a step from 1.5 to 4 at once left campus × heterogeneous5 with 36 s more mission time
than the 2.0 step that balances it."""


def _deferred_spurs(ctx: _Context, cand: _Candidate, best: Plan, t0: float) -> Plan:
    """The same lanes with the wedges swept after them (``_Candidate.respur``): the bulk of
    the area is covered before any wedge work, the wedges complete the coverage. Only the
    most valuable wedges first: enough for each of ``_SPUR_SHARES`` times the missing
    coverage in turn, until they cover enough."""
    assert cand.respur is not None
    lanes = best.coverage
    inside_m2 = float(lanes.inside.sum()) * lanes.cell_m**2
    missing = max(ctx.opts.min_plan_coverage - lanes.coverage, 0.0) * inside_m2
    fraction = WEDGE_SPUR_FRACTION / 3
    short = ctx.opts.min_plan_coverage

    def key(p: Plan) -> tuple[bool, bool, float]:
        # Overlap as ``_rank`` weighs it: a larger share of spurs may finish sooner (the
        # lanes re-balance around it) but sweep the lanes' area again beyond the limit.
        return (p.coverage.coverage < short, _overlapping(ctx, p), p.predicted_mission_time_s)

    kept = None
    for share in _SPUR_SHARES:
        budget = (lanes, share * missing) if math.isfinite(share) else None
        spurred = _package(ctx, replace(cand, routes=cand.respur(fraction, budget)), {}, t0)
        if kept is None or key(spurred) < key(kept):
            kept = spurred
        if not key(kept)[0]:
            break  # covers enough
    assert kept is not None
    if kept.coverage.coverage <= best.coverage.coverage:
        return best
    return replace(kept, notes=(*kept.notes, "lane-end wedges swept after the lanes"))


def _overlapping(ctx: _Context, p: Plan) -> bool:
    """Does ``p`` sweep more than ``max_overlap_beyond_sidelap`` of the area twice beyond
    the sidelap's own share s / (1 − s)?"""
    s = p.sidelap
    return p.coverage.overlap - s / (1.0 - s) > ctx.opts.max_overlap_beyond_sidelap


def _rank(ctx: _Context, p: Plan) -> tuple[float, bool, float]:
    """Order of the ways to complete a plan's coverage: covering enough (else the least short
    of ``min_plan_coverage``), overlap within ``max_overlap_beyond_sidelap``, then the
    earliest time to the target coverage. Not how close together the vehicles end their
    scans: the lanes are balanced by the fill, and the wedge spurs after them go to whoever
    is free first; plans ranked by their scan ends' spread first kept, over bench/
    plan_corpus.py's 32 cases, a mean efficiency 0.6 points lower, and in one case a plan that
    reached 95 % 20 s later and ended its scans 78 s later than the plan passed over."""
    return (
        max(ctx.opts.min_plan_coverage - p.coverage.coverage, 0.0),
        _overlapping(ctx, p),
        p.predicted_mission_time_s,
    )


def _sparing_connectors(ctx: _Context, cand: _Candidate, t0: float) -> Plan:
    """The same lanes with the connectors scanning only next to lane ends whose wedges reach
    beyond ``CONNECTOR_WEDGE_SHARE`` × the scan width, then wedge spurs after the lanes if
    the coverage falls short: lanes slightly slanted to an edge leave many shallow wedges,
    whose scanned connectors sweep far more of the lanes' area again than they gain."""
    assert cand.respur is not None
    share = ctx.connector_share
    ctx.connector_share = CONNECTOR_WEDGE_SHARE
    try:
        again = _package(ctx, replace(cand, routes=cand.respur(math.inf, None)), {}, t0)
        if again.coverage.coverage < ctx.opts.min_plan_coverage:
            again = _deferred_spurs(ctx, cand, again, t0)
    finally:
        ctx.connector_share = share
    note = f"connectors scan only wedges beyond {CONNECTOR_WEDGE_SHARE:g} scan widths"
    return replace(again, notes=(*again.notes, note))


def _complete_plan(
    ctx: _Context,
    make: Callable[[_Context], _Candidate],
    plans: list[Plan],
    t0: float,
    inline: bool = True,
) -> Plan:
    """One strategy's plan (``make``), its coverage completed (wedge spurs after the lanes or
    sparing connectors) where it falls short or overlaps too much; then, if it still does,
    with spurs inline (a search again, made where the lanes alone fall short of
    ``min_plan_coverage``), unless ``inline`` is off. (With 50 drones on the pentagon, the
    deferred spurs swept 3.96 % of the area twice beyond the sidelap, the spurs inline
    1.57 %.)"""
    opts = ctx.opts
    ctx.spur_fraction = math.inf
    first = make(ctx)
    plain = _package(ctx, first, {}, t0)
    cands = [first, *first.runners_up]
    done = [plain] + [_package(ctx, c, {}, t0) for c in first.runners_up]
    todo = [k for k, c in enumerate(cands) if _to_complete(ctx, c, done[k])]
    if opts.workers > 1 and len(todo) > 1:
        # The completions are independent: one per process (the same plans as in turn).
        state = (ctx, cands, done, t0)
        for k, p in zip(todo, _fork_map(_completion_job, todo, opts.workers, state), strict=True):
            done[k] = p
    else:
        for k in todo:
            done[k] = _completed(ctx, cands[k], done[k], t0)
    best = done[0]
    for other in done[1:]:
        if _rank(ctx, other) < _rank(ctx, best):
            best = other
    if inline and (best.coverage.coverage < opts.min_plan_coverage or _overlapping(ctx, best)):
        spurred = _inline_spurs(ctx, make, plain, plans, t0)
        best = min((best, spurred), key=lambda p: _rank(ctx, p))
    return best


def _to_complete(ctx: _Context, cand: _Candidate, packaged: Plan) -> bool:
    """Does ``cand`` (``packaged``) fall short of ``min_plan_coverage`` or overlap too much,
    with a way to complete it (``_Candidate.respur``)?"""
    short = packaged.coverage.coverage < ctx.opts.min_plan_coverage
    return cand.respur is not None and (short or _overlapping(ctx, packaged))


def _completed(ctx: _Context, cand: _Candidate, packaged: Plan, t0: float) -> Plan:
    """``cand`` (``packaged``) with its coverage completed: where it falls short, the better
    ranked (``_rank``) of wedge spurs after the lanes and sparing connectors; where it only
    overlaps too much, of itself and sparing connectors."""
    short = packaged.coverage.coverage < ctx.opts.min_plan_coverage
    ways = [_deferred_spurs(ctx, cand, packaged, t0)] if short else [packaged]
    ways.append(_sparing_connectors(ctx, cand, t0))
    return min(ways, key=lambda p: _rank(ctx, p))


def _completion_job(k: int) -> Plan:
    assert _FORK_STATE is not None
    ctx, cands, packaged, t0 = _FORK_STATE
    return _completed(ctx, cands[k], packaged[k], t0)


_SPLIT_TOPS_MIN_VEHICLES = 10
"""The regions search is made again with ``FillStyle.meet_split_tops`` for a plan sweeping
too much twice only in fleets larger than this: a few vehicles split a few top lanes (the
5-drone examples never kept it), and the second search doubled the planning of small random
areas in the property tests."""


def plan(area: Area, fleet: Fleet, options: PlanOptions | None = None) -> Plan:
    """Plan the coverage mission of ``area`` by ``fleet`` (pure: no I/O)."""
    t0 = time.perf_counter()
    opts = options or PlanOptions()
    ctx = _context(area, fleet, opts)
    wanted = ("regions", "swarm") if opts.strategy == "auto" else (opts.strategy,)
    plans: list[Plan] = []
    for name in wanted:
        make = _plan_regions if name == "regions" else _plan_swarm
        ctx.spur_fraction = math.inf
        if name == "swarm" and plans:
            # The paper's strategy as the alternative: a quick plan first; the full search
            # only when it could compete.
            quick = _package(ctx, _plan_swarm(ctx, quick=True), {}, t0)
            if quick.predicted_mission_time_s > _QUICK_MARGIN * plans[0].predicted_mission_time_s:
                plans.append(replace(quick, notes=(*quick.notes, "estimated by a quick plan")))
                continue
        best = _complete_plan(ctx, make, plans, t0)
        many = len(ctx.vehicles) > _SPLIT_TOPS_MIN_VEHICLES
        if name == "regions" and many and _overlapping(ctx, best):
            # Many vehicles split many cells' top lanes, each leaving a band along the join
            # above swept twice: the search again with the cells above meeting them. (Not
            # with spurs inline: they sweep the most twice, 3.7-6.7 % beyond the sidelap on
            # the campus for 50 drones, and cost another search.)
            ctx.meet_split_tops = True
            try:
                other = _complete_plan(ctx, make, plans, t0, inline=False)
            finally:
                ctx.meet_split_tops = False
            if _rank(ctx, other) < _rank(ctx, best):
                note = "regions: cells above a split top lane start where its footprints end"
                best = replace(other, notes=(*other.notes, note))
        plans.append(best)
    times = {p.strategy: p.predicted_mission_time_s for p in plans}
    chosen = min(plans, key=lambda p: (p.predicted_mission_time_s, p.scan_complete_s))
    return replace(chosen, alternatives=times, planning_time_s=time.perf_counter() - t0)
