"""Re-planning in flight (mission.replan): remaining work, events, routes from where drones are.

One real plan (the pentagon, about 1 km², with the heterogeneous five) is flown as predicted to
30 % of its scanning time; events are applied to that state and the new routes are checked
through the public functions: where they start and end, what they avoid, what they cover
(rastered by ``evaluate_coverage``), and that covered ground is not swept again.
"""

from __future__ import annotations

import itertools
import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import shapely
import shapely.affinity
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from shapely.geometry import Point, Polygon, box
from shapely.ops import unary_union

from mission.area import Area, build_area, parse_geojson_polygons
from mission.cells import SweepFrame, decompose
from mission.coverage import evaluate_coverage
from mission.errors import PlanError
from mission.geo import LocalFrame
from mission.model import Route
from mission.plan import plan
from mission.recipes import parse_fleet
from mission.replan import (
    GRID_M,
    NO_FLY_MARGIN_M,
    AreaChanged,
    LowBattery,
    MissionState,
    NoFlyZoneAdded,
    NoFlyZoneRemoved,
    ReplanOptions,
    VehicleJoined,
    VehicleLost,
    VehicleState,
    position_at,
    progress_at,
    remaining_geometry,
    replan,
    route_prefix,
    state_from_plan,
    swept_footprint,
)

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
DATA = Path(__file__).resolve().parent / "data"
PROGRESS = 0.3


@pytest.fixture(scope="module")
def mission():
    fleet = parse_fleet((CONFIGS / "fleet_heterogeneous5.yaml").read_text(), "fleet")
    area_ll = parse_geojson_polygons((CONFIGS / "pentagon.geojson").read_text(), "pentagon")
    area = build_area(area_ll, source="pentagon", reference_lonlat=fleet.home_lonlat)
    p = plan(area, fleet)
    now = PROGRESS * p.scan_complete_s
    covered, positions = progress_at(p, now)
    return p, now, covered, state_from_plan(p, covered, positions, now)


def _shift(route: Route, dt: float) -> Route:
    return Route(
        route.points_en, route.kinds, route.scanning, route.strip_index,
        route.t_start_s + dt, route.t_end_s + dt, route.speeds_mps,
    )  # fmt: skip


def _flown_and_new(p, now, routes, keep_rest=()):
    """(route, width) of what was flown until now, the new routes, and the original rest of
    the vehicles in ``keep_rest`` (unchanged missions)."""
    out = []
    for vp in p.vehicles:
        w = vp.vehicle.scan_width_m
        vid = vp.vehicle.id
        if vid in keep_rest:
            out.append((vp.route, w))
            continue
        out.append((route_prefix(vp.route, now), w))
        if vid in routes:
            out.append((_shift(routes[vid], now), w))
    return out


def _ideal_s(remaining, specs) -> float:
    return remaining.area / sum(s.scan_width_m * s.speed_mps for s in specs)


def _check_routes(result, state, home):
    for vid, r in result.routes.items():
        assert np.allclose(r.points_en[-1], home, atol=1e-6), vid
        assert r.t_start_s[0] >= 0.0
        assert np.all(np.diff(r.t_end_s) >= -1e-9)
        # no stub lanes: a vehicle at speed overshoots one by metres (into a fence, once)
        w = state.vehicle(vid).spec.scan_width_m
        seg = np.linalg.norm(np.diff(r.points_en, axis=0), axis=1)
        lanes: dict[int, float] = {}
        for k, kind in enumerate(r.kinds):
            if kind == "lane":
                lanes[int(r.strip_index[k])] = lanes.get(int(r.strip_index[k]), 0.0) + seg[k]
        assert all(length >= 0.5 * w for length in lanes.values()), (vid, w, lanes)
    for v in state.vehicles:
        if v.spec.id in result.routes:
            start = result.routes[v.spec.id].points_en[0]
            assert np.allclose(start, v.position_en, atol=1e-6), v.spec.id


# ------------------------------------------------------------------------- bookkeeping


