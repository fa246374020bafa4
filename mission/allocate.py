"""Allocate sweep lanes to vehicles so that their predicted finishing times are equal.

The work is the area's boustrophedon cells (``mission.cells``), visited in a given order and
swept bottom to top in the sweep frame. Vehicles take the work in a given order, each laying
lanes at its own line spacing (scan width less sidelap) until its time budget T is spent; its
last lane is usually partial and the next vehicle takes the rest of that lane, so boundaries
between vehicles are found by time — which is area ∝ wᵢ·vᵢ with turns and transit counted —
rather than by a straight cut. T is found by bisection so that the last vehicle finishes the
area exactly. Lane times use the kinematic model of ``mission.timing`` in closed form; the
caller corrects the residual with per-vehicle time offsets (exact route time − estimate).

The paper's splits are available too (``split_fixed``): strips whose height (across the
lanes) is proportional to scan width ("width", the paper's sᵢ = W·wᵢ/Σw) or whose area is
proportional to wᵢ·vᵢ ("capability"), each swept with evenly spaced lanes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mission.cells import Cell
from mission.recipes import VehicleSpec

__all__ = [
    "FillStyle",
    "Kinematics",
    "LanePiece",
    "VehicleStart",
    "balanced_fill",
    "cell_siblings",
    "fill",
    "split_fixed",
]


@dataclass(frozen=True)
class Kinematics:
    """Closed-form flight-time pieces for one vehicle (seconds, metres, m/s)."""

    v: float
    a: float
    u_corner: float
    """Speed through a 90° corner with the vehicle's corner tolerance (see mission.timing)."""
    _memo: dict[tuple[float, float, float], float] = field(
        default_factory=dict, compare=False, repr=False, hash=False
    )
    """``trap`` results by (length, u0, u1): the fill and its bisection time the same lanes
    many times over."""
    _lanes: dict[float, tuple[float, float]] = field(
        default_factory=dict, compare=False, repr=False, hash=False
    )
    """``lane_costs`` results by lane length (m)."""

    @classmethod
    def of(cls, vehicle: VehicleSpec, transit: bool = False) -> Kinematics:
        """Scan flight, or (``transit``) flight at the vehicle's maximum speed."""
        key = (
            vehicle.corner_tolerance_m, vehicle.speed_mps, vehicle.accel_mps2,
            vehicle.max_speed_mps, transit,
        )  # fmt: skip
        kin = _KINEMATICS.get(key)
        if kin is None:
            kin = _KINEMATICS[key] = cls._of(vehicle, transit)
        return kin

    @classmethod
    def _of(cls, vehicle: VehicleSpec, transit: bool) -> Kinematics:
        s = math.sin(math.pi / 4)
        radius = max(vehicle.corner_tolerance_m, 1e-3) * s / (1 - s)
        u = min(vehicle.speed_mps, math.sqrt(vehicle.accel_mps2 * radius))
        v = max(vehicle.max_speed_mps, vehicle.speed_mps) if transit else vehicle.speed_mps
        return cls(v, vehicle.accel_mps2, u)

    def trap(self, length: float, u0: float, u1: float) -> float:
        """Seconds to fly ``length`` m entering at u0 and leaving at u1 (trapezoidal profile)."""
        if length <= 0:
            return 0.0
        key = (length, u0, u1)
        memo = self._memo
        t = memo.get(key)
        if t is None:
            if len(memo) >= _MEMO_LIMIT:
                memo.clear()
            t = memo[key] = self._trap(length, u0, u1)
        return t

    def _trap(self, length: float, u0: float, u1: float) -> float:
        # The arithmetic of min()/max() without the builtins' call overhead (the same
        # operands in the same order: ``b if b < a else a`` is ``min(a, b)``).
        v, a = self.v, self.a
        a2l = 2 * a * length
        r = math.sqrt(u1 * u1 + a2l)
        u0 = r if r < u0 else u0
        r = math.sqrt(u0 * u0 + a2l)
        u1 = r if r < u1 else u1
        r = math.sqrt((a2l + u0 * u0 + u1 * u1) / 2)
        peak = r if r < v else v
        if u0 > peak:
            peak = u0
        if u1 > peak:
            peak = u1
        if peak < 1e-9:
            peak = 1e-9
        d_acc = (peak * peak - u0 * u0) / (2 * a)
        d_dec = (peak * peak - u1 * u1) / (2 * a)
        cruise = length - d_acc - d_dec
        if cruise < 0.0:
            cruise = 0.0
        return (peak - u0) / a + (peak - u1) / a + cruise / peak

    def lane_costs(self, length: float) -> tuple[float, float]:
        """(seconds to fly a lane between two corners, extra seconds if it ends at rest)."""
        lanes = self._lanes
        costs = lanes.get(length)
        if costs is None:
            if len(lanes) >= _MEMO_LIMIT:
                lanes.clear()
            u = self.u_corner
            through = self.trap(length, u, u)
            costs = lanes[length] = (through, self.trap(length, u, 0.0) - through)
        return costs

    def partial_length(self, budget: float, full_length: float, u0: float) -> float:
        """Longest ℓ ≤ full_length with trap(ℓ, u0, 0) ≤ budget (closed form; metres)."""
        if budget <= 0 or full_length <= 0:
            return 0.0
        v, a = self.v, self.a
        d_acc = (v * v - u0 * u0) / (2 * a)
        d_dec = v * v / (2 * a)
        t_ramps = (v - u0) / a + v / a
        if budget >= t_ramps:
            ell = d_acc + d_dec + v * (budget - t_ramps)
        else:
            # Accelerate to a peak p then brake to rest: budget = (2p - u0) / a.
            p = max((a * budget + u0) / 2, u0)
            ell = (2 * p * p - u0 * u0) / (2 * a)
        return float(min(max(ell, 0.0), full_length))


