"""Connectors between lanes: where they scan next to the lane ends."""

from __future__ import annotations

import numpy as np

from mission.allocate import LanePiece
from mission.cells import Cell
from mission.sweep import CONNECTOR_WEDGE_SHARE, _connector


def _flags(slope: float, share: float) -> list[bool]:
    """Scan flags of the connector between two 40 m lanes (38 m apart) ending on a right
    edge x = 400 + slope·y (sweep frame): the edge leaves a wedge of 20·slope m beyond each
    lane end, on the side of the lane's band the connector runs along."""
    cell = Cell(
        np.array([0.0, 100.0]), np.array([0.0, 0.0]), np.array([400.0, 400.0 + 100 * slope])
    )
    inset = 0.5

    def right(y: float) -> float:
        return 400.0 + slope * y - inset

    a = LanePiece(0, 20.0, inset, right(20.0), 40.0, (0.0, 40.0))
    b = LanePiece(0, 58.0, right(58.0), inset, 40.0, (38.0, 78.0))
    _, flags = _connector(cell, a, b, 1, inset, share)
    return flags


def test_a_connector_scans_a_shallow_wedge_only_when_asked_to() -> None:
    """A 1 m wedge beyond a 40 m lane's end: the default scans the connector next to it; the
    sparing share (0.25 × 40 m = 10 m) does not — its footprint would sweep some 400 m² of
    the lanes again for about 10 m² of wedge."""
    assert any(_flags(0.05, 0.0))
    assert not any(_flags(0.05, CONNECTOR_WEDGE_SHARE))


def test_a_deep_wedge_is_scanned_either_way() -> None:
    assert any(_flags(0.8, 0.0))  # a 16 m wedge
    assert any(_flags(0.8, CONNECTOR_WEDGE_SHARE))
