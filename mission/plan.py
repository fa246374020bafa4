"""The planner facade: ``plan(area, fleet, options) -> Plan``.

Two strategies, both ending in one boustrophedon route per vehicle (ENU metres):

* ``swarm`` (``mission.plan_swarm``) — the paper's: KMeans subregions (made a true
  partition), visited by the whole swarm together in a greedy + 2-opt tour from the entry
  point; inside each subregion every vehicle gets a strip sized so that all of them finish it
  at the same predicted time (or, as in the paper, strips ∝ scan width: ``split="width"``).
* ``regions`` (``mission.plan_regions``) — beyond the paper: each vehicle gets its own
  capability-sized share of the whole area, laid out along one sweep direction (long lanes,
  few turns), far work to fast vehicles, shares sized by predicted time including its transit
  and turns.

``strategy="auto"`` plans both and keeps the one predicted to reach the target coverage first;
the other's time is reported in ``Plan.alternatives``. This module packages a strategy's
routes into a ``Plan`` and completes its coverage where the lanes alone fall short (wedge
spurs after the lanes, sparing connectors, or spurs inline); ``mission.plan_context`` holds
what the strategies share.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
from shapely.ops import unary_union

from mission.area import Area, check_home_clear
from mission.coverage import evaluate_coverage
from mission.errors import PlanError
from mission.model import Plan, Subregion, VehiclePlan
from mission.plan_context import Candidate, PlanContext, fork_map, fork_state
from mission.plan_regions import plan_regions
from mission.plan_swarm import plan_swarm
from mission.recipes import Fleet
from mission.sweep import CONNECTOR_WEDGE_SHARE, WEDGE_SPUR_FRACTION
from mission.timing import lower_bound_time, vertical_time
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


_QUICK_MARGIN = 1.15
"""A quick swarm plan this much slower than the regions plan is not searched further."""


# ---------------------------------------------------------------------------------- facade


def _package(ctx: PlanContext, cand: Candidate, alternatives: dict[str, float], t0: float) -> Plan:
    cov = evaluate_coverage(
        ctx.area.scan_en,
        [(r, v.scan_width_m) for r, v in zip(cand.routes, ctx.vehicles, strict=True)],
        target_coverage=ctx.opts.target_coverage,
        cell_m=ctx.opts.cell_m,
    )
    vplans = []
    for i, veh in enumerate(ctx.vehicles):
        r = cand.routes[i]
        scan_end = r.scan_end_s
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


def _context(area: Area, fleet: Fleet, opts: PlanOptions) -> PlanContext:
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
    return PlanContext(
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
    ctx: PlanContext,
    make: Callable[[PlanContext], Candidate],
    best: Plan,
    plans: list[Plan],
    t0: float,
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


def _deferred_spurs(ctx: PlanContext, cand: Candidate, best: Plan, t0: float) -> Plan:
    """The same lanes with the wedges swept after them (``Candidate.respur``): the bulk of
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


def _overlapping(ctx: PlanContext, p: Plan) -> bool:
    """Does ``p`` sweep more than ``max_overlap_beyond_sidelap`` of the area twice beyond
    the sidelap's own share s / (1 − s)?"""
    s = p.sidelap
    return p.coverage.overlap - s / (1.0 - s) > ctx.opts.max_overlap_beyond_sidelap


def _rank(ctx: PlanContext, p: Plan) -> tuple[float, bool, float]:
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


def _sparing_connectors(ctx: PlanContext, cand: Candidate, t0: float) -> Plan:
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
    ctx: PlanContext,
    make: Callable[[PlanContext], Candidate],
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
        for k, p in zip(todo, fork_map(_completion_job, todo, opts.workers, state), strict=True):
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


def _to_complete(ctx: PlanContext, cand: Candidate, packaged: Plan) -> bool:
    """Does ``cand`` (``packaged``) fall short of ``min_plan_coverage`` or overlap too much,
    with a way to complete it (``Candidate.respur``)?"""
    short = packaged.coverage.coverage < ctx.opts.min_plan_coverage
    return cand.respur is not None and (short or _overlapping(ctx, packaged))


def _completed(ctx: PlanContext, cand: Candidate, packaged: Plan, t0: float) -> Plan:
    """``cand`` (``packaged``) with its coverage completed: where it falls short, the better
    ranked (``_rank``) of wedge spurs after the lanes and sparing connectors; where it only
    overlaps too much, of itself and sparing connectors."""
    short = packaged.coverage.coverage < ctx.opts.min_plan_coverage
    ways = [_deferred_spurs(ctx, cand, packaged, t0)] if short else [packaged]
    ways.append(_sparing_connectors(ctx, cand, t0))
    return min(ways, key=lambda p: _rank(ctx, p))


def _completion_job(k: int) -> Plan:
    ctx, cands, packaged, t0 = fork_state()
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
        make = plan_regions if name == "regions" else plan_swarm
        ctx.spur_fraction = math.inf
        if name == "swarm" and plans:
            # The paper's strategy as the alternative: a quick plan first; the full search
            # only when it could compete.
            quick = _package(ctx, plan_swarm(ctx, quick=True), {}, t0)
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