_MEMO_LIMIT = 25_000
"""Entries a ``Kinematics`` memo keeps before it starts afresh: one plan of the pentagon makes
up to 22 000 per vehicle type, and an orchestrator that re-plans for hours makes new ones
every time (at 200 000 the memos of ten types grew by some 5 000 objects per mission, up to
hundreds of MB; ``bench/soak.py``)."""
_KINEMATICS: dict[tuple, Kinematics] = {}
"""``Kinematics.of`` by the vehicle's parameters (the allocator asks for it per fill)."""


@dataclass(frozen=True)
class FillStyle:
    """Equally valid ways to lay the lanes; the planner tries several and keeps the fastest.

    ``centre_last``: the last lane of a cell sits in the middle of what is left (else its
    footprint starts where the previous lane's ends and overshoots the cell's top).
    ``reversible``: budget each vehicle as if its route may be flown from its far end when
    that is nearer to where it starts (else as laid, first piece first).
    ``meet_split_tops``: where a cell's top lane is split between vehicles (a partial lane
    and its rest), the cells above it start at the lowest top of the pieces' footprints less
    the sidelap, as above a whole top lane (else at their bottom: a band along the join swept
    twice). The planner's lane search leaves it off, and searches again with it where a plan of
    more than 10 vehicles sweeps too much twice (``mission.plan``).
    """

    centre_last: bool = True
    reversible: bool = True
    meet_split_tops: bool = False


@dataclass(slots=True)
class LanePiece:
    """One straight scan pass in the sweep frame: at height ``y``, flown from ``xa`` to ``xb``.

    ``cell`` indexes the cell list it belongs to; ``width_m`` is the footprint of the vehicle
    flying it; ``band`` the heights (lo, hi) this pass is responsible for covering.
    """

    cell: int
    y: float
    xa: float
    xb: float
    width_m: float
    band: tuple[float, float]

    @property
    def length(self) -> float:
        return abs(self.xb - self.xa)

    @property
    def start(self) -> np.ndarray:
        return np.array([self.xa, self.y])

    @property
    def end(self) -> np.ndarray:
        return np.array([self.xb, self.y])


@dataclass(frozen=True)
class VehicleStart:
    """Where and when a vehicle becomes free for this allocation (sweep frame, seconds)."""

    pos: np.ndarray
    t0_s: float
    moving: bool = False
    """True when it arrives from earlier work (so it does not start from rest)."""


@dataclass
class _Slot:
    """Work not yet assigned: the band [lo, hi] of ``cell`` between x0 and x1."""

    cell: int
    lo: float
    hi: float
    x0: float
    x1: float
    start_x: float | None = None
    """Preferred start (the cut end of a partial lane), so the pass ends on the boundary."""


@dataclass
class _Cursor:
    """Fill state: current cell, footprint base in it, and pending partial slots."""

    cells: list[Cell]
    order: list[int]
    k: int = 0
    base: float = field(default=0.0)
    pending: list[_Slot] = field(default_factory=list)
    top_cover: dict[int, float] = field(default_factory=dict)
    """Per swept cell, the upper edge of the footprint of its highest lane so far."""
    bottom_cover: dict[int, float] = field(default_factory=dict)
    """Per swept cell, the lower edge of the footprint of its lowest lane."""
    meet_split_tops: bool = False
    """``FillStyle.meet_split_tops``."""
    pending_top: dict[int, float] = field(default_factory=dict)
    """Per cell with a band shared by several vehicles (a partial lane and its rest, still
    pending): the lowest upper footprint edge of the pieces laid in it so far. The band is
    covered all along up to there once its rest is laid (``_settle_pending``)."""
    stop: float = math.inf
    """The current cell's sweep ends at this height (below its top where swept cells above
    it reach down into it: ``_entry_base``)."""

    def __post_init__(self) -> None:
        if self.order:
            self.base = self.cells[self.order[0]].y_lo

    def done(self) -> bool:
        return not self.pending and self.k >= len(self.order)