def test_route_helpers_cut_and_sweep_a_known_route():
    pts = np.array([[0.0, 0.0], [100.0, 0.0], [100.0, 50.0]])
    route = Route(
        pts, ("lane", "transit"), np.array([True, False]), np.array([0, -1]),
        np.array([0.0, 10.0]), np.array([10.0, 15.0]),
    )  # fmt: skip
    assert np.allclose(position_at(route, 5.0), [50.0, 0.0])
    assert np.allclose(position_at(route, 12.5), [100.0, 25.0])
    assert np.allclose(position_at(route, 99.0), [100.0, 50.0])
    assert swept_footprint(route, 20.0, 5.0).area == pytest.approx(50.0 * 20.0)
    assert swept_footprint(route, 20.0).area == pytest.approx(100.0 * 20.0)
    prefix = route_prefix(route, 12.5)
    assert prefix.segment_count == 2
    assert np.allclose(prefix.points_en[-1], [100.0, 25.0])
    assert prefix.t_end_s[-1] == pytest.approx(12.5)


boxes = st.lists(
    st.tuples(st.floats(-300, 300), st.floats(-300, 300), st.floats(1, 200), st.floats(1, 200)),
    max_size=6,
)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(boxes, st.floats(-300, 300), st.floats(-300, 300), st.floats(0, 120), st.floats(5, 60))
# GEOS refused the opening (a mitred buffer, invalid) in the snapped intersection
@example(rects=[], nx=25.0, ny=-296.0, nr=26.0, min_width=57.875)
# GEOS's mitred opening returned nested shells where the box's and the zone's holes merge
# when eroded: the whole box came back as remaining (found by this property).
@example(
    [(0.0, 0.0, 94.0, 153.0)], 233.10469888437592, 165.0574649975817, 90.859375, 48.87729303104524
)
def test_remaining_is_area_minus_covered_minus_no_fly_less_only_slivers(
    rects, nx, ny, nr, min_width
):
    scan = Polygon([(-400, -400), (400, -350), (350, 420), (-380, 380)])
    covered = unary_union([box(x, y, x + w, y + h) for x, y, w, h in rects])
    no_fly = Point(nx, ny).buffer(nr) if nr > 0 else Polygon()
    rem = remaining_geometry(scan, covered, no_fly, min_width_m=min_width)
    # Overlays snap to a millimetre grid: differences up to that along the edges.
    tol = 2 * GRID_M * (scan.length + covered.length + no_fly.length) + 1e-6
    assert rem.difference(scan).area < tol
    assert rem.intersection(covered).area < tol
    assert rem.intersection(no_fly).area < tol
    # remaining ∪ covered ⊇ scan − no-fly, except slivers narrower than min_width and
    # fragments smaller than a quarter of min_width²:
    dropped = scan.difference(no_fly).difference(covered).difference(rem)
    for part in shapely.get_parts(dropped):
        wide = part.buffer(-min_width / 2 * 1.02, join_style="mitre")
        assert wide.is_empty or part.area <= 0.25 * min_width**2 + tol


@settings(max_examples=40, deadline=None, derandomize=True)
@given(
    st.lists(st.tuples(st.floats(-400, 400), st.floats(0.5, 8.0)), min_size=1, max_size=30),
    st.floats(0, 3.2),
    st.floats(0, 20000),
)
def test_slivers_are_dropped_only_within_the_budget(strips, angle, budget):
    # Thin holes (narrower than the sliver width, 10 m) left between footprints at any angle:
    # what remaining_geometry leaves out stays within max_dropped_m2, the largest holes kept.
    scan = Polygon([(-400, -400), (400, -350), (350, 420), (-380, 380)])
    holes = unary_union(
        [
            shapely.affinity.rotate(
                box(x, -600, x + w, 600), angle, origin=(0, 0), use_radians=True
            )
            for x, w in strips
        ]
    )
    covered = scan.difference(holes)
    free = remaining_geometry(scan, covered, None, min_width_m=10.0)
    rem = remaining_geometry(scan, covered, None, min_width_m=10.0, max_dropped_m2=budget)
    tol = 2 * GRID_M * (scan.length + covered.length) + 1e-6
    assert rem.difference(scan).area < tol
    assert rem.intersection(covered).area < tol
    assert free.difference(rem).area < tol  # only ever more work
    left_out = scan.difference(covered).difference(rem).area
    assert left_out <= budget + tol
    dropped = scan.difference(covered).difference(free).area
    if dropped <= budget:  # within the budget: the slivers are dropped as without one
        assert rem.symmetric_difference(free).area < tol


