"""Coverage measured from telemetry: each vehicle's footprint along its flown scan legs.

The flown track (GLOBAL_POSITION_INT samples) becomes a route in the plan's local ENU frame; a
flown segment counts as scanning while the vehicle flies to a waypoint that ends a planned
scanning leg, or while it is on one of its planned scanning legs (within a quarter scan width,
at least 2 m): the autopilot counts a waypoint reached up to its acceptance radius early, and the
camera keeps scanning to the lane's end. The planner's own raster evaluator then
gives pass counts, coverage, overlap and the time (vehicle seconds from launch) at which the
target coverage was reached, so measured and predicted figures are computed the same way.

In flight, ``LiveCoverage`` keeps a seen-mask and adds only the samples that came since its
last update: the whole evaluation of a pentagon flight's tracks takes seconds by its end, and
was made every few seconds (every quarter second while a scripted fault waited for it).
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import numpy as np
import shapely

from fleetctl.runner import MissionLeg, VehicleFlight
from mission.coverage import evaluate_coverage, grid_for, mark_swept
from mission.model import CoverageReport, LegKind, Plan, Route

__all__ = ["LiveCoverage", "covered_geometry", "flown_route", "measured_coverage"]


def flown_route(plan: Plan, flight: VehicleFlight, start: int = 0) -> Route | None:
    """The flown track (from sample ``start`` on) as a Route (ENU metres, times from
    launch), or None if too short."""
    track = [
        p for p in flight.track[start:] if flight.armed_at_s is None or p[0] >= flight.armed_at_s
    ]
    if len(track) < 2:
        return None
    t = np.array([p[0] for p in track])
    east, north = plan.area.frame.to_en(
        np.array([p[2] for p in track]), np.array([p[1] for p in track])
    )
    points = np.column_stack([np.ravel(east), np.ravel(north)])
    seqs = [p[4] for p in track]
    mission_nos = [p[5] for p in track]
    legs = flight.missions
    if legs:
        points, t, seqs, mission_nos = _through_the_gaps(points, t, seqs, mission_nos, legs)
        # each sample's seq refers to the mission current when it was taken
        pairs = zip(seqs[1:], mission_nos[1:], strict=True)
        scanning = np.array(
            [s in legs[min(m, len(legs) - 1)].scan_seqs for s, m in pairs], dtype=bool
        )
    else:
        scanning = np.array([s in flight.scan_seqs for s in seqs[1:]], dtype=bool)
    planned = _planned_scan_legs(plan, flight)
    if planned is not None:
        mid = (points[1:] + points[:-1]) / 2.0
        tolerance = max(2.0, flight.scan_width_m / 4.0)
        near = shapely.dwithin(shapely.points(mid), planned, tolerance)
        scanning |= near
    t0 = flight.armed_at_s if flight.armed_at_s is not None else float(t[0])
    keep = _kept_samples(points, t, scanning)
    points, t, scanning = points[keep], t[keep], scanning[keep[:-1]]
    return Route(
        points_en=points,
        kinds=tuple(LegKind.LANE if s else LegKind.TRANSIT for s in scanning),
        scanning=scanning,
        strip_index=np.full(len(scanning), -1),
        t_start_s=t[:-1] - t0,
        t_end_s=t[1:] - t0,
    )


GAP_S = 2.0
"""Vehicle seconds without a position sample (5 Hz) that make a gap in the track: a link cut,
or a burst of losses. The autopilot flew its mission meanwhile."""
MISSION_CURRENT_LAG_S = 1.2
"""Vehicle seconds after a gap within which the reported mission seq (MISSION_CURRENT, 1 Hz)
catches up with the vehicle's."""


