"""Re-planning in flight: remaining work, events that change it, and fast new routes.

Pure geometry (no I/O, no asyncio): the runner calls ``replan(state, event)`` (e.g. through
``asyncio.to_thread``) and uploads the routes it returns. Everything is in the area's local
ENU frame (metres east/north of ``Area.frame``'s origin); route times are seconds from *now*
(the moment the state describes), lengths metres, speeds m/s.

Bookkeeping: ``remaining_geometry`` = scan area − covered − no-fly zones, without slivers too
narrow to fly back for, as long as all they leave out (with the holes earlier re-plans left)
stays within ``ReplanOptions.sliver_budget`` of the coverage target's allowance; beyond it the
largest are kept as work. ``MissionState`` holds the area, the covered geometry, the mission
clock and each active vehicle's position and remaining assignment (the part of the area it
is responsible for; ``state_from_plan`` builds it from a ``Plan``).

Events: ``VehicleLost`` and ``LowBattery`` hand the vehicle's remaining work to its nearest
neighbours (a *local* re-plan: only those vehicles get new routes; a low-battery vehicle also
gets its route home): each finishes its own work, then a share of the orphaned work, handed
out lane by lane or cut into one band per helper (``ReplanOptions.split_rounds``), whichever
finishes first. What a helper took over and has not begun yet (``VehicleState.adopted_en``)
is handed out again with a later orphan, so that two losses close together are shared as one.
``VehicleJoined`` takes work from the newcomer's nearest neighbours (local).
``NoFlyZoneAdded``, ``NoFlyZoneRemoved`` and ``AreaChanged`` change the area's topology
(*global*): in fleets up to ``ReplanOptions.full_global_max`` every vehicle is
re-planned (each finishing its own work with the rest shared, or the whole remainder
re-partitioned, whichever finishes first: both are allocated, and only the one the lane
allocator predicts faster is routed unless the two are within ``decide_margin``); larger
fleets re-plan only the vehicles the change touches (their work changed, or their route
crosses a new zone) with the nearest neighbours of the work nobody else holds, so the others
keep flying.

The fast path reuses the planner's stages with one lane direction (the original plan's),
no screening: boustrophedon cells of the work (``mission.cells``), the time-balanced lane
fill from the vehicles' current positions and times (``mission.allocate``, ``VehicleStart``),
then lanes whose band the neighbouring lanes already sweep are dropped, each vehicle's lanes
are chained by the shortest of three orders, and the exact routes are built
(``mission.sweep``): from where each vehicle is (out of a new no-fly zone first, if caught in
one) to above home, transits around the no-fly zones. Overlays snap to a millimetre grid
(``GRID_M``).

Runner use: ``state = state_from_plan(plan, covered_en, positions_en, now_s)``, then
``result = await asyncio.to_thread(replan, state, event)``; upload ``result.routes``
(times from now) and keep ``result.state``, brought up to date with
``result.state.advanced(covered_en, positions_en, now_s)`` before the next event.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from functools import cached_property
from typing import Literal

import numpy as np
import shapely
from shapely.geometry import LineString, MultiPolygon, Point, Polygon, box
from shapely.geometry.base import BaseGeometry
from shapely.ops import nearest_points

from mission.allocate import LanePiece, VehicleStart, balanced_fill, fill
from mission.area import Area, check_home_clear
from mission.cells import SweepFrame, decompose
from mission.errors import PlanError
from mission.model import LegKind, Plan, Route
from mission.plan_context import cell_sweep_order, cruise_speeds, timed_route
from mission.recipes import Fleet, VehicleSpec
from mission.sweep import RouteDraft, build_route, pieces_footprint
from mission.timing import segment_times, vertical_time
from mission.transit import FreeSpace

__all__ = [
    "GRID_M",
    "NO_FLY_MARGIN_M",
    "AreaChanged",
    "Event",
    "LowBattery",
    "MissionState",
    "NoFlyZoneAdded",
    "NoFlyZoneRemoved",
    "ReplanOptions",
    "ReplanResult",
    "VehicleJoined",
    "VehicleLost",
    "VehicleState",
    "position_at",
    "progress_at",
    "remaining_geometry",
    "replan",
    "route_home",
    "route_prefix",
    "state_from_plan",
    "swept_footprint",
]

GRID_M = 1e-3
"""Overlay operations snap to this grid (metres): the covered geometry, assignments and
remaining work share nearly coincident edges, where unsnapped overlays can go wrong."""

SLIVER_FRACTION = 0.25
"""Remaining parts narrower than this fraction of the narrowest scan width are dropped."""
_CLEARANCE_M = 2.0
"""How far transits keep from no-fly zones (metres), as ``FreeSpace``'s default."""
NO_FLY_MARGIN_M = 8.0
"""Re-planned routes keep this far (metres) from the no-fly zones, beyond ``_CLEARANCE_M``:
a flying vehicle overshoots lane ends and cuts corners by a few metres, and a fence around
the zone would take that for a breach. The band is left out of the scan zone of a changed
area (its ground is mostly under the footprints of the lanes beside it)."""


# ------------------------------------------------------------------------------ options


@dataclass(frozen=True)
class ReplanOptions:
    """Knobs of the fast re-planner."""

    sidelap: float | None = None
    """Fraction of scan width shared by neighbouring lanes; None = the fleet's."""
    inset_m: float = 0.5
    """Lanes end this far inside the work's boundary (metres)."""
    wedge_spur_fraction: float = 2.0
    """Wedges reaching further than this × the scan width beyond a lane end (where the lane
    meets a slanted edge) get a spur along the boundary, as in ``mission.sweep.build_route``;
    shallower ones are left. The plan sweeps them from one scan width on, after its lanes; a
    re-plan flying them between its lanes finished later and reached its coverage target
    later (on the bench's pentagon: the worst pair of losses of five 1.45 → 1.42 × the
    ideal, whole-area coverage 99.3 → 98.9 %). ``math.inf``: no spurs."""
    sliver_fraction: float = SLIVER_FRACTION
    """Drop remaining parts narrower than this × the narrowest active scan width."""
    sliver_budget: float = 0.5
    """The slivers dropped (in all, with the holes earlier re-plans dropped) leave out at most
    this fraction of the coverage target's allowance ((1 − target_coverage) × scan area);
    beyond it the largest are kept as work, so that a mission re-planned several times still
    reaches its target (other losses, such as turns and position errors, share the rest)."""
    neighbours: int = 4
    """How many nearest vehicles share a lost (or joining) vehicle's work in a local re-plan."""
    local_mode: Literal["auto", "pool", "share", "best"] = "auto"
    """Local re-plans: "pool" re-partitions the group's remaining work with the orphaned
    work from scratch; "share" lets each finish its own and shares only the orphaned work;
    "best" plans both and keeps the one the allocator predicts faster (both routed when
    close, ``decide_margin``); "auto" shares. (It used to pool when the group was every
    active vehicle, a small fleet. On the bench's pentagon, sharing with the orphaned work
    cut into bands (``split_rounds``) finishes 1-18 % sooner after any one loss of five and
    in 9 of the 10 pairs of losses; pooling each event as well, and keeping the faster,
    never won.) Global re-plans in fleets up to ``full_global_max`` try both as "best"
    does."""
    split_rounds: int = 3
    """Besides handing the shared work out lane by lane (``balanced_fill``), cut it into one
    contiguous band per vehicle, sized so that all finish together, and keep whichever
    finishes first: both cut directions (across the lanes and along them) are routed once,
    the better one is resized from its exact routes' times this many − 1 more times. 0: no
    bands."""
    rebalance: bool = False
    """Local re-plans fill the shared work a second time with half of each vehicle's error
    of the allocator's prediction (exact − predicted scan end, from the first routes) as an
    offset, and keep the routes that finish first (the allocator's moves between pieces are
    straight and in its order; the routes chain them shorter, unevenly). On the bench's
    pentagon it shortens the worst loss of one or two of five by 3-4 % for about twice the
    latency of a local re-plan; global re-plans, which already allocate two variants, skip
    it."""
    decide_margin: float = 0.05
    """When both variants are tried ("best", global re-plans), only the one the lane allocator
    predicts faster is routed, unless the two predictions are within this fraction of each
    other: then both are routed and the exact routes decide."""
    simplify_m: float = 0.5
    """Tolerance (metres) for simplifying the remaining work before it is decomposed (the
    covered geometry from telemetry has many vertices)."""
    angles: int = 1
    """Lane directions tried per re-plan (the long side of the work's rotated bounding box,
    its perpendicular, the area's original lane direction if known); the fastest is kept."""
    full_global_max: int = 10
    """Global events re-plan every vehicle in fleets up to this size; larger fleets re-plan
    the vehicles the change touches (their work changed, or their route crosses a new no-fly
    zone or leaves the new area) with their nearest neighbours, the rest keep their missions."""


# -------------------------------------------------------------------------------- state


