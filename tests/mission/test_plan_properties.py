"""Property tests of the coverage planner (issue 2, "Tests"): random valid areas and fleets.

Areas are built in metres in a local frame around ``ORIGIN`` (near 50.45 N, 30.52 E) —
star-shaped, convex or concave polygons of 0.1–1.5 km², optionally with a hole and/or a
no-fly zone (inside or overlapping the area, never containing home) — converted to lon/lat
and passed through ``build_area`` like a GeoJSON file would be. Home is 50–300 m outside the
area. Fleets are inline YAML: 1–5 vehicles, scan widths 15–60 m, speeds 6–15 m/s, sidelap
0–0.1. Every plan-level property runs with both ``strategy="regions"`` and ``"swarm"``.

A failing example prints as a ``Scenario`` (geometry in metres) followed by its reproducer:
the area/no-fly WKT in lon/lat (ready for ``build_area``), the fleet YAML and the options.
Failures found by these properties are pinned as explicit regression tests at the end of the
file (``CELL_REGRESSIONS``, ``PLAN_REGRESSIONS``), each with a comment saying what broke.

Everything is seeded (``derandomize=True`` or a fixed ``@seed``, no example database): every
run tests the same examples. Shrinking of the expensive plan-level properties is off unless
``FLEETCTL_SHRINK=1`` (a shrink replays the planner hundreds of times, minutes per failure);
``FLEETCTL_PLAN_EXAMPLES=N`` runs N instead of 8 random plans per plan-level property.
"""

from __future__ import annotations

import functools
import math
import os
from dataclasses import dataclass

import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, Phase, assume, given, note, seed, settings
from hypothesis import strategies as st
from shapely import wkt
from shapely.geometry import LineString, MultiLineString, Point, Polygon
from shapely.geometry.base import BaseGeometry
from threadpoolctl import threadpool_limits

from mission.area import Area, build_area
from mission.cells import SweepFrame, decompose
from mission.errors import AreaError
from mission.geo import LocalFrame
from mission.model import Plan
from mission.order import plan_tour, tour_length
from mission.partition import kmeans_subregions
from mission.plan import PlanOptions, plan
from mission.recipes import Fleet, parse_fleet
from mission.transit import FreeSpace

ORIGIN = LocalFrame(30.52, 50.45)
"""The frame the random geometry is drawn in (metres east/north of this lon/lat)."""

STRATEGIES = st.sampled_from(["regions", "swarm"])


@pytest.fixture(autouse=True)
def _one_thread() -> object:
    """KMeans (scikit-learn, OpenMP) on one thread: on this 2-core machine its threads spin
    against any other load and made a run 5x slower; results do not depend on it."""
    with threadpool_limits(limits=1):
        yield


# Shrinking a failing plan example replays the planner hundreds of times; it is on only when
# asked for (FLEETCTL_SHRINK=1), so a failing run stays within the test budget. Failures found
# with shrinking on are pinned as regression tests below.
_PHASES = (
    tuple(Phase)
    if os.environ.get("FLEETCTL_SHRINK") == "1"
    else (Phase.explicit, Phase.reuse, Phase.generate)
)


def _settings(n: int, *, shrink_ok: bool = False) -> settings:
    return settings(
        derandomize=True,
        database=None,
        deadline=None,
        max_examples=n,
        phases=tuple(Phase) if shrink_ok else _PHASES,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
        print_blob=False,
    )


# ------------------------------------------------------------------------------ scenarios


