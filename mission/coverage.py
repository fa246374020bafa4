"""Rasterised evaluation of routes over the scan zone P: pass counts and time to coverage.

A square grid (cell size ≤ the smallest scan width / 4, metres) covers P's bounds; a cell is in
P when its centre is. Every scanning segment of every route sweeps a rectangle as wide as its
vehicle's scan width (a line sensor across the track), and where the track turns between two
scanning segments, the wedge the footprint sweeps on the outside of the turn (a flown track is
many short segments: without the wedges every bend left a gap); one straight run of scanning
segments is one pass, and a cell counts each pass that sweeps it. The earliest time a cell is
swept gives the coverage curve, hence the time to reach the target coverage. Vectorised per
segment over the cells of its bounding box; no per-cell Python loops.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from mission.model import CoverageReport, Route

__all__ = ["evaluate_coverage", "grid_for", "mark_swept", "unseen_area_along"]

MAX_CELLS = 6_000_000
"""Upper bound on grid cells (memory/time guard); the cell grows if the area needs more."""

_STRAIGHT_COS = math.cos(math.radians(5.0))


def grid_for(
    scan_en: BaseGeometry, min_width_m: float, cell_m: float | None = None
) -> tuple[float, float, float, np.ndarray]:
    """(cell_m, x0_m, y0_m, inside mask (rows, cols)) of the evaluation grid over P."""
    minx, miny, maxx, maxy = scan_en.bounds
    cell = cell_m or min_width_m / 4.0
    while ((maxx - minx) / cell + 1) * ((maxy - miny) / cell + 1) > MAX_CELLS:
        cell *= 1.25
    cols = max(1, math.ceil((maxx - minx) / cell))
    rows = max(1, math.ceil((maxy - miny) / cell))
    xs = minx + (np.arange(cols) + 0.5) * cell
    ys = miny + (np.arange(rows) + 0.5) * cell
    gx, gy = np.meshgrid(xs, ys)
    shapely.prepare(scan_en)
    inside = shapely.contains_xy(scan_en, gx, gy)
    return cell, minx, miny, inside


def _passes(route: Route) -> list[list[int]]:
    """Split a route's scanning segments into straight passes (lists of segment indices)."""
    out: list[list[int]] = []
    pts = route.points_en
    run: list[int] = []

    def flush() -> None:
        if run:
            out.append(list(run))
            run.clear()

    for i in range(route.segment_count):
        if not route.scanning[i]:
            flush()
            continue
        if run:
            d0 = pts[i] - pts[i - 1]
            d1 = pts[i + 1] - pts[i]
            n0, n1 = np.linalg.norm(d0), np.linalg.norm(d1)
            if n0 > 0 and n1 > 0 and float(d0 @ d1) / (n0 * n1) < _STRAIGHT_COS:
                flush()
        run.append(i)
    flush()
    return out


_Box = tuple[tuple[int, int, int, int], np.ndarray, "np.ndarray | float"]


def _cell_box(
    lo: np.ndarray, hi: np.ndarray, cell: float, x0: float, y0: float, rows: int, cols: int
) -> tuple[int, int, int, int] | None:
    """(r0, r1, c0, c1): the grid cells whose centres may lie in the box [lo, hi] (ENU m)."""
    c0 = max(int((lo[0] - x0) / cell), 0)
    c1 = min(int((hi[0] - x0) / cell) + 1, cols)
    r0 = max(int((lo[1] - y0) / cell), 0)
    r1 = min(int((hi[1] - y0) / cell) + 1, rows)
    if c0 >= c1 or r0 >= r1:
        return None
    return r0, r1, c0, c1


def _offsets(box: tuple[int, int, int, int], origin: np.ndarray, cell: float, x0: float, y0: float):
    """Cell centres of ``box`` relative to ``origin`` (ENU m): (dx row vector, dy column)."""
    r0, r1, c0, c1 = box
    cx = x0 + (np.arange(c0, c1) + 0.5) * cell - origin[0]
    cy = y0 + (np.arange(r0, r1) + 0.5) * cell - origin[1]
    return cx[None, :], cy[:, None]