@dataclass(frozen=True, eq=False)
class VehicleState:
    """One active vehicle as the runner sees it now.

    ``position_en``: current horizontal position (ENU metres, shape (2,)). ``assigned_en``: the
    part of the area this vehicle is responsible for (what it has covered may be included;
    the remaining work is its intersection with the remaining geometry). ``scan_end_at_s``:
    mission clock (seconds) at which its current route finishes scanning (None: unknown,
    estimated from its remaining area). ``airborne``: False for a vehicle still on the ground
    (its new route then starts with the climb).
    """

    spec: VehicleSpec
    position_en: np.ndarray
    assigned_en: BaseGeometry = field(default_factory=Polygon)
    scan_end_at_s: float | None = None
    airborne: bool = True
    route: Route | None = None
    """Its current route (ENU metres), None if unknown; with ``route_t0_s``, the mission clock
    (seconds) at which that route's time 0 was: a global event leaves a vehicle of a large
    fleet its mission only when this route (from now on) stays clear of what changed."""
    route_t0_s: float = 0.0
    adopted_en: BaseGeometry = field(default_factory=Polygon)
    """The part of ``assigned_en`` it took over from a lost or recalled vehicle in a local
    re-plan (ENU), to be swept after its own work, from ``adopted_from_s`` (mission clock,
    seconds) on. Until then a later loss may hand it out again with the new orphan, so that
    two losses close together are shared as one."""
    adopted_from_s: float = math.inf


@dataclass(frozen=True, eq=False)
class MissionState:
    """What ``replan`` needs: the area (ENU, with its current no-fly zones), the fleet (home,
    altitude, sidelap), the covered geometry (union of footprints flown so far, ENU metres),
    the mission clock ``now_s`` (seconds from launch) and the active vehicles."""

    area: Area
    fleet: Fleet
    covered_en: BaseGeometry
    now_s: float
    vehicles: tuple[VehicleState, ...]
    target_coverage: float = 0.95
    lane_angle_rad: float | None = None
    """The lane direction the original plan used (radians from east), tried first."""

    def vehicle(self, vehicle_id: str) -> VehicleState:
        for v in self.vehicles:
            if v.spec.id == vehicle_id:
                return v
        known = ", ".join(v.spec.id for v in self.vehicles) or "none"
        raise PlanError(f"no active vehicle {vehicle_id!r} (active: {known})")

    def advanced(
        self,
        covered_en: BaseGeometry,
        positions_en: Mapping[str, np.ndarray],
        now_s: float,
    ) -> MissionState:
        """The same assignments with new progress: covered geometry, positions (ENU m) of
        the vehicles listed (others keep theirs) and the mission clock (seconds)."""
        vehicles = tuple(
            replace(v, position_en=np.asarray(positions_en[v.spec.id], float))
            if v.spec.id in positions_en
            else v
            for v in self.vehicles
        )
        return replace(self, covered_en=covered_en, vehicles=vehicles, now_s=float(now_s))

    @property
    def home_en(self) -> np.ndarray:
        p = check_home_clear(self.area, self.fleet)
        return np.array([p.x, p.y])


# ------------------------------------------------------------------------------- events


@dataclass(frozen=True)
class VehicleLost:
    """The vehicle stopped answering (heartbeat timeout) or crashed; its work is reassigned."""

    vehicle_id: str


@dataclass(frozen=True)
class LowBattery:
    """The vehicle must return to launch now; its remaining work is reassigned."""

    vehicle_id: str


@dataclass(frozen=True, eq=False)
class VehicleJoined:
    """A new vehicle joins at ``position_en`` (ENU metres; ``airborne`` False: on the ground
    there, its route starts with the climb)."""

    spec: VehicleSpec
    position_en: tuple[float, float]
    airborne: bool = True


@dataclass(frozen=True, eq=False)
class NoFlyZoneAdded:
    """A new no-fly zone (polygon, ENU metres)."""

    polygon_en: Polygon | MultiPolygon


@dataclass(frozen=True, eq=False)
class NoFlyZoneRemoved:
    """A no-fly zone is lifted: the parts of the current no-fly zones inside ``polygon_en``
    (ENU metres; e.g. the zone as it was added) become flyable and scannable again."""

    polygon_en: Polygon | MultiPolygon


@dataclass(frozen=True, eq=False)
class AreaChanged:
    """The drawn area is now ``boundary_en`` (ENU metres, same frame): grown or shrunk."""

    boundary_en: Polygon | MultiPolygon


Event = VehicleLost | LowBattery | VehicleJoined | NoFlyZoneAdded | NoFlyZoneRemoved | AreaChanged


@dataclass(frozen=True, eq=False)
class ReplanResult:
    """New missions after an event.

    ``routes``: vehicle id → new route (ENU metres, times in seconds from now), from its
    current position through its new work and back above home; only vehicles whose work
    changed (a low-battery vehicle's is its way home). ``unchanged``: vehicles that keep their
    current missions. ``scope``: "local" (one vehicle's work changed hands among neighbours)
    or "global" (the remainder re-partitioned among everyone). ``predicted_finish_s``:
    seconds from now until the last vehicle finishes scanning. ``state``: the state after the
    event (area, vehicles and assignments updated), to feed the next event after ``advanced``.
    """

    routes: dict[str, Route]
    unchanged: tuple[str, ...]
    scope: Literal["local", "global"]
    predicted_finish_s: float
    remaining_en: BaseGeometry
    state: MissionState
    planning_time_s: float
    notes: tuple[str, ...] = ()


# ------------------------------------------------------------------------ bookkeeping


def _union(geoms: Sequence[BaseGeometry] | BaseGeometry) -> BaseGeometry:
    """Union of ``geoms`` snapped to ``GRID_M``."""
    if isinstance(geoms, BaseGeometry):
        geoms = [geoms]
    geoms = list(geoms) if not isinstance(geoms, np.ndarray) else geoms
    if len(geoms) == 0:
        return Polygon()
    if 2 <= len(geoms) <= 4:
        # GEOS's snapped unary union of a few polygons that share edges (the partition's
        # pieces) costs two to three times a chain of binary unions.
        geoms = list(geoms)
        while len(geoms) > 1:
            pairs = zip(geoms[0::2], geoms[1::2], strict=False)
            merged = [shapely.union(_areal(a), _areal(b), grid_size=GRID_M) for a, b in pairs]
            geoms = merged + ([geoms[-1]] if len(geoms) % 2 else [])
        return geoms[0]
    return shapely.union_all(geoms, grid_size=GRID_M)


def _areal(g: BaseGeometry) -> BaseGeometry:
    """``g`` with only its polygon parts if it is a mixed collection (overlays need one
    dimension)."""
    return _polygonal(g) if g.geom_type == "GeometryCollection" else g


def _valid(g: BaseGeometry) -> BaseGeometry:
    """``g`` made valid, its polygon parts only (a retry input for an overlay GEOS refused)."""
    return _polygonal(shapely.make_valid(g)) if not g.is_valid else _areal(g)


def _overlay(op, a: BaseGeometry, b: BaseGeometry) -> BaseGeometry:
    """``op(a, b)`` snapped to ``GRID_M``; if GEOS refuses an input ("side location
    conflict": e.g. a mitred buffer that folds onto itself is invalid), once more from the
    inputs made valid. GEOS's snap-rounding divides by zero inside (degenerate segments) and
    handles it; numpy would report those floating-point flags as RuntimeWarnings."""
    with np.errstate(divide="ignore", invalid="ignore"):
        try:
            return op(_areal(a), _areal(b), grid_size=GRID_M)
        except shapely.errors.GEOSException:
            return op(_valid(a), _valid(b), grid_size=GRID_M)


def _inter(a: BaseGeometry, b: BaseGeometry) -> BaseGeometry:
    """a ∩ b snapped to ``GRID_M`` (polygonal inputs)."""
    return _overlay(shapely.intersection, a, b)


def _diff(a: BaseGeometry, b: BaseGeometry) -> BaseGeometry:
    """a − b snapped to ``GRID_M`` (polygonal inputs)."""
    return _overlay(shapely.difference, a, b)


def _polygonal(geom: BaseGeometry) -> BaseGeometry:
    """Only the polygon parts of ``geom`` (an empty Polygon if none), valid: as it is when
    it is a valid (multi)polygon already (overlay results are), else their union."""
    kind = geom.geom_type
    if kind in ("Polygon", "MultiPolygon") and (geom.is_empty or shapely.is_valid(geom)):
        return geom
    parts = [g for g in shapely.get_parts(geom) if g.geom_type in ("Polygon", "MultiPolygon")]
    if not parts:
        return Polygon()
    if kind == "GeometryCollection" and all(g.geom_type == "Polygon" for g in parts):
        multi = MultiPolygon(parts)
        if shapely.is_valid(multi):
            return multi
    return _union(parts)


def remaining_geometry(
    scan_en: BaseGeometry,
    covered_en: BaseGeometry | None,
    no_fly_en: BaseGeometry | None = None,
    *,
    min_width_m: float,
    simplify_m: float = 0.0,
    max_dropped_m2: float | None = None,
) -> BaseGeometry:
    """What is left to scan (ENU metres): ``scan_en`` − ``covered_en`` − ``no_fly_en``, with
    the parts narrower than ``min_width_m`` (metres) dropped (a morphological opening: every
    dropped point lies in a strip narrower than that). ``simplify_m`` (metres) simplifies
    the result. ``max_dropped_m2``: at most this much (m²) is dropped in all; beyond it the
    largest dropped pieces are kept as work (so that holes left by earlier passes cannot add
    up to a coverage below the target; None: no limit). Returns a (possibly empty) Polygon or
    MultiPolygon."""
    return _remaining_and_dropped(
        scan_en,
        covered_en,
        no_fly_en,
        min_width_m=min_width_m,
        simplify_m=simplify_m,
        max_dropped_m2=max_dropped_m2,
    )[0]