@dataclass(frozen=True)
class Scenario:
    """One planner input, all geometry in metres in ``ORIGIN``'s frame.

    ``area_wkt`` is the area (holes kept), ``no_fly_wkt`` the no-fly zone or None,
    ``home_xy`` home (m), ``vehicles`` (scan width m, speed m/s) per vehicle.
    """

    area_wkt: str
    no_fly_wkt: str | None
    home_xy: tuple[float, float]
    vehicles: tuple[tuple[float, float], ...]
    sidelap: float

    # -- inputs as the planner sees them ------------------------------------------------
    def area_lonlat(self) -> BaseGeometry:
        return ORIGIN.geometry_to_lonlat(wkt.loads(self.area_wkt))

    def no_fly_lonlat(self) -> BaseGeometry | None:
        if self.no_fly_wkt is None:
            return None
        return ORIGIN.geometry_to_lonlat(wkt.loads(self.no_fly_wkt))

    def home_lonlat(self) -> tuple[float, float]:
        lon, lat = ORIGIN.to_lonlat(*self.home_xy)
        return float(lon), float(lat)

    def fleet_yaml(self) -> str:
        lon, lat = self.home_lonlat()
        lines = [
            f"home: {{lat: {lat:.8f}, lon: {lon:.8f}, alt: 0}}",
            "altitude_m: 40",
            f"sidelap: {self.sidelap}",
            "recipes:",
        ]
        for k, (w, v) in enumerate(self.vehicles):
            lines += [
                f"  r{k}:",
                "    perception_radius_m: 150",
                f"    speed_mps: {v}",
                "    cohesion: 0.2",
                "    alignment: 0.3",
                "    separation: 1.0",
                "    random_steering: 0.02",
                "    self_propulsion: 0.5",
                f"    scan_width_m: {w}",
                "    endurance_s: 20000",
            ]
        lines.append("vehicles:")
        for k in range(len(self.vehicles)):
            lines.append(
                f'  - {{id: uav{k + 1}, recipe: r{k}, connection: "udpin://0.0.0.0:{14541 + k}"}}'
            )
        return "\n".join(lines) + "\n"

    def reproducer(self, options: PlanOptions | None = None) -> str:
        nf = self.no_fly_lonlat()
        return "\n".join(
            [
                f"area (m, frame {ORIGIN}): {self.area_wkt}",
                f"no-fly (m): {self.no_fly_wkt}",
                f"area lon/lat WKT: {shapely.to_wkt(self.area_lonlat(), rounding_precision=8)}",
                "no-fly lon/lat WKT: "
                + (shapely.to_wkt(nf, rounding_precision=8) if nf is not None else "None"),
                "fleet YAML:",
                self.fleet_yaml(),
                f"options: {options}",
            ]
        )


@functools.lru_cache(maxsize=64)
def built(sc: Scenario) -> tuple[Area, Fleet]:
    area = build_area(sc.area_lonlat(), sc.no_fly_lonlat(), source="random.geojson")
    fleet = parse_fleet(sc.fleet_yaml(), "random.yaml")
    return area, fleet


@functools.lru_cache(maxsize=64)
def planned(sc: Scenario, options: PlanOptions) -> Plan:
    area, fleet = built(sc)
    return plan(area, fleet, options)


def _round_poly(p: Polygon) -> Polygon:
    """Coordinates to 0.1 m (short WKT), made valid again if rounding broke anything."""
    return shapely.set_precision(p, 0.1)


def _star(draw: st.DrawFn, n: int, r_lo: float, spiky: bool) -> np.ndarray:
    """Unit-scale star-shaped ring (N, 2) with n vertices at sorted angles."""
    jit = draw(st.lists(st.floats(0.0, 1.0), min_size=n, max_size=n))
    rad = draw(st.lists(st.floats(r_lo, 1.0), min_size=n, max_size=n))
    ang = 2 * math.pi * (np.arange(n) + 0.1 + 0.8 * np.asarray(jit)) / n
    r = np.asarray(rad)
    if spiky:  # alternate deep notches and tips
        r = np.where(np.arange(n) % 2 == 0, r, r * 0.45)
    return np.column_stack([r * np.cos(ang), r * np.sin(ang)])


@st.composite
def polygons_en(draw: st.DrawFn, min_km2: float = 0.1, max_km2: float = 1.5) -> Polygon:
    """A valid simple polygon (no holes) in metres around (0, 0): convex, star or concave."""
    kind = draw(st.sampled_from(["convex", "star", "concave"]))
    n = draw(st.integers(5, 14))
    if kind == "convex":
        ring = np.asarray(Polygon(_star(draw, n, 0.6, False)).convex_hull.exterior.coords)[:-1]
    elif kind == "star":
        ring = _star(draw, n, 0.45, False)
    else:
        ring = _star(draw, max(n, 6), 0.5, True)
    aspect = draw(st.floats(1.0, 2.5))
    rot = draw(st.floats(0.0, math.pi))
    ring = ring * np.array([aspect, 1.0])
    c, s = math.cos(rot), math.sin(rot)
    ring = ring @ np.array([[c, s], [-s, c]])
    poly = Polygon(ring)
    target = draw(st.floats(min_km2, max_km2)) * 1e6
    poly = shapely.affinity.scale(
        poly, math.sqrt(target / poly.area), math.sqrt(target / poly.area), origin=(0, 0)
    )
    poly = _round_poly(poly)
    assume(isinstance(poly, Polygon) and poly.is_valid and not poly.interiors)
    return poly


def _point_in(draw: st.DrawFn, region: BaseGeometry, tries: int = 1) -> Point:
    """A point inside ``region``: drawn in its bounding box (``tries`` times), else its
    representative point."""
    minx, miny, maxx, maxy = region.bounds
    for _ in range(tries):
        u = draw(st.floats(0.0, 1.0))
        v = draw(st.floats(0.0, 1.0))
        p = Point(minx + u * (maxx - minx), miny + v * (maxy - miny))
        if region.contains(p):
            return p
    return region.representative_point()


