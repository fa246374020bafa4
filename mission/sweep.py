"""Boustrophedon routes: turn a vehicle's allocated lane pieces into a flyable route.

Lanes come from ``mission.allocate`` in the sweep frame. Consecutive lanes of one cell are
joined by a connector that follows the cell's boundary (so it never cuts a concave corner);
where a lane ends on a boundary slanted to it, the half of the connector next to that lane end
scans too, covering the wedge a lane ending on a slanted edge would otherwise leave (the
"uncovered triangles" of common survey tools). Everything else is joined by transits routed
inside the area (``FreeSpace``), and the route starts and ends above the vehicle's launch
point with transits that go around no-fly zones. Output is in local ENU metres.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from shapely.geometry import Polygon, box
from shapely.ops import unary_union

from mission.allocate import LanePiece
from mission.cells import Cell, SweepFrame
from mission.errors import PlanError
from mission.model import LegKind
from mission.transit import FreeSpace

__all__ = [
    "CONNECTOR_WEDGE_SHARE",
    "WEDGE_SPUR_FRACTION",
    "RouteDraft",
    "build_route",
    "fly_spur",
    "orient_pieces",
    "pieces_footprint",
    "transit_length",
]

_SPUR_TOLERANCE_M = 0.5
"""A lane-end wedge narrower than this is not worth scanning the connector for."""
CONNECTOR_WEDGE_SHARE = 0.25
"""A sparing choice of ``build_route``'s ``connector_wedge_share`` (its default, 0, scans
next to every lane end with a wedge beyond ``_SPUR_TOLERANCE_M``): only wedges reaching
further than this share of the scan width w. Scanning the connector there sweeps some
(w/2)² of the lanes' area again to gain the wedge, about (w/2)·d/2 for a wedge d deep, so
shallower wedges cost over twice their area in overlap (lanes a few degrees off a straight
edge scan every connector there); but where each vehicle has few lanes, scanning
the connectors can complete the coverage with less overlap than spurs do. The planner
tries both."""


@dataclass
class RouteDraft:
    """A route under construction: ENU points and per-segment kind/scanning/piece index."""

    points: list[np.ndarray]
    kinds: list[LegKind]
    scanning: list[bool]
    piece: list[int]

    def copy(self) -> RouteDraft:
        """A draft with its own lists (the points themselves are shared, never changed)."""
        return RouteDraft(
            list(self.points), list(self.kinds), list(self.scanning), list(self.piece)
        )

    def add(self, pts: np.ndarray, kind: LegKind, scanning: bool | list[bool], piece: int) -> None:
        pts = np.asarray(pts, dtype=float)
        if len(pts) == 0:
            return
        if not self.points:
            self.points.append(pts[0])
        flags = [scanning] * (len(pts) - 1) if isinstance(scanning, bool) else scanning
        for p, f in zip(pts[1:], flags, strict=True):
            if np.linalg.norm(p - self.points[-1]) < 1e-6:
                continue
            self.points.append(p)
            self.kinds.append(kind)
            self.scanning.append(bool(f))
            self.piece.append(piece)


def _side(cell: Cell, x: float, y: float, inset: float) -> int:
    """+1 if (x, y) lies on the cell's right boundary, -1 on the left, 0 inside."""
    left, right = cell.chord(y)
    if abs(x - (float(right) - inset)) < 1e-3 + inset:
        return 1
    if abs(x - (float(left) + inset)) < 1e-3 + inset:
        return -1
    return 0


def _needs_spur(
    cell: Cell, x: float, y0: float, y1: float, side: int, inset: float, tol: float
) -> bool:
    """Does the cell reach beyond x (on ``side``) somewhere between heights y0 and y1 by more
    than ``tol`` (sweep frame, m)?"""
    lo, hi = min(y0, y1), max(y0, y1)
    left, right = cell.extent_x(lo, hi)
    if side > 0:
        return right - inset > x + tol
    return left + inset < x - tol