def _remaining_and_dropped(
    scan_en: BaseGeometry,
    covered_en: BaseGeometry | None,
    no_fly_en: BaseGeometry | None,
    *,
    min_width_m: float,
    simplify_m: float,
    max_dropped_m2: float | None,
) -> tuple[BaseGeometry, float]:
    """``remaining_geometry``, and the area (m²) it leaves out of what is not covered."""
    left = scan_en
    if no_fly_en is not None and not no_fly_en.is_empty:
        left = _diff(left, no_fly_en)
    if covered_en is not None and not covered_en.is_empty:
        left = _diff(left, covered_en)
    left = _polygonal(left)
    if left.is_empty:
        return Polygon(), 0.0
    everything = left
    if min_width_m > 0:
        r = min_width_m / 2.0
        opened = left.buffer(-r, join_style="mitre").buffer(r, join_style="mitre")
        if not opened.is_valid:
            # GEOS's mitred buffers can return nested shells where holes of the work merge
            # when eroded; overlaid with that, covered ground came back as remaining work.
            # The round opening (which drops no more than the mitred one) stays valid.
            opened = _polygonal(left.buffer(-r).buffer(r))
        left = _polygonal(_inter(opened, left))
    if simplify_m > 0 and not left.is_empty:
        left = _polygonal(_inter(left.simplify(simplify_m, preserve_topology=True), scan_en))
    parts = [g for g in shapely.get_parts(left) if g.area >= max(1.0, 0.25 * min_width_m**2)]
    kept = _polygonal(MultiPolygon(parts)) if parts else Polygon()
    if max_dropped_m2 is not None:
        kept = _within_budget(everything, kept, max_dropped_m2)
    return kept, max(everything.area - kept.area, 0.0)


def _within_budget(everything: BaseGeometry, kept: BaseGeometry, budget_m2: float) -> BaseGeometry:
    """``kept`` (ENU) with the largest pieces of ``everything`` − ``kept`` added back until
    what is left out is at most ``budget_m2`` (m²)."""
    dropped = _polygonal(_diff(everything, kept)) if not kept.is_empty else everything
    excess = dropped.area - budget_m2
    if excess <= 0:
        return kept
    back = []
    for piece in sorted(shapely.get_parts(dropped), key=lambda g: -g.area):
        if excess <= 0:
            break
        back.append(piece)
        excess -= piece.area
    return _polygonal(_union([kept, *back]))


def _passes_until(route: Route, until_s: float) -> list[np.ndarray]:
    """Polylines (ENU) of the scanning segments flown by ``until_s`` (seconds, route clock)."""
    lines: list[np.ndarray] = []
    run: list[np.ndarray] = []
    pts = route.points_en
    for i in range(route.segment_count):
        t0, t1 = float(route.t_start_s[i]), float(route.t_end_s[i])
        if not route.scanning[i] or t0 >= until_s:
            if len(run) >= 2:
                lines.append(np.array(run))
            run = []
            if t0 >= until_s:
                break
            continue
        a, b = pts[i], pts[i + 1]
        if t1 > until_s:
            b = a + (b - a) * (until_s - t0) / max(t1 - t0, 1e-9)
        if not run:
            run = [a]
        run.append(b)
    if len(run) >= 2:
        lines.append(np.array(run))
    return lines


def swept_footprint(route: Route, width_m: float, until_s: float = math.inf) -> BaseGeometry:
    """The ground a route's scanning segments sweep by ``until_s`` (seconds on the route's
    clock): each segment buffered by half the scan width (metres) with flat ends, ENU."""
    segs = []
    for line in _passes_until(route, until_s):
        for a, b in itertools.pairwise(line):
            if np.linalg.norm(b - a) > 1e-9:
                segs.append(LineString([a, b]))
    if not segs:
        return Polygon()
    return _union(shapely.buffer(segs, width_m / 2.0, cap_style="flat"))


def position_at(route: Route, t_s: float) -> np.ndarray:
    """Where the route is at ``t_s`` (seconds on its clock), ENU metres, shape (2,)."""
    pts = route.points_en
    if route.segment_count == 0:
        return np.asarray(pts[0], float) if len(pts) else np.zeros(2)
    if t_s <= route.t_start_s[0]:
        return np.asarray(pts[0], float)
    i = int(np.searchsorted(route.t_end_s, t_s))
    if i >= route.segment_count:
        return np.asarray(pts[-1], float)
    t0, t1 = float(route.t_start_s[i]), float(route.t_end_s[i])
    f = (t_s - t0) / max(t1 - t0, 1e-9)
    return pts[i] + (pts[i + 1] - pts[i]) * min(max(f, 0.0), 1.0)


def route_prefix(route: Route, until_s: float) -> Route:
    """The part of ``route`` flown by ``until_s`` (seconds on its clock), cut mid-segment."""
    if route.segment_count == 0 or until_s <= route.t_start_s[0]:
        p = route.points_en[:1] if len(route.points_en) else np.zeros((1, 2))
        return Route(p, (), np.zeros(0, bool), np.zeros(0, int), np.zeros(0), np.zeros(0))
    k = min(int(np.searchsorted(route.t_end_s, until_s)) + 1, route.segment_count)
    pts = route.points_en[: k + 1].copy()
    t_end = route.t_end_s[:k].copy()
    if until_s < t_end[-1]:
        pts[-1] = position_at(route, until_s)
        t_end[-1] = until_s
    speeds = None if route.speeds_mps is None else route.speeds_mps[:k]
    return Route(
        pts,
        route.kinds[:k],
        route.scanning[:k].copy(),
        route.strip_index[:k].copy(),
        route.t_start_s[:k].copy(),
        t_end,
        speeds,
    )


def progress_at(plan_: Plan, t_s: float) -> tuple[BaseGeometry, dict[str, np.ndarray]]:
    """A mission flying ``plan_`` exactly as predicted, ``t_s`` seconds after launch: the
    covered geometry (ENU) and each vehicle's position (ENU m). For rehearsals and tests."""
    covered = _union(
        [swept_footprint(vp.route, vp.vehicle.scan_width_m, t_s) for vp in plan_.vehicles]
    )
    positions = {vp.vehicle.id: position_at(vp.route, t_s) for vp in plan_.vehicles}
    return _polygonal(covered), positions


def _lane_angle(plan_: Plan) -> float | None:
    for vp in plan_.vehicles:
        r = vp.route
        for i in range(r.segment_count):
            if r.kinds[i] == LegKind.LANE:
                d = r.points_en[i + 1] - r.points_en[i]
                return math.atan2(d[1], d[0]) % math.pi
    return None


def state_from_plan(
    plan_: Plan,
    covered_en: BaseGeometry,
    positions_en: Mapping[str, np.ndarray],
    now_s: float,
) -> MissionState:
    """The state of a mission flying ``plan_``: its vehicles with the plan's strips as their
    assignments, current positions (ENU m; vehicles missing here are not active) and scan
    ends from the plan, the covered geometry (ENU) and the mission clock ``now_s`` (s)."""
    vehicles = []
    for vp in plan_.vehicles:
        if vp.vehicle.id not in positions_en:
            continue
        vehicles.append(
            VehicleState(
                spec=vp.vehicle,
                position_en=np.asarray(positions_en[vp.vehicle.id], float),
                assigned_en=_union(vp.strips) if vp.strips else Polygon(),
                scan_end_at_s=float(vp.scan_end_s),
                route=vp.route,
            )
        )
    return MissionState(
        area=plan_.area,
        fleet=plan_.fleet,
        covered_en=covered_en,
        now_s=float(now_s),
        vehicles=tuple(vehicles),
        target_coverage=plan_.coverage.target_coverage,
        lane_angle_rad=_lane_angle(plan_),
    )


# ---------------------------------------------------------------------------- planning


@dataclass
class _Alloc:
    """A plan for a set of vehicles before its routes are finished (``_allocate``): each
    vehicle's route through its own work (``drafts``, ENU), when and where it is free
    (``t_free``, seconds from now; ``pos_en``), and the time-balanced lanes of the shared
    work (``pieces`` in ``frame`` over ``cells``; None if there is none). ``estimate_s``: the
    allocator's prediction (seconds from now) of when the last vehicle finishes scanning."""

    vehicles: Sequence[VehicleState]
    own_work: Sequence[BaseGeometry]
    shared: BaseGeometry
    drafts: list[RouteDraft]
    t_free: list[float]
    pos_en: list[np.ndarray]
    counts: list[int]
    claims: list[BaseGeometry]
    climbs: list[float]
    angle: float
    frame: SweepFrame | None = None
    cells: list | None = None
    pieces: list[list[LanePiece]] | None = None
    estimate_s: float = 0.0
    t_end: np.ndarray | None = None
    """The allocator's predicted scan end per vehicle (seconds from now)."""
    fill_args: tuple | None = None
    """What ``balanced_fill`` was given for ``pieces`` (cells, order, vehicles, vehicle order,
    starts, sidelap), to fill again with corrections."""
    drop_budget_m2: float = math.inf
    """What the pruned shared lanes may leave out (m²): the budget the own work left."""


