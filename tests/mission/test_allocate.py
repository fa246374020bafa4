"""The balanced fill's hand-over of a partial lane to the next vehicle."""

from __future__ import annotations

import pytest

from mission.allocate import _handoff_band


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