@dataclass(slots=True)
class _Entry:
    """A vehicle's approach to its work. The route may be flown from either end
    (``mission.sweep.orient_pieces``): ``first_link`` is the approach to the first piece, and
    approaching the last piece's end instead saves the difference."""

    kin: Kinematics
    x: float
    y: float
    speed: float
    reversible: bool = True
    first_link: float | None = None

    def saving(self, x: float, y: float) -> float:
        """Seconds saved by entering at (x, y) rather than at the first piece."""
        first = self.first_link
        if first is None or not self.reversible:
            return 0.0
        kin = self.kin
        gain = first - kin.trap(math.hypot(x - self.x, y - self.y), self.speed, kin.u_corner)
        return gain if gain > 0.0 else 0.0  # max(0.0, gain)


def _fits_budget(t: float, entry: _Entry, x: float, y: float, budget: float) -> bool:
    """``t - entry.saving(x, y) <= budget`` (seconds), the saving computed only when it
    matters: it is never negative, so ``t <= budget`` already implies it (also in floating
    point, where ``t - s`` rounds to at most ``t`` for s ≥ 0)."""
    return t <= budget or t - entry.saving(x, y) <= budget


def _partial_with_entry(
    kin: Kinematics, entry: _Entry, budget: float, xa: float, xb: float, y: float, length: float
) -> float:
    """Longest part ℓ of the lane xa → xb (at height y) flown to a stop within ``budget``
    seconds, counting that the route may then be entered at its end (metres).

    A few fixed-point steps on the entry saving at the candidate end, then a short bisection
    if they overshoot."""
    direction = 1.0 if xb > xa else -1.0

    def fits(ell: float) -> bool:
        return _fits_budget(
            kin.trap(ell, kin.u_corner, 0.0), entry, xa + direction * ell, y, budget
        )

    if not fits(0.0):
        return 0.0
    ell = kin.partial_length(budget + entry.saving(xa, y), length, kin.u_corner)
    for _ in range(3):
        if fits(ell):
            return ell
        ell = kin.partial_length(
            budget + entry.saving(xa + direction * ell, y), length, kin.u_corner
        )
    lo, hi = 0.0, ell
    while hi - lo > 1.0:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if fits(mid) else (lo, mid)
    return lo


def _handoff_band(w: float, w_next: float, sidelap: float, done: float, rest: float) -> float:
    """Height of the band shared by a partial lane (width w, ``done`` metres flown) and the
    next vehicle (width w_next, ``rest`` metres to fly): whichever wastes least footprint.

    The band is either w — the next vehicle re-sweeps it in as many of its own lanes as it
    needs, overshooting on ``rest`` — or, when the next vehicle is narrower, a height it fills
    exactly with m of its own lanes (w_next + (m − 1)·w_next·(1 − sidelap) < w, m ≥ 1) — then
    the partial lane's footprint beyond it is swept twice along ``done``.
    """
    if w_next >= w:
        return w
    step = w_next * (1.0 - sidelap)
    lanes = math.ceil((w - w_next) / step - 1e-9) + 1
    best, waste = w, (w_next + (lanes - 1) * step - w) * rest
    for m in range(lanes - 1):
        height = w_next + m * step
        if (w - height) * done < waste:
            best, waste = height, (w - height) * done
    return best


def _lane_centre(
    cell: Cell, lo: float, hi: float, width: float, inset: float, *, centred: bool
) -> float:
    """Height of a lane covering the band [lo, hi] of ``cell``.

    Its footprint starts at ``lo``; a band narrower than the footprint either gets the lane
    in its middle (``centred``, for a partial lane's rest between two vehicles' work) or keeps
    the footprint's lower edge at ``lo`` so the excess falls beyond the cell's top.
    """
    y = 0.5 * (lo + hi) if centred and hi - lo < width else lo + width / 2
    if cell.y_hi - cell.y_lo <= 2 * inset:
        return 0.5 * (cell.y_lo + cell.y_hi)
    return min(max(y, cell.y_lo + inset), cell.y_hi - inset)