@dataclass
class _Work:
    """The fast planner's output for a set of vehicles: routes (ENU, seconds from now),
    scan ends (seconds from now), the lane direction used; ``claims`` (each vehicle's new
    assignment, ENU) is only computed when asked for (the re-planner asks for the plan it
    keeps)."""

    routes: list[Route]
    scan_end_s: list[float]
    angle: float
    _raw_claims: list[list[BaseGeometry]]
    _work: list[BaseGeometry]
    _pos_en: list[np.ndarray]

    @cached_property
    def claims(self) -> list[BaseGeometry]:
        claims = [_union(parts) if len(parts) > 1 else parts[0] for parts in self._raw_claims]
        return _partition(claims, _polygonal(_union(self._work)), self._pos_en)


def _angles(work: BaseGeometry, preferred: float | None, count: int) -> list[float]:
    rect = np.asarray(work.minimum_rotated_rectangle.exterior.coords)
    edges = np.diff(rect[:3], axis=0)
    k = int(np.argmax(np.linalg.norm(edges, axis=1)))
    long_side = math.atan2(edges[k, 1], edges[k, 0]) % math.pi
    out = [] if preferred is None else [preferred % math.pi]
    for a in (long_side, long_side + math.pi / 2):
        if all(abs((a - b + math.pi / 2) % math.pi - math.pi / 2) > 1e-3 for b in out):
            out.append(a % math.pi)
    return out[: max(count, 1)]


def _home_route(
    spec: VehicleSpec,
    pos: np.ndarray,
    home: np.ndarray,
    outside: FreeSpace,
    no_fly: BaseGeometry,
    t0: float,
) -> Route:
    """From ``pos`` (out of a no-fly zone first, if caught in one) back above home."""
    draft = RouteDraft([], [], [], [])
    draft.add(_exit_path(pos, no_fly), LegKind.TRANSIT, False, -1)
    start = draft.points[-1] if draft.points else pos
    path = outside.path(start, home)
    if len(draft.points) == 0:
        draft.add(path if len(path) >= 2 else np.array([pos, pos]), LegKind.TRANSIT, False, -1)
    else:
        draft.add(path, LegKind.TRANSIT, False, -1)
    if not draft.kinds:
        draft.points = [pos, pos]
        draft.kinds, draft.scanning, draft.piece = [LegKind.TRANSIT], [False], [-1]
    return timed_route(draft, spec, t0)


def route_home(state: MissionState, spec: VehicleSpec, position_en: np.ndarray) -> Route:
    """A route (ENU metres, times from now) from ``position_en`` back above home around the
    state's no-fly zones (out of one first, if caught inside): for a vehicle already on its
    way home whose straight way crosses a new zone."""
    pos = np.asarray(position_en, float)
    outside = FreeSpace(None, _forbidden(state))
    return _home_route(spec, pos, state.home_en, outside, _keep_out(state), 0.0)


def _exit_path(pos: np.ndarray, no_fly: BaseGeometry) -> np.ndarray:
    """From inside a no-fly zone, the shortest way out (a vehicle caught by a new zone must
    leave it); elsewhere just the position."""
    if no_fly.is_empty or not no_fly.buffer(-1e-3).contains(Point(pos)):
        return np.array([pos])
    ring = no_fly.buffer(_CLEARANCE_M, join_style="mitre")
    out = nearest_points(ring.boundary, Point(pos))[0]
    return np.array([pos, [out.x, out.y]])


def _sweep(work: BaseGeometry, angle: float):
    frame = SweepFrame(angle)
    return frame, decompose(frame.geometry_to_sweep(work), vectorised=True)


def _draft_end_time(draft: RouteDraft, spec: VehicleSpec, t0: float) -> float:
    if len(draft.points) < 2:
        return t0
    pts = np.array(draft.points)
    return t0 + float(segment_times(pts, spec, cruise_speeds(draft.kinds, spec)).sum())


def _prune(
    pieces: list[list[LanePiece]],
    min_gap_m: float,
    budget_m2: float = math.inf,
    cells: Sequence | None = None,
) -> tuple[list[list[LanePiece]], float]:
    """Drop thin lanes (a band, what they are responsible for, narrower than their footprint)
    whose work the other lanes' footprints already cover but for slivers narrower than
    ``min_gap_m`` (metres) and corners smaller than half a footprint square (w² / 2): the
    work is cut into many cells by what is covered, and a cell's thin leftover band would
    otherwise get a whole lane, or a corner a long detour, of its own. What a lane would
    leave out is all the work (the ``cells``; else the lanes' bands) only its footprint
    covers, its own band and beyond (sweep frame). Stubs (lanes shorter than half their
    footprint's width) go the same way: a vehicle that reaches one at speed cannot turn
    within it, and overshoots by metres (seen: 11 m, into a no-fly zone's fence, a 3.5 m lane
    reached after a transit at 12 m/s). What the dropped lanes leave uncovered adds up to at
    most ``budget_m2`` (m²; a lane beyond it is kept: a wide vehicle's corner can be a few
    per cent of a small area). Thinnest bands first; each list keeps its order. Returns the
    lanes kept and the ground (m²) the dropped ones leave out. With the ``cells`` the pieces
    index, each band is taken within its cell's heights: a first lane laid to meet swept
    footprints above hangs below its cell (``mission.allocate``)."""
    flat = [(i, k, pc) for i, own in enumerate(pieces) for k, pc in enumerate(own)]
    if len(flat) < 2:
        return pieces, 0.0

    def band_of(pc: LanePiece) -> tuple[float, float]:
        lo, hi = pc.band
        if cells is None:
            return lo, hi
        cell = cells[pc.cell]
        return max(lo, cell.y_lo), min(hi, cell.y_hi)

    # every lane's footprint strip, as boxes made at once (sweep frame)
    geo = np.array([(pc.xa, pc.xb, pc.y, pc.width_m) for _, _, pc in flat])
    lo_x, hi_x = np.minimum(geo[:, 0], geo[:, 1]), np.maximum(geo[:, 0], geo[:, 1])
    strips = shapely.box(lo_x, geo[:, 2] - geo[:, 3] / 2, hi_x, geo[:, 2] + geo[:, 3] / 2)
    tree = shapely.STRtree(strips)
    alive = np.ones(len(flat), dtype=bool)
    used = 0.0

    def stub(pc: LanePiece) -> bool:
        return abs(pc.xb - pc.xa) < 0.5 * pc.width_m

    bands = [band_of(pc) for _, _, pc in flat]
    thin = sorted(
        (
            j
            for j, (_, _, pc) in enumerate(flat)
            if bands[j][1] - bands[j][0] < pc.width_m or stub(pc)
        ),
        key=lambda j: bands[j][1] - bands[j][0],
    )
    if not thin:
        return pieces, 0.0
    # The work: the cells (else every lane's band). A lane dropped leaves out whatever of it
    # only its footprint covers, not only of its own band: a cell reached from above stops
    # its lanes where the footprints above begin, and a thin band's lane there may be the
    # one footprint over a wide part of the cell below (seen: 2 800 m² of a re-planned bus
    # flight never flown).
    if cells is not None:
        work = np.array([cells[c].polygon() for c in sorted({pc.cell for _, _, pc in flat})])
    else:
        work = shapely.box(lo_x, [b[0] for b in bands], hi_x, [b[1] for b in bands])
    work_tree = shapely.STRtree(work)
    for j in thin:
        pc = flat[j][2]
        needed = shapely.union_all(
            shapely.intersection(work[work_tree.query(strips[j])], strips[j])
        )
        near = [m for m in tree.query(needed) if m != j and alive[m]]
        if not near and not stub(pc):
            continue
        # footprints are axis-aligned boxes in the sweep frame, the cells its own polygons
        left = shapely.difference(needed, shapely.union_all(strips[near])) if near else needed
        if left.is_empty:
            alive[j] = False
        elif used + left.area <= budget_m2 and _slivers_and_corners(left, min_gap_m, pc.width_m):
            alive[j] = False
            used += left.area
    out: list[list[LanePiece]] = [[] for _ in pieces]
    for j, (i, _, pc) in enumerate(flat):
        if alive[j]:
            out[i].append(pc)
    return out, used


def _slivers_and_corners(left: BaseGeometry, min_gap_m: float, width_m: float) -> bool:
    """Is ``left`` (what a dropped lane would leave out, sweep frame) only slivers narrower
    than ``min_gap_m`` and corners smaller than half a footprint square (``width_m``² / 2)?
    (A thin band along the lane with a wedge at each end is; a wide part of the next cell
    is not.)"""
    r = min_gap_m / 2
    thick = left.buffer(-r, join_style="mitre").buffer(r, join_style="mitre")
    return all(g.area <= 0.5 * width_m**2 for g in shapely.get_parts(thick))


def _flipped(pc: LanePiece) -> LanePiece:
    return LanePiece(pc.cell, pc.y, pc.xb, pc.xa, pc.width_m, pc.band)


def _gaps(pieces: list[LanePiece], start_sw: np.ndarray) -> float:
    """Straight-line length (m) of the moves between the pieces, from ``start_sw``."""
    if not pieces:
        return 0.0
    heads = np.array([(pc.xa, pc.y) for pc in pieces])
    tails = np.vstack([np.asarray(start_sw, float)[None], [(pc.xb, pc.y) for pc in pieces[:-1]]])
    return float(np.linalg.norm(heads - tails, axis=1).sum())