def test_thin_holes_of_earlier_passes_are_flown_when_the_target_needs_them(mission):
    # Holes 3 m wide (narrower than the sliver width, a quarter of 20 m) every 30 m along the
    # lanes, about a tenth of the area: dropping them all would leave the mission at 90 %
    # coverage; they are kept as work until what is left out is within half the allowance
    # (2.5 % of the area), and the new routes sweep them.
    p, now, _covered, state = mission
    scan = p.area.scan_en
    c = scan.centroid
    rot = state.lane_angle_rad or 0.0
    holes = unary_union(
        [
            shapely.affinity.rotate(
                box(c.x - 900, y, c.x + 900, y + 3.0), rot, origin=c, use_radians=True
            )
            for y in np.arange(c.y - 900, c.y + 900, 30.0)
        ]
    ).intersection(scan)
    assert holes.area / scan.area > 0.08
    covered = scan.difference(holes)
    positions = {v.spec.id: v.position_en for v in state.vehicles}
    st_ = state.advanced(covered, positions, now)
    result = replan(st_, VehicleLost("uav3"))
    left_out = holes.difference(result.remaining_en).area / scan.area
    assert left_out <= 0.5 * (1 - st_.target_coverage) + 1e-3
    widths = {vp.vehicle.id: vp.vehicle.scan_width_m for vp in p.vehicles}
    swept = unary_union([swept_footprint(r, widths[vid]) for vid, r in result.routes.items()])
    reached = covered.union(swept).intersection(scan).area / scan.area
    assert reached >= st_.target_coverage
    # Without the budget every hole is dropped, below the target.
    unlimited = replan(st_, VehicleLost("uav3"), ReplanOptions(sliver_budget=math.inf))
    assert holes.difference(unlimited.remaining_en).area / scan.area > 1 - st_.target_coverage


@settings(max_examples=40, deadline=None, derandomize=True)
@given(
    st.lists(
        st.tuples(st.floats(-350, 350), st.floats(-350, 350), st.floats(3, 150), st.floats(0, 3.2)),
        max_size=8,
    ),
    st.floats(0, 3.2),
)
def test_remaining_work_with_holes_decomposes_into_cells_that_tile_it(swaths, angle):
    # The remaining work is the area less footprints at any angle (many holes and notches,
    # vertices at arbitrary heights): its boustrophedon cells, in any lane direction, are
    # y-monotone and tile it exactly (cells are computed from the edges crossing each height).
    scan = Polygon([(-400, -400), (400, -350), (350, 420), (-380, 380)])
    covered = unary_union(
        [
            shapely.affinity.rotate(box(x, y, x + w, y + 12.0), a, origin=(x, y), use_radians=True)
            for x, y, w, a in swaths
        ]
    )
    rem = remaining_geometry(scan, covered, None, min_width_m=2.5)
    frame = SweepFrame(angle)
    region = frame.geometry_to_sweep(rem)
    cells = decompose(region, vectorised=True)
    assert sum(c.area_m2 for c in cells) == pytest.approx(
        region.area, rel=1e-6, abs=1.0 * (len(cells) + 1)
    )
    for c in cells:
        assert np.all(np.diff(c.ys) > 0)
        assert (c.xr - c.xl).min() >= -1e-9
    polys = [c.polygon() for c in cells]
    assert unary_union(polys).symmetric_difference(region).area < 1e-3 * region.area + 1.0
    for a, b in itertools.combinations(polys, 2):
        assert a.intersection(b).area < 1e-3


def test_progress_matches_the_plan(mission):
    p, _now, covered, state = mission
    share = covered.intersection(p.area.scan_en).area / p.area.scan_en.area
    assert 0.15 < share < 0.35
    assert {v.spec.id for v in state.vehicles} == {vp.vehicle.id for vp in p.vehicles}


# ---------------------------------------------------------------------------- scenarios


def test_lose_one_of_five_locally_the_others_keep_their_missions(mission):
    p, now, _covered, state = mission
    result = replan(state, VehicleLost("uav3"), ReplanOptions(neighbours=2))
    assert result.scope == "local"
    assert len(result.routes) == 2
    assert "uav3" not in result.routes
    assert set(result.unchanged) | set(result.routes) == {"uav1", "uav2", "uav4", "uav5"}
    _check_routes(result, state, state.home_en)
    cov = evaluate_coverage(
        p.area.scan_en,
        _flown_and_new(p, now, result.routes, keep_rest=result.unchanged),
        target_coverage=0.95,
    )
    assert cov.coverage >= 0.95


