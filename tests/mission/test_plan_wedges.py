"""Lane-end wedges on the bundled campus (an area with a hole): swept after the lanes.

The campus's slanted edges leave wedges at the lane ends that the lanes alone do not cover
(about 99.4 %). The planner completes the coverage by sweeping the most valuable wedges after
each vehicle's lanes, so the time to the target coverage stays close to that of the lanes
alone; flying the spurs where the wedges are (the former way) cost about 3 % of it.
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

import numpy as np
import pytest

from mission.area import Area, build_area, parse_geojson_polygons
from mission.model import LegKind, Plan
from mission.plan import PlanOptions, plan
from mission.recipes import Fleet, parse_fleet
from tests.mission.test_plan_properties import check_regions_busy

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


@cache
def _fleet(name: str) -> Fleet:
    return parse_fleet((CONFIGS / f"{name}.yaml").read_text(), f"configs/{name}.yaml")


@cache
def _campus(fleet_name: str) -> Area:
    text = (CONFIGS / "campus_with_hole.geojson").read_text()
    area_ll = parse_geojson_polygons(text, "configs/campus_with_hole.geojson")
    return build_area(
        area_ll, None, source="campus_with_hole.geojson",
        reference_lonlat=_fleet(fleet_name).home_lonlat,
    )  # fmt: skip


@cache
def _plan(fleet_name: str, min_plan_coverage: float) -> Plan:
    opts = PlanOptions(strategy="regions", min_plan_coverage=min_plan_coverage)
    return plan(_campus(fleet_name), _fleet(fleet_name), opts)


@pytest.mark.parametrize("fleet_name", ["fleet_homogeneous5", "fleet_heterogeneous5"])
def test_campus_meets_coverage_overlap_and_efficiency(fleet_name: str) -> None:
    """Issue 2's targets on the campus: ≥ 99.5 % covered, overlap ≤ 3 % beyond the sidelap,
    efficiency (lower bound / time to 95 %) ≥ 0.80, every vehicle scanning until 95 % of the
    time to 95 % (``check_regions_busy``). (The
    heterogeneous fleet swept 3.1 % beyond the sidelap twice while every connector scanned
    its lane ends' wedges, most of them shallow: it now spares them.)"""
    p = _plan(fleet_name, PlanOptions().min_plan_coverage)
    s = p.sidelap
    assert p.coverage.coverage >= 0.995
    assert p.coverage.overlap - s / (1 - s) <= 0.03
    assert p.efficiency >= 0.80, f"efficiency {p.efficiency:.4f}"
    check_regions_busy(p)


def test_wedges_are_swept_after_the_lanes_without_delaying_the_bulk() -> None:
    """Completing the coverage costs the time to 95 % at most 2 % over the lanes alone, and
    every vehicle's wedge sweeps come after its last lane."""
    lanes_only = _plan("fleet_homogeneous5", 0.0)
    full = _plan("fleet_homogeneous5", 0.995)
    assert lanes_only.coverage.coverage < 0.995  # the wedges are real
    assert full.coverage.coverage >= 0.995
    assert full.predicted_mission_time_s <= 1.02 * lanes_only.predicted_mission_time_s
    wedge_sweeps = 0
    for v in full.vehicles:
        kinds = np.array([str(k) for k in v.route.kinds])
        lanes = np.flatnonzero(kinds == str(LegKind.LANE))
        if len(lanes) == 0:
            continue
        after = np.arange(len(kinds)) > lanes[-1]
        wedge_sweeps += int((after & v.route.scanning & (kinds == str(LegKind.CONNECTOR))).sum())
    assert wedge_sweeps > 0


@cache
def _campus_no_fly(fleet_name: str) -> Area:
    text = (CONFIGS / "campus_with_hole.geojson").read_text()
    area_ll = parse_geojson_polygons(text, "configs/campus_with_hole.geojson")
    no_fly_text = (CONFIGS / "campus_no_fly.geojson").read_text()
    no_fly_ll = parse_geojson_polygons(no_fly_text, "campus_no_fly.geojson", role="no-fly zone")
    return build_area(
        area_ll, no_fly_ll, source="campus_with_hole.geojson",
        reference_lonlat=_fleet(fleet_name).home_lonlat, no_fly_source="campus_no_fly.geojson",
    )  # fmt: skip


def test_cells_may_be_swept_from_the_lowest_one_up() -> None:
    """Lanes along the campus's arms cut it (with the no-fly zone) into cells around the lake
    and the zone; swept from the cell nearest home, the fill comes back for the cells on the
    other side. The planner also screens the cells swept from the lowest one up: with the
    heterogeneous fleet that order wins (overlap beyond the sidelap 3.40 -> 3.00 % when it
    was added)."""
    fleet = _fleet("fleet_heterogeneous5")
    p = plan(_campus_no_fly("fleet_heterogeneous5"), fleet, PlanOptions(strategy="regions"))
    assert any("from the lowest one up" in note for note in p.notes), p.notes
    assert p.coverage.coverage >= 0.995
    check_regions_busy(p)