def _in_order(pieces: list[LanePiece], start_sw: np.ndarray) -> list[LanePiece]:
    """The pieces in the given order, each flown from the end nearer the previous one."""
    out: list[LanePiece] = []
    hx, hy = float(start_sw[0]), float(start_sw[1])
    for pc in pieces:
        if math.hypot(pc.xb - hx, pc.y - hy) < math.hypot(pc.xa - hx, pc.y - hy) - 1e-6:
            pc = _flipped(pc)
        out.append(pc)
        hx, hy = pc.xb, pc.y
    return out


def _chain(pieces: list[LanePiece], start_sw: np.ndarray) -> list[LanePiece]:
    """The pieces in flight order (sweep frame), fewest metres between them of: the fill's
    order and its reverse (each piece flown from its nearer end), and the greedy nearest
    piece from ``start_sw``. The remaining work is cut into many cells by what is covered;
    the fill's cell-by-cell order can run lanes one way with transits back, the greedy one
    leave a corner for a long detour at the end."""
    if len(pieces) < 2:
        return list(pieces)
    options = [
        _in_order(pieces, start_sw),
        _in_order(pieces[::-1], start_sw),
        _nearest_first(pieces, start_sw),
    ]
    return min(options, key=lambda o: _gaps(o, start_sw))


def _nearest_first(pieces: list[LanePiece], start_sw: np.ndarray) -> list[LanePiece]:
    """From ``start_sw``, always the piece whose nearer end is nearest, from that end."""
    starts = np.array([pc.start for pc in pieces])
    ends = np.array([pc.end for pc in pieces])
    left = np.ones(len(pieces), dtype=bool)
    here = np.asarray(start_sw, float)
    out: list[LanePiece] = []
    for _ in range(len(pieces)):
        d_start = np.where(left, np.linalg.norm(starts - here, axis=1), np.inf)
        d_end = np.where(left, np.linalg.norm(ends - here, axis=1), np.inf)
        k_s, k_e = int(np.argmin(d_start)), int(np.argmin(d_end))
        if d_end[k_e] < d_start[k_s] - 1e-6:
            pc = _flipped(pieces[k_e])
            left[k_e] = False
        else:
            pc = pieces[k_s]
            left[k_s] = False
        out.append(pc)
        here = pc.end
    return out


def _plan_vehicles(
    own_work: Sequence[BaseGeometry],
    shared: BaseGeometry,
    vehicles: Sequence[VehicleState],
    state: MissionState,
    opts: ReplanOptions,
    inside: FreeSpace,
    outside: FreeSpace,
    *,
    rebalance: bool = False,
    drop_budget_m2: float = math.inf,
) -> _Work:
    """Routes (ENU m, seconds from now) for ``vehicles``: each first sweeps its own remaining
    work (``own_work[i]``), then a time-balanced share of ``shared``, and flies home
    (``rebalance``: see ``_complete``; ``drop_budget_m2``: see ``_prune``).

    Own work keeps each vehicle on the contiguous region it was already sweeping; the shared
    work (an orphaned region, a new part of the area) is filled from where and when each
    vehicle finishes its own (``VehicleStart``), so that they all finish together.
    """
    alloc = _allocate(own_work, shared, vehicles, state, opts, inside, outside, drop_budget_m2)
    return _complete(alloc, state, opts, inside, outside, rebalance=rebalance)


def _sweep_work(
    draft: RouteDraft,
    work: BaseGeometry,
    v: VehicleState,
    pos: np.ndarray,
    preferred_angle: float | None,
    sidelap: float,
    min_gap_m: float,
    drop_budget_m2: float,
    opts: ReplanOptions,
    inside: FreeSpace,
    outside: FreeSpace,
    piece_offset: int = 0,
) -> tuple[int, float]:
    """Append to ``draft`` one vehicle's boustrophedon sweep of ``work`` (ENU) from ``pos``:
    lanes along the preferred direction (else the work's long side), thin bands pruned within
    ``drop_budget_m2`` (m²), chained shortest. Returns (lanes flown, ground the pruned lanes
    leave out in m²)."""
    if work.is_empty:
        return 0, 0.0
    angle = _angles(work, preferred_angle, 1)[0]
    frame, cells = _sweep(work, angle)
    if not cells:
        return 0, 0.0
    start_sw = frame.to_sweep(pos[None])[0]
    order = cell_sweep_order(cells, start_sw)
    pieces, _, _ = fill(
        cells, order, [v.spec], [0], [VehicleStart(start_sw, 0.0, v.airborne)],
        np.array([math.inf]), sidelap=sidelap, inset_m=opts.inset_m,
    )  # fmt: skip
    kept_pieces, used = _prune(pieces, min_gap_m, drop_budget_m2, cells)
    lanes = _chain(kept_pieces[0], start_sw)
    if not lanes:
        return 0, used
    build_route(
        lanes, cells, frame, pos, None, inside, outside,
        inset_m=opts.inset_m, draft=draft, piece_offset=piece_offset,
        wedge_spur_fraction=opts.wedge_spur_fraction,
    )  # fmt: skip
    return len(lanes), used


def _allocate(
    own_work: Sequence[BaseGeometry],
    shared: BaseGeometry,
    vehicles: Sequence[VehicleState],
    state: MissionState,
    opts: ReplanOptions,
    inside: FreeSpace,
    outside: FreeSpace,
    drop_budget_m2: float = math.inf,
) -> _Alloc:
    """The first half of ``_plan_vehicles``: routes through each vehicle's own work, then the
    time-balanced lanes of the shared work (not yet routed). ``drop_budget_m2``: how much
    ground (m²) the lanes ``_prune`` drops may leave out in all."""
    fleet = state.fleet
    sidelap = fleet.sidelap if opts.sidelap is None else opts.sidelap
    specs = [v.spec for v in vehicles]
    n = len(vehicles)
    no_fly = _keep_out(state)
    min_gap = opts.sliver_fraction * min((s.scan_width_m for s in specs), default=10.0)
    drafts, t_free, pos_en, counts, claims = [], [], [], [], []
    angle_used = state.lane_angle_rad or 0.0
    climbs = [
        0.0 if v.airborne else vertical_time(v.spec.altitude_or(fleet.altitude_m), v.spec)
        for v in vehicles
    ]
    for i, v in enumerate(vehicles):
        draft = RouteDraft([], [], [], [])
        # A vehicle inside a (new) no-fly zone leaves it first, then starts from there.
        exit_path = _exit_path(np.asarray(v.position_en, float), no_fly)
        if len(exit_path) > 1:
            draft.add(exit_path, LegKind.TRANSIT, False, -1)
        pos = exit_path[-1]
        work = own_work[i]
        count, used = _sweep_work(
            draft, work, v, pos, state.lane_angle_rad, sidelap, min_gap, drop_budget_m2,
            opts, inside, outside,
        )  # fmt: skip
        drop_budget_m2 -= used
        claim: BaseGeometry = work if count else Polygon()
        drafts.append(draft)
        counts.append(count)
        claims.append(claim)
        pos_en.append(np.asarray(draft.points[-1] if draft.points else pos, float))
        t_free.append(_draft_end_time(draft, v.spec, climbs[i]))
    alloc = _Alloc(
        vehicles, own_work, shared, drafts, t_free, pos_en, counts, claims, climbs, angle_used,
        estimate_s=max(t_free, default=0.0), drop_budget_m2=drop_budget_m2,
    )  # fmt: skip
    if not shared.is_empty and n:
        best = None
        for angle in _angles(shared, state.lane_angle_rad, opts.angles):
            frame, cells = _sweep(shared, angle)
            if not cells:
                continue
            pos_sw = [frame.to_sweep(p[None])[0] for p in pos_en]
            vorder = sorted(range(n), key=lambda i: (pos_sw[i][1], pos_sw[i][0]))
            order = cell_sweep_order(cells, pos_sw[vorder[0]])
            moving = [counts[i] > 0 or vehicles[i].airborne for i in range(n)]
            starts = [VehicleStart(pos_sw[i], t_free[i], moving[i]) for i in range(n)]
            pieces, t_end, t = balanced_fill(
                cells, order, specs, vorder, starts, sidelap=sidelap, inset_m=opts.inset_m
            )
            if best is None or t < best[0]:
                fill_args = (cells, order, specs, vorder, starts, sidelap)
                best = (t, angle, frame, cells, pieces, t_end, fill_args)
        if best is not None:
            _, alloc.angle, alloc.frame, alloc.cells, alloc.pieces, t_end, alloc.fill_args = best
            alloc.t_end = np.asarray(t_end, float)
            alloc.estimate_s = max(alloc.estimate_s, float(np.max(t_end)))
    return alloc


def _complete(
    alloc: _Alloc,
    state: MissionState,
    opts: ReplanOptions,
    inside: FreeSpace,
    outside: FreeSpace,
    *,
    rebalance: bool = False,
) -> _Work:
    """The second half of ``_plan_vehicles``: the shared lanes chained and routed after each
    vehicle's own work, then home. With ``rebalance``, the shared work is then filled
    again with each vehicle's error of the allocator's prediction (exact − predicted scan
    end) as an offset, and the routes of the two fills that finish first are kept."""
    work = _route_shared(alloc, alloc.pieces, _copies(alloc.drafts), state, opts, inside, outside)
    if not rebalance or alloc.pieces is None or len(alloc.vehicles) < 2:
        return work
    cells, order, specs, vorder, starts, sidelap = alloc.fill_args
    offsets = 0.5 * (np.array(work.scan_end_s) - alloc.t_end)
    offsets = np.where(np.array([bool(p) for p in alloc.pieces]), offsets, 0.0)
    if np.abs(offsets).max() < 1.0:
        return work
    pieces, _, _ = balanced_fill(
        cells, order, specs, vorder, starts,
        sidelap=sidelap, inset_m=opts.inset_m, offsets_s=offsets,
    )  # fmt: skip
    again = _route_shared(alloc, pieces, _copies(alloc.drafts), state, opts, inside, outside)
    return again if max(again.scan_end_s) < max(work.scan_end_s) else work