def test_lose_two_of_five_the_survivors_cover_the_rest(mission):
    p, now, _covered, state = mission
    first = replan(state, VehicleLost("uav3"))
    second = replan(first.state, VehicleLost("uav5"))
    routes = {**first.routes, **second.routes}
    routes = {k: v for k, v in routes.items() if k not in ("uav3", "uav5")}
    assert set(second.routes) == {"uav1", "uav2", "uav4"}
    _check_routes(second, first.state, state.home_en)
    # The remaining work itself is covered by the new routes...
    rem = evaluate_coverage(
        second.remaining_en,
        [(r, state.vehicle(k).spec.scan_width_m) for k, r in second.routes.items()],
        target_coverage=0.95,
    )
    assert rem.coverage >= 0.97
    # ... and so the whole area, counting what was flown before.
    total = evaluate_coverage(
        p.area.scan_en, _flown_and_new(p, now, second.routes), target_coverage=0.95
    )
    assert total.coverage >= 0.95
    survivors = [state.vehicle(k).spec for k in ("uav1", "uav2", "uav4")]
    ratio = second.predicted_finish_s / _ideal_s(second.remaining_en, survivors)
    assert 1.0 < ratio < 1.8  # bench/replan_bench.py reports it against the 1.2 target


def test_a_second_loss_shares_the_first_ones_work_not_yet_begun_again(mission):
    # Losses close together: the helpers have not begun the first lost vehicle's work
    # (they finish their own first), so the second re-plan hands it out again with the
    # second orphan, both cut as one, instead of sharing one helper's leftover on its own.
    _p, now, _covered, state = mission
    gains = []
    for first_id, second_id in (("uav1", "uav2"), ("uav1", "uav4"), ("uav4", "uav5")):
        first = replan(state, VehicleLost(first_id))
        helpers = [v for v in first.state.vehicles if not v.adopted_en.is_empty]
        assert helpers and all(v.adopted_from_s > now for v in helpers)
        for v in helpers:  # what it took over lies within its new assignment
            assert v.adopted_en.difference(v.assigned_en).area < 1.0
        second = replan(first.state, VehicleLost(second_id))
        assert any("not yet started" in n for n in second.notes)
        claims = [v.assigned_en for v in second.state.vehicles]
        assert unary_union(claims).symmetric_difference(second.remaining_en).area < 1.0
        # begun already (or no longer known): each keeps what it took over
        begun = replace(
            first.state,
            vehicles=tuple(replace(v, adopted_from_s=now) for v in first.state.vehicles),
        )
        kept = replan(begun, VehicleLost(second_id))
        assert not any("not yet started" in n for n in kept.notes)
        # one already inside what it took over (ahead of the prediction) keeps it too
        early = next(v for v in helpers if v.spec.id != second_id)
        inside = early.adopted_en.representative_point()
        ahead = replace(
            first.state,
            vehicles=tuple(
                replace(v, position_en=np.array(inside.coords[0]))
                if v.spec.id == early.spec.id
                else v
                for v in first.state.vehicles
            ),
        )
        after = replan(ahead, VehicleLost(second_id)).state.vehicle(early.spec.id)
        assert early.adopted_en.difference(after.assigned_en).area < 1.0
        assert second.predicted_finish_s <= kept.predicted_finish_s + 1e-6
        gains.append(second.predicted_finish_s / kept.predicted_finish_s)
    assert min(gains) < 0.97


def test_replans_leave_shallow_lane_end_wedges_and_still_reach_the_target(mission):
    # Spurs into wedges under two scan widths deep, flown between the lanes, cost more time
    # than the coverage they add is worth once the target is in reach.
    p, now, _covered, state = mission
    lean = replan(state, VehicleLost("uav1"))
    spurred = replan(state, VehicleLost("uav1"), ReplanOptions(wedge_spur_fraction=1.0))
    assert lean.predicted_finish_s < spurred.predicted_finish_s

    def connectors_m(result):
        total = 0.0
        for r in result.routes.values():
            legs = np.linalg.norm(np.diff(r.points_en, axis=0), axis=1)
            total += float(legs[np.array([k == "connector" for k in r.kinds])].sum())
        return total

    # the same lanes (handed out in turn), with and without the spurs
    lanes = ReplanOptions(split_rounds=0)
    lean_lanes = replan(state, VehicleLost("uav1"), lanes)
    spurred_lanes = replan(state, VehicleLost("uav1"), replace(lanes, wedge_spur_fraction=1.0))
    assert connectors_m(lean_lanes) < connectors_m(spurred_lanes) - 100.0
    flown = _flown_and_new(p, now, lean.routes)
    cov = evaluate_coverage(p.area.scan_en, flown, target_coverage=0.95)
    assert cov.coverage >= 0.97


