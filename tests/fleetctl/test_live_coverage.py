"""Coverage measured from telemetry tracks: in one go, and as the tracks grow in flight."""

from __future__ import annotations

import copy
import math
from pathlib import Path

import numpy as np
import pytest
from shapely.geometry import Polygon

from fleetctl.live_coverage import LiveCoverage, covered_geometry, measured_coverage
from fleetctl.runner import MissionLeg, VehicleFlight
from mission.area import build_area
from mission.model import Route
from mission.plan import plan
from mission.recipes import parse_fleet
from mission.replan import position_at

FLEET = Path(__file__).resolve().parents[2] / "configs" / "fleet_heterogeneous5.yaml"


@pytest.fixture(scope="module")
def flown():
    """A 300 m × 220 m plan and each vehicle's track along its route: a GLOBAL_POSITION_INT
    sample every 0.2 s of vehicle time, with a sideways wobble of 0.1 m."""
    fleet = parse_fleet(FLEET.read_text(), "fleet")
    lon0, lat0 = fleet.home_lonlat
    d_lat, d_lon = 1 / 111_132, 1 / (111_132 * math.cos(math.radians(lat0)))
    x0, y0 = lon0 + 150 * d_lon, lat0 + 150 * d_lat
    ring = [(x0, y0), (x0 + 300 * d_lon, y0), (x0 + 300 * d_lon, y0 + 220 * d_lat),
            (x0, y0 + 220 * d_lat)]  # fmt: skip
    p = plan(build_area(Polygon(ring), reference_lonlat=fleet.home_lonlat), fleet)
    rng = np.random.default_rng(7)
    flights = []
    for k, vp in enumerate(p.vehicles):
        f = VehicleFlight(vp.vehicle.id, k + 1, scan_width_m=vp.vehicle.scan_width_m)
        f.armed_at_s = 10.0
        for t in np.arange(0.0, float(vp.route.t_end_s[-1]), 0.2):
            e, n = position_at(vp.route, float(t)) + rng.normal(0.0, 0.1, 2)
            lon, lat = p.area.frame.to_lonlat(e, n)
            f.track.append((10.0 + t, float(lat), float(lon), 40.0, 0, 0))
        flights.append(f)
    return p, flights


def test_tracks_flown_as_planned_measure_as_planned(flown):
    p, flights = flown
    measured = measured_coverage(p, flights, 0.95)
    assert measured.coverage == pytest.approx(p.coverage.coverage, abs=0.01)
    assert measured.time_to_target_s == pytest.approx(p.predicted_mission_time_s, rel=0.03)
    # what the re-planner subtracts: the same footprints as polygons (GEOS's flat caps cut off
    # the wedge of a bend next to the end of a scanning stretch, a little under 1 % here)
    covered = covered_geometry(p, flights).intersection(p.area.scan_en).area
    assert covered / p.area.scan_en.area == pytest.approx(measured.coverage, abs=0.015)