def _copies(drafts: Sequence[RouteDraft]) -> list[RouteDraft]:
    """Independent copies of route drafts (the allocation's own-work drafts are extended by
    more than one candidate)."""
    return [d.copy() for d in drafts]


def _route_shared(
    alloc: _Alloc,
    shared_pieces: list[list[LanePiece]] | None,
    drafts: list[RouteDraft],
    state: MissionState,
    opts: ReplanOptions,
    inside: FreeSpace,
    outside: FreeSpace,
) -> _Work:
    """Routes (ENU, seconds from now): each vehicle's ``drafts[i]`` (its own work, extended
    here), its ``shared_pieces[i]`` (pruned, chained), then home."""
    home = state.home_en
    vehicles, pos_en = alloc.vehicles, alloc.pos_en
    specs = [v.spec for v in vehicles]
    min_gap = opts.sliver_fraction * min((s.scan_width_m for s in specs), default=10.0)
    claims: list[list[BaseGeometry]] = [[c] for c in alloc.claims]
    if shared_pieces is not None:
        frame, cells = alloc.frame, alloc.cells
        pieces, _ = _prune(shared_pieces, min_gap, alloc.drop_budget_m2, cells)
        for i in range(len(vehicles)):
            if not pieces[i]:
                continue
            start = pos_en[i]
            extra = _chain(pieces[i], frame.to_sweep(start[None])[0])
            if not drafts[i].points:
                drafts[i].add(np.array([start]), LegKind.TRANSIT, False, -1)
            build_route(
                extra, cells, frame, start, None, inside, outside,
                inset_m=opts.inset_m, draft=drafts[i], piece_offset=alloc.counts[i],
                wedge_spur_fraction=opts.wedge_spur_fraction,
            )  # fmt: skip
            claims[i].extend(pieces_footprint(extra, cells, frame, opts.inset_m))
    routes, ends = _routes_home(drafts, vehicles, alloc.climbs, home, outside)
    return _Work(routes, ends, alloc.angle, claims, [*alloc.own_work, alloc.shared], pos_en)


def _routes_home(
    drafts: list[RouteDraft],
    vehicles: Sequence[VehicleState],
    climbs: Sequence[float],
    home: np.ndarray,
    outside: FreeSpace,
) -> tuple[list[Route], list[float]]:
    """Each draft finished with the transit home (around the no-fly zones): the routes (ENU,
    seconds from now) and their scan ends (seconds from now)."""
    routes, ends = [], []
    for i, v in enumerate(vehicles):
        draft = drafts[i]
        here = np.asarray(draft.points[-1] if draft.points else v.position_en, float)
        if not draft.points:
            draft.add(np.array([here]), LegKind.TRANSIT, False, -1)
        draft.add(outside.path(here, home), LegKind.TRANSIT, False, -1)
        if not draft.kinds:  # already above home with nothing to do
            draft.add(np.array([here, here + np.array([1e-3, 0.0])]), LegKind.TRANSIT, False, -1)
        route = timed_route(draft, v.spec, climbs[i])
        routes.append(route)
        ends.append(route.scan_end_s)
    return routes, ends


def _band_areas(total_m2: float, rate: np.ndarray, ready_s: np.ndarray) -> np.ndarray:
    """How much of ``total_m2`` each vehicle can sweep so that all finish together: the common
    time T with Σ rateᵢ · max(T − readyᵢ, 0) = total (rates m²/s, ready times s)."""
    lo, hi = float(ready_s.min()), float(ready_s.max()) + total_m2 / float(rate.sum()) + 1.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if float((rate * np.maximum(mid - ready_s, 0.0)).sum()) < total_m2:
            lo = mid
        else:
            hi = mid
    areas = rate * np.maximum(hi - ready_s, 0.0)
    return areas * (total_m2 / areas.sum())


def _cut_bands(work: BaseGeometry, frame: SweepFrame, areas_m2: Sequence[float]) -> list:
    """``work`` (ENU) cut by lines along the frame's x into consecutive bands, lowest y first,
    of the given areas (m²; they add up to the work's area). Returns the bands (ENU; empty
    polygons for zero areas)."""
    g = frame.geometry_to_sweep(work)
    cells = decompose(g, vectorised=True)
    if not cells:
        return [Polygon() for _ in areas_m2]
    # The cumulative area below y: per cell on its own dense grid (widths are piecewise
    # linear in y, so the trapezoid sums are exact at the cell's vertices), summed.
    grids, cums = [], []
    for c in cells:
        y = np.union1d(c.ys, np.linspace(c.y_lo, c.y_hi, 65))
        left, right = c.chord(y)
        widths = right - left
        cum = np.concatenate([[0.0], np.cumsum(0.5 * (widths[1:] + widths[:-1]) * np.diff(y))])
        grids.append(y)
        cums.append(cum)
    ys = np.unique(np.concatenate(grids))
    below = np.zeros_like(ys)
    for y, cum in zip(grids, cums, strict=True):
        below += np.interp(ys, y, cum, left=0.0, right=cum[-1])
    targets = np.cumsum(np.asarray(areas_m2, float))[:-1] * (below[-1] / max(sum(areas_m2), 1e-9))
    cuts = np.interp(targets, below, ys)
    x0, _, x1, _ = g.bounds
    edges = [ys[0] - 1.0, *cuts.tolist(), ys[-1] + 1.0]
    out = []
    for k, a in enumerate(areas_m2):
        if a <= 0.0 or edges[k + 1] - edges[k] <= 1e-6:
            out.append(Polygon())
            continue
        band = _polygonal(_inter(g, box(x0 - 1.0, edges[k], x1 + 1.0, edges[k + 1])))
        out.append(frame.geometry_to_en(band) if not band.is_empty else Polygon())
    return out


_SPLIT_RATE = 0.85
"""First guess of how much of its lane rate (scan width × (1 − sidelap) × speed) a vehicle
achieves on a band of shared work (turns and connectors take the rest); the bands are then
resized from the exact routes' times."""


def _split_shared(
    alloc: _Alloc,
    axes: Sequence[float],
    state: MissionState,
    opts: ReplanOptions,
    inside: FreeSpace,
    outside: FreeSpace,
) -> _Work | None:
    """The shared work cut into one contiguous band per vehicle instead of lanes handed out
    in turn (``ReplanOptions.split_rounds``): cut by lines along an axis (``axes``, radians
    ENU, each tried once, the best one refined), bands in the order of the vehicles'
    positions across it, each sized so that the vehicles finish together (``_band_areas``)
    and swept after the vehicle's own work with lanes in the area's direction. The sizes
    start from a guess of each vehicle's rate and are corrected from the exact routes; the
    routes that finish scanning first are kept. None when there is no shared work.

    A long orphaned strip handed out lane by lane sends every helper its whole length and
    the slowest a whole lane more than their share; cut across, each helper sweeps the end
    nearest to it."""
    shared, vehicles = alloc.shared, alloc.vehicles
    n = len(vehicles)
    if shared.is_empty or n == 0 or opts.split_rounds < 1 or not axes:
        return None
    sidelap = state.fleet.sidelap if opts.sidelap is None else opts.sidelap
    specs = [v.spec for v in vehicles]
    rate0 = _SPLIT_RATE * np.array([s.scan_width_m * (1.0 - sidelap) * s.speed_mps for s in specs])
    dist = shapely.distance(shared, shapely.points(np.array(alloc.pos_en)))
    ready = np.array(alloc.t_free, float) + dist / np.array([s.max_speed_mps for s in specs])
    preferred = state.lane_angle_rad if state.lane_angle_rad is not None else alloc.angle
    min_gap = opts.sliver_fraction * _widths(vehicles)

    def once(axis: float, rate: np.ndarray) -> tuple[_Work, np.ndarray]:
        frame = SweepFrame(axis)
        order = np.argsort(frame.to_sweep(np.array(alloc.pos_en))[:, 1], kind="stable")
        areas = _band_areas(shared.area, rate, ready)
        bands = _cut_bands(shared, frame, areas[order].tolist())
        chunk: list[BaseGeometry] = [Polygon()] * n
        for k, i in enumerate(order.tolist()):
            chunk[i] = bands[k]
        drafts = _copies(alloc.drafts)
        budget = alloc.drop_budget_m2
        claims: list[list[BaseGeometry]] = [[c] for c in alloc.claims]
        for i, v in enumerate(vehicles):
            pos = alloc.pos_en[i]
            if not drafts[i].points and not chunk[i].is_empty:
                drafts[i].add(np.array([pos]), LegKind.TRANSIT, False, -1)
            count, used = _sweep_work(
                drafts[i], chunk[i], v, pos, preferred, sidelap, min_gap, budget,
                opts, inside, outside, piece_offset=alloc.counts[i],
            )  # fmt: skip
            budget -= used
            if count:
                claims[i].append(chunk[i])
        routes, ends = _routes_home(drafts, vehicles, alloc.climbs, state.home_en, outside)
        pos_en = list(alloc.pos_en)
        work = _Work(routes, ends, preferred, claims, [*alloc.own_work, shared], pos_en)
        # each vehicle's rate on its band, as flown
        achieved = rate.copy()
        took = np.array(ends) - ready
        ok = (areas > 1.0) & (took > 1.0)
        achieved[ok] = areas[ok] / took[ok]
        return work, achieved

    tried = [(axis, *once(axis, rate0)) for axis in axes]
    axis, best, rate = min(tried, key=lambda t: max(t[1].scan_end_s))
    for _ in range(opts.split_rounds - 1):
        work, rate = once(axis, rate)
        if max(work.scan_end_s) < max(best.scan_end_s):
            best = work
    return best