def test_global_replans_route_only_the_variant_predicted_faster_without_loss(mission):
    # Both variants (finish own work / re-partition) are allocated; only the one the
    # allocator predicts faster by more than decide_margin is routed. On these events that
    # gives the same plan as routing both and keeping the faster.
    p, now, _covered, state = mission
    c = p.area.boundary_en.centroid
    zone = Point(position_at(p.vehicles[0].route, now + 60.0)).buffer(40.0)
    events = [
        AreaChanged(shapely.affinity.scale(p.area.boundary_en, 1.1, 1.1, origin=c)),
        AreaChanged(shapely.affinity.scale(p.area.boundary_en, 0.9, 0.9, origin=c)),
        NoFlyZoneAdded(zone),
    ]
    skipped = 0
    for event in events:
        fast = replan(state, event)
        both = replan(state, event, ReplanOptions(decide_margin=1.0))
        assert fast.predicted_finish_s == pytest.approx(both.predicted_finish_s, abs=1e-6)
        assert "both routed" in both.notes[-1]
        skipped += "predicted slower" in fast.notes[-1]
    assert skipped >= 1


def test_rebalanced_local_replans_finish_no_later(mission):
    # The second fill (with the first routes' errors of the allocator's prediction) is kept
    # only when it finishes first; on the pentagon it does for some losses (the lane-by-lane
    # fill alone: the bands usually beat both).
    _p, _now, _covered, state = mission
    gains = []
    for vid in ("uav1", "uav2", "uav3", "uav4", "uav5"):
        plain = replan(state, VehicleLost(vid), ReplanOptions(split_rounds=0))
        again = replan(state, VehicleLost(vid), ReplanOptions(rebalance=True, split_rounds=0))
        assert again.predicted_finish_s <= plain.predicted_finish_s + 1e-6
        assert set(again.routes) == set(plain.routes)
        gains.append(plain.predicted_finish_s - again.predicted_finish_s)
    assert max(gains) > 1.0


def test_a_lost_vehicles_work_cut_into_bands_finishes_sooner_than_lane_by_lane(mission):
    # Handed out lane by lane, a lost vehicle's long strip sends every helper its whole length
    # and the slowest a whole lane more than their share; one band per helper, sized so that
    # all finish together, beats it for most losses and is kept only when it does.
    _p, _now, _covered, state = mission
    ratios = []
    for v in state.vehicles:
        bands = replan(state, VehicleLost(v.spec.id))
        lanes = replan(state, VehicleLost(v.spec.id), ReplanOptions(split_rounds=0))
        assert bands.predicted_finish_s <= lanes.predicted_finish_s + 1e-6
        ratios.append(bands.predicted_finish_s / lanes.predicted_finish_s)
        if "one band per vehicle" in bands.notes[-1]:
            # every helper's new assignment still tiles the remaining work
            claims = [w.assigned_en for w in bands.state.vehicles]
            assert unary_union(claims).symmetric_difference(bands.remaining_en).area < 1.0
    assert min(ratios) < 0.95


def test_covered_ground_is_not_swept_again_beyond_sidelap(mission):
    _p, _now, covered, state = mission
    result = replan(state, VehicleLost("uav2"))
    new = unary_union(
        [swept_footprint(r, state.vehicle(k).spec.scan_width_m) for k, r in result.routes.items()]
    )
    # Lanes next to covered ground share up to one scan width's sidelap with it and the last
    # lane of a band overshoots; the bulk of the new sweep is new ground.
    again = new.intersection(covered.buffer(-1.0)).area
    assert again / new.area < 0.15


def test_no_fly_zone_over_work_in_progress_is_avoided_and_the_rest_covered(mission):
    p, now, _covered, state = mission
    # A zone ahead of uav1 on its work, not containing anyone.
    vp = next(v for v in p.vehicles if v.vehicle.id == "uav1")
    ahead = position_at(vp.route, now + 60.0)
    zone = Point(ahead).buffer(80.0)
    assert all(not zone.contains(Point(v.position_en)) for v in state.vehicles)
    result = replan(state, NoFlyZoneAdded(zone))
    assert result.scope == "global"
    assert set(result.routes) == {v.spec.id for v in state.vehicles}
    _check_routes(result, state, state.home_en)
    inner = zone.buffer(-0.01)
    for r in result.routes.values():
        assert r.line().intersection(inner).length == pytest.approx(0.0, abs=1e-6)
    allowed = p.area.scan_en.difference(zone)
    cov = evaluate_coverage(allowed, _flown_and_new(p, now, result.routes), target_coverage=0.95)
    assert cov.coverage >= 0.95
    assert result.remaining_en.intersection(zone).area < 1.0  # snapping along the edge
    # Lifting the zone again makes its inside work once more.
    lifted = replan(result.state, NoFlyZoneRemoved(zone))
    assert lifted.remaining_en.intersection(zone).area > 0.5 * zone.area