def _segment_cells(
    route: Route, i: int, half: float, cell: float, x0: float, y0: float, rows: int, cols: int
) -> _Box | None:
    """The cells segment ``i`` sweeps: a rectangle ``2 * half`` wide (metres), flat ends; with
    the time (s) each is swept."""
    a, b = route.points_en[i], route.points_en[i + 1]
    seg = b - a
    length = float(np.linalg.norm(seg))
    if length < 1e-9:
        return None
    box = _cell_box(np.minimum(a, b) - half, np.maximum(a, b) + half, cell, x0, y0, rows, cols)
    if box is None:
        return None
    cx, cy = _offsets(box, a, cell, x0, y0)
    u = seg / length
    along = cy * u[1] + cx * u[0]
    perp = cy * u[0] - cx * u[1]
    hit = (along >= 0) & (along <= length) & (np.abs(perp) <= half)
    ts, te = route.t_start_s[i], route.t_end_s[i]
    return box, hit, ts + (te - ts) * np.clip(along / length, 0, 1)


def _joint_cells(
    route: Route, i: int, half: float, cell: float, x0: float, y0: float, rows: int, cols: int
) -> _Box | None:
    """The cells a footprint ``2 * half`` wide (metres) sweeps while the track turns from
    segment ``i`` into segment ``i + 1``: the wedge on the outside of the turn, which neither
    segment's rectangle holds (cells within ``half`` of the joint, past the end of one and
    before the start of the other). Empty where the track runs straight; swept at the time
    the vehicle is at the joint."""
    a, p, b = route.points_en[i], route.points_en[i + 1], route.points_en[i + 2]
    d0, d1 = p - a, b - p
    n0, n1 = float(np.linalg.norm(d0)), float(np.linalg.norm(d1))
    if n0 < 1e-9 or n1 < 1e-9 or float(d0 @ d1) >= n0 * n1 * (1.0 - 1e-12):
        return None
    box = _cell_box(p - half, p + half, cell, x0, y0, rows, cols)
    if box is None:
        return None
    cx, cy = _offsets(box, p, cell, x0, y0)
    past_incoming = cx * d0[0] + cy * d0[1] > 0
    before_outgoing = cx * d1[0] + cy * d1[1] < 0
    hit = past_incoming & before_outgoing & (cx * cx + cy * cy <= half * half)
    return box, hit, float(route.t_end_s[i])


def mark_swept(
    seen: np.ndarray, cell_m: float, x0_m: float, y0_m: float, route: Route, width_m: float
) -> None:
    """Set the cells of ``seen`` (a ``grid_for`` grid: rows × cols, origin ``x0_m, y0_m``,
    cells ``cell_m`` wide, ENU metres) that ``route``'s scanning segments sweep with a
    footprint ``width_m`` wide, the wedges of its bends included (as ``evaluate_coverage``
    counts them), in place. For coverage measured as a track grows: mark only what is new."""
    rows, cols = seen.shape
    half = width_m / 2.0
    scanning = np.asarray(route.scanning, dtype=bool)
    for i in np.flatnonzero(scanning):
        swept = [_segment_cells(route, int(i), half, cell_m, x0_m, y0_m, rows, cols)]
        if i + 1 < route.segment_count and scanning[i + 1]:
            swept.append(_joint_cells(route, int(i), half, cell_m, x0_m, y0_m, rows, cols))
        for box in swept:
            if box is not None:
                (r0, r1, c0, c1), hit, _ = box
                seen[r0:r1, c0:c1] |= hit


