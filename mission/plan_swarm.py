"""The swarm strategy (``mission.plan``'s internals), the paper's: KMeans subregions made a
true partition, visited by the whole swarm together in a greedy + 2-opt tour from the entry
point; inside each subregion every vehicle gets a strip sized so that all of them finish it at
the same predicted time (seconds), or strips ∝ scan width (``split="width"``). ENU metres."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from shapely.geometry.base import BaseGeometry
from shapely.ops import unary_union

from mission.allocate import LanePiece, VehicleStart, balanced_fill, split_fixed
from mission.cells import Cell, SweepFrame, decompose
from mission.model import LegKind
from mission.order import plan_tour
from mission.partition import kmeans_subregions
from mission.plan_context import (
    BALANCED_SPREAD,
    MAX_BALANCE_ITERATIONS,
    Candidate,
    PlanContext,
    cell_sweep_order,
    draft_end_times,
    ends_spread,
    feedback_share,
    lane_angles,
    timed_route,
)
from mission.sweep import RouteDraft, build_route, orient_pieces, pieces_footprint


def _append_pieces(
    ctx: PlanContext,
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


def _swarm_angles(region: BaseGeometry) -> list[float]:
    """A quick plan's lane directions: along the long side of the minimum rotated rectangle."""
    rect = np.asarray(region.minimum_rotated_rectangle.exterior.coords)
    edges = np.diff(rect[:3], axis=0)
    k = int(np.argmax(np.linalg.norm(edges, axis=1)))
    a = math.atan2(edges[k, 1], edges[k, 0]) % math.pi
    return [a]


def _spread_of(pieces: list[list[LanePiece]], times: list[float]) -> float:
    """Spread of the finishing times of the vehicles that have work."""
    return ends_spread(np.array([t for t, p in zip(times, pieces, strict=True) if p]))


def _balance_subregion(
    ctx: PlanContext,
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
    for it in range(1, MAX_BALANCE_ITERATIONS):
        if it >= opts.balance_iterations and kept[0] <= BALANCED_SPREAD:
            break
        for i in range(n):
            if pieces[i]:
                offsets[i] += feedback_share(it - 1) * (times[i] - approx[i])
        pieces, approx, _ = balanced_fill(
            cells, order, ctx.vehicles, vorder, starts,
            sidelap=ctx.sidelap, inset_m=opts.inset_m, offsets_s=offsets,
        )  # fmt: skip
        new = _append_pieces(ctx, drafts, frame, cells, pieces, pos_en, piece_count)
        times = draft_end_times(ctx, new)
        if _spread_of(pieces, times) < kept[0]:
            kept = (_spread_of(pieces, times), frame, cells, pieces, new, times)
    return kept


def plan_swarm(ctx: PlanContext, quick: bool = False) -> Candidate:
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
            else lane_angles(region, replace(opts, angle_step_deg=45.0), True)
        )
        options = []
        for angle in angles:
            frame = SweepFrame(angle)
            cells = decompose(frame.geometry_to_sweep(region))
            if not cells:
                continue
            pos_sw = [frame.to_sweep(p[None])[0] for p in pos_en]
            mean_sw = np.mean(pos_sw, axis=0)
            order = cell_sweep_order(cells, mean_sw)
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
                and ends_spread(np.array([a for a, p in zip(approx, pieces, strict=True) if p]))
                > 2 * BALANCED_SPREAD
            )
            options.append(((unbalanced, t), frame, cells, order, vorder, starts, pieces, approx))
        if not options:
            continue
        options.sort(key=lambda o: o[0])
        chosen = None
        for _, frame, cells, order, vorder, starts, pieces, approx in options[:3]:
            new = _append_pieces(ctx, drafts, frame, cells, pieces, pos_en, piece_count)
            times = draft_end_times(ctx, new)
            result = (_spread_of(pieces, times), frame, cells, pieces, new, times)
            if approx is not None and not quick:
                result = _balance_subregion(
                    ctx, drafts, frame, cells, order, vorder, starts, pieces, approx, new,
                    times, pos_en, piece_count,
                )  # fmt: skip
            if chosen is None or result[0] < chosen[0]:
                chosen = result
            if chosen[0] <= 2 * BALANCED_SPREAD or approx is None or quick:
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
        routes.append(timed_route(d, veh, ctx.climb_s[i]))
    # Re-time the subregion finishes on the final routes (corners at the joins included).
    for i in range(n):
        for j, (a, b) in spans[i].items():
            mask = (routes[i].strip_index >= a) & (routes[i].strip_index < b)
            finish[i][j] = float(routes[i].t_end_s[mask].max())
    return Candidate("swarm", routes, strips, regions, tour, notes, finish)
