"""Boustrophedon decomposition: split a polygon into cells that lanes can sweep in one pass.

Everything here is in a *sweep frame*: the local ENU frame rotated so that lanes run along +x
(east after rotation) and are stacked along y. A ``SweepFrame`` converts between the two.
A ``Cell`` is y-monotone — every horizontal line meets it in at most one interval — described
by its left and right boundary chains as piecewise-linear functions x(y), so chords, areas and
lane extents are plain numpy interpolation. Holes, concave notches and no-fly zones only ever
produce more cells, never a lane that crosses them.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import shapely
from shapely import affinity
from shapely.geometry import Polygon
from shapely.geometry.base import BaseGeometry

__all__ = ["Cell", "SweepFrame", "decompose"]

_MIN_CELL_AREA_M2 = 1.0
"""Slivers smaller than this are left to the neighbouring lanes' footprints."""


@dataclass(frozen=True)
class SweepFrame:
    """Rotation of the ENU frame by ``-angle_rad`` about the origin: lanes run along +x."""

    angle_rad: float

    def to_sweep(self, pts: np.ndarray) -> np.ndarray:
        c, s = math.cos(self.angle_rad), math.sin(self.angle_rad)
        pts = np.asarray(pts, dtype=float)
        return pts @ np.array([[c, -s], [s, c]])

    def to_en(self, pts: np.ndarray) -> np.ndarray:
        c, s = math.cos(self.angle_rad), math.sin(self.angle_rad)
        pts = np.asarray(pts, dtype=float)
        return pts @ np.array([[c, s], [-s, c]])

    def geometry_to_sweep(self, geom: BaseGeometry) -> BaseGeometry:
        return affinity.rotate(geom, -self.angle_rad, origin=(0, 0), use_radians=True)

    def geometry_to_en(self, geom: BaseGeometry) -> BaseGeometry:
        return affinity.rotate(geom, self.angle_rad, origin=(0, 0), use_radians=True)