def _faster(
    kept: _Alloc,
    fresh: _Alloc,
    state: MissionState,
    opts: ReplanOptions,
    inside: FreeSpace,
    outside: FreeSpace,
) -> tuple[_Work, bool, bool]:
    """The plan that finishes scanning first of two allocations ("share": ``kept``; "pool":
    ``fresh``): (its routes, whether it is ``fresh``, whether both were routed). Routing is
    most of a plan's cost, so only the allocation the allocator predicts faster is routed
    unless the predictions are within ``opts.decide_margin`` of each other (the allocator
    leaves out transits around obstacles and lanes later pruned, a few per cent)."""
    a, b = kept.estimate_s, fresh.estimate_s
    if b < a * (1.0 - opts.decide_margin):
        return _complete(fresh, state, opts, inside, outside), True, False
    if a < b * (1.0 - opts.decide_margin):
        return _complete(kept, state, opts, inside, outside), False, False
    share = _complete(kept, state, opts, inside, outside)
    pool = _complete(fresh, state, opts, inside, outside)
    if max(pool.scan_end_s, default=0.0) < max(share.scan_end_s, default=0.0):
        return pool, True, True
    return share, False, True


def _partition(
    claims: list[BaseGeometry], total: BaseGeometry, pos_en: list[np.ndarray]
) -> list[BaseGeometry]:
    """The claims made disjoint (earlier ones keep overlaps) and complete: parts of
    ``total`` nobody claims (bands of pruned lanes, slivers) go to the nearest claim (or
    vehicle position), so that the next event's bookkeeping loses no work. ENU metres."""
    clipped = [_polygonal(_inter(c, total)) if not c.is_empty else c for c in claims]
    if total.is_empty or not clipped:
        return clipped
    # Each claim less the earlier claims whose interiors it meets (claims mostly only touch).
    out: list[BaseGeometry] = []
    for i, c in enumerate(clipped):
        earlier = [
            e
            for e in clipped[:i]
            if not e.is_empty and not c.is_empty and c.relate_pattern(e, "2********")
        ]
        out.append(_polygonal(_diff(c, _union(earlier))) if earlier else c)
    taken = _union([c for c in clipped if not c.is_empty])
    left = _polygonal(_diff(total, taken)) if not taken.is_empty else total
    parts = [g for g in shapely.get_parts(left) if g.area >= 1e-6]
    extra: list[list[BaseGeometry]] = [[] for _ in out]
    if parts:
        # The nearest claim of each part (the first of equally near ones), by vehicle
        # position when nobody claims anything.
        owners = [k for k, c in enumerate(out) if not c.is_empty]
        if owners:
            tree = shapely.STRtree([out[k] for k in owners])
            which, hit = tree.query_nearest(parts, all_matches=True)
            best: dict[int, int] = {}
            for w, h in zip(which.tolist(), hit.tolist(), strict=True):
                best[w] = min(best.get(w, owners[h]), owners[h])
            for w, part in enumerate(parts):
                extra[best[w]].append(part)
        else:
            for part in parts:
                dist = [Point(p).distance(part) for p in pos_en]
                extra[int(np.argmin(dist))].append(part)
    return [_polygonal(_union([c, *e])) if e else c for c, e in zip(out, extra, strict=True)]


def _reclaim_adopted(
    group: Sequence[VehicleState], remaining: BaseGeometry, now_s: float
) -> tuple[list[VehicleState], BaseGeometry]:
    """The work the ``group`` took over in earlier local re-plans and has not begun yet
    (``VehicleState.adopted_from_s`` after ``now_s``, mission clock seconds, and the vehicle
    not inside it: one ahead of its prediction may have begun), taken back: (the group with
    those parts left out of their assignments, the remaining part of what was taken back,
    ENU). Shared again with a new orphan, the two are cut as one."""
    out: list[VehicleState] = []
    back: list[BaseGeometry] = []
    for v in group:
        begun = now_s >= v.adopted_from_s
        if v.adopted_en.is_empty or begun or v.adopted_en.contains(Point(v.position_en)):
            out.append(v)
            continue
        left = _polygonal(_inter(v.adopted_en, remaining))
        if not left.is_empty:
            back.append(left)
        own = _polygonal(_diff(v.assigned_en, v.adopted_en))
        out.append(replace(v, assigned_en=own, adopted_en=Polygon(), adopted_from_s=math.inf))
    return out, (_union(back) if back else Polygon())


def _estimate_end(v: VehicleState, remaining: BaseGeometry, now_s: float) -> float:
    """Seconds from now until ``v`` finishes its current work."""
    if v.scan_end_at_s is not None:
        return max(v.scan_end_at_s - now_s, 0.0)
    left = _inter(v.assigned_en, remaining).area if not v.assigned_en.is_empty else 0.0
    return left / (v.spec.scan_width_m * v.spec.speed_mps)


def _neighbours(
    state: MissionState,
    focus: BaseGeometry | np.ndarray,
    candidates: Sequence[VehicleState],
    remaining: BaseGeometry,
    k: int,
) -> list[VehicleState]:
    """The ``k`` candidates nearest ``focus`` (a geometry or a point, ENU): by the distance
    from their remaining work (or position, when they have none) to it."""
    target = Point(focus) if isinstance(focus, np.ndarray) else focus
    if target.is_empty:
        return list(candidates[:k])

    def dist(v: VehicleState) -> float:
        where = v.assigned_en if not v.assigned_en.is_empty else Point(v.position_en)
        return float(where.distance(target))

    return sorted(candidates, key=dist)[:k]


def _widths(vehicles: Sequence[VehicleState]) -> float:
    return min((v.spec.scan_width_m for v in vehicles), default=10.0)


def _remaining(
    state: MissionState, opts: ReplanOptions, vehicles: Sequence[VehicleState]
) -> tuple[BaseGeometry, float]:
    """The remaining work (ENU), slivers dropped while what they leave out in all stays
    within ``opts.sliver_budget`` of the coverage target's allowance; and what is left of
    that budget (m²) for the lanes ``_prune`` drops."""
    allowance = max(1.0 - state.target_coverage, 0.0) * state.area.scan_en.area
    budget = math.inf if math.isinf(opts.sliver_budget) else opts.sliver_budget * allowance
    remaining, dropped = _remaining_and_dropped(
        state.area.scan_en,
        state.covered_en,
        state.area.no_fly_en,
        min_width_m=opts.sliver_fraction * _widths(vehicles),
        simplify_m=opts.simplify_m,
        max_dropped_m2=None if math.isinf(budget) else budget,
    )
    return remaining, max(budget - dropped, 0.0)


def _with_area(state: MissionState, boundary: BaseGeometry, no_fly: BaseGeometry) -> MissionState:
    """The state with a new drawn area and no-fly zones (ENU): the scan zone recomputed."""
    boundary = _polygonal(boundary.buffer(0))
    no_fly = _polygonal(no_fly)
    keep_out = no_fly.buffer(NO_FLY_MARGIN_M, join_style="mitre")
    scan = _polygonal(_diff(boundary, keep_out)) if not no_fly.is_empty else boundary
    if scan.is_empty:
        raise PlanError("nothing left to scan: the no-fly zones cover the whole area")
    nf = (
        no_fly
        if isinstance(no_fly, MultiPolygon)
        else MultiPolygon([no_fly] if not no_fly.is_empty else [])
    )
    area = replace(state.area, boundary_en=boundary, no_fly_en=nf, scan_en=scan)
    return replace(state, area=area)