def _neighbour_cover(
    cur: _Cursor, ci: int, covers: dict[int, float], *, above: bool
) -> float | None:
    """The swept cells right above (``above``) or below cell ``ci``, when together they span
    its top (bottom) chord: the highest of their lowest footprint edges (the lowest of their
    highest ones), sweep-frame height in m; None when they do not span it."""
    cell = cur.cells[ci]
    edge = cell.y_hi if above else cell.y_lo
    lo_x, hi_x = cell.edge_chords[1 if above else 0]
    found = []
    for cj, cover in covers.items():
        other = cur.cells[cj]
        theirs = other.y_lo if above else other.y_hi
        if abs(theirs - edge) > 1e-3:
            continue
        a, b = other.edge_chords[0 if above else 1]
        if min(b, hi_x) - max(a, lo_x) > 1e-6:
            found.append((cover, a, b))
    if not found or not _spans(lo_x, hi_x, [(a, b) for _, a, b in found]):
        return None
    return max(c for c, _, _ in found) if above else min(c for c, _, _ in found)


def _entry_base(cur: _Cursor, ci: int, width: float, sidelap: float) -> tuple[float, float]:
    """Where the sweep of cell ``ci`` starts and stops (sweep-frame heights, m).

    When swept cells below it span its bottom together (one cell, or several where the area
    joins again above a hole), it starts above the lowest of their last footprints, less the
    sidelap. Else, when swept cells above it span its top (the order reached it from above),
    its lanes are laid so that the last one's footprint meets theirs with the sidelap: the
    first one starts below its bottom, and the sweep stops where their footprints begin.
    Else it starts at its bottom. Either way no band along a join is swept twice.
    """
    cell = cur.cells[ci]
    floor = _neighbour_cover(cur, ci, cur.top_cover, above=False)
    if floor is not None:
        return max(cell.y_lo, floor - sidelap * width), math.inf
    ceiling = _neighbour_cover(cur, ci, cur.bottom_cover, above=True)
    if ceiling is None:
        return cell.y_lo, math.inf
    top = ceiling + sidelap * width
    step = width * (1.0 - sidelap)
    height = top - cell.y_lo
    lanes = 1 if height <= width else math.ceil((height - width) / step - 1e-9) + 1
    return top - width - (lanes - 1) * step, ceiling


def cell_siblings(cells: list[Cell]) -> dict[int, tuple[int, ...]]:
    """Cells that begin side by side where the area splits (around a hole, a no-fly zone or a
    notch): for each such cell, the other cells whose bottoms lie on the tops of exactly the
    same cells below (sweep frame). ``fill`` may sweep any of them next and takes the one
    whose first lane is nearest to the vehicle."""
    below: list[frozenset[int]] = []
    for c in cells:
        l_bot, r_bot = c.chord(c.y_lo)
        under = set()
        for j, other in enumerate(cells):
            if other is c or abs(other.y_hi - c.y_lo) > 1e-3:
                continue
            l_top, r_top = other.chord(other.y_hi)
            if min(r_top, r_bot) - max(l_top, l_bot) > 1e-6:
                under.add(j)
        below.append(frozenset(under))
    out: dict[int, tuple[int, ...]] = {}
    for i, under in enumerate(below):
        twins = tuple(j for j, u in enumerate(below) if j != i and u and u == under)
        if twins:
            out[i] = twins
    return out


def _take_nearest_sibling(
    cur: _Cursor,
    siblings: dict[int, tuple[int, ...]],
    pos: tuple[float, float],
    width: float,
    sidelap: float,
    inset: float,
) -> None:
    """Before the sweep of ``cur.order[cur.k]`` starts: if sibling cells of it are still to
    come, move the one whose first lane has an end nearest to ``pos`` (sweep frame, m) to the
    front, so that the vehicle does not cross the split to reach the cell the order names."""
    k = cur.k
    twins = siblings.get(cur.order[k])
    if not twins:
        return
    candidates = [j for j in range(k, len(cur.order)) if j == k or cur.order[j] in twins]
    if len(candidates) < 2:
        return

    def gap(j: int) -> float:
        ci = cur.order[j]
        cell = cur.cells[ci]
        y = min(_entry_base(cur, ci, width, sidelap)[0] + width / 2, cell.y_hi)
        left, right = cell.chord_at(y)
        return min(math.hypot(left + inset - pos[0], y - pos[1]),
                   math.hypot(right - inset - pos[0], y - pos[1]))  # fmt: skip

    best = min(candidates, key=gap)
    if best != k:
        cur.order.insert(k, cur.order.pop(best))


def _spans(lo: float, hi: float, intervals: list[tuple[float, float]], tol: float = 1e-3) -> bool:
    """Do ``intervals`` together cover [lo, hi] (to ``tol`` metres)?"""
    reach = lo
    for a, b in sorted(intervals):
        if a > reach + tol:
            return False
        reach = max(reach, b)
    return reach >= hi - tol