def test_live_coverage_as_the_tracks_grow_ends_where_the_whole_tracks_do(flown):
    p, flights = flown
    live = LiveCoverage()
    growing = [VehicleFlight(f.vehicle_id, f.sysid, scan_width_m=f.scan_width_m) for f in flights]
    for g, f in zip(growing, flights, strict=True):
        g.armed_at_s = f.armed_at_s
    values = []
    for step in range(1, 13):
        for g, f in zip(growing, flights, strict=True):
            g.track[:] = f.track[: len(f.track) * step // 12]
        values.append(live.update(p, growing))
    assert values == sorted(values) and values[0] < 0.5
    assert values[-1] == pytest.approx(measured_coverage(p, flights, 0.95).coverage, abs=0.002)


def test_a_gap_in_the_track_is_bridged_by_the_mission_flown_meanwhile(flown):
    """A link cut: no samples for 40 % of a vehicle's flight, over several lanes and turns.
    Its mission seq after the cut says which waypoints it passed: the measured coverage is
    that of the whole track. Without the seqs the gap's chord is all there is."""
    p, _ = flown
    vp = p.vehicles[0]
    route = vp.route
    scan_seqs = frozenset(i + 1 for i in range(route.segment_count) if route.scanning[i])
    leg = MissionLeg(route, scan_seqs, {i: i for i in range(len(route.points_en))}, 0, 0)
    end = float(route.t_end_s[-1])

    def flight(gap: tuple[float, float], legs: list[MissionLeg]) -> VehicleFlight:
        f = VehicleFlight(vp.vehicle.id, 1, scan_width_m=vp.vehicle.scan_width_m)
        f.armed_at_s, f.missions, f.scan_seqs = 0.0, legs, scan_seqs
        for t in np.arange(0.0, end, 0.2):
            if gap[0] <= t < gap[1]:
                continue
            seq = int(np.searchsorted(route.t_end_s, t, side="right")) + 1  # flying to it
            lon, lat = p.area.frame.to_lonlat(*position_at(route, float(t)))
            f.track.append((float(t), float(lat), float(lon), 40.0, seq, 0))
        return f

    whole = measured_coverage(p, [flight((-1.0, -1.0), [leg])], 0.95).coverage
    cut = (0.3 * end, 0.7 * end)
    bridged = measured_coverage(p, [flight(cut, [leg])], 0.95).coverage
    chord = measured_coverage(p, [flight(cut, [])], 0.95).coverage
    assert bridged == pytest.approx(whole, abs=0.005)
    assert chord < whole - 0.03, (chord, whole)


def test_a_mission_flown_to_the_end_but_short_of_its_target_is_incomplete(flown, tmp_path):
    """Every vehicle finished its mission, nobody was lost, yet the measured coverage is below
    the target: the report says incomplete, and why (so ``mission fly`` exits 4)."""
    from fleetctl.fly import _write_report

    p, flights = flown
    done = _write_report(tmp_path / "a", p, flights, 0.95, "completed")
    assert done["status"] == "completed" and done["incomplete_reason"] is None
    # The same flights, but every track stops halfway (the flags still say completed): every
    # mission ended, the ground left is not seen.
    cut = copy.deepcopy(flights)
    for f in cut:
        f.track[:] = f.track[: len(f.track) // 2]
    seen = measured_coverage(p, cut, 0.95).coverage
    assert seen < 0.95, seen
    short = _write_report(tmp_path / "b", p, cut, 0.95, "completed")
    assert short["status"] == "incomplete"
    assert short["incomplete_reason"].startswith(f"coverage {seen:.1%} is short of the 95 % target")
    assert _write_report(tmp_path / "c", p, cut, 0.95, "interrupted")["status"] == "interrupted"


def test_a_gap_over_a_mission_swap_is_bridged_by_the_new_mission(flown):
    """The orchestrator swaps in a re-planned mission and is killed (or the link cuts) before
    any sample on it: the samples after the gap are on the new mission, whose seqs are its
    own. The vehicle flew from where it was to the new mission's first waypoint (where the
    swap resumes it), and on: the measured coverage is that of the whole track."""
    p, _ = flown
    vp = p.vehicles[0]
    route = vp.route
    end = float(route.t_end_s[-1])
    scan_seqs = frozenset(i + 1 for i in range(route.segment_count) if route.scanning[i])
    old = MissionLeg(route, scan_seqs, {i: i for i in range(len(route.points_en))}, 0, 0)
    cut = (0.3 * end, 0.7 * end)
    # The new mission: the rest of the route from where the vehicle is at the swap (its
    # point 0), waypoint seq s = its point s (a TAKEOFF at seq 0, as build_mission_items).
    i_swap = int(np.searchsorted(route.t_end_s, cut[0], side="right"))
    rest = Route(
        np.vstack([position_at(route, cut[0]), route.points_en[i_swap + 1 :]]),
        route.kinds[i_swap:],
        route.scanning[i_swap:],
        route.strip_index[i_swap:],
        route.t_start_s[i_swap:],
        route.t_end_s[i_swap:],
    )
    new_scan = frozenset(j + 1 for j in range(rest.segment_count) if rest.scanning[j])
    new = MissionLeg(rest, new_scan, {j: j for j in range(1, len(rest.points_en))}, 0, 0)

    def flight(gap: tuple[float, float]) -> VehicleFlight:
        f = VehicleFlight(vp.vehicle.id, 1, scan_width_m=vp.vehicle.scan_width_m)
        f.armed_at_s, f.missions, f.scan_seqs = 0.0, [old, new], new_scan
        for t in np.arange(0.0, end, 0.2):
            if gap[0] <= t < gap[1]:
                continue
            seq = int(np.searchsorted(route.t_end_s, t, side="right")) + 1  # flying to it
            mission = 0 if t < cut[0] else 1
            if mission == 1:
                seq -= i_swap
            lon, lat = p.area.frame.to_lonlat(*position_at(route, float(t)))
            f.track.append((float(t), float(lat), float(lon), 40.0, seq, mission))
        return f

    whole = measured_coverage(p, [flight((-1.0, -1.0))], 0.95).coverage
    bridged = measured_coverage(p, [flight(cut)], 0.95).coverage
    assert bridged == pytest.approx(whole, abs=0.005), (bridged, whole)