def replan(state: MissionState, event: Event, options: ReplanOptions | None = None) -> ReplanResult:
    """New missions for the vehicles ``event`` affects (pure; see the module doc).

    Raises PlanError (one line) for an event about an unknown vehicle or an area with
    nothing left to scan.
    """
    t0 = time.perf_counter()
    opts = options or ReplanOptions()
    notes: list[str] = []
    scope: Literal["local", "global"] = "local"
    homing: dict[str, Route] = {}
    active = list(state.vehicles)
    if isinstance(event, (VehicleLost, LowBattery)):
        gone = state.vehicle(event.vehicle_id)
        active = [v for v in active if v.spec.id != gone.spec.id]
        state = replace(state, vehicles=tuple(active))
        if isinstance(event, LowBattery):
            outside = FreeSpace(None, _forbidden(state))
            homing[gone.spec.id] = _home_route(
                gone.spec,
                np.asarray(gone.position_en, float),
                state.home_en,
                outside,
                _keep_out(state),
                0.0,
            )
        remaining, spare = _remaining(state, opts, active or [gone])
        orphan = _inter(gone.assigned_en, remaining) if not gone.assigned_en.is_empty else Polygon()
        group = _neighbours(state, orphan, active, remaining, opts.neighbours)
        notes.append(
            f"{gone.spec.id}: {orphan.area:.0f} m² left, shared by "
            f"{', '.join(v.spec.id for v in group) or 'nobody'}"
        )
        group, reclaimed = _reclaim_adopted(group, remaining, state.now_s)
        if not reclaimed.is_empty:
            notes.append(
                f"with {reclaimed.area:.0f} m² taken over earlier and not yet started, shared again"
            )
        extra = _union([orphan, reclaimed]) if not reclaimed.is_empty else orphan
        pool_all = opts.local_mode == "pool"
        adopting = not pool_all
    elif isinstance(event, VehicleJoined):
        pos = np.asarray(event.position_en, float)
        newcomer = VehicleState(spec=event.spec, position_en=pos, airborne=event.airborne)
        if any(v.spec.id == event.spec.id for v in active):
            raise PlanError(f"vehicle {event.spec.id!r} is already active; give it a new id")
        remaining, spare = _remaining(state, opts, [*active, newcomer])
        group = _neighbours(state, pos, active, remaining, max(opts.neighbours - 1, 1))
        # Work nobody holds (e.g. grown area) goes to the newcomer's group too.
        held = _union([v.assigned_en for v in active]) if active else Polygon()
        extra = _diff(remaining, held) if not held.is_empty else remaining
        group = [*group, newcomer]
        pool_all = True
        adopting = False
        active = [*active, newcomer]
        state = replace(state, vehicles=tuple(active))
    else:
        scope = "global"
        before = state
        if isinstance(event, NoFlyZoneAdded):
            zone = _polygonal(event.polygon_en)
            no_fly = _union([state.area.no_fly_en, zone])
            state = _with_area(state, state.area.boundary_en, no_fly)
        elif isinstance(event, NoFlyZoneRemoved):
            no_fly = _diff(state.area.no_fly_en, _polygonal(event.polygon_en))
            state = _with_area(state, state.area.boundary_en, no_fly)
        elif isinstance(event, AreaChanged):
            state = _with_area(state, event.boundary_en, state.area.no_fly_en)
        else:
            raise PlanError(f"unknown re-plan event {type(event).__name__}")
        remaining, spare = _remaining(state, opts, active)
        group = list(active)
        extra = remaining
        pool_all = False
        adopting = False
        if len(active) > opts.full_global_max:
            group, extra = _touched(before, state, remaining, opts)
    inside = FreeSpace(state.area.scan_en)
    outside = FreeSpace(None, _forbidden(state))
    # Global re-plans already allocate two variants: the second fill is for local ones.
    rebalance = opts.rebalance and scope == "local"
    own = [_polygonal(_inter(v.assigned_en, remaining)) for v in group]
    held = _union(own) if own else Polygon()
    t_free = [0.0] * len(group)  # when each begins the work it takes over (s from now)
    if pool_all:
        # Re-partition: the group's remaining work and the extra work, shared from scratch.
        shared = _polygonal(_inter(_union([held, extra]), remaining))
        result = _plan_vehicles(
            [Polygon()] * len(group), shared, group, state, opts, inside, outside,
            rebalance=rebalance, drop_budget_m2=spare,
        )  # fmt: skip
    else:
        # Everyone finishes what it holds; the rest (orphaned, new or unheld work) is
        # shared so that they finish together. Global events also try the re-partition.
        shared = _polygonal(_diff(_inter(extra, remaining), held))
        kept = _allocate(own, shared, group, state, opts, inside, outside, spare)
        t_free = kept.t_free
        small = len(active) <= opts.full_global_max
        if (scope == "global" and small) or opts.local_mode == "best":
            pooled = _polygonal(_union([held, shared]))
            fresh = _allocate(
                [Polygon()] * len(group), pooled, group, state, opts, inside, outside, spare
            )
            result, pooled_won, both = _faster(kept, fresh, state, opts, inside, outside)
            adopting = adopting and not pooled_won
            how = "both routed" if both else "the other predicted slower by the allocator"
            if pooled_won:
                notes.append(f"{scope}: the group's remaining work re-partitioned ({how})")
            else:
                notes.append(
                    f"{scope}: every vehicle finishes its own work; the rest shared ({how})"
                )
        else:
            result = _complete(kept, state, opts, inside, outside, rebalance=rebalance)
        # A lost vehicle's work cut into one band per helper, across the lanes and along
        # them (global events already try two variants, within their latency budget).
        base = state.lane_angle_rad if state.lane_angle_rad is not None else kept.angle
        axes = (base + math.pi / 2, base) if scope == "local" else ()
        split = _split_shared(kept, axes, state, opts, inside, outside)
        if split is not None and max(split.scan_end_s) < max(result.scan_end_s):
            result = split
            notes.append(f"{scope}: the shared work cut into one band per vehicle")
    routes = dict(homing)
    new_vehicles = []
    ids = {v.spec.id: k for k, v in enumerate(group)}
    ends = []
    for v in active:
        if v.spec.id in ids:
            k = ids[v.spec.id]
            routes[v.spec.id] = result.routes[k]
            end = result.scan_end_s[k]
            ends.append(end)
            claim = result.claims[k]
            # what it holds beyond its own work, and when it begins it (local hand-overs)
            adopted = _polygonal(_diff(claim, own[k])) if adopting else Polygon()
            new_vehicles.append(
                replace(
                    v,
                    assigned_en=claim,
                    scan_end_at_s=state.now_s + end,
                    route=result.routes[k],
                    route_t0_s=state.now_s,
                    adopted_en=adopted,
                    adopted_from_s=(state.now_s + t_free[k] if not adopted.is_empty else math.inf),
                )
            )
        else:
            ends.append(_estimate_end(v, remaining, state.now_s))
            new_vehicles.append(v)
    unchanged = tuple(v.spec.id for v in active if v.spec.id not in ids)
    new_state = replace(state, vehicles=tuple(new_vehicles), lane_angle_rad=result.angle)
    return ReplanResult(
        routes=routes,
        unchanged=unchanged,
        scope=scope,
        predicted_finish_s=max(ends, default=0.0),
        remaining_en=remaining,
        state=new_state,
        planning_time_s=time.perf_counter() - t0,
        notes=tuple(notes),
    )


def _route_ahead(v: VehicleState, now_s: float) -> BaseGeometry | None:
    """The rest of a vehicle's current route from now (ENU line), None if unknown."""
    if v.route is None or v.route.segment_count == 0:
        return None
    t = now_s - v.route_t0_s
    keep = v.route.t_end_s >= t
    if not keep.any():
        return Point(v.position_en)
    k = int(np.argmax(keep))
    pts = np.vstack([np.asarray(v.position_en, float)[None], v.route.points_en[k + 1 :]])
    return LineString(pts) if len(pts) >= 2 else Point(pts[0])


def _touched(
    before: MissionState,
    after: MissionState,
    remaining: BaseGeometry,
    opts: ReplanOptions,
) -> tuple[list[VehicleState], BaseGeometry]:
    """For a large fleet after a global event: the vehicles to re-plan and the extra work
    nobody unchanged holds. A vehicle is touched when its assignment meets the part of the
    scan zone that changed (added or removed), or its route from now on (unknown routes
    count as touched) enters a no-fly zone; the nearest neighbours of the work nobody else
    holds join them."""
    # the scan zone before, by the same rule as after (no-fly margins), so that only the
    # change itself differs
    before_scan = _with_area(before, before.area.boundary_en, before.area.no_fly_en).area.scan_en
    delta = _polygonal(
        shapely.symmetric_difference(
            _areal(before_scan), _areal(after.area.scan_en), grid_size=GRID_M
        )
    )
    delta = delta.buffer(-1e-2) if not delta.is_empty else delta
    zones = _keep_out(after).buffer(-1e-3)
    shapely.prepare(delta)
    touched, kept = [], []
    for v in after.vehicles:
        changed = not delta.is_empty and v.assigned_en.intersects(delta)
        ahead = _route_ahead(v, after.now_s)
        crosses = ahead is None or (not zones.is_empty and ahead.intersects(zones))
        (touched if changed or crosses else kept).append(v)
    held = _union([v.assigned_en for v in kept]) if kept else Polygon()
    extra = _polygonal(_diff(remaining, held)) if not held.is_empty else remaining
    if not extra.is_empty:
        # Enough helpers that none takes on much more than half again its share.
        share = extra.area / max(remaining.area, 1.0)
        k = min(max(opts.neighbours, math.ceil(1.5 * share * len(after.vehicles))), len(kept))
        near = _neighbours(after, extra, kept, remaining, k)
        touched += [v for v in near if v not in touched]
    return touched, extra


def _keep_out(state: MissionState) -> BaseGeometry:
    """The no-fly zones with their margin (empty if none)."""
    forbidden = _forbidden(state)
    return Polygon() if forbidden is None else forbidden


def _forbidden(state: MissionState) -> BaseGeometry | None:
    """Where re-planned routes must not go: the no-fly zones and their margin."""
    nf = state.area.no_fly_en
    return None if nf.is_empty else nf.buffer(NO_FLY_MARGIN_M, join_style="mitre")