def fill(
    cells: list[Cell],
    cell_order: list[int],
    vehicles: list[VehicleSpec],
    vehicle_order: list[int],
    starts: list[VehicleStart],
    finish_s: np.ndarray,
    *,
    sidelap: float,
    inset_m: float,
    offsets_s: np.ndarray | None = None,
    style: FillStyle = FillStyle(),
    siblings: dict[int, tuple[int, ...]] | None = None,
) -> tuple[list[list[LanePiece]], np.ndarray, float]:
    """Give each vehicle lanes until its predicted time reaches ``finish_s[i]``.

    Returns (pieces per vehicle in flight order, approximate finishing time per vehicle, area
    of the work left unassigned in m² — 0 when the budgets suffice). ``offsets_s`` are added
    to each vehicle's approximate time (exact − approximate, from a previous pass).
    ``style`` chooses between equally valid ways to lay lanes (see ``FillStyle``).
    ``siblings`` (``cell_siblings``): where the order reaches a cell with siblings still to
    sweep, the one nearest to the vehicle is swept first (None: the order as given).
    """
    n = len(vehicles)
    offsets = np.zeros(n) if offsets_s is None else offsets_s
    pieces: list[list[LanePiece]] = [[] for _ in range(n)]
    t_end = np.array([s.t0_s for s in starts], dtype=float)
    cur = _Cursor(cells, list(cell_order), meet_split_tops=style.meet_split_tops)
    # The cursor's lists change in place only (never rebound), and its order keeps its length.
    pending, order, n_order = cur.pending, cur.order, len(cur.order)
    centre_last = style.centre_last
    for pos_in_order, i in enumerate(vehicle_order):
        veh = vehicles[i]
        kin = Kinematics.of(veh)
        fast = Kinematics.of(veh, transit=True)
        u_c = kin.u_corner
        w = veh.scan_width_m
        step = w * (1.0 - sidelap)
        connector_max = 1.5 * w
        nxt = vehicle_order[pos_in_order + 1] if pos_in_order + 1 < len(vehicle_order) else None
        nxt_w = vehicles[nxt].scan_width_m if nxt is not None else w
        px, py = float(starts[i].pos[0]), float(starts[i].pos[1])
        speed_in = u_c if starts[i].moving else 0.0
        t = starts[i].t0_s
        budget = float(finish_s[i] - offsets[i])  # a Python float: the loop compares it often
        # The route may be flown from either end (mission.sweep.orient_pieces): ``first_link``
        # is the approach to the first piece, and reaching the last piece's end instead saves
        # the difference.
        entry = _Entry(fast, px, py, speed_in, reversible=style.reversible)
        mine = pieces[i]
        ended_at_rest = False  # True when the last piece is a partial lane (timed to a stop)
        while pending or cur.k < n_order:
            # Next slot: a pending partial band first, else the next band of the cursor.
            if pending:
                slot = pending[0]
                ci = slot.cell
                cell = cells[ci]
                lo, hi = slot.lo, slot.hi
                if hi - lo > w + 1e-6:
                    # A band wider than this vehicle's footprint: sweep it in several lanes.
                    sub = _Slot(ci, lo, min(hi, lo + w), slot.x0, slot.x1)
                    rest = _Slot(ci, lo + step, hi, slot.x0, slot.x1)
                    pending[0:1] = [sub, rest]
                    continue
                y, left, right = _pending_lane(cell, lo, hi, w, inset_m)
                x0 = max(slot.x0, left + inset_m)
                x1 = min(slot.x1, right - inset_m)
                if x1 - x0 < 1e-3:
                    pending.pop(0)
                    _settle_pending(cur)
                    continue
                from_pending = True
                start_x = slot.start_x
            else:
                ci = order[cur.k]
                cell = cells[ci]
                lo = cur.base
                cell_top = cell.y_hi
                if lo >= min(cell_top, cur.stop) - 1e-6:
                    cur.k += 1
                    if cur.k < n_order:
                        if siblings:
                            _take_nearest_sibling(cur, siblings, (px, py), w, sidelap, inset_m)
                        cur.base, cur.stop = _entry_base(cur, order[cur.k], w, sidelap)
                    continue
                hi, y, x0, x1 = _band_lane(cell, lo, w, inset_m, centre_last)
                from_pending = False
                start_x = None
            # Fly it from the end nearer to where the vehicle is (a partial lane's rest from its
            # cut end, so that it ends on the boundary where the next lane begins).
            if start_x is not None:
                near_x0 = abs(start_x - x0) <= abs(start_x - x1)
            else:
                near_x0 = abs(px - x0) <= abs(px - x1)
            xa, xb = (x0, x1) if near_x0 else (x1, x0)
            link = math.hypot(xa - px, y - py)
            # Next lane over: a connector at scan speed; anything further: a fast transit.
            dt_link = (kin if link <= connector_max else fast).trap(link, speed_in, u_c)
            length = abs(xb - xa)
            dt_lane, stop_extra = kin.lane_costs(length)
            if entry.first_link is None:
                entry.first_link = dt_link
            if _fits_budget(t + dt_link + dt_lane + stop_extra, entry, xb, y, budget):
                mine.append(LanePiece(ci, y, xa, xb, w, (lo, hi)))
                t += dt_link + dt_lane
                px, py = xb, y
                speed_in = u_c
                if from_pending:
                    pending.pop(0)
                    _note_pending_top(cur, ci, y + w / 2)
                    _settle_pending(cur)
                else:
                    cur.base = lo + step if hi - lo >= w - 1e-9 else cell_top
                    _note_cover(cur, ci, y - w / 2, y + w / 2)
                continue
            # Partial lane: as far as the budget allows, the rest goes to the next vehicle.
            ell = _partial_with_entry(kin, entry, budget - t - dt_link, xa, xb, y, length)
            if ell > 1.0:
                direction = 1.0 if xb > xa else -1.0
                xc = xa + direction * ell
                if from_pending:
                    band_hi = hi
                else:
                    band = _handoff_band(w, nxt_w, sidelap, ell, length - ell)
                    band_hi = min(lo + band, cell.y_hi)
                mine.append(LanePiece(ci, y, xa, xc, w, (lo, band_hi)))
                # The rest goes to the next vehicle, at its own width: only the band's lower
                # edge is sure to be covered all along until the rest is laid.
                if not from_pending:
                    _note_cover(cur, ci, lo, None)
                _note_pending_top(cur, ci, y + w / 2)
                t += dt_link + kin.trap(ell, u_c, 0.0)
                ended_at_rest = True
                rest = _Slot(ci, lo, band_hi, min(xc, xb), max(xc, xb), start_x=xc)
                if from_pending:
                    pending[0] = rest
                else:
                    pending.insert(0, rest)
                    cur.base = (
                        band_hi - sidelap * (band_hi - lo) if band_hi < cell.y_hi else cell.y_hi
                    )
            break
        if mine:
            last = mine[-1]
            if not ended_at_rest:
                t += kin.lane_costs(last.length)[1]
            t -= entry.saving(last.xb, last.y)
        t_end[i] = t + offsets[i]
    left = _remaining_area(cur)
    return pieces, t_end, left