def _through_the_gaps(
    points: np.ndarray,
    t: np.ndarray,
    seqs: list[int],
    mission_nos: list[int],
    legs: Sequence[MissionLeg],
) -> tuple[np.ndarray, np.ndarray, list[int], list[int]]:
    """The track with each gap (``GAP_S``) in which the mission went on bridged by the
    waypoints the vehicle passed meanwhile (its mission seq before the gap up to the one it
    reports after it): missions live on the vehicle, so a vehicle out of touch flew its legs,
    and the gap's straight chord (across a turn, or over what it never scanned) is not what it
    flew. Where the mission after the gap is another one (a re-plan's, swapped in while the
    orchestrator was down or the link cut), the bridge runs from the new mission's first
    waypoint, where the swap resumed it. Times along the bridge are spread by distance; ENU
    metres, vehicle seconds."""
    gaps = np.flatnonzero(np.diff(t) > GAP_S)
    if len(gaps) == 0:
        return points, t, seqs, mission_nos
    out_p, out_t, out_s, out_m = [points[: gaps[0] + 1]], [t[: gaps[0] + 1]], [], []
    out_s.extend(seqs[: gaps[0] + 1])
    out_m.extend(mission_nos[: gaps[0] + 1])
    for n, k in enumerate(gaps):
        after = k + 1
        end = gaps[n + 1] + 1 if n + 1 < len(gaps) else len(t)
        window = [i for i in range(after, end) if t[i] <= t[after] + MISSION_CURRENT_LAG_S] or [
            after
        ]
        mission = mission_nos[after]
        leg = legs[min(mission, len(legs) - 1)]
        # A new mission swapped in during the gap: the vehicle flew from where it was to the
        # new mission's first waypoint (``mission_swap`` resumes there), and on.
        swapped = mission != mission_nos[k]
        first = min(leg.seq_points, default=seqs[after]) if swapped else seqs[k]
        same = [i for i in window if mission_nos[i] == mission]
        seq_after = max((seqs[i] for i in same), default=first)
        bridge = [
            (s, leg.route.points_en[leg.seq_points[s]])
            for s in range(first, seq_after)
            if s in leg.seq_points and leg.seq_points[s] < len(leg.route.points_en)
        ]
        if bridge:
            path = np.vstack([points[k], *(p for _, p in bridge), points[after]])
            run = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(path, axis=0).T))])
            share = run[1:-1] / run[-1] if run[-1] > 0 else np.zeros(len(bridge))
            out_p.append(np.array([p for _, p in bridge]))
            out_t.append(t[k] + share * (t[after] - t[k]))
            out_s.extend(s for s, _ in bridge)
            out_m.extend([mission] * len(bridge))
        out_p.append(points[after:end])
        out_t.append(t[after:end])
        out_s.extend(seqs[after:end])
        out_m.extend(mission_nos[after:end])
    return np.vstack(out_p), np.concatenate(out_t), out_s, out_m


TRACK_TOLERANCE_M = 0.25
"""A flown track is thinned to the samples that leave its path more than this (metres) off
the chord between their neighbours kept, or ``TRACK_TOLERANCE_S`` off its clock: a sample
every 2 m along a straight lane changes no footprint, and the evaluation's cost is per segment."""
TRACK_TOLERANCE_S = 0.5


def _kept_samples(points: np.ndarray, t: np.ndarray, scanning: np.ndarray) -> np.ndarray:
    """Indices of the samples to keep (ENU m, vehicle s; ``scanning`` per segment): both
    ends of every run of segments scanning alike, and within a run those that a
    Douglas-Peucker thinning keeps, by distance from the chord (to the segment, so that a
    vehicle turning back along its own line keeps its turning point) and by time off the
    chord's clock (so that a hold keeps its start and end)."""
    n = len(points)
    keep = np.zeros(n, dtype=bool)
    keep[0] = keep[-1] = True
    keep[1:-1] = scanning[1:] != scanning[:-1]
    stack = list(itertools.pairwise(np.flatnonzero(keep).tolist()))
    while stack:
        a, b = stack.pop()
        if b - a < 2:
            continue
        chord = points[b] - points[a]
        rel = points[a + 1 : b] - points[a]
        length2 = float(chord @ chord)
        u = np.clip(rel @ chord / length2, 0.0, 1.0) if length2 > 1e-12 else np.zeros(b - a - 1)
        off_m = np.hypot(*(rel - u[:, None] * chord).T)
        off_s = np.abs(t[a + 1 : b] - (t[a] + u * (t[b] - t[a])))
        worst = np.maximum(off_m / TRACK_TOLERANCE_M, off_s / TRACK_TOLERANCE_S)
        k = int(np.argmax(worst))
        if worst[k] > 1.0:
            m = a + 1 + k
            keep[m] = True
            stack += [(a, m), (m, b)]
    return np.flatnonzero(keep)


