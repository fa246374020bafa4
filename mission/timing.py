"""Predicted flight time and energy of a route, and the physical lower bound of a mission.

Kinematic model of a multirotor flying a waypoint route (the same model the simulators use):
horizontal speed is capped at each segment's cruise speed ``v`` (m/s: the scan speed on lanes
and connectors, the vehicle's maximum speed on transits) and changes at most at
``a`` (m/s², ``accel_mps2``). At an interior waypoint the vehicle turns on an arc that cuts the
corner by at most ``corner_tolerance_m`` (its acceptance radius), so it passes the corner at
``sqrt(a · R)`` where R is that arc's radius (a U-turn stops; a straight-through waypoint is not
slowed). The route starts and ends at rest. Take-off is a vertical climb to the mission altitude
at ``climb_rate_mps`` before the horizontal route; landing the same descent after it.
Energy = ``cruise_power_w`` × flight time (a first-order model; hover ≈ cruise for multirotors).
"""

from __future__ import annotations

import numpy as np
from shapely.geometry.base import BaseGeometry

from mission.recipes import VehicleSpec

__all__ = [
    "corner_speeds",
    "lower_bound_time",
    "segment_times",
    "vertical_time",
]


def vertical_time(altitude_m: float, vehicle: VehicleSpec) -> float:
    """Seconds to climb (or descend) ``altitude_m`` from rest to rest."""
    c = vehicle.climb_rate_mps
    a = vehicle.accel_mps2
    if altitude_m <= c * c / a:
        return 2.0 * float(np.sqrt(max(altitude_m, 0.0) / a))
    return altitude_m / c + c / a


def _cruise(points: np.ndarray, vehicle: VehicleSpec, speeds: np.ndarray | None) -> np.ndarray:
    if speeds is None:
        return np.full(max(len(points) - 1, 0), vehicle.speed_mps)
    return np.asarray(speeds, dtype=float)


def corner_speeds(
    points: np.ndarray, vehicle: VehicleSpec, speeds: np.ndarray | None = None
) -> np.ndarray:
    """Speed (m/s) at each point of the polyline ``points`` (N, 2): 0 at both ends.

    ``speeds`` are the segments' cruise speeds (default: the vehicle's scan speed)."""
    n = len(points)
    u = np.zeros(n)
    if n < 3:
        return u
    cruise = _cruise(points, vehicle, speeds)
    v = np.minimum(cruise[:-1], cruise[1:])
    a, d = vehicle.accel_mps2, max(vehicle.corner_tolerance_m, 1e-3)
    seg = np.diff(points, axis=0)
    length = np.linalg.norm(seg, axis=1)
    din = seg[:-1] / np.maximum(length[:-1, None], 1e-12)
    dout = seg[1:] / np.maximum(length[1:, None], 1e-12)
    cos_turn = np.clip((din * dout).sum(axis=1), -1.0, 1.0)
    turn = np.arccos(cos_turn)  # 0 = straight on, pi = U-turn
    half_interior = (np.pi - turn) / 2.0
    s = np.sin(half_interior)
    with np.errstate(divide="ignore", invalid="ignore"):
        radius = np.where(s < 1.0 - 1e-9, d * s / (1.0 - s), np.inf)
        # The arc's tangent points must fit on half of each adjacent segment.
        fit = 0.5 * np.minimum(length[:-1], length[1:]) * np.tan(half_interior)
    radius = np.minimum(radius, fit)
    u[1:-1] = np.minimum(v, np.sqrt(a * np.maximum(radius, 0.0)))
    u[1:-1] = np.where(turn < 1e-6, v, u[1:-1])
    # Speeds reachable with the acceleration limit along each segment, both ways.
    for k in range(1, n):
        u[k] = min(u[k], np.sqrt(u[k - 1] ** 2 + 2 * a * length[k - 1]))
    for k in range(n - 2, -1, -1):
        u[k] = min(u[k], np.sqrt(u[k + 1] ** 2 + 2 * a * length[k]))
    return u


def segment_times(
    points: np.ndarray, vehicle: VehicleSpec, speeds: np.ndarray | None = None
) -> np.ndarray:
    """Seconds to fly each segment of ``points`` (N, 2) → array (N-1,), trapezoidal profile;
    ``speeds`` are the segments' cruise speeds (default: the vehicle's scan speed)."""
    if len(points) < 2:
        return np.zeros(0)
    u = corner_speeds(points, vehicle, speeds)
    v, a = _cruise(points, vehicle, speeds), vehicle.accel_mps2
    length = np.linalg.norm(np.diff(points, axis=0), axis=1)
    u0, u1 = u[:-1], u[1:]
    peak = np.minimum(v, np.sqrt(np.maximum((2 * a * length + u0**2 + u1**2) / 2.0, 0.0)))
    peak = np.maximum(peak, np.maximum(u0, u1))
    accel_d = (peak**2 - u0**2) / (2 * a)
    decel_d = (peak**2 - u1**2) / (2 * a)
    cruise_d = np.maximum(length - accel_d - decel_d, 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (peak - u0) / a + (peak - u1) / a + np.where(peak > 0, cruise_d / peak, 0.0)
    return np.where(length > 0, t, 0.0)


def lower_bound_time(
    scan_en: BaseGeometry,
    home_en: tuple[float, float],
    vehicles: tuple[VehicleSpec, ...],
    altitude_m: float,
) -> float:
    """Physical lower bound of the scanning time (seconds).

    The larger of (a) A / Σ(wᵢ·vᵢ,max) plus the unavoidable flight from the entry point to the
    area — the fastest vehicle reaching the nearest point of the area, at least its climb — and
    (b) the time for the fastest vehicle to reach the farthest point of the area. wᵢ is the scan
    width, vᵢ,max the fastest scan speed the recipe allows (``max_scan_speed_mps``); flights
    that scan nothing (a and b's travel) count at the vehicle's top speed (``max_speed_mps``),
    as the planner flies transits. The climb is to each vehicle's own altitude layer
    (``altitude_m`` for a vehicle without one).
    """
    from shapely.geometry import Point

    home = Point(home_en)
    capacity = sum(v.scan_width_m * v.max_scan_speed_mps for v in vehicles)
    vmax = max(max(v.max_speed_mps, v.max_scan_speed_mps) for v in vehicles)
    climb = min(v.altitude_or(altitude_m) / v.climb_rate_mps for v in vehicles)  # own layer
    near = scan_en.distance(home)
    coords = np.vstack(
        [np.asarray(g.exterior.coords) for g in getattr(scan_en, "geoms", [scan_en])]
    )
    far = float(np.max(np.linalg.norm(coords - np.asarray(home_en), axis=1)))
    t_entry = max(near / vmax, climb)
    t_far = max(far / vmax, climb)
    return max(scan_en.area / capacity + t_entry, t_far)
