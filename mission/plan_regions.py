"""The regions strategy (``mission.plan``'s internals): each vehicle gets its own
capability-sized share of the whole area, laid out along one lane direction (ENU metres), far
work to fast vehicles, shares sized by predicted time (seconds) including transit and turns.
The search screens lane directions, vehicle orders and fill styles by a balanced fill, refines
the best with exact route times fed back, and keeps the one that reaches the target coverage
first; lane-end wedge spurs may be swept after the lanes (``Candidate.respur``)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from shapely.ops import unary_union

from mission.allocate import (
    FillStyle,
    LanePiece,
    VehicleStart,
    balanced_fill,
    cell_siblings,
    split_fixed,
)
from mission.cells import Cell, SweepFrame, decompose
from mission.coverage import evaluate_coverage, unseen_area_along
from mission.errors import PlanError
from mission.model import CoverageReport, LegKind, Route
from mission.partition import exact_partition
from mission.plan_context import (
    BALANCED_SPREAD,
    MAX_BALANCE_ITERATIONS,
    Candidate,
    PlanContext,
    cell_sweep_order,
    draft_end_times,
    ends_spread,
    feedback_share,
    fork_map,
    fork_state,
    lane_angles,
    timed_route,
)
from mission.recipes import VehicleSpec
from mission.sweep import (
    RouteDraft,
    build_route,
    fly_spur,
    orient_pieces,
    pieces_footprint,
    transit_length,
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
    ctx: PlanContext,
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
        timed_route(d, veh, ctx.climb_s[i])
        for i, (d, veh) in enumerate(zip(drafts, ctx.vehicles, strict=True))
    ]


def _most_valuable(
    ctx: PlanContext,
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
    ctx: PlanContext, drafts: list[RouteDraft], spurs: list[list[tuple[np.ndarray, int]]]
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
        return max(draft_end_times(ctx, [ds[i]], first=i)[0] for i in busy)

    if latest(other) < latest(drafts) - 1e-6:
        drafts[:] = other


_LONGEST_FIRST_WIDTH_RATIO = 1.25
"""Longest first, a spur goes only to vehicles within this ratio of the width it was laid
for: given to much wider ones, campus + no-fly × heterogeneous5 swept 3.4 % of its area
twice beyond the sidelap (the limit is 3 %)."""


def _dispatch_spurs(
    ctx: PlanContext,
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
    t_free = np.array(draft_end_times(ctx, drafts))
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
        t_free[i] = draft_end_times(ctx, drafts[i : i + 1], first=i)[0]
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


def _best_by_coverage(ctx: PlanContext, finalists: list[tuple]) -> tuple:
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


def plan_regions(ctx: PlanContext) -> Candidate:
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
                fills.update(fork_map(_screen_job, keys, opts.workers, (ctx, cache, fills)))
        return [screen(a, v, st) for a, v, st in jobs]

    # Stage 1: every direction with two representative vehicle orders; stage 2: all orders
    # for the best directions.
    first = []
    # Large fleets: a coarser fan of directions (each fill is proportionally dearer).
    fan = opts if n <= 10 else replace(opts, angle_step_deg=max(opts.angle_step_deg, 30.0))
    stage1 = orders[:1] + orders[-1:] if opts.split == "time" and n <= 10 else orders[:1]
    jobs: list[tuple[float, list[int], FillStyle]] = []
    for angle in lane_angles(scan, fan, full_turn=True):
        if angle in cache:  # laid out by an earlier search
            frame, cells, order, home_sw, siblings = cache[angle]
        else:
            frame = SweepFrame(angle)
            cells = decompose(frame.geometry_to_sweep(scan))
            if not cells:
                continue
            home_sw = frame.to_sweep(ctx.home_en[None])[0]
            order = cell_sweep_order(cells, home_sw)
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
                upward = cell_sweep_order(cells, home_sw, first=lowest)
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
        refined = fork_map(_refine_job, jobs, opts.workers, (ctx, cache, fills))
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


def _regions_candidate(ctx: PlanContext, cache: dict, finalist: tuple) -> Candidate:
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
    finish = [{i: routes[i].scan_end_s} if pieces[i] else {} for i in range(n)]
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
            spread = ends_spread(
                np.array([r.scan_end_s for r, p in zip(rts, work, strict=True) if p])
            )
            # Covering enough, then the earliest time to the target coverage (rastered: the
            # wedges' share is what matters). Not the pass whose scans end closest together
            # (``plan._rank``).
            cov = evaluate_coverage(
                scan, list(zip(rts, widths, strict=True)), target_coverage=target,
                cell_m=opts.cell_m,
            )  # fmt: skip
            score = (cov.coverage < opts.min_plan_coverage, cov.time_to_target_s)
            if chosen is None or score < chosen[0]:
                chosen = (score, rts)
            if spread <= BALANCED_SPREAD or approx is None:
                break
            for i in range(n):
                if work[i]:
                    offsets[i] += (
                        _RESPUR_GAIN * feedback_share(it) * (rts[i].scan_end_s - approx[i])
                    )
            work, approx, t_fill = balanced_fill(
                cells, order, ctx.vehicles, vorder, starts,
                sidelap=ctx.sidelap, inset_m=opts.inset_m, offsets_s=offsets, style=style,
                siblings=siblings, t_hint=t_fill,
            )  # fmt: skip
        assert chosen is not None
        return chosen[1]

    return Candidate("regions", routes, strips, regions, None, notes, finish, respur)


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
    ctx: PlanContext, angle: float, vorder: list[int] | tuple[int, ...], style: FillStyle
) -> tuple:
    """Key of a plain fill in ``PlanContext.plain_fills``: layout key, vehicle order, style and
    the context's ``meet_split_tops`` (which the fill's style takes on)."""
    return (angle, tuple(vorder), style, ctx.meet_split_tops)


def _plain_fill(
    ctx: PlanContext, cache: dict, fills: dict, angle: float, vorder: list[int], style: FillStyle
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
    ctx: PlanContext,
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
    for it in range(MAX_BALANCE_ITERATIONS if opts.split == "time" else 1):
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
        ends = np.array([r.scan_end_s for r, p in zip(routes, pieces, strict=True) if p])
        # Prefer balanced plans: equal finishing times is the allocation's contract.
        score = (
            ends_spread(ends) > 2 * BALANCED_SPREAD,
            _expected_target_time(routes, widths, opts.target_coverage),
        )
        # What a re-balance needs: how the pieces were filled (None for fixed splits).
        fill_state = (vorder_l, style, offsets.copy(), approx, t_fill)
        out.append((score, routes, [list(p) for p in pieces], angle, fill_state))
        if approx is None:
            break
        if it + 1 >= opts.balance_iterations and ends_spread(ends) <= BALANCED_SPREAD:
            break
        for i in range(n):
            if pieces[i]:
                offsets[i] += feedback_share(it) * (routes[i].scan_end_s - approx[i])
    return out


def _screen_job(key: tuple[float, tuple[int, ...], FillStyle]) -> tuple:
    ctx, cache, fills = fork_state()
    return _fill_key(ctx, *key), _plain_fill(ctx, cache, fills, *key)


def _refine_job(key: tuple[float, tuple[int, ...], FillStyle]) -> list[tuple]:
    return _refine(*fork_state(), *key)