def _blob(draw: st.DrawFn, centre: Point, radius: float, convex: bool) -> Polygon | None:
    """A small star-shaped (or convex) polygon of about ``radius`` m around ``centre``."""
    n = draw(st.integers(4, 8))
    ring = _star(draw, n, 0.6, False) * radius + np.array([centre.x, centre.y])
    poly = Polygon(ring)
    out = _round_poly(poly.convex_hull if convex else poly)
    return out if isinstance(out, Polygon) and not out.is_empty and out.is_valid else None


def _home_outside(outline: Polygon, angle: float, dist: float) -> Point:
    """A point at distance ``dist`` (m) from ``outline``, on a ray from its centroid."""
    c = outline.centroid
    reach = max(Point(c).distance(Point(xy)) for xy in outline.exterior.coords)
    u = np.array([math.cos(angle), math.sin(angle)])
    lo, hi = 0.0, reach + dist
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        p = Point(c.x + mid * u[0], c.y + mid * u[1])
        if outline.distance(p) < dist:
            lo = mid
        else:
            hi = mid
    return Point(round(c.x + hi * u[0], 1), round(c.y + hi * u[1], 1))


@st.composite
def scenarios(
    draw: st.DrawFn,
    *,
    max_vehicles: int = 5,
    hole: bool | None = None,
    no_fly: bool | None = None,
    max_km2: float = 1.5,
) -> Scenario:
    outer = draw(polygons_en(max_km2=max_km2))
    size = math.sqrt(outer.area)
    area: Polygon = outer
    if hole if hole is not None else draw(st.booleans()):
        r = draw(st.floats(0.05, 0.2)) * size
        room = outer.buffer(-(r + 15.0))
        if not room.is_empty:
            h = _blob(draw, _point_in(draw, room), r, convex=False)
            if h is not None and outer.buffer(-5.0).contains(h):
                area = Polygon(outer.exterior, [h.exterior])
    home = _home_outside(outer, draw(st.floats(0.0, 2 * math.pi)), draw(st.floats(50.1, 300.0)))
    nf: Polygon | None = None
    if no_fly if no_fly is not None else draw(st.booleans()):
        r = draw(st.floats(0.05, 0.3)) * size
        if draw(st.booleans()):  # overlapping the boundary
            c = outer.exterior.interpolate(draw(st.floats(0.0, 1.0)), normalized=True)
        else:
            room = outer.buffer(-r)
            c = _point_in(draw, room) if not room.is_empty else outer.representative_point()
        nf = _blob(draw, c, r, convex=draw(st.booleans()))
        if nf is not None and nf.distance(home) < 5.0:
            nf = None
    # Hypothesis favours (and shrinks towards) the first choice: two vehicles, the smallest
    # fleet where sharing and balancing matter.
    n = draw(st.sampled_from([k for k in (2, 3, 1, 4, 5) if k <= max_vehicles]))
    vehicles = tuple(
        (float(draw(st.integers(15, 60))), float(draw(st.integers(12, 30))) / 2) for _ in range(n)
    )
    sidelap = draw(st.integers(0, 10)) / 100
    sc = Scenario(
        area_wkt=shapely.to_wkt(area, rounding_precision=1),
        no_fly_wkt=shapely.to_wkt(nf, rounding_precision=1) if nf is not None else None,
        home_xy=(home.x, home.y),
        vehicles=vehicles,
        sidelap=sidelap,
    )
    try:
        a, _ = built(sc)
    except AreaError:  # the generator made something build_area rejects: not a planner case
        assume(False)
        raise
    # P must be one connected piece: otherwise no route can stay inside P between its parts.
    assume(isinstance(a.scan_en, Polygon))
    assume(a.area_m2 > 0.05e6)
    return sc


def _describe(sc: Scenario, opts: PlanOptions) -> None:
    note(sc.reproducer(opts))


def _plan_or_note(sc: Scenario, opts: PlanOptions) -> Plan:
    _describe(sc, opts)
    return planned(sc, opts)


# Faster option search for the property runs (the properties hold for any options).
def _opts(strategy: str, **kw: object) -> PlanOptions:
    return PlanOptions(strategy=strategy, angle_step_deg=20.0, refine_candidates=2, **kw)


# The plan-level property tests below share one example sequence (same seed, same strategies,
# same options), so each random plan is computed once (``planned`` caches it) and checked by
# every property; that keeps the file within its time budget.
PLAN_SEED = 20240501
PLAN_EXAMPLES = int(os.environ.get("FLEETCTL_PLAN_EXAMPLES", "8"))
"""Examples per plan-level property (both strategies); raise it for a deeper run."""