def test_large_fleets_replan_only_the_vehicles_a_zone_touches(mission):
    p, now, _covered, state = mission
    vp = next(v for v in p.vehicles if v.vehicle.id == "uav1")
    # (35 m: with the re-planner's margin it stays clear of the other vehicles' shares)
    zone = Point(position_at(vp.route, now + 60.0)).buffer(35.0)
    # As if the fleet were large: only touched vehicles and neighbours get new routes.
    result = replan(state, NoFlyZoneAdded(zone), ReplanOptions(full_global_max=2, neighbours=1))
    assert result.scope == "global"
    assert "uav1" in result.routes
    assert result.unchanged
    for vid in result.unchanged:
        route = state.vehicle(vid).route
        first = int(np.argmax(route.t_end_s >= now))
        ahead = shapely.LineString(route.points_en[first:])
        assert not ahead.intersects(zone.buffer(-0.01)), vid
    for r in result.routes.values():
        assert r.line().intersection(zone.buffer(-0.01)).length == pytest.approx(0.0, abs=1e-6)
    kept = [
        (vp.route, vp.vehicle.scan_width_m)
        for vp in p.vehicles
        if vp.vehicle.id in result.unchanged
    ]
    new = [(_shift(r, now), state.vehicle(k).spec.scan_width_m) for k, r in result.routes.items()]
    prefix = [
        (route_prefix(vp.route, now), vp.vehicle.scan_width_m)
        for vp in p.vehicles
        if vp.vehicle.id not in result.unchanged
    ]
    cov = evaluate_coverage(
        p.area.scan_en.difference(zone), kept + new + prefix, target_coverage=0.95
    )
    assert cov.coverage >= 0.95


def test_a_vehicle_caught_in_a_new_zone_leaves_it_by_the_shortest_way(mission):
    _p, _now, _covered, state = mission
    here = state.vehicle("uav4").position_en
    zone = Point(here).buffer(40.0)
    result = replan(state, NoFlyZoneAdded(zone))
    route = result.routes["uav4"]
    first_out = route.points_en[1]
    assert not zone.buffer(-0.01).contains(Point(first_out))
    assert np.linalg.norm(first_out - here) <= 40.0 + NO_FLY_MARGIN_M + 2.0 + 1e-6
    # After the exit leg it never enters again.
    rest = shapely.LineString(route.points_en[1:])
    assert rest.intersection(zone.buffer(-0.01)).length == pytest.approx(0.0, abs=1e-6)


def test_area_grows_the_new_part_is_covered(mission):
    p, _now, _covered, state = mission
    grown = p.area.boundary_en.union(
        box(*p.area.boundary_en.bounds[:2], p.area.boundary_en.bounds[2], -300.0)
    ).convex_hull
    result = replan(state, AreaChanged(grown))
    assert result.scope == "global"
    new_part = grown.difference(p.area.boundary_en)
    assert new_part.area > 50_000
    routes = [(r, state.vehicle(k).spec.scan_width_m) for k, r in result.routes.items()]
    cov = evaluate_coverage(new_part, routes, target_coverage=0.95)
    assert cov.coverage >= 0.95


def test_area_shrinks_nobody_scans_what_was_removed(mission):
    p, now, _covered, state = mission
    x0, y0, x1, y1 = p.area.boundary_en.bounds
    kept = p.area.boundary_en.intersection(box(x0, y0, x1, 0.5 * (y0 + y1)))
    result = replan(state, AreaChanged(kept))
    assert result.remaining_en.difference(kept).area < 1.0
    removed = p.area.boundary_en.difference(kept).buffer(-1.0)
    for r in result.routes.values():
        scan_segments = [
            shapely.LineString(r.points_en[i : i + 2])
            for i in range(r.segment_count)
            if r.scanning[i]
        ]
        scanning = unary_union(scan_segments) if scan_segments else Polygon()
        assert scanning.intersection(removed).length == pytest.approx(0.0, abs=1e-6)
    cov = evaluate_coverage(kept, _flown_and_new(p, now, result.routes), target_coverage=0.95)
    assert cov.coverage >= 0.95