def evaluate_coverage(
    scan_en: BaseGeometry,
    routes: list[tuple[Route, float]],
    *,
    target_coverage: float,
    cell_m: float | None = None,
) -> CoverageReport:
    """Pass counts and coverage metrics of ``routes`` = [(route, scan width m), ...] over P."""
    min_w = min((w for _, w in routes), default=10.0)
    cell, x0, y0, inside = grid_for(scan_en, min_w, cell_m)
    rows, cols = inside.shape
    count = np.zeros((rows, cols), dtype=np.int32)
    first = np.full((rows, cols), np.inf)
    for route, width in routes:
        half = width / 2.0
        scanning = np.asarray(route.scanning, dtype=bool)
        for run in _passes(route):
            # Within one straight pass a cell counts once: accumulate into a pass mask.
            touched = np.zeros((rows, cols), dtype=bool) if len(run) > 1 else None
            for seg_index in run:
                swept = [_segment_cells(route, seg_index, half, cell, x0, y0, rows, cols)]
                if seg_index + 1 < route.segment_count and scanning[seg_index + 1]:
                    swept.append(_joint_cells(route, seg_index, half, cell, x0, y0, rows, cols))
                for box in swept:
                    if box is None:
                        continue
                    (r0, r1, c0, c1), hit, t = box
                    sub = first[r0:r1, c0:c1]
                    np.minimum(sub, np.where(hit, t, np.inf), out=sub)
                    if touched is None:
                        count[r0:r1, c0:c1] += hit
                    else:
                        touched[r0:r1, c0:c1] |= hit
            if touched is not None:
                count += touched
    count = np.where(inside, count, 0)
    first = np.where(inside, first, np.inf)
    n_in = int(inside.sum())
    seen = count > 0
    coverage = float(seen.sum()) / n_in if n_in else 0.0
    overlap = float((count >= 2).sum()) / n_in if n_in else 0.0
    gap = float((inside & ~seen).sum()) * cell * cell
    times = np.sort(first[inside])
    t_target = math.inf
    if n_in and coverage >= target_coverage:
        t_target = float(times[max(math.ceil(target_coverage * n_in) - 1, 0)])
    t_full = float(times[int(seen.sum()) - 1]) if seen.any() else math.inf
    return CoverageReport(
        cell_m=cell,
        x0_m=x0,
        y0_m=y0,
        inside=inside,
        pass_count=count,
        first_seen_s=first,
        coverage=coverage,
        overlap=overlap,
        gap_area_m2=gap,
        target_coverage=target_coverage,
        time_to_target_s=t_target,
        time_to_full_s=t_full,
    )


def unseen_area_along(report: CoverageReport, path_en: np.ndarray, width_m: float) -> float:
    """Area (m²) of P's cells that ``report`` leaves unseen and a scanning pass along the
    polyline ``path_en`` (ENU metres) with footprint ``width_m`` would sweep."""
    path = np.asarray(path_en, dtype=float)
    cell, x0, y0 = report.cell_m, report.x0_m, report.y0_m
    rows, cols = report.inside.shape
    half = width_m / 2.0
    lo = path.min(axis=0) - half
    hi = path.max(axis=0) + half
    c0, c1 = max(int((lo[0] - x0) / cell), 0), min(int((hi[0] - x0) / cell) + 1, cols)
    r0, r1 = max(int((lo[1] - y0) / cell), 0), min(int((hi[1] - y0) / cell) + 1, rows)
    if c0 >= c1 or r0 >= r1:
        return 0.0
    cx = x0 + (np.arange(c0, c1) + 0.5) * cell
    cy = y0 + (np.arange(r0, r1) + 0.5) * cell
    hit = np.zeros((r1 - r0, c1 - c0), dtype=bool)
    for a, b in itertools.pairwise(path):
        seg = b - a
        length = float(np.linalg.norm(seg))
        if length < 1e-9:
            continue
        u = seg / length
        dx, dy = cx[None, :] - a[0], cy[:, None] - a[1]
        along = dy * u[1] + dx * u[0]
        perp = dy * u[0] - dx * u[1]
        hit |= (along >= 0) & (along <= length) & (np.abs(perp) <= half)
    unseen = report.inside[r0:r1, c0:c1] & (report.pass_count[r0:r1, c0:c1] == 0)
    return float((hit & unseen).sum()) * cell * cell