def shared_plan_examples(test):  # type: ignore[no-untyped-def]
    """Decorate a property ``test(sc, strategy)`` to run on the shared plan examples."""
    return seed(PLAN_SEED)(_settings(PLAN_EXAMPLES)(given(scenarios(), STRATEGIES)(test)))


# --------------------------------------------------------------------- property checks

GRID_M = 1e-6
"""Overlays in the checks snap to this grid (m): GEOS's floating-point overlay can return
garbage on near-degenerate input (a planner subregion with a zero-width spike made
``a.intersection(b)`` report 73 461 m² for two disjoint regions); snap-rounding is robust and
moves vertices by at most half a micrometre."""


def _inter(a: BaseGeometry, b: BaseGeometry) -> BaseGeometry:
    return shapely.intersection(a, b, grid_size=GRID_M)


def _diff(a: BaseGeometry, b: BaseGeometry) -> BaseGeometry:
    return shapely.difference(a, b, grid_size=GRID_M)


def check_partition(pieces: list[BaseGeometry], scan: BaseGeometry) -> None:
    """Pieces pairwise overlap < 1e-6·A and their union differs from P by < 1e-6·A."""
    a = scan.area
    tol = 1e-6 * a
    pieces = [p for p in pieces if not p.is_empty]
    assert pieces, "no subregions"
    for i in range(len(pieces)):
        for j in range(i):
            inter = _inter(pieces[i], pieces[j]).area
            assert inter < tol, f"subregions {j} and {i} overlap by {inter:.6g} m² (tol {tol:.3g})"
    union = shapely.union_all(pieces, grid_size=GRID_M)
    sym = shapely.symmetric_difference(union, scan, grid_size=GRID_M).area
    assert sym < tol, (
        f"union of subregions differs from P by {sym:.6g} m² (tol {tol:.3g}): "
        f"{_diff(union, scan).area:.6g} m² outside P, {_diff(scan, union).area:.6g} m² "
        "of P uncovered"
    )


def _work_span(scanning: np.ndarray) -> tuple[int, int] | None:
    idx = np.flatnonzero(scanning)
    return (int(idx[0]), int(idx[-1])) if len(idx) else None


def check_routes(p: Plan) -> None:
    """Work part of every route inside P; whole route (approach/return too) out of no-fly."""
    inside = p.area.scan_en.buffer(1e-3)
    nfz = p.area.no_fly_en
    forbidden = nfz.buffer(-1e-3) if not nfz.is_empty else None
    for vp in p.vehicles:
        r = vp.route
        pts = r.points_en
        assert np.isfinite(pts).all()
        span = _work_span(r.scanning)
        if span is not None:
            a, b = span
            segs = MultiLineString([pts[k : k + 2] for k in range(a, b + 1)])
            out = _diff(segs, inside)
            assert out.length < 1e-3, (
                f"{vp.vehicle.id}: {out.length:.3f} m of the route between its first and last "
                f"scanning segment (segments {a}..{b}) lies outside P, e.g. near "
                f"{np.round(out.representative_point().coords[0], 1).tolist()} m"
            )
        if forbidden is not None and len(pts) >= 2:
            bad = _inter(LineString(pts), forbidden).length
            assert bad < 1e-3, f"{vp.vehicle.id}: {bad:.3f} m of the route is in a no-fly zone"


def check_finish_times(p: Plan) -> None:
    """swarm: vehicles sharing a subregion finish it within 5 %; regions (a region of its
    own per vehicle): when every vehicle has work, none ends its scan more than 5 % of the
    mission time before the target coverage is reached (``check_regions_busy``)."""
    assert len(p.subregion_finish_s) == len(p.vehicles)
    ids = {s.id for s in p.subregions}
    for f in p.subregion_finish_s:
        assert set(f) <= ids
    if p.strategy == "swarm":
        for sid in sorted(ids):
            times = [f[sid] for f in p.subregion_finish_s if sid in f]
            if len(times) >= 2:
                spread = (max(times) - min(times)) / max(times)
                assert spread <= 0.05, (
                    f"subregion {sid}: finishing times {np.round(times, 1).tolist()} s differ by "
                    f"{spread:.1%} (> 5 %)"
                )
    elif all(np.any(v.route.scanning) for v in p.vehicles):
        check_regions_busy(p)