def _planned_scan_legs(plan: Plan, flight: VehicleFlight) -> shapely.Geometry | None:
    """The scanning legs of every route the vehicle was given (the plan's, then re-plans')."""
    routes = [leg.route for leg in flight.missions]
    if not routes:
        routes = [vp.route for vp in plan.vehicles if vp.vehicle.id == flight.vehicle_id]
    legs = [r.points_en[i : i + 2] for r in routes for i in range(r.segment_count) if r.scanning[i]]
    return shapely.multilinestrings(legs) if legs else None


class LiveCoverage:
    """The share of the scan zone under some flown footprint, kept up to date as the tracks
    grow: each ``update`` marks only the samples recorded since the previous one (and the two
    before them, so that the bend into the new ones counts) on a seen-mask over the area's
    evaluation grid, which is made again when the area changes (an operator's change). The
    same rules as ``measured_coverage`` but for samples classified before a later re-plan's
    legs were known; one thread at a time."""

    def __init__(self) -> None:
        self._scan: object = None
        self._grid: tuple[float, float, float] = (1.0, 0.0, 0.0)
        self._inside = np.zeros((0, 0), dtype=bool)
        self._seen = np.zeros((0, 0), dtype=bool)
        self._done: dict[str, int] = {}

    def update(self, plan: Plan, flights: Sequence[VehicleFlight]) -> float:
        """Coverage fraction (0..1) of ``plan``'s scan zone from ``flights``' tracks so far."""
        scan = plan.area.scan_en
        if scan is not self._scan:
            widths = [f.scan_width_m for f in flights if f.scan_width_m > 0]
            cell, x0, y0, inside = grid_for(scan, min(widths, default=10.0), plan.coverage.cell_m)
            self._scan, self._grid, self._inside = scan, (cell, x0, y0), inside
            self._seen = np.zeros_like(inside)
            self._done = {}
        for flight in flights:
            count = len(flight.track)
            start = max(self._done.get(flight.vehicle_id, 0) - 2, 0)
            route = flown_route(plan, flight, start)
            if route is not None:
                mark_swept(self._seen, *self._grid, route, flight.scan_width_m)
            self._done[flight.vehicle_id] = count
        cells = int(self._inside.sum())
        return float((self._seen & self._inside).sum()) / cells if cells else 0.0


def measured_coverage(
    plan: Plan, flights: Sequence[VehicleFlight], target_coverage: float
) -> CoverageReport:
    """Pass counts and coverage of the plan's area from what the vehicles actually flew."""
    routes = []
    for flight in flights:
        route = flown_route(plan, flight)
        if route is not None:
            routes.append((route, flight.scan_width_m))
    return evaluate_coverage(
        plan.area.scan_en, routes, target_coverage=target_coverage, cell_m=plan.coverage.cell_m
    )


def covered_geometry(plan: Plan, flights: Sequence[VehicleFlight]) -> shapely.Geometry:
    """The ground under some camera footprint so far (local ENU metres, the plan's frame):
    each flown scanning stretch swept by its vehicle's scan width (flat ends), all unioned.
    What the re-planner subtracts from the area to find the remaining work."""
    swaths = []
    for flight in flights:
        route = flown_route(plan, flight)
        if route is None:
            continue
        pts, scanning = route.points_en, np.asarray(route.scanning, dtype=bool)
        # runs of consecutive scanning segments: segment i joins points i and i + 1
        edges = np.flatnonzero(np.diff(np.concatenate([[0], scanning.astype(int), [0]])))
        for start, stop in zip(edges[::2], edges[1::2], strict=True):
            line = shapely.linestrings(pts[start : stop + 1])
            swaths.append(shapely.buffer(line, flight.scan_width_m / 2.0, cap_style="flat"))
    if not swaths:
        return shapely.Polygon()
    return shapely.union_all(swaths)
