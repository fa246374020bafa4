"""Visiting order of subregions: greedy nearest neighbour from the entry point, then 2-opt.

The tour is closed (entry → every subregion once → entry), distances are Euclidean between
subregion centroids in local ENU metres, as in the paper; 2-opt reverses sub-sequences while
that shortens the tour and never makes it longer than the greedy one.
"""

from __future__ import annotations

import numpy as np

from mission.model import TourReport

__all__ = ["plan_tour", "tour_length"]


def tour_length(points: np.ndarray, start: np.ndarray, order: list[int]) -> float:
    """Length in metres of the closed tour start → points[order] → start."""
    path = np.vstack([start, points[order], start]) if order else np.vstack([start, start])
    return float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())


def _greedy(points: np.ndarray, start: np.ndarray) -> list[int]:
    left = list(range(len(points)))
    pos = start
    order = []
    while left:
        d = np.linalg.norm(points[left] - pos, axis=1)
        k = left.pop(int(np.argmin(d)))
        order.append(k)
        pos = points[k]
    return order


def _two_opt(points: np.ndarray, start: np.ndarray, order: list[int]) -> list[int]:
    best = list(order)
    seq = np.vstack([start, points[best], start])
    improved = True
    while improved:
        improved = False
        n = len(best)
        for i in range(1, n):
            for j in range(i + 1, n + 1):
                # Reverse seq[i:j+1]: edges (i-1,i) and (j,j+1) become (i-1,j) and (i,j+1).
                a, b, c, d = seq[i - 1], seq[i], seq[j], seq[j + 1]
                delta = (
                    np.linalg.norm(a - c) + np.linalg.norm(b - d)
                    - np.linalg.norm(a - b) - np.linalg.norm(c - d)
                )  # fmt: skip
                if delta < -1e-9:
                    best[i - 1 : j] = best[i - 1 : j][::-1]
                    seq = np.vstack([start, points[best], start])
                    improved = True
    return best


def plan_tour(centroids_en: np.ndarray, start_en: np.ndarray) -> TourReport:
    """Greedy nearest-neighbour tour from ``start_en`` and its 2-opt improvement."""
    pts = np.asarray(centroids_en, dtype=float).reshape(-1, 2)
    start = np.asarray(start_en, dtype=float)
    greedy = _greedy(pts, start)
    improved = _two_opt(pts, start, greedy)
    return TourReport(
        greedy_order=tuple(greedy),
        greedy_length_m=tour_length(pts, start, greedy),
        improved_order=tuple(improved),
        improved_length_m=tour_length(pts, start, improved),
    )