def _remember(memo: dict, key: tuple, value: Any) -> Any:
    """Store ``value`` under ``key`` in a cell's memo (``Cell.scratch``, bounded by
    ``_CELL_MEMO_LIMIT``) and return it. The memo holds results that are pure functions of
    the cell and the key: the fill's bisection and the lane search lay the same bands many
    times over. (Each user looks its key up inline: the fill's loop calls them for every
    lane.)"""
    if len(memo) >= _CELL_MEMO_LIMIT:
        memo.clear()
    memo[key] = value
    return value


def _band_lane(
    cell: Cell, lo: float, width: float, inset: float, centred: bool
) -> tuple[float, float, float, float]:
    """The lane of the cursor's next band of ``cell``, from ``lo`` up by ``width`` (m):
    (band top, lane height, lane's x0 and x1 after the inset), sweep frame, metres;
    memoised on the cell (``_remember``)."""
    key = ("band", lo, width, inset, centred)
    lane = cell.scratch.get(key)
    if lane is None:
        hi = min(cell.y_hi, lo + width)
        y = _lane_centre(cell, lo, hi, width, inset, centred=centred)
        left, right = cell.chord_at(y)
        x0, x1 = left + inset, right - inset
        if x1 < x0:
            x0 = x1 = 0.5 * (left + right)
        lane = _remember(cell.scratch, key, (hi, y, x0, x1))
    return lane


def _pending_lane(
    cell: Cell, lo: float, hi: float, width: float, inset: float
) -> tuple[float, float, float]:
    """The lane of a pending band [lo, hi] of ``cell`` (no wider than ``width``): (lane
    height, chord's left and right x at it), sweep frame, metres; memoised."""
    key = ("pending", lo, hi, width, inset)
    lane = cell.scratch.get(key)
    if lane is None:
        y = _lane_centre(cell, lo, hi, width, inset, centred=True)
        lane = _remember(cell.scratch, key, (y, *cell.chord_at(y)))
    return lane


def _area_between(cell: Cell, y0: float, y1: float) -> float:
    """``cell.area_between(y0, y1)`` (m²), memoised: the fills of one bisection that leave
    work over mostly stop at the same heights."""
    key = ("area", y0, y1)
    area = cell.scratch.get(key)
    if area is None:
        area = _remember(cell.scratch, key, cell.area_between(y0, y1))
    return area