def check_regions_busy(p: Plan) -> None:
    """A regions plan's vehicles all scan until 95 % of the time to the target coverage (the
    mission time): balanced regions, none idle while the others still cover the bulk. After
    the target, the wedge spurs completing the coverage go to whoever is free first and may
    end the scans further apart."""
    ends = [v.scan_end_s for v in p.vehicles]
    t_target = p.predicted_mission_time_s
    assert min(ends) >= 0.95 * t_target, (
        f"regions: scan end times {np.round(ends, 1).tolist()} s, the first more than 5 % "
        f"before the target coverage at {t_target:.1f} s"
    )


def check_coverage(p: Plan, target: float) -> None:
    cov = p.coverage
    assert cov.target_coverage == target
    assert cov.coverage >= target, f"coverage {cov.coverage:.4f} < target {target}"
    assert math.isfinite(cov.time_to_target_s)
    assert math.isfinite(p.predicted_mission_time_s)
    assert 0 < cov.time_to_target_s <= cov.time_to_full_s + 1e-9


def _is_perm(seq: object, n: int) -> bool:
    return sorted(seq) == list(range(n))  # type: ignore[call-overload]


def check_order(p: Plan) -> None:
    n = len(p.subregions)
    assert _is_perm([s.id for s in p.subregions], n)
    assert _is_perm([s.order for s in p.subregions], n)
    if p.strategy == "swarm":
        t = p.tour
        assert t is not None
        assert _is_perm(t.improved_order, n), t.improved_order
        assert _is_perm(t.greedy_order, n), t.greedy_order
        assert t.improved_length_m <= t.greedy_length_m + 1e-6
        rank = {j: r for r, j in enumerate(t.improved_order)}
        assert all(s.order == rank[s.id] for s in p.subregions)


def check_cells(region: BaseGeometry) -> None:
    """decompose(region): cells' total area = region's (rel 1e-6), each cell y-monotone."""
    cells = decompose(region)
    assert cells, "no cells"
    total = sum(c.area_m2 for c in cells)
    assert math.isclose(total, region.area, rel_tol=1e-6), (
        f"cells total {total:.6f} m² vs polygon {region.area:.6f} m²"
    )
    for c in cells:
        assert np.all(np.diff(c.ys) > 0), "cell heights not increasing"
        widths = c.xr - c.xl
        assert widths.min() >= -1e-9, f"negative chord width {widths.min():.3g} m"


# ------------------------------------------------------------------- 1. subregions partition


@shared_plan_examples
def test_subregions_partition_p(sc: Scenario, strategy: str) -> None:
    p = _plan_or_note(sc, _opts(strategy))
    assert p.strategy == strategy
    check_partition([s.polygon_en for s in p.subregions], p.area.scan_en)


@_settings(15, shrink_ok=True)
@given(scenarios(), st.integers(1, 8), st.integers(0, 3))
def test_kmeans_subregions_partition_p(sc: Scenario, k: int, km_seed: int) -> None:
    area, _ = built(sc)
    note(sc.reproducer())
    note(f"k={k} seed={km_seed}")
    regions, hulls, centres = kmeans_subregions(area.scan_en, k, seed=km_seed)
    assert 1 <= len(regions) <= k
    assert len(hulls) == len(regions) == len(centres)
    assert all(not r.is_empty and r.area > 0 for r in regions)
    check_partition(regions, area.scan_en)


# ------------------------------------------------------------- 2. routes inside P, out of NFZ


@shared_plan_examples
def test_routes_stay_inside_p_and_outside_no_fly(sc: Scenario, strategy: str) -> None:
    check_routes(_plan_or_note(sc, _opts(strategy)))


# ------------------------------------------------------------------- 3. equal finishing times


@shared_plan_examples
def test_finishing_times_agree(sc: Scenario, strategy: str) -> None:
    check_finish_times(_plan_or_note(sc, _opts(strategy)))


# --------------------------------------------------------------------------- 4. coverage


@shared_plan_examples
def test_coverage_reaches_target(sc: Scenario, strategy: str) -> None:
    check_coverage(_plan_or_note(sc, _opts(strategy, target_coverage=0.95)), 0.95)


@_settings(4)
@given(scenarios(max_vehicles=4, max_km2=1.0), STRATEGIES)
def test_default_plans_cover_99_percent(sc: Scenario, strategy: str) -> None:
    p = _plan_or_note(sc, PlanOptions(strategy=strategy))
    assert p.coverage.coverage >= 0.99, f"coverage {p.coverage.coverage:.4f} < 0.99"


# ------------------------------------------------------------------------ 5. tour / order


@shared_plan_examples
def test_order_is_a_permutation_of_subregions(sc: Scenario, strategy: str) -> None:
    check_order(_plan_or_note(sc, _opts(strategy)))


points_xy = st.tuples(st.floats(-2000, 2000), st.floats(-2000, 2000))