@dataclass(frozen=True, eq=False)
class Cell:
    """A y-monotone piece of the area in the sweep frame (metres).

    ``ys`` is increasing; ``xl[k] <= xr[k]`` are the left and right boundary at ``ys[k]``.
    """

    ys: np.ndarray
    xl: np.ndarray
    xr: np.ndarray

    @cached_property
    def y_lo(self) -> float:
        return float(self.ys[0])

    @cached_property
    def y_hi(self) -> float:
        return float(self.ys[-1])

    def chord(self, y: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Left and right x of the cell at height(s) ``y`` (clamped to the cell's y-range)."""
        return np.interp(y, self.ys, self.xl), np.interp(y, self.ys, self.xr)

    @cached_property
    def edge_chords(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """``chord`` at the bottom and at the top: ((left, right) at y_lo, (left, right) at
        y_hi), metres."""
        bottom, top = self.chord(self.y_lo), self.chord(self.y_hi)
        return (float(bottom[0]), float(bottom[1])), (float(top[0]), float(top[1]))

    @cached_property
    def scratch(self) -> dict:
        """Memo of results that are pure functions of the cell and the key (the allocator's
        lanes by band, ``mission.allocate``); each user bounds its entries. Not part of
        the cell's value."""
        return {}

    @cached_property
    def _chains(self) -> tuple[list[float], list[float], list[float]]:
        return self.ys.tolist(), self.xl.tolist(), self.xr.tolist()

    def chord_at(self, y: float) -> tuple[float, float]:
        """``chord`` for one height, without numpy overhead (the allocator's hot path)."""
        ys, xl, xr = self._chains
        if y <= ys[0]:
            return xl[0], xr[0]
        if y >= ys[-1]:
            return xl[-1], xr[-1]
        k = bisect.bisect_right(ys, y) - 1
        y0, y1 = ys[k], ys[k + 1]
        f = (y - y0) / (y1 - y0) if y1 > y0 else 0.0
        return xl[k] + f * (xl[k + 1] - xl[k]), xr[k] + f * (xr[k + 1] - xr[k])

    def area_between(self, y0: float, y1: float) -> float:
        """Area of the cell between heights y0 < y1, m² (exact for the piecewise-linear chains)."""
        y0, y1 = max(y0, self.y_lo), min(y1, self.y_hi)
        if y1 <= y0:
            return 0.0
        inner = self.ys[(self.ys > y0) & (self.ys < y1)]
        y = np.concatenate([[y0], inner, [y1]])
        left, right = self.chord(y)
        return float(np.trapezoid(right - left, y))

    @cached_property
    def area_m2(self) -> float:
        return self.area_between(self.y_lo, self.y_hi)

    def extent_x(self, y0: float, y1: float) -> tuple[float, float]:
        """Smallest left and largest right x of the cell over heights [y0, y1]."""
        y0, y1 = max(y0, self.y_lo), min(y1, self.y_hi)
        inner = self.ys[(self.ys > y0) & (self.ys < y1)]
        y = np.concatenate([[y0], inner, [y1]])
        left, right = self.chord(y)
        return float(left.min()), float(right.max())

    def polygon(self) -> Polygon:
        """The cell as a polygon in the sweep frame."""
        return self._polygon

    @cached_property
    def _polygon(self) -> Polygon:
        # computed once: the cell order, footprints and checks all ask for it
        ring = np.vstack(
            [np.column_stack([self.xl, self.ys]), np.column_stack([self.xr, self.ys])[::-1]]
        )
        return Polygon(ring).buffer(0)

    @property
    def centroid(self) -> np.ndarray:
        mid = 0.5 * (self.y_lo + self.y_hi)
        left, right = self.chord(mid)
        return np.array([0.5 * (float(left) + float(right)), mid])


def _intervals(line_hits: BaseGeometry) -> list[tuple[float, float]]:
    """Sorted x-intervals of the intersection of a horizontal line with the region."""
    out = []
    for g in shapely.get_parts(line_hits):
        if g.is_empty or g.geom_type not in ("LineString", "LinearRing"):
            continue
        xs = shapely.get_coordinates(g)[:, 0]
        if xs.max() - xs.min() > 1e-9:
            out.append((float(xs.min()), float(xs.max())))
    out.sort()
    return out


def _slab_heights(y0: float, y1: float) -> tuple[float, float, float, float]:
    """The three heights a slab's chords are measured at (just inside its bottom, its
    middle, just inside its top) and the extrapolation factor to its edges."""
    h = y1 - y0
    d = min(0.1, 0.25 * h)
    f = d / (h - 2 * d) if h > 2 * d else 0.0
    return y0 + d, 0.5 * (y0 + y1), y1 - d, f


def _slab_trapezoids(
    region: BaseGeometry, y0: float, y1: float, minx: float, maxx: float
) -> list[tuple[float, float, float, float]]:
    """Trapezoids (xlb, xrb, xlt, xrt) of the region between heights y0 < y1 with no vertex
    strictly inside, by line intersections (``_trapezoids`` tells how)."""
    *ys, f = _slab_heights(y0, y1)
    lines = shapely.linestrings([[(minx - 1, y), (maxx + 1, y)] for y in ys])
    low, mid, high = (_intervals(g) for g in shapely.intersection(region, lines))
    return _trapezoids(low, mid, high, f)


def _trapezoids(
    low: list[tuple[float, float]],
    mid: list[tuple[float, float]],
    high: list[tuple[float, float]],
    f: float,
) -> list[tuple[float, float, float, float]]:
    """A slab's trapezoids (xlb, xrb, xlt, xrt) from its chords (sorted x-intervals) just
    inside its bottom, at its middle and just inside its top: one per interval of the
    mid-height chord. Chords are measured just inside the slab and extrapolated to its edges
    (by ``f`` times their change), so vertices merged into a neighbouring height (closer
    than ``min_height_m``) or pinch points on the slab's edges do no harm."""
    out = []
    if not (len(low) == len(mid) == len(high)):
        # A vertex closer to the slab's edge than d: match each mid chord to the chords
        # nearest to it (no vertex lies inside the slab, so chords move continuously).
        def nearest(ivs: list[tuple[float, float]], c: float) -> tuple[float, float] | None:
            return min(ivs, key=lambda iv: abs(0.5 * (iv[0] + iv[1]) - c)) if ivs else None

        pairs = [(nearest(low, 0.5 * (m0 + m1)), nearest(high, 0.5 * (m0 + m1))) for m0, m1 in mid]
    else:
        pairs = list(zip(low, high, strict=True))
    for lo, hi in pairs:
        if lo is None or hi is None:
            continue
        b0, b1 = lo
        t0, t1 = hi
        out.append((b0 - (t0 - b0) * f, b1 - (t1 - b1) * f, t0 + (t0 - b0) * f, t1 + (t1 - b1) * f))
    return out


def _chords(region: BaseGeometry, heights: np.ndarray) -> list[list[tuple[float, float]]] | None:
    """Sorted x-intervals of the region's chord at each of ``heights`` (increasing, none at a
    vertex's height), from the edges crossing each height (even-odd rule, half-open in y so
    that a ring passing through a height counts once), vectorised over all heights. None
    when some height has an odd number of crossings (an invalid region): the caller then
    intersects lines instead."""
    rings = shapely.get_rings(shapely.get_parts(region))
    coords, ring = shapely.get_coordinates(rings, return_index=True)
    same = ring[1:] == ring[:-1]
    a, b = coords[:-1][same], coords[1:][same]
    lo = np.minimum(a[:, 1], b[:, 1])
    hi = np.maximum(a[:, 1], b[:, 1])
    first = np.searchsorted(heights, lo, side="left")
    count = np.searchsorted(heights, hi, side="left") - first
    count = np.maximum(count, 0)
    total = int(count.sum())
    out: list[list[tuple[float, float]]] = [[] for _ in heights]
    if total == 0:
        return out
    edge = np.repeat(np.arange(len(a)), count)
    offset = np.arange(total) - np.repeat(np.cumsum(count) - count, count)
    which = first[edge] + offset
    y = heights[which]
    ax, ay, bx, by = a[edge, 0], a[edge, 1], b[edge, 0], b[edge, 1]
    x = ax + (y - ay) * (bx - ax) / (by - ay)
    if np.any(np.bincount(which, minlength=len(heights)) % 2):
        return None
    order = np.lexsort((x, which))
    which, x = which[order], x[order]
    x0, x1, at = x[0::2], x[1::2], which[0::2]
    ok = x1 - x0 > 1e-9
    for k, x_l, x_r in zip(at[ok].tolist(), x0[ok].tolist(), x1[ok].tolist(), strict=True):
        out[k].append((x_l, x_r))
    return out


def decompose(
    region_sweep: BaseGeometry, min_height_m: float = 1e-6, *, vectorised: bool = False
) -> list[Cell]:
    """Boustrophedon cells of ``region_sweep`` (a (multi)polygon already in the sweep frame).

    Slabs between consecutive vertex heights are cut out, each connected piece of a slab is a
    trapezoid, and vertically adjacent trapezoids that meet one-to-one are chained into cells.
    Slabs thinner than ``min_height_m`` are merged into their neighbours' heights.

    ``vectorised``: measure every slab's chords at once from the edges crossing each height
    (several times faster on regions with many vertices, e.g. remaining work with holes)
    instead of intersecting lines one slab at a time. The chords agree to about 1e-9 m, not
    bit for bit: the planner, whose optimisation can amplify such differences into other
    plans, keeps the line intersections so that plans stay reproducible.
    """
    if region_sweep.is_empty:
        return []
    coords = shapely.get_coordinates(region_sweep)
    ys = np.unique(np.round(coords[:, 1], 6))
    # Drop critical heights closer than min_height_m to the previous one.
    keep = [ys[0]]
    for y in ys[1:]:
        if y - keep[-1] >= min_height_m:
            keep.append(y)
    if keep[-1] != ys[-1]:
        keep[-1] = ys[-1]
    ys = np.array(keep)
    if len(ys) < 2:
        return []
    slabs = np.array([_slab_heights(float(ys[k]), float(ys[k + 1])) for k in range(len(ys) - 1)])
    chords = _chords(region_sweep, slabs[:, :3].ravel()) if vectorised else None
    if chords is not None:
        traps = [
            _trapezoids(chords[3 * k], chords[3 * k + 1], chords[3 * k + 2], float(slabs[k, 3]))
            for k in range(len(ys) - 1)
        ]
    else:
        minx, _, maxx, _ = region_sweep.bounds
        shapely.prepare(region_sweep)
        traps = [
            _slab_trapezoids(region_sweep, float(ys[k]), float(ys[k + 1]), minx, maxx)
            for k in range(len(ys) - 1)
        ]

    def overlaps(a: tuple, b: tuple) -> bool:
        # a below b: a's top interval against b's bottom interval.
        return min(a[3], b[1]) - max(a[2], b[0]) > 1e-6

    cells: list[Cell] = []
    # open_chain[j] = (list of (k, trap)) for trapezoid j of the previous slab.
    open_chains: list[list[tuple[int, tuple]]] = []
    prev: list[tuple] = []
    for k, tk in enumerate(traps):
        links_up = [[j for j, b in enumerate(tk) if overlaps(a, b)] for a in prev]
        links_down = [[i for i, a in enumerate(prev) if overlaps(a, b)] for b in tk]
        new_chains: list[list[tuple[int, tuple]]] = []
        continued = set()
        for j, b in enumerate(tk):
            down = links_down[j]
            if len(down) == 1 and links_up[down[0]] == [j] and _same_interval(prev[down[0]], b):
                chain = open_chains[down[0]]
                chain.append((k, b))
                continued.add(down[0])
                new_chains.append(chain)
            else:
                new_chains.append([(k, b)])
        for i, chain in enumerate(open_chains):
            if i not in continued:
                cells.append(_chain_to_cell(chain, ys))
        open_chains = new_chains
        prev = tk
    for chain in open_chains:
        cells.append(_chain_to_cell(chain, ys))
    return [c for c in cells if c.area_m2 > _MIN_CELL_AREA_M2]


def _same_interval(a: tuple, b: tuple) -> bool:
    """Does the top of trapezoid a coincide with the bottom of b (no horizontal step)?"""
    return abs(a[2] - b[0]) < 1e-4 and abs(a[3] - b[1]) < 1e-4


def _chain_to_cell(chain: list[tuple[int, tuple]], ys: np.ndarray) -> Cell:
    yv, xl, xr = [], [], []
    for n, (k, (xlb, xrb, xlt, xrt)) in enumerate(chain):
        if n == 0:
            yv.append(ys[k])
            xl.append(xlb)
            xr.append(xrb)
        yv.append(ys[k + 1])
        xl.append(xlt)
        xr.append(xrt)
    left = np.array(xl)
    return Cell(np.array(yv), left, np.maximum(np.array(xr), left))