def _connector(
    cell: Cell, a: LanePiece, b: LanePiece, side: int, inset: float, share: float
) -> tuple[np.ndarray, list[bool]]:
    """Boundary-following connector from a's end to b's start (sweep frame) and scan flags:
    it scans next to a lane end whose wedge reaches beyond ``share`` × that lane's width."""
    ya, yb = a.y, b.y
    sgn = 1.0 if yb > ya else -1.0
    inner = cell.ys[(cell.ys - min(ya, yb) > 1e-6) & (max(ya, yb) - cell.ys > 1e-6)]
    inner = inner[::-1] if sgn < 0 else inner
    left, right = cell.chord(inner)
    xs = (right - inset) if side > 0 else (left + inset)
    pts = [a.end, *np.column_stack([xs, inner]), b.start]
    half_a = a.width_m / 2
    half_b = b.width_m / 2
    tol_a = max(_SPUR_TOLERANCE_M, share * a.width_m)
    tol_b = max(_SPUR_TOLERANCE_M, share * b.width_m)
    spur_a = _needs_spur(cell, a.xb, ya, ya + sgn * half_a, side, inset, tol_a)
    spur_b = _needs_spur(cell, b.xa, yb - sgn * half_b, yb, side, inset, tol_b)
    cuts = []
    if spur_a:
        cuts.append(ya + sgn * half_a)
    if spur_b:
        cuts.append(yb - sgn * half_b)
    # Insert points at the cut heights so the scanning part ends exactly there.
    out = [np.asarray(pts[0], float)]
    for p, q in itertools.pairwise(pts):
        p = np.asarray(p, float)
        q = np.asarray(q, float)
        ts = []
        for c in cuts:
            if (p[1] - c) * (q[1] - c) < 0:
                ts.append((c - p[1]) / (q[1] - p[1]))
        for t in sorted(ts):
            out.append(p + t * (q - p))
        out.append(q)
    out = np.array(out)
    flags = []
    for p, q in itertools.pairwise(out):
        m = 0.5 * (p[1] + q[1])
        s = spur_a and (m - ya) * sgn >= 0 and (ya + sgn * half_a - m) * sgn >= 0
        s = s or (spur_b and (yb - m) * sgn >= 0 and (m - (yb - sgn * half_b)) * sgn >= 0)
        flags.append(bool(s))
    return out, flags


WEDGE_SPUR_FRACTION = 1.0
"""Default: wedges reaching further than this fraction of the scan width beyond a lane end that
no connector sweeps get a spur along the boundary (smaller ones are left)."""


def _out_and_back(
    cell: Cell, x: float, y: float, direction: float, width: float, inset: float, fraction: float
) -> np.ndarray | None:
    """Boundary path (sweep frame) from a lane end (x, y) out to the far edge of the half
    band on ``direction`` (+1 up, -1 down) when the cell reaches well beyond x there."""
    side = _side(cell, x, y, inset)
    if side == 0:
        return None
    y_far = y + direction * (width / 2 - inset)
    y_far = min(max(y_far, cell.y_lo + inset), cell.y_hi - inset)
    if abs(y_far - y) < 1e-3:
        return None
    left, right = cell.extent_x(min(y, y_far), max(y, y_far))
    beyond = (right - inset - x) if side > 0 else (x - left - inset)
    if beyond < fraction * width:
        return None
    lo, hi = min(y, y_far), max(y, y_far)
    inner = cell.ys[(cell.ys > lo + 1e-6) & (cell.ys < hi - 1e-6)]
    ys = np.concatenate([[y], inner if direction > 0 else inner[::-1], [y_far]])
    cl, cr = cell.chord(ys)
    xs = (cr - inset) if side > 0 else (cl + inset)
    xs[0] = x
    return np.column_stack([xs, ys])


def _spurs_at(
    cell: Cell, pc: LanePiece, at_start: bool, covered: float, inset: float, fraction: float
) -> list[np.ndarray]:
    """Spur paths (sweep frame, from the lane end outward) needed at one end of a piece.

    ``covered`` is the direction (+1/-1) whose half band a connector already sweeps (0: none).
    """
    x = pc.xa if at_start else pc.xb
    out = []
    for d in (1.0, -1.0):
        if d == covered:
            continue
        spur = _out_and_back(cell, x, pc.y, d, pc.width_m, inset, fraction)
        if spur is not None:
            out.append(spur)
    return out