_CELL_MEMO_LIMIT = 20_000
"""Entries ``Cell.scratch`` keeps for the allocator before it starts afresh (one plan of
the pentagon makes a few thousand per cell; the bound keeps a long-lived cell small)."""


def _note_cover(cur: _Cursor, ci: int, bottom: float, top: float | None) -> None:
    """Record the heights a lane of cell ``ci`` covers all along (``_Cursor`` covers)."""
    # max()/min() with the stored edge, spelled out (the fill calls this for every lane).
    if top is not None:
        tops = cur.top_cover
        old = tops.get(ci)
        if old is None or top > old:
            tops[ci] = top
    bottoms = cur.bottom_cover
    old = bottoms.get(ci)
    if old is None or bottom < old:
        bottoms[ci] = bottom


def _note_pending_top(cur: _Cursor, ci: int, top: float) -> None:
    """A piece of a shared band of cell ``ci`` whose footprint reaches up to ``top`` (m)."""
    cur.pending_top[ci] = min(cur.pending_top.get(ci, math.inf), top)


def _settle_pending(cur: _Cursor) -> None:
    """Once no shared band is pending, its cells are covered all along up to the lowest top
    of its pieces' footprints (at least; sweep-frame height, m). With ``meet_split_tops`` that
    is noted, so the cells above them start there less the sidelap, not at their bottom."""
    if cur.pending:
        return
    if cur.meet_split_tops:
        for ci, top in cur.pending_top.items():
            cur.top_cover[ci] = max(cur.top_cover.get(ci, -math.inf), top)
    cur.pending_top.clear()


def _remaining_area(cur: _Cursor) -> float:
    area = 0.0
    for s in cur.pending:
        area += (s.hi - s.lo) * abs(s.x1 - s.x0)
    if cur.k < len(cur.order):
        area += _area_between(cur.cells[cur.order[cur.k]], cur.base, cur.stop)
        for ci in cur.order[cur.k + 1 :]:
            area += cur.cells[ci].area_m2
    return area


def balanced_fill(
    cells: list[Cell],
    cell_order: list[int],
    vehicles: list[VehicleSpec],
    vehicle_order: list[int],
    starts: list[VehicleStart],
    *,
    sidelap: float,
    inset_m: float,
    offsets_s: np.ndarray | None = None,
    style: FillStyle = FillStyle(),
    siblings: dict[int, tuple[int, ...]] | None = None,
    t_hint: float | None = None,
) -> tuple[list[list[LanePiece]], np.ndarray, float]:
    """``fill`` with the common finishing time T that leaves no work and no idle vehicle.

    Bracketed from the ideal time (all capacity busy), one secant step on the balance
    g(T) = work left over − idle capacity (Σ wᵢ·vᵢ × time vehicle i would wait for T), then
    bisection on feasibility to half a second. ``t_hint`` (s): the T of a fill of nearly the
    same work (the caller's previous balancing pass); when T lies within
    ``_HINT_MARGIN_S`` of it, that narrower bracket is bisected instead (fewer fills).
    Returns (pieces, approximate finishing times, T).
    """
    n = len(vehicles)
    total = sum(cells[c].area_m2 for c in cell_order)
    rate = np.array([v.scan_width_m * v.speed_mps for v in vehicles])
    t_start = np.array([s.t0_s for s in starts])
    tol_area = 1e-6 * total + 0.5

    def run(t: float) -> tuple[tuple, float]:
        res = fill(
            cells, cell_order, vehicles, vehicle_order, starts, np.full(n, t),
            sidelap=sidelap, inset_m=inset_m, offsets_s=offsets_s, style=style,
            siblings=siblings,
        )  # fmt: skip
        idle = float((rate * np.maximum(t - res[1], 0.0)).sum())
        return res, res[2] - idle

    lo = float((total + (rate * t_start).sum()) / rate.sum())  # no faster than ideal
    bracket = _hinted_bracket(run, lo, t_hint, tol_area)
    if bracket is not None:
        lo, g_lo, hi, res_hi, g_hi = bracket
    else:
        _, g_lo = run(lo)
        hi = lo * 1.5 + 300.0
        res_hi, g_hi = run(hi)
    for _ in range(30):
        if res_hi[2] <= tol_area:
            break
        lo, g_lo = hi, g_hi
        hi = hi * 2.0
        res_hi, g_hi = run(hi)
    best = res_hi if res_hi[2] <= tol_area else None
    best_t = hi
    # One secant step on g narrows the bracket; the fill is piecewise (a lane more or less
    # for someone), so then plain bisection, to half a second.
    first = True
    while hi - lo > 0.5:
        if first and g_lo > 0 > g_hi:
            t = hi - g_hi * (hi - lo) / (g_hi - g_lo)
            t = min(max(t, lo + 0.05 * (hi - lo)), hi - 0.05 * (hi - lo))
        else:
            t = 0.5 * (lo + hi)
        first = False
        res, g = run(t)
        feasible = res[2] <= tol_area
        if feasible:
            if t < best_t:
                best, best_t = res, t
            if -g < 0.25 * rate.sum():
                break  # less than a quarter second of idle capacity: balanced
            hi, res_hi, g_hi = t, res, g
        else:
            lo, g_lo = t, g
    if best is None:
        best, best_t = res_hi, hi
    pieces, t_end, _ = best
    return pieces, t_end, best_t


