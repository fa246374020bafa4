"""The balanced fill: the hand-over of a partial lane to the next vehicle, and the cells
around a hole."""

from __future__ import annotations

import numpy as np
import pytest
from shapely import wkt

from mission.allocate import (
    FillStyle,
    VehicleStart,
    _handoff_band,
    balanced_fill,
    cell_siblings,
    fill,
)
from mission.cells import decompose
from mission.recipes import parse_fleet


def test_a_narrow_successor_takes_a_band_it_fills_with_its_own_lanes() -> None:
    """A 60 m lane half flown, handed to a 20 m vehicle (sidelap 0.05, lanes 19 m apart):
    three of its lanes fill 58 m exactly, so only 2 m of the partial lane's footprint is swept
    twice, where re-sweeping the whole 60 m band (four lanes, 77 m) or one lane's 20 m would
    waste 17 m or 40 m across the lane."""
    assert _handoff_band(60.0, 20.0, 0.05, done=100.0, rest=100.0) == pytest.approx(58.0)


def test_the_successor_re_sweeps_the_whole_band_when_little_is_left() -> None:
    # Nearly flown: overshooting on the short rest costs less than anything on the long done.
    assert _handoff_band(60.0, 20.0, 0.05, done=500.0, rest=10.0) == 60.0
    # Wider successors always take the partial lane's whole band.
    assert _handoff_band(30.0, 50.0, 0.05, done=100.0, rest=100.0) == 30.0
    # One narrower lane leaves less than the partial lane's footprint beyond it.
    assert _handoff_band(60.0, 40.0, 0.05, done=10.0, rest=500.0) == 40.0


# ------------------------------------------------------------------ cells around a hole

_ONE_VEHICLE = """home: {lat: 50.45, lon: 30.52, alt: 0}
altitude_m: 40
sidelap: 0.05
recipes:
  r: {perception_radius_m: 150, speed_mps: 10, max_speed_mps: 12.5, cohesion: 0.2,
      alignment: 0.3, separation: 1.0, random_steering: 0.02, self_propulsion: 0.5,
      scan_width_m: 30, endurance_s: 20000}
vehicles:
  - {id: uav1, recipe: r, connection: "udpin://0.0.0.0:14541"}
"""
# A 400 m square (sweep frame: lanes along x) with a diamond hole: below it one cell, beside
# it two (left, right), above it one that both side cells end under.
_DIAMOND = (
    "POLYGON ((0 0, 400 0, 400 400, 0 400, 0 0), (200 130, 250 180, 200 230, 150 180, 200 130))"
)


def _fill_around_the_hole(siblings: bool) -> tuple[list, list, float]:
    cells = decompose(wkt.loads(_DIAMOND))
    assert [(c.y_lo, c.y_hi) for c in cells] == [(0, 130), (130, 230), (130, 230), (230, 400)]
    vehicles = list(parse_fleet(_ONE_VEHICLE, "t").vehicles)
    start = VehicleStart(np.array([-50.0, -50.0]), 0.0)
    pieces, _, t = balanced_fill(
        cells, [0, 1, 2, 3], vehicles, [0], [start], sidelap=0.05, inset_m=0.5,
        style=FillStyle(centre_last=False), siblings=cell_siblings(cells) if siblings else None,
    )  # fmt: skip
    return cells, pieces[0], t


def test_a_cell_above_a_hole_continues_the_lanes_of_both_sides() -> None:
    """The cell where the area joins again above the hole starts above the lower of the two
    side cells' last footprints (less the sidelap), not at its bottom: a band along the join
    would be swept twice."""
    cells, pieces, _ = _fill_around_the_hole(siblings=True)
    tops = [max(p.y + p.width_m / 2 for p in pieces if p.cell == c) for c in (1, 2)]
    first_above = next(p for p in pieces if p.cell == 3)
    assert min(tops) > cells[3].y_lo + 1.0
    assert first_above.band[0] == pytest.approx(min(tops) - 0.05 * 30.0)


def test_the_fill_sweeps_first_the_side_of_a_hole_it_ends_next_to() -> None:
    """Below the hole the last lane ends at the right edge: the right side cell is swept next
    (the order names the left one first), and the mission is shorter for it."""
    _, pieces, t = _fill_around_the_hole(siblings=True)
    last_below = [p for p in pieces if p.cell == 0][-1]
    first_beside = next(p for p in pieces if p.cell in (1, 2))
    assert last_below.xb > 390.0
    assert first_beside.cell == 2
    assert abs(first_beside.xa - last_below.xb) < 1.0
    _, as_ordered, t_ordered = _fill_around_the_hole(siblings=False)
    assert next(p for p in as_ordered if p.cell in (1, 2)).cell == 1
    assert t < t_ordered - 2.0