@_settings(150, shrink_ok=True)
@given(st.lists(points_xy, min_size=0, max_size=12), points_xy)
def test_plan_tour_on_random_points(
    pts: list[tuple[float, float]], start: tuple[float, float]
) -> None:
    p = np.array(pts, dtype=float).reshape(-1, 2)
    s = np.array(start)
    t = plan_tour(p, s)
    n = len(p)
    assert _is_perm(t.greedy_order, n)
    assert _is_perm(t.improved_order, n)
    assert t.improved_length_m <= t.greedy_length_m + 1e-6
    assert math.isclose(t.greedy_length_m, tour_length(p, s, list(t.greedy_order)), abs_tol=1e-6)
    assert math.isclose(
        t.improved_length_m, tour_length(p, s, list(t.improved_order)), abs_tol=1e-6
    )
    # Greedy: each step goes to a nearest unvisited point.
    pos, left = s, set(range(n))
    for k in t.greedy_order:
        d = {j: float(np.linalg.norm(p[j] - pos)) for j in left}
        assert d[k] <= min(d.values()) + 1e-9
        left.remove(k)
        pos = p[k]
    # 2-opt: no reversal of a sub-sequence shortens the improved tour.
    order = list(t.improved_order)
    for i in range(n):
        for j in range(i + 1, n):
            cand = order[:i] + order[i : j + 1][::-1] + order[j + 1 :]
            assert tour_length(p, s, cand) >= t.improved_length_m - 1e-6


# ----------------------------------------------------------------------- unit: cells, transit


@_settings(40, shrink_ok=True)
@given(scenarios(max_vehicles=1), st.floats(0.0, 2 * math.pi))
def test_decompose_cells_tile_the_polygon(sc: Scenario, angle: float) -> None:
    area, _ = built(sc)
    note(sc.reproducer())
    note(f"angle={angle!r}")
    check_cells(SweepFrame(angle).geometry_to_sweep(area.scan_en))


@_settings(30, shrink_ok=True)
@given(scenarios(max_vehicles=1, hole=True), st.data())
def test_free_space_path_stays_inside(sc: Scenario, data: st.DataObject) -> None:
    area, _ = built(sc)
    note(sc.reproducer())
    poly = area.scan_en
    assume(len(poly.interiors) > 0)
    fs = FreeSpace(poly)
    covered = poly.buffer(1e-3)
    for _ in range(3):
        a = _point_in(data.draw, poly, tries=4)
        b = _point_in(data.draw, poly, tries=4)
        note(f"start={a.wkt} goal={b.wkt}")
        path = fs.path(np.array(a.coords[0]), np.array(b.coords[0]))
        assert np.allclose(path[0], a.coords[0]) and np.allclose(path[-1], b.coords[0])
        line = LineString(path) if len(path) >= 2 else Point(path[0])
        outside = _diff(line, covered).length
        assert outside < 1e-3, f"{outside:.4f} m of the path leaves the polygon"
        length = float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())
        assert length >= a.distance(b) - 1e-9
        assert math.isclose(fs.distance(np.array(a.coords[0]), np.array(b.coords[0])), length)


# ----------------------------------------------------------------------------- regressions
# Shrunk failing examples found by the properties above, pinned so that they keep being
# checked exactly. Each names the property it broke; a failing one is a planner bug.


# Cells: (name, region WKT already in the sweep frame). Found by
# test_decompose_cells_tile_the_polygon (then minimised by hand).
CELL_REGRESSIONS = [
    # A split vertex whose height has more than 6 decimals: decompose rounded the slab heights
    # to 1e-6 m, the slab above the notch then started 4e-7 m below it, its two pieces were
    # joined by that sliver and became one 10000 m² cell spanning the notch (450e223).
    (
        "split_vertex_off_rounded_height",
        "POLYGON ((0 0, 100 0, 100 100, 50 50.0000004, 0 100, 0 0))",
    ),
    # A leaning strip (10 m wide, leaning 100 m): its chords at the bottom, middle and top of
    # the slab do not overlap in x, so the slab's trapezoid was dropped: no cells (20a7ecd).
    ("leaning_strip", "POLYGON ((0 0, 10 0, 110 100, 100 100, 0 0))"),
    # An apex at a height with more than 6 decimals, reached along an almost horizontal edge:
    # the top chord was extrapolated to the rounded height above the apex, xl > xr by 0.4 mm.
    ("apex_below_rounded_height", "POLYGON ((0 0, 1000 -100, 1000 1.0000006, 0 0))"),
    # Shrunk random area (angle 0): two tips at one height above a notch; 450e223 made one
    # cell spanning the notch (+22 % area), 20a7ecd dropped both tips (-19 % area).
    (
        "two_tips_above_notch",
        "POLYGON ((259.3 -305.726177945, 576.3 844.473822055, 179.5 454.373822055, "
        "-576.3 844.473822055, -438.8 5.173822057, -398.8 -844.426177946, 259.3 -305.726177945))",
    ),
]


