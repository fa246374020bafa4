"""Subregions of the scan zone P: the paper's KMeans clusters, made a true partition.

1. A regular grid over P's bounding box, keeping the points inside P (ENU metres).
2. KMeans (scikit-learn, seeded) on those points into K clusters.
3. The paper's subregions are hull(clusterᵢ) ∩ P. Hulls of neighbouring clusters can overlap
   and leave slivers of P uncovered between them, so (beyond the paper) each subregion is
   grown to P ∩ Voronoi cell of its cluster centre: for converged KMeans every cluster lies in
   its centre's Voronoi cell, so the cell contains the paper's hull ∩ P, and the cells
   partition the plane — no two subregions overlap and their union is P. A piece of a cell
   cut off by a concave part of P is handed to the neighbour it shares the longest border with.
"""

from __future__ import annotations

import math

import numpy as np
import shapely
from shapely.geometry import MultiPoint, MultiPolygon, Polygon
from shapely.geometry.base import BaseGeometry
from shapely.ops import unary_union
from threadpoolctl import threadpool_limits

__all__ = ["exact_partition", "grid_points", "kmeans_subregions"]

_GRID_M = 1e-6
"""Precision grid (metres) of the partition overlays."""


def grid_points(scan_en: BaseGeometry, step_m: float) -> np.ndarray:
    """Centres of a regular grid of step ``step_m`` metres that fall inside P, shape (N, 2)."""
    minx, miny, maxx, maxy = scan_en.bounds
    xs = np.arange(minx + step_m / 2, maxx, step_m)
    ys = np.arange(miny + step_m / 2, maxy, step_m)
    gx, gy = np.meshgrid(xs, ys)
    mask = shapely.contains_xy(scan_en, gx, gy)
    return np.column_stack([gx[mask], gy[mask]])


def _polygons(geom: BaseGeometry) -> list[Polygon]:
    """Every polygon (of positive area) in ``geom``, collections and multi-parts flattened."""
    out: list[Polygon] = []
    stack = [geom]
    while stack:
        g = stack.pop()
        if isinstance(g, Polygon):
            if g.area > 1e-6:
                out.append(g)
        elif hasattr(g, "geoms"):
            stack.extend(g.geoms)
    return out[::-1]


def _areal(geom: BaseGeometry, grid: float | None = None) -> MultiPolygon:
    """The polygonal part of an overlay result (slivers collapse to lines and points), on the
    precision grid when given."""
    if grid is not None:
        geom = shapely.set_precision(geom, grid)
    return MultiPolygon(_polygons(geom))


def _absorb(main: list[list[Polygon]], strays: list[Polygon]) -> list[BaseGeometry]:
    """Give each stray piece to the part it shares the longest border with (else the nearest)
    and return one geometry per part."""
    for s in strays:
        best, best_len = None, 0.0
        for i, parts in enumerate(main):
            if not parts:
                continue
            shared = s.boundary.intersection(unary_union(parts).boundary).length
            if shared > best_len:
                best, best_len = i, shared
        if best is None:
            best = int(np.argmin([s.distance(unary_union(p)) if p else math.inf for p in main]))
        main[best].append(s)
    regions = []
    for parts in main:
        geom = unary_union(parts) if parts else Polygon()
        if isinstance(geom, MultiPolygon) and len(geom.geoms) == 1:
            geom = geom.geoms[0]
        regions.append(geom)
    return regions


def exact_partition(scan_en: BaseGeometry, claims: list[BaseGeometry]) -> list[BaseGeometry]:
    """Turn overlapping claims on P (e.g. vehicles' footprints) into a partition of P.

    Overlaps go to the earlier claim; parts of P nobody claimed go to the neighbour they share
    the longest border with. Empty claims stay empty.
    """
    # Overlays on a 1 µm grid: footprints built from many boxes otherwise trip GEOS'
    # robustness limits ("side location conflict") on near-coincident edges.
    grid = _GRID_M
    scan = _areal(scan_en, grid)
    taken: BaseGeometry = Polygon()
    main: list[list[Polygon]] = []
    for claim in claims:
        if claim.is_empty:
            main.append([])
            continue
        mine = _areal(shapely.intersection(_areal(claim, grid), scan, grid_size=grid))
        mine = _areal(shapely.difference(mine, taken, grid_size=grid))
        main.append(_polygons(mine))
        if not mine.is_empty:
            taken = _areal(shapely.union(taken, mine, grid_size=grid))
    strays = _polygons(_areal(shapely.difference(scan, taken, grid_size=grid)))
    return _absorb(main, strays)


def kmeans_subregions(
    scan_en: BaseGeometry, k: int, *, seed: int = 0, grid_step_m: float | None = None
) -> tuple[list[BaseGeometry], list[BaseGeometry], np.ndarray]:
    """Partition P into ``k`` subregions.

    Returns (partition pieces, the paper's hull ∩ P per cluster, cluster centres (k, 2)).
    """
    area = scan_en.area
    step = grid_step_m or max(math.sqrt(area / 4000.0), 1.0)
    pts = grid_points(scan_en, step)
    while len(pts) < 4 * k:
        step /= 2
        pts = grid_points(scan_en, step)
    k = min(k, len(pts))
    # One OpenMP thread: a few thousand points cluster in ~0.1 s alone, while the default
    # thread team spins for seconds when the cores are busy (and one thread makes the
    # floating-point reduction order, hence the result, reproducible).
    # scikit-learn takes seconds to import (it loads most of scipy): only a plan that
    # clusters pays for it, not every command that checks its input first
    from sklearn.cluster import KMeans

    with threadpool_limits(limits=1, user_api="openmp"):
        km = KMeans(n_clusters=k, n_init=4 if k <= 10 else 2, random_state=seed).fit(pts)
    centres = km.cluster_centers_
    hulls = [MultiPoint(pts[km.labels_ == i]).convex_hull.intersection(scan_en) for i in range(k)]
    envelope = scan_en.envelope.buffer(max(scan_en.length, 1.0))
    cells = shapely.voronoi_polygons(MultiPoint(centres), extend_to=envelope, ordered=True)
    pieces = [shapely.intersection(c, scan_en) for c in shapely.get_parts(cells)]
    # Hand detached fragments to the neighbour they share most border with.
    main: list[list[Polygon]] = []
    strays: list[Polygon] = []
    for geom in pieces:
        parts = sorted(_polygons(geom), key=lambda p: p.area, reverse=True)
        main.append(parts[:1])
        strays.extend(parts[1:])
    regions = _absorb(main, strays)
    keep = [i for i, g in enumerate(regions) if not g.is_empty and g.area > 1e-6]
    return [regions[i] for i in keep], [hulls[i] for i in keep], centres[keep]