_HINT_MARGIN_S = 3.0
"""Half width of the bracket a ``balanced_fill`` hint opens (seconds). In the planner's
balancing passes T lands within it about 40 % of the time (the rest fall back to the full
bracket, one or two fills later); 8 s catches 75 % but bisects longer: the same planning time
over bench/plan_corpus.py's areas."""


def _hinted_bracket(
    run: Any, ideal: float, t_hint: float | None, tol_area: float
) -> tuple[float, float, float, tuple, float] | None:
    """(lo, g(lo), hi, fill at hi, g(hi)) around ``t_hint`` when the fill is infeasible at
    its lower end and feasible at its upper end; None (no hint, or T lies outside)."""
    if t_hint is None or not math.isfinite(t_hint) or t_hint - _HINT_MARGIN_S <= ideal:
        return None
    hi = t_hint + _HINT_MARGIN_S
    res_hi, g_hi = run(hi)
    if res_hi[2] > tol_area:
        return None
    lo = t_hint - _HINT_MARGIN_S
    res_lo, g_lo = run(lo)
    if res_lo[2] <= tol_area:
        return None
    return lo, g_lo, hi, res_hi, g_hi


def split_fixed(
    cells: list[Cell],
    cell_order: list[int],
    vehicles: list[VehicleSpec],
    vehicle_order: list[int],
    starts: list[VehicleStart],
    *,
    mode: str,
    sidelap: float,
    inset_m: float,
) -> list[list[LanePiece]]:
    """The paper's proportional strips: cut the region across the lanes into one strip per
    vehicle, heights ∝ wᵢ ("width") or areas ∝ wᵢ·vᵢ ("capability"), lanes evenly spaced."""
    y_lo = min(cells[c].y_lo for c in cell_order)
    y_hi = max(cells[c].y_hi for c in cell_order)
    if mode == "width":
        share = np.array([vehicles[i].scan_width_m for i in vehicle_order], float)
    else:
        share = np.array([vehicles[i].scan_width_m * vehicles[i].speed_mps for i in vehicle_order])
    share = share / share.sum()
    if mode == "width":
        cuts = y_lo + np.concatenate([[0.0], np.cumsum(share)]) * (y_hi - y_lo)
    else:
        total = sum(cells[c].area_m2 for c in cell_order)
        cuts = [y_lo]
        for frac in np.cumsum(share)[:-1]:
            target = frac * total
            a, b = y_lo, y_hi
            for _ in range(50):
                m = 0.5 * (a + b)
                if sum(cells[c].area_between(y_lo, m) for c in cell_order) < target:
                    a = m
                else:
                    b = m
            cuts.append(0.5 * (a + b))
        cuts.append(y_hi)
        cuts = np.array(cuts)
    out: list[list[LanePiece]] = [[] for _ in vehicles]
    for k, i in enumerate(vehicle_order):
        w = vehicles[i].scan_width_m
        step = w * (1 - sidelap)
        lo, hi = float(cuts[k]), float(cuts[k + 1])
        pos = starts[i].pos
        for ci in cell_order:
            cell = cells[ci]
            a, b = max(lo, cell.y_lo), min(hi, cell.y_hi)
            if b - a <= 1e-6:
                continue
            h = b - a
            count = 1 if h <= w else math.ceil((h - w) / step - 1e-9) + 1
            ys = [0.5 * (a + b)] if count == 1 else list(np.linspace(a + w / 2, b - w / 2, count))
            for j, y in enumerate(ys):
                left, right = cell.chord(y)
                x0, x1 = float(left) + inset_m, float(right) - inset_m
                if x1 < x0:
                    continue
                if abs(pos[0] - x0) > abs(pos[0] - x1):
                    x0, x1 = x1, x0
                band = (a + j * (h / count), a + (j + 1) * (h / count))
                out[i].append(LanePiece(ci, float(y), x0, x1, w, band))
                pos = np.array([x1, y])
    return out