@pytest.mark.parametrize(
    "region_wkt", [c[1] for c in CELL_REGRESSIONS], ids=[c[0] for c in CELL_REGRESSIONS]
)
def test_regression_decompose(region_wkt: str) -> None:
    check_cells(wkt.loads(region_wkt))


_SQUARE = "POLYGON ((0 0, 600 0, 600 600, 0 600, 0 0))"
_TRIANGLE = "POLYGON ((0 0, 800 0, 400 600, 0 0))"
_PARALLELOGRAM = "POLYGON ((0 0, 200 0, 700 500, 500 500, 0 0))"
_L_SHAPE = "POLYGON ((0 0, 800 0, 800 300, 300 300, 300 800, 0 800, 0 0))"
_ONE = ((15.0, 6.0),)
_TWO = ((20.0, 10.0), (40.0, 8.0))
_THREE = ((20.0, 15.0), (40.0, 6.0), (60.0, 10.0))
_SLOW_PAIR = ((20.0, 6.0), (60.0, 6.0))
_FAST_NARROW_SLOW_WIDE = ((15.0, 15.0), (60.0, 6.0))


def _simple(area_wkt: str, vehicles: tuple[tuple[float, float], ...]) -> Scenario:
    """A hand-made scenario: home 141 m south-west of the area's corner at (0, 0), no sidelap."""
    return Scenario(area_wkt, None, (-100.0, -100.0), vehicles, 0.0)