def test_low_battery_goes_home_and_its_work_is_finished_by_others(mission):
    _p, _now, _covered, state = mission
    result = replan(state, LowBattery("uav1"))
    home_route = result.routes["uav1"]
    assert not home_route.scanning.any()
    assert np.allclose(home_route.points_en[0], state.vehicle("uav1").position_en)
    assert np.allclose(home_route.points_en[-1], state.home_en)
    assert "uav1" not in {v.spec.id for v in result.state.vehicles}
    others = {k: r for k, r in result.routes.items() if k != "uav1"}
    # Its work, what it flew before and what the others fly now, reaches the target. (The
    # others alone leave thin slivers of what was left within the re-planner's budget for
    # them, ``ReplanOptions.sliver_budget``: 4 m along a 760 m edge, here.)
    p, now = _p, _now
    cov = evaluate_coverage(
        state.vehicle("uav1").assigned_en,
        _flown_and_new(p, now, others),
        target_coverage=0.95,
    )
    assert cov.coverage >= 0.95
    uav1_left = state.vehicle("uav1").assigned_en.intersection(result.remaining_en)
    by_others = evaluate_coverage(
        uav1_left,
        [(r, state.vehicle(k).spec.scan_width_m) for k, r in others.items()],
        target_coverage=0.95,
    )
    allowance = 0.5 * (1 - 0.95) * state.area.scan_en.area
    assert by_others.gap_area_m2 <= allowance
    assert by_others.coverage >= 0.9


def test_a_joining_vehicle_takes_a_share(mission):
    _p, _now, _covered, state = mission
    spec = state.vehicle("uav2").spec.with_params(id="uav9")
    result = replan(state, VehicleJoined(spec, tuple(state.home_en), airborne=False))
    assert result.scope == "local"
    assert result.routes["uav9"].scanning.any()
    assert result.routes["uav9"].t_start_s[0] > 0.0  # climbs first
    assert len(result.state.vehicles) == 6


def test_unknown_vehicle_is_a_one_line_error(mission):
    _, _, _, state = mission
    with pytest.raises(PlanError, match="no active vehicle 'uav42'"):
        replan(state, VehicleLost("uav42"))


# ------------------------------------------------------------------------ properties


@settings(
    max_examples=6, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    st.floats(-500, 500), st.floats(-500, 500), st.floats(20, 150),
    st.sampled_from(["uav1", "uav2", "uav3", "uav4", "uav5"]),
)  # fmt: skip
def test_routes_stay_in_the_area_and_out_of_no_fly_zones(mission, zx, zy, zr, lost):
    p, _now, _covered, state = mission
    zone = Point(zx, zy).buffer(zr)
    if any(zone.buffer(3.0).contains(Point(v.position_en)) for v in state.vehicles):
        return  # vehicles caught inside leave it first (tested above)
    if zone.buffer(3.0).contains(Point(state.home_en)):
        return
    after = replan(state, NoFlyZoneAdded(zone)).state
    result = replan(after, VehicleLost(lost))
    inner = zone.buffer(-0.01)
    fence = p.area.boundary_en.buffer(0.01)
    for vid, r in result.routes.items():
        assert r.line().intersection(inner).length == pytest.approx(0.0, abs=1e-6), vid
        work = [i for i in range(r.segment_count) if r.kinds[i] != "transit"]
        for i in work:
            seg = shapely.LineString(r.points_en[i : i + 2])
            assert seg.difference(fence).length < 1e-6, vid
    assert result.remaining_en.intersection(inner).area < 1.0
    assert math.isfinite(result.predicted_finish_s)


@pytest.fixture(scope="module")
def small_mission():
    """The heterogeneous five (scan widths 20 to 60 m) over a 300 m × 220 m rectangle: a
    wide vehicle's lane piece there can be a few per cent of the area."""
    fleet = parse_fleet((CONFIGS / "fleet_heterogeneous5.yaml").read_text(), "fleet")
    lon0, lat0 = fleet.home_lonlat
    d_lat, d_lon = 1 / 111_132, 1 / (111_132 * math.cos(math.radians(lat0)))
    x0, y0 = lon0 + 150 * d_lon, lat0 + 150 * d_lat
    ring = [(x0, y0), (x0 + 300 * d_lon, y0), (x0 + 300 * d_lon, y0 + 220 * d_lat),
            (x0, y0 + 220 * d_lat)]  # fmt: skip
    area = build_area(Polygon(ring), source="small", reference_lonlat=fleet.home_lonlat)
    return plan(area, fleet)