def test_a_cell_reached_from_above_meets_the_lanes_swept_there() -> None:
    """Swept top first (the order reaches the cells below from above), the side cells' lanes
    are laid so that their last footprints meet the top cell's first one with the sidelap
    (their first lanes hang below their bottoms instead), and so are the bottom cell's."""
    cells = decompose(wkt.loads(_DIAMOND))
    vehicles = list(parse_fleet(_ONE_VEHICLE, "t").vehicles)
    start = VehicleStart(np.array([-50.0, 450.0]), 0.0)
    pieces, _, _ = balanced_fill(
        cells, [3, 1, 2, 0], vehicles, [0], [start], sidelap=0.05, inset_m=0.5,
        style=FillStyle(centre_last=False), siblings=cell_siblings(cells),
    )  # fmt: skip
    lanes = pieces[0]

    def lowest(c: int) -> float:
        return min(p.y - p.width_m / 2 for p in lanes if p.cell == c)

    def highest(c: int) -> float:
        return max(p.y + p.width_m / 2 for p in lanes if p.cell == c)

    for side in (1, 2):
        assert highest(side) == pytest.approx(lowest(3) + 0.05 * 30.0)
        assert lowest(side) < cells[side].y_lo
    assert highest(0) == pytest.approx(max(lowest(1), lowest(2)) + 0.05 * 30.0)


# ------------------------------------------------------- a cell's top lane split in two

_TWO_VEHICLES = _ONE_VEHICLE + '  - {id: uav2, recipe: r, connection: "udpin://0.0.0.0:14542"}\n'
# A 400 m wide, 130 m tall cell (sweep frame: lanes along x) under a 200 m wide one up to 400 m.
_STEP = "POLYGON ((0 0, 400 0, 400 130, 200 130, 200 400, 0 400, 0 0))"


def _fill_the_step(first_budget_s: float, meet_split_tops: bool) -> tuple[list, float]:
    """The fill of ``_STEP`` by two 30 m vehicles; the first one's budget given (s)."""
    cells = decompose(wkt.loads(_STEP))
    assert [(c.y_lo, c.y_hi) for c in cells] == [(0, 130), (130, 400)]
    vehicles = list(parse_fleet(_TWO_VEHICLES, "t").vehicles)
    starts = [VehicleStart(np.array([-50.0, -50.0]), 0.0)] * 2
    pieces, _, left = fill(
        cells, [0, 1], vehicles, [0, 1], starts, np.array([first_budget_s, 1e6]),
        sidelap=0.05, inset_m=0.5,
        style=FillStyle(centre_last=True, meet_split_tops=meet_split_tops),
    )  # fmt: skip
    assert left == pytest.approx(0.0, abs=1e-6)
    top_lanes = [p for ps in pieces for p in ps if p.cell == 0 and p.band[1] == 130.0]
    assert sum(p.length for p in top_lanes) == pytest.approx(399.0)
    assert len(top_lanes) == (2 if first_budget_s == 200.0 else 1)
    reach = max(p.y + p.width_m / 2 for p in top_lanes)
    first_above = min((p for ps in pieces for p in ps if p.cell == 1), key=lambda p: p.y)
    return first_above.band, reach


@pytest.mark.parametrize("first_budget_s", [150.0, 200.0])
def test_a_top_lane_split_between_vehicles_is_met_by_the_cell_above(
    first_budget_s: float,
) -> None:
    """The lower cell's top lane (30 m footprint on the last 16 m: it reaches 7 m into the
    cell above) is flown by the second vehicle alone (150 s budget for the first) or split
    between the two (200 s): with ``meet_split_tops`` either way the cell above starts at that
    footprint's top less the sidelap."""
    band, reach = _fill_the_step(first_budget_s, meet_split_tops=True)
    assert reach > 135.0
    assert band[0] == pytest.approx(reach - 0.05 * 30.0)


def test_without_meet_split_tops_a_split_top_lane_leaves_the_cell_above_at_its_bottom() -> None:
    """The lane search's fills (the style's default): the rest of a split top lane is not
    noted as covered, and the cell above starts at its bottom, sweeping a 5.5 m band along
    the join twice (0.5 % of the campus with its no-fly zone for 50 drones)."""
    band, reach = _fill_the_step(200.0, meet_split_tops=False)
    assert band[0] == pytest.approx(130.0)
    assert _fill_the_step(150.0, meet_split_tops=False)[0][0] == pytest.approx(reach - 1.5)