# (name, scenario, options, property). Each was found failing by the property named in it
# (on the commit named in its comment); random ones were shrunk by hypothesis.
PLAN_REGRESSIONS: list[tuple[str, Scenario, PlanOptions, str]] = [
    # test_subregions_partition_p on 450e223: regions' subregions left 24 m² of P uncovered
    # next to the hole (cells of the rounded-heights bug above).
    (
        "partition_regions_hole",
        Scenario(
            "POLYGON ((393.9 231.5, 458.1 9.1, 436.7 -215, 401.1 -319, 136 -434.2, -111 -416.4, "
            "-577.8 -208.1, -691.3 -96.2, -586.2 338.4, -443 556.6, 140.7 476.9, 393.9 231.5), "
            "(-101.6 69.6, -136.5 94.9, -111.2 129.8, -76.3 104.5, -101.6 69.6))",
            None,
            (320.5, 372.3),
            _ONE,
            0.0,
        ),
        _opts("regions"),
        "partition",
    ),
    # test_routes_stay_inside_p_and_outside_no_fly on 450e223: a lane crossed the hole
    # (29.5 m outside P).
    (
        "routes_regions_hole",
        Scenario(
            "POLYGON ((-384.9 -175.7, -402.2 179.6, -352.7 357.5, -19.3 367.5, 117.3 320, "
            "173.7 255.8, 335.5 32.7, 397.8 -202.7, 246 -378.7, -222.2 -436.2, -384.9 -175.7), "
            "(-157 -53.4, -189.4 -62.6, -213.8 -33.4, -191.1 -6.4, -159.9 3.5, -152 -16.6, "
            "-157 -53.4))",
            None,
            (405.0, -34.3),
            _ONE,
            0.0,
        ),
        _opts("regions"),
        "routes",
    ),
    # test_coverage_reaches_target on 20a7ecd (slab trapezoids dropped): coverage 0.61 / 0.44
    # of a plain triangle, 0.08 of a parallelogram.
    ("coverage_triangle_regions", _simple(_TRIANGLE, _ONE), _opts("regions"), "coverage"),
    ("coverage_triangle_swarm", _simple(_TRIANGLE, _ONE), _opts("swarm"), "coverage"),
    ("coverage_parallelogram_regions", _simple(_PARALLELOGRAM, _ONE), _opts("regions"), "coverage"),
    ("coverage_square_3_swarm", _simple(_SQUARE, _THREE), _opts("swarm"), "coverage"),
    # test_finishing_times_agree (20a7ecd and 98139e2): vehicles' predicted finishing times
    # differ by 7-17 % on simple shapes.
    ("finish_l_shape_3_regions", _simple(_L_SHAPE, _THREE), _opts("regions"), "finish"),
    ("finish_l_shape_3_swarm", _simple(_L_SHAPE, _THREE), _opts("swarm"), "finish"),
    ("finish_parallelogram_3_swarm", _simple(_PARALLELOGRAM, _THREE), _opts("swarm"), "finish"),
    ("finish_parallelogram_2_swarm", _simple(_PARALLELOGRAM, _TWO), _opts("swarm"), "finish"),
    # Hand-made on 7b0fa25 (uncommitted edits): plan() raised shapely's GEOSException
    # "TopologyException: side location conflict" in partition.exact_partition
    # (taken.union(mine)) for the regions strategy.
    (
        "crash_parallelogram_2_regions",
        _simple(_PARALLELOGRAM, _SLOW_PAIR),
        _opts("regions"),
        "partition",
    ),
    (
        "crash_triangle_2_regions",
        _simple(_TRIANGLE, _FAST_NARROW_SLOW_WIDE),
        _opts("regions"),
        "partition",
    ),
    # test_finishing_times_agree (7b0fa25 + edits), shrunk by hypothesis: scan end times
    # 576.0, 546.2, 561.2 s (5.2 % apart; 5.4 % a few edits later).
    (
        "finish_random_3_regions",
        Scenario(
            "POLYGON ((74 556.4, 240.3 624.3, 323.7 384.3, 332.2 -162.9, 343 -265.2, "
            "105.3 -405, 22.5 -660.6, -156.1 -616.9, -312.7 -534.5, -359.2 -189.8, "
            "-297.5 58.2, -187.4 380.2, -100.1 667.4, -29.1 456.1, 74 556.4))",
            None,
            (-136.4, 723.6),
            ((53.0, 15.0), (51.0, 6.0), (36.0, 12.0)),
            0.05,
        ),
        _opts("regions"),
        "finish",
    ),
    # test_default_plans_cover_99_percent on 98139e2: coverage 0.9892 with default options.
    (
        "default_coverage_no_fly_regions",
        Scenario(
            "POLYGON ((332.4 -144.2, 19.1 -226.4, -484.2 -261.8, -375.3 58.2, -13.7 381.6, "
            "326.5 133.5, 332.4 -144.2))",
            "POLYGON ((-22.6 23.8, -51.8 -30.1, -185.5 46.1, -135.3 93.8, -62 136.8, 4.7 93.8, "
            "-22.6 23.8))",
            (509.2, 9.0),
            ((33.0, 12.5), (24.0, 7.0), (49.0, 12.0)),
            0.09,
        ),
        PlanOptions(strategy="regions"),
        "coverage99",
    ),
    # test_finishing_times_agree with the cells swept from the lowest one up (the campus
    # merge, 80b7d42): the lanes balanced within 3 %, the wedge spurs after them could not be
    # shared out evenly (scan ends 1321-1436 s, 8 % apart); the order from home balances.
    (
        "finish_upward_wedges_4_regions",
        Scenario(
            "POLYGON ((-269.6 421.5, -48.8 1291.9, 207.5 249.7, 1335.3 -128.3, 593.3 -231.8, "
            "542 -1295, 47 -331.6, -887.5 -678.7, -437.3 37.6, -702.3 506.2, -269.6 421.5), "
            "(146.8 -173.5, 130.2 -222.1, -69 -130.1, -100.1 26, 84.4 142.6, 201.5 110.8, "
            "146.8 -173.5))",
            None,
            (124.0, 1537.2),
            ((47.0, 6.0), (32.0, 13.0), (44.0, 6.0), (58.0, 14.0)),
            0.07,
        ),
        _opts("regions"),
        "finish",
    ),
]


def _check(prop: str, p: Plan) -> None:
    if prop == "partition":
        check_partition([s.polygon_en for s in p.subregions], p.area.scan_en)
    elif prop == "routes":
        check_routes(p)
    elif prop == "finish":
        check_finish_times(p)
    elif prop == "coverage":
        check_coverage(p, p.coverage.target_coverage)
    elif prop == "coverage99":
        assert p.coverage.coverage >= 0.99, f"coverage {p.coverage.coverage:.4f} < 0.99"
    elif prop == "order":
        check_order(p)
    else:  # pragma: no cover - a typo in the table
        raise AssertionError(f"unknown property {prop!r}")


@pytest.mark.parametrize(
    ("sc", "opts", "prop"), [r[1:] for r in PLAN_REGRESSIONS], ids=[r[0] for r in PLAN_REGRESSIONS]
)
def test_regression_plan(sc: Scenario, opts: PlanOptions, prop: str) -> None:
    p = planned(sc, opts)
    print(sc.reproducer(opts))  # shown by pytest when the test fails
    assert p.strategy == opts.strategy
    _check(prop, p)
    # Every pinned plan must keep all the other properties too.
    check_routes(p)
    check_order(p)
    check_partition([s.polygon_en for s in p.subregions], p.area.scan_en)
