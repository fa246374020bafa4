"""``evaluate_coverage`` on flown-like tracks: many short segments that bend."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.geometry import LineString, box

from mission.coverage import evaluate_coverage
from mission.model import LegKind, Route


def _track(points: np.ndarray, speed_mps: float = 10.0) -> Route:
    """A scanning route through ``points`` (ENU m) flown at ``speed_mps``."""
    n = len(points) - 1
    t = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
    t /= speed_mps
    return Route(
        points_en=points,
        kinds=(LegKind.LANE,) * n,
        scanning=np.ones(n, dtype=bool),
        strip_index=np.full(n, -1),
        t_start_s=t[:-1],
        t_end_s=t[1:],
    )


def _arc(radius_m: float, sweep_deg: float, step_m: float) -> np.ndarray:
    count = max(int(np.radians(sweep_deg) * radius_m / step_m), 2)
    a = np.radians(np.linspace(0.0, sweep_deg, count + 1))
    return np.column_stack([radius_m * np.cos(a), radius_m * np.sin(a)])


@settings(max_examples=25, deadline=None, derandomize=True)
@given(
    radius=st.floats(30.0, 120.0),
    sweep=st.floats(30.0, 300.0),
    step=st.floats(1.0, 8.0),
    width=st.floats(30.0, 60.0),
)
def test_a_bending_track_covers_what_its_footprint_sweeps(radius, sweep, step, width):
    """A track of short segments around a bend sweeps its buffer (flat ends, round joins):
    the raster agrees but for the cells its outline cuts. (Each segment's rectangle alone
    left the outside of every bend unswept: 4 % less on a flown 60 m footprint.)"""
    points = _arc(radius, sweep, step)
    swept = LineString(points).buffer(width / 2.0, cap_style="flat")
    scan = box(*swept.bounds).buffer(5.0)
    cov = evaluate_coverage(scan, [(_track(points), width)], target_coverage=0.5, cell_m=1.0)
    cells = np.count_nonzero(cov.pass_count > 0) * cov.cell_m**2
    edge = 0.25 * swept.length * cov.cell_m  # cells cut by the footprint's outline
    assert abs(cells - swept.area) <= edge, (cells, swept.area)


def test_a_bend_counts_once_and_a_straight_lane_gains_nothing():
    width = 20.0
    scan = box(-50, -50, 250, 250)
    straight = np.column_stack([np.linspace(0, 200, 101), np.full(101, 100.0)])
    cov = evaluate_coverage(scan, [(_track(straight), width)], target_coverage=0.5)
    assert cov.pass_count.max() == 1
    swept = np.count_nonzero(cov.pass_count) * cov.cell_m**2
    assert swept == pytest.approx(200 * width, rel=0.03)
    # a right angle made of many segments: one pass per straight run, the corner once
    corner = np.vstack(
        [straight[:51], np.column_stack([np.full(50, 100.0), 100 - np.arange(1, 51) * 2])]
    )
    cov = evaluate_coverage(scan, [(_track(corner), width)], target_coverage=0.5, cell_m=1.0)
    assert cov.pass_count.max() <= 2  # the corner square is in both straight runs' footprints
    outline = LineString(corner).buffer(width / 2, cap_style="flat")
    got = np.count_nonzero(cov.pass_count) * cov.cell_m**2
    assert got == pytest.approx(outline.area, rel=0.01)  # the corner's wedge is 2 %