def _transit(first: FreeSpace, fallback: FreeSpace, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Shortest transit in ``first`` (inside the area); where the area is in pieces (a no-fly
    zone cuts it through), leave it and go around the no-fly zones instead."""
    try:
        return first.path(a, b)
    except PlanError:
        return fallback.path(a, b)


def _fits(path_sw: np.ndarray, frame: SweepFrame, inside: FreeSpace) -> np.ndarray | None:
    path = frame.to_en(path_sw)
    return path if inside.segments_ok(path[:-1], path[1:]).all() else None


def _connectors(
    pieces: list[LanePiece],
    cells: list[Cell],
    frame: SweepFrame,
    inside: FreeSpace,
    inset: float,
    share: float,
) -> list[tuple[np.ndarray, list[bool]] | None]:
    """connectors[k] joins piece k-1 to piece k along the cell boundary (None: transit);
    ``share`` as in ``_connector``."""
    out: list[tuple[np.ndarray, list[bool]] | None] = [None] * len(pieces)
    for k in range(1, len(pieces)):
        prev, pc = pieces[k - 1], pieces[k]
        if prev.cell != pc.cell:
            continue
        cell = cells[pc.cell]
        side_a = _side(cell, prev.xb, prev.y, inset)
        side_b = _side(cell, pc.xa, pc.y, inset)
        if side_a == 0 or side_a != side_b:
            continue
        if abs(pc.y - prev.y) > 1.05 * max(prev.width_m, pc.width_m):
            continue
        pts_sw, flags = _connector(cell, prev, pc, side_a, inset, share)
        pts_en = frame.to_en(pts_sw)
        if inside.segments_ok(pts_en[:-1], pts_en[1:]).all():
            out[k] = (pts_en, flags)
    return out


def build_route(
    pieces: list[LanePiece],
    cells: list[Cell],
    frame: SweepFrame,
    start_en: np.ndarray,
    end_en: np.ndarray | None,
    inside: FreeSpace,
    outside: FreeSpace,
    *,
    inset_m: float,
    draft: RouteDraft | None = None,
    piece_offset: int = 0,
    wedge_spur_fraction: float = WEDGE_SPUR_FRACTION,
    defer_spurs: list[tuple[np.ndarray, int]] | None = None,
    connector_wedge_share: float = 0.0,
) -> RouteDraft:
    """Append to ``draft`` (or a new one) the flight from ``start_en`` through ``pieces``.

    ``inside`` routes transits between pieces (inside the area, outside no-fly zones);
    ``outside`` routes the approach from ``start_en`` and the return to ``end_en`` (if given).
    Where a lane end leaves a wedge no connector sweeps, a spur follows the boundary: one way
    when the route arrives or leaves there by transit (the transit uses the spur's tip), out
    and back otherwise; ``wedge_spur_fraction`` (× scan width) is the smallest wedge worth it
    (``math.inf``: no spurs). ``defer_spurs``: a list that receives the spurs (ENU boundary
    paths with their piece index) instead of flying them, for the caller to fly after the
    lanes (``fly_spur``), so that the bulk of the coverage is not delayed by them.
    ``connector_wedge_share``: connectors scan next to lane ends whose wedge reaches beyond
    this share of the scan width too (``CONNECTOR_WEDGE_SHARE``), not only beyond 0.5 m.
    """
    draft = draft or RouteDraft([], [], [], [])
    pos = np.asarray(start_en, float)
    if not pieces:
        if end_en is not None:
            draft.add(outside.path(pos, end_en), LegKind.TRANSIT, False, -1)
        return draft
    links = _connectors(pieces, cells, frame, inside, inset_m, connector_wedge_share)
    approach = outside if not draft.points else inside
    for k, pc in enumerate(pieces):
        cell = cells[pc.cell]
        tag = piece_offset + k
        # Arrive: by connector (already flown), or by transit — to a lead-in spur if any.
        covered = float(np.sign(pieces[k - 1].y - pc.y)) if links[k] is not None else 0.0
        spurs = [p for p in (_fits(sp, frame, inside) for sp in _spurs_at(cell, pc, True, covered,
                 inset_m, wedge_spur_fraction)) if p is not None]  # fmt: skip
        if defer_spurs is not None:
            defer_spurs.extend((sp, tag) for sp in spurs)
            spurs = []
        if links[k] is None:
            lead = max(spurs, key=len) if spurs else None
            target = lead[-1] if lead is not None else frame.to_en(pc.start[None])[0]
            here = draft.points[-1] if draft.points else pos
            draft.add(_transit(approach if k == 0 else inside, outside, here, target),
                      LegKind.TRANSIT, False, -1)  # fmt: skip
            if lead is not None:
                draft.add(lead[::-1], LegKind.CONNECTOR, True, tag)
                spurs = [p for p in spurs if p is not lead]
        for sp in spurs:
            draft.add(sp, LegKind.CONNECTOR, True, tag)
            draft.add(sp[::-1], LegKind.CONNECTOR, False, tag)
        draft.add(frame.to_en(np.array([pc.start, pc.end])), LegKind.LANE, True, tag)
        # Leave: out-and-back spurs for what the next connector misses, or a one-way trailing
        # spur from which the transit departs.
        nxt = links[k + 1] if k + 1 < len(pieces) else None
        covered = float(np.sign(pieces[k + 1].y - pc.y)) if nxt is not None else 0.0
        spurs = [p for p in (_fits(sp, frame, inside) for sp in _spurs_at(cell, pc, False,
                 covered, inset_m, wedge_spur_fraction)) if p is not None]  # fmt: skip
        if defer_spurs is not None:
            defer_spurs.extend((sp, tag) for sp in spurs)
            spurs = []
        trail = max(spurs, key=len) if spurs and nxt is None else None
        for sp in spurs:
            if sp is trail:
                continue
            draft.add(sp, LegKind.CONNECTOR, True, tag)
            draft.add(sp[::-1], LegKind.CONNECTOR, False, tag)
        if trail is not None:
            draft.add(trail, LegKind.CONNECTOR, True, tag)
        if nxt is not None:
            draft.add(nxt[0], LegKind.CONNECTOR, nxt[1], piece_offset + k + 1)
    if end_en is not None:
        draft.add(outside.path(draft.points[-1], end_en), LegKind.TRANSIT, False, -1)
    return draft


def transit_length(inside: FreeSpace, outside: FreeSpace, a: np.ndarray, b: np.ndarray) -> float:
    """Length (m) of the transit ``fly_spur`` would fly from ``a`` to ``b``."""
    return float(np.linalg.norm(np.diff(_transit(inside, outside, a, b), axis=0), axis=1).sum())


def fly_spur(
    draft: RouteDraft, spur: np.ndarray, tag: int, inside: FreeSpace, outside: FreeSpace
) -> None:
    """Append a transit (inside the area where it can) to the start of ``spur`` (an ENU
    boundary path, either way round) and the spur itself, scanning."""
    draft.add(_transit(inside, outside, draft.points[-1], spur[0]), LegKind.TRANSIT, False, -1)
    draft.add(spur, LegKind.CONNECTOR, True, tag)


def orient_pieces(pieces: list[LanePiece], start_sw: np.ndarray) -> list[LanePiece]:
    """The pieces in flight order, or all reversed when that puts the entry nearer to
    ``start_sw`` (sweep frame): the zigzag is the same, flown from its other end."""
    if len(pieces) == 0:
        return pieces
    fwd = float(np.linalg.norm(pieces[0].start - start_sw))
    rev = float(np.linalg.norm(pieces[-1].end - start_sw))
    if rev >= fwd:
        return pieces
    return [LanePiece(p.cell, p.y, p.xb, p.xa, p.width_m, p.band) for p in reversed(pieces)]


def pieces_footprint(
    pieces: list[LanePiece], cells: list[Cell], frame: SweepFrame, inset_m: float
) -> list[Polygon]:
    """The part of the area each run of pieces is responsible for, one polygon per cell (ENU).

    Each piece owns its band across the lane and, where it reaches the cell boundary, the
    cell out to that boundary.
    """
    by_cell: dict[int, list] = {}
    for pc in pieces:
        cell = cells[pc.cell]
        lo, hi = pc.band
        left, right = cell.chord(pc.y)
        x_lo, x_hi = min(pc.xa, pc.xb), max(pc.xa, pc.xb)
        ext_l, ext_r = cell.extent_x(lo, hi)
        if x_lo <= float(left) + inset_m + 1e-6:
            x_lo = ext_l
        if x_hi >= float(right) - inset_m - 1e-6:
            x_hi = ext_r
        by_cell.setdefault(pc.cell, []).append(box(x_lo, lo, x_hi, hi))
    out = []
    for ci, boxes in by_cell.items():
        geom = unary_union(boxes).intersection(cells[ci].polygon())
        if not geom.is_empty and geom.area > 1e-6:
            geom = frame.geometry_to_en(geom)
            out.extend(g for g in getattr(geom, "geoms", [geom]) if isinstance(g, Polygon))
    return out