@pytest.mark.parametrize(
    ("progress", "silent", "low"),
    [(0.2, "uav3", "uav1"), (0.8, "uav1", "uav4"), (0.45, None, "uav5"), (0.5, "uav1", "uav5")],
)
def test_lanes_dropped_as_covered_by_others_leave_out_no_more_than_the_budget(
    small_mission, progress, silent, low
):
    """A vehicle low on battery while another is silent (not yet known lost, so left out of
    the re-plan, its mission kept): what was flown, the new routes and the unchanged
    missions still reach the coverage target. (Lane pieces of the wide vehicles, nobody
    else's, were dropped as "corners smaller than w² / 2": 93.4 % here, and a flight
    re-planned twice ended at 89 % measured.)"""
    p = small_mission
    now = progress * p.scan_complete_s
    covered, positions = progress_at(p, now)
    positions.pop(silent, None)
    result = replan(state_from_plan(p, covered, positions, now), LowBattery(low))
    routes = {k: r for k, r in result.routes.items() if k != low}
    keep = (*result.unchanged, silent)
    cov = evaluate_coverage(
        p.area.scan_en, _flown_and_new(p, now, routes, keep_rest=keep), target_coverage=0.95
    )
    assert cov.coverage >= 0.96, cov.coverage


def _recorded_state(name: str) -> tuple[MissionState, AreaChanged]:
    """A re-planner state recorded in flight (``tests/mission/data/NAME.json``: WKT in ENU
    metres of the frame it names, the heterogeneous five) and the event it met."""
    data = json.loads((DATA / f"{name}.json").read_text())
    fleet = parse_fleet((CONFIGS / "fleet_heterogeneous5.yaml").read_text(), "fleet")
    area = Area(
        frame=LocalFrame(*data["frame_origin_lonlat"]),
        boundary_en=shapely.from_wkt(data["boundary_en"]),
        no_fly_en=shapely.from_wkt(data["no_fly_en"]),
        scan_en=shapely.from_wkt(data["scan_en"]),
        source=name,
    )
    specs = {v.id: v for v in fleet.vehicles}
    vehicles = tuple(
        VehicleState(
            spec=specs[v["id"]],
            position_en=np.array(v["position_en"]),
            assigned_en=shapely.from_wkt(v["assigned_en"]),
            scan_end_at_s=v["scan_end_at_s"],
            airborne=v["airborne"],
        )
        for v in data["vehicles"]
    )
    state = MissionState(
        area=area,
        fleet=fleet,
        covered_en=shapely.from_wkt(data["covered_en"]),
        now_s=data["now_s"],
        vehicles=vehicles,
        target_coverage=data["target_coverage"],
        lane_angle_rad=data["lane_angle_rad"],
    )
    return state, AreaChanged(shapely.from_wkt(data["event"]["boundary_en"]))


def test_a_lane_dropped_as_thin_keeps_the_work_below_that_only_it_covered():
    """A bus flight re-planned for a strip cut off its area (the recorded state): a cell
    reached from above stops its lanes where the footprint of the lane above begins, and that
    lane's own band was 0.6 m thin, covered by the lanes above it. It was dropped with the
    ground below that only its footprint covered: 1 300 m², 8-11 m wide and 160 m long, never
    flown (the flight ended at 92.8 % instead of 97-99.8 %). Now the new routes sweep every part
    of the remaining work wider than a quarter of the narrowest scan width but for corners a
    lane may leave (at most w² / 2 for its vehicle's width w)."""
    state, event = _recorded_state("bus_shrink_replan")
    result = replan(state, event)
    swept = unary_union(
        [swept_footprint(result.routes[v.spec.id], v.spec.scan_width_m) for v in state.vehicles]
    )
    unswept = result.remaining_en.difference(swept)
    r = 0.25 * min(v.spec.scan_width_m for v in state.vehicles) / 2
    wide = unswept.buffer(-r, join_style="mitre").buffer(r, join_style="mitre")
    largest_corner = 0.5 * max(v.spec.scan_width_m for v in state.vehicles) ** 2
    pieces = sorted((g.area for g in shapely.get_parts(wide)), reverse=True)
    assert pieces[0] <= largest_corner, pieces[:5]
    # the band left before, between the lanes at north 42 m and 74 m (slivers left)
    band = box(-40.0, 48.0, 140.0, 64.0)
    assert wide.intersection(band).area < 50.0, wide.intersection(band).area
