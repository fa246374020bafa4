"""Transit legs that stay inside an allowed region and/or out of forbidden zones.

Shortest paths in the plane by a visibility graph (ENU metres): the nodes are the vertices of
the region's rings (and of the forbidden zones, pushed outward by a clearance), two nodes are
joined when the straight segment between them is admissible, all-pairs distances are computed
once per ``FreeSpace`` and each query only tests its two end points against the nodes.
"""

from __future__ import annotations

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from mission.errors import PlanError

__all__ = ["FreeSpace"]

_TOLERANCE_M = 1e-3
"""Numerical slack: a segment that leaves the allowed region by less than this still counts."""


def _ring_vertices(geom: BaseGeometry) -> np.ndarray:
    """All distinct ring vertices of a (multi)polygon, shape (N, 2)."""
    if geom is None or geom.is_empty:
        return np.empty((0, 2))
    rings = shapely.get_rings(shapely.get_parts(geom))
    coords = np.vstack([shapely.get_coordinates(r)[:-1] for r in rings])
    return np.unique(np.round(coords, 6), axis=0)


class FreeSpace:
    """Where a vehicle may fly: inside ``allowed`` (if given) and never through ``forbidden``.

    ``clearance_m`` is how far around forbidden zones the detour keeps (metres).
    """

    def __init__(
        self,
        allowed: BaseGeometry | None = None,
        forbidden: BaseGeometry | None = None,
        *,
        clearance_m: float = 2.0,
    ) -> None:
        self._allowed = None
        self._forbidden = None
        nodes = []
        if allowed is not None and not allowed.is_empty:
            self._allowed = allowed.buffer(_TOLERANCE_M, join_style="mitre")
            shapely.prepare(self._allowed)
            nodes.append(_ring_vertices(allowed))
        if forbidden is not None and not forbidden.is_empty:
            # Touching the boundary of a forbidden zone is not entering it.
            self._forbidden = forbidden.buffer(-_TOLERANCE_M)
            shapely.prepare(self._forbidden)
            outside = _ring_vertices(forbidden.buffer(clearance_m, join_style="mitre"))
            nodes.append(outside[self._points_ok(outside)])
        self._nodes = np.vstack(nodes) if nodes else np.empty((0, 2))
        self._dist: np.ndarray | None = None
        self._pred: np.ndarray | None = None

    # -- admissibility -------------------------------------------------------------------
    def _points_ok(self, pts: np.ndarray) -> np.ndarray:
        ok = np.ones(len(pts), dtype=bool)
        if self._allowed is not None:
            ok &= shapely.contains_xy(self._allowed, pts[:, 0], pts[:, 1])
        if self._forbidden is not None:
            ok &= ~shapely.contains_xy(self._forbidden, pts[:, 0], pts[:, 1])
        return ok

    def segments_ok(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Vectorised: is each straight segment a[i] → b[i] admissible? (arrays (M, 2))."""
        a = np.atleast_2d(a)
        b = np.atleast_2d(b)
        if len(a) == 0:
            return np.zeros(0, dtype=bool)
        segs = shapely.linestrings(np.stack([a, b], axis=1))
        ok = np.ones(len(a), dtype=bool)
        if self._allowed is not None:
            ok &= shapely.covers(self._allowed, segs)
        if self._forbidden is not None:
            ok &= ~shapely.intersects(self._forbidden, segs)
        return ok

    def segment_ok(self, a: np.ndarray, b: np.ndarray) -> bool:
        return bool(self.segments_ok(np.asarray(a, float)[None], np.asarray(b, float)[None])[0])

    # -- graph -------------------------------------------------------------------------------
    def _graph(self) -> tuple[np.ndarray, np.ndarray]:
        if self._dist is None:
            n = len(self._nodes)
            if n == 0:
                self._dist = np.zeros((0, 0))
                self._pred = np.zeros((0, 0), dtype=int)
            else:
                from scipy.sparse import csr_matrix  # only with obstacles: a slow import
                from scipy.sparse.csgraph import shortest_path

                i, j = np.triu_indices(n, k=1)
                ok = self.segments_ok(self._nodes[i], self._nodes[j])
                i, j = i[ok], j[ok]
                w = np.linalg.norm(self._nodes[i] - self._nodes[j], axis=1)
                m = csr_matrix((np.r_[w, w], (np.r_[i, j], np.r_[j, i])), shape=(n, n))
                self._dist, self._pred = shortest_path(m, directed=False, return_predecessors=True)
        return self._dist, self._pred  # type: ignore[return-value]

    def path(self, start: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """Shortest admissible polyline from ``start`` to ``goal`` (ENU metres), shape (K, 2).

        Raises PlanError when no admissible path exists (the goal is walled off).
        """
        start = np.asarray(start, dtype=float)
        goal = np.asarray(goal, dtype=float)
        if self.segment_ok(start, goal):
            return np.array([start, goal])
        dist, pred = self._graph()
        n = len(self._nodes)
        if n == 0:
            raise PlanError(
                f"no admissible transit from ({start[0]:.0f}, {start[1]:.0f}) m to "
                f"({goal[0]:.0f}, {goal[1]:.0f}) m; check the area and no-fly zones"
            )
        s_ok = self.segments_ok(np.repeat(start[None], n, axis=0), self._nodes)
        g_ok = self.segments_ok(self._nodes, np.repeat(goal[None], n, axis=0))
        ds = np.where(s_ok, np.linalg.norm(self._nodes - start, axis=1), np.inf)
        dg = np.where(g_ok, np.linalg.norm(self._nodes - goal, axis=1), np.inf)
        total = ds[:, None] + dist + dg[None, :]
        k = int(np.argmin(total))
        i, j = divmod(k, n)
        if not np.isfinite(total[i, j]):
            raise PlanError(
                f"no admissible transit from ({start[0]:.0f}, {start[1]:.0f}) m to "
                f"({goal[0]:.0f}, {goal[1]:.0f}) m: it is walled off by the area boundary or "
                "no-fly zones; check that the area is connected"
            )
        chain = [j]
        while chain[-1] != i:
            chain.append(int(pred[i, chain[-1]]))
        chain.reverse()
        return np.vstack([start, self._nodes[chain], goal])

    def distance(self, start: np.ndarray, goal: np.ndarray) -> float:
        """Length of ``path(start, goal)`` in metres."""
        p = self.path(start, goal)
        return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())
