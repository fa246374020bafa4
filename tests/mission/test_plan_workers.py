"""Planning with worker processes gives exactly the plan planned in one process."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from shapely import wkt

from mission.area import build_area
from mission.errors import PlanError
from mission.plan import PlanOptions, plan
from mission.recipes import parse_fleet
from tests.mission.test_plan_cases import FRAME, _fleet


def test_two_workers_give_the_same_plan_as_one() -> None:
    """The lane-direction screens and refinements run in forked workers; the chosen plan,
    its routes and its figures are bit for bit those of the single-process plan."""
    notch = wkt.loads("POLYGON ((0 0, 500 0, 500 400, 300 400, 250 200, 200 400, 0 400, 0 0))")
    area = build_area(FRAME.geometry_to_lonlat(notch), None, source="t")
    fleet = parse_fleet(_fleet((-80.0, -60.0), [(40.0, 10.0), (25.0, 12.0), (30.0, 8.0)]), "t")
    # A coarse fan and no coverage spurs keep it short; the parallel stages are all there.
    base = PlanOptions(strategy="regions", angle_step_deg=45.0, min_plan_coverage=0.9)
    one = plan(area, fleet, base)
    two = plan(area, fleet, replace(base, workers=2))
    assert two.predicted_mission_time_s == one.predicted_mission_time_s
    assert two.coverage.coverage == one.coverage.coverage
    assert two.coverage.overlap == one.coverage.overlap
    assert two.notes == one.notes
    for a, b in zip(one.vehicles, two.vehicles, strict=True):
        np.testing.assert_array_equal(a.route.points_en, b.route.points_en)
        np.testing.assert_array_equal(a.route.t_end_s, b.route.t_end_s)


def test_zero_workers_is_refused() -> None:
    square = wkt.loads("POLYGON ((0 0, 300 0, 300 300, 0 300, 0 0))")
    area = build_area(FRAME.geometry_to_lonlat(square), None, source="t")
    fleet = parse_fleet(_fleet((-50.0, -50.0), [(30.0, 10.0)]), "t")
    with pytest.raises(PlanError, match="workers = 0"):
        plan(area, fleet, PlanOptions(workers=0))
