"""Chemistry in flight, the pure part: when a vehicle needs a correction, and how fast it may go.

Everything here is numpy over the whole fleet at once (no I/O, no asyncio); ``flight_chemistry``
feeds it live telemetry and sends what it decides. Frames and units: local ENU metres of the
plan's area frame (x east, y north, z up = height above home), velocities m/s in the same
axes, times in vehicle seconds.

Where the thresholds come from (``ChemistryConfig``, set by ``mission fly --safety-radius`` and
``--comm-range``, validated here):

- the **safety radius** R (default 20 m) is the horizontal distance two vehicles must keep. It is
  an operator's figure (airframe span, GPS error, the stacks' position-hold accuracy), not a
  recipe property, so it is one number for the fleet;
- **vertical separation**: two vehicles are in conflict only if their heights above home differ
  by less than ``vertical_clearance_m`` (default 2.5 m) now or at their closest approach. Vehicles
  in different altitude layers (the fleet's ``altitude_step_m``, default 3 m) therefore never
  conflict, vehicles in the same layer (``altitude_layers`` 1, or k and k + layers) do, and a
  fleet whose layer step is under the clearance gets no credit for its layers;
- the **communication range** (default 1500 m, a telemetry radio's reach) defines the swarm:
  the ground station at home and the airborne vehicles, linked where two are within range
  (relays count). A vehicle outside the ground station's component is straying. The recipe's
  perception radius R (KP1, 150–250 m in the bundled fleets) is not used for this: the regions
  strategy spreads vehicles further apart than that by design, and pulling them together would
  undo the plan. Straying corrections pull a vehicle that drifted back; a plan whose own
  routes leave the range (``planned_stray_time``) would be fought all the way, so for such a
  plan they are off (the report says so) and the range is a planning problem.

Two vehicles that are both within ``launch_zone_m`` (50 m) of home are never in conflict: they
take off from and land on pads metres apart by design. A pair already moving apart is no
conflict either unless it is closer than R.

Who corrects: in a conflicting pair the vehicle with priority (on a scanning leg over one in
transit, then the earlier in fleet order) keeps flying its mission and the other yields,
starting when their predicted closest approach within ``horizon_s`` (20 s) falls under 1.5 R and
keeping 1.3 R. The priority vehicle corrects only if the gap is about to close below 1.1 R
anyway (the yielder could not keep it). A vehicle that cannot be corrected (taking off,
returning, landing) never yields, so the other one does.

The velocity a correcting vehicle is sent (``choose_velocity``) is, among 50 candidates (its
desired velocity, a stop, 12 headings × 4 speeds), the one closest to what it wants (its
planned leg plus the swarm chemistry) whose predicted track over ``horizon_s`` (reaching the
candidate at the recipe's acceleration, the others flying straight on) keeps the kept gap from
every neighbour of its layer, whose speed is at most the recipe's maximum (Vmax), and whose
positions ``fence_horizon_s`` ahead (and half-way), plus the distance it needs to stop from
that velocity, are inside the plan's geofence less ``fence_margin_m`` and outside every no-fly
zone grown by the same margin (a correction may end at any moment, and the autopilot then
brakes and turns for its next waypoint: a vehicle handed back at 10 m/s toward the fence's edge
breached it, in CI, 12 m short of it). Head-on, right
turns win, so two vehicles pass each other on their left. A vehicle already outside the
allowed region is sent straight back in (``fence_filter``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry
from shapely.ops import nearest_points

__all__ = [
    "ChemistryConfig",
    "ChemistryConfigError",
    "FenceLimits",
    "choose_velocity",
    "closest_approach",
    "fence_filter",
    "limit_speed",
    "path_velocity",
    "planned_stray_time",
    "priority_over",
    "straying",
]

YIELD_TRIGGER = 1.5  # × safety radius: a yielding vehicle starts when the predicted gap is below
YIELD_KEEP = 1.3  # × safety radius: the gap a yielding vehicle keeps
PRIORITY_TRIGGER = 1.1  # × safety radius: the priority vehicle corrects only below this
PRIORITY_KEEP = 1.05
CLEAR = 1.6  # × safety radius: predicted gap (flying the mission again) that ends a correction


class ChemistryConfigError(ValueError):
    """An out-of-range chemistry setting (one line naming the option)."""


@dataclass(frozen=True)
class ChemistryConfig:
    """Settings of the in-flight chemistry (metres, seconds of vehicle time, Hz)."""

    safety_radius_m: float = 20.0
    """Horizontal distance two vehicles in the same altitude layer must keep (--safety-radius)."""
    comm_range_m: float = 1500.0
    """Link range between two vehicles or a vehicle and the ground station (--comm-range)."""
    vertical_clearance_m: float = 2.5
    """Height difference that separates two vehicles by itself."""
    horizon_s: float = 20.0
    """Look-ahead for predicted conflicts (straight-line extrapolation)."""
    max_correction_s: float = 45.0
    """Bound on one correction, from its first setpoint until the mission mode is back."""
    resume_margin_s: float = 3.0
    """The resume starts this long before the bound, so the bound is never exceeded."""
    rate_hz: float = 8.0
    """Loop and setpoint rate in vehicle time (≥ 5 Hz: PX4 OFFBOARD needs > 2 Hz)."""
    fence_horizon_s: float = 5.0
    fence_margin_m: float = 5.0
    launch_zone_m: float = 50.0
    """Around home, where vehicles take off and land metres apart by design (separated by
    their launch pads and altitude layers): a pair that is both inside is not a conflict."""
    rejoin_tolerance_m: float = 3.0
    """Cross-track distance within which a vehicle is back on its scan leg."""
    seed: int = 0

    def __post_init__(self) -> None:
        checks = [
            ("--safety-radius", self.safety_radius_m, 2.0, 200.0, "m"),
            ("--comm-range", self.comm_range_m, 50.0, 100_000.0, "m"),
            ("vertical_clearance_m", self.vertical_clearance_m, 0.0, 50.0, "m"),
            ("horizon_s", self.horizon_s, 1.0, 120.0, "s"),
            ("max_correction_s", self.max_correction_s, 5.0, 600.0, "s"),
            ("rate_hz", self.rate_hz, 5.0, 50.0, "Hz"),
            ("fence_horizon_s", self.fence_horizon_s, 0.5, 60.0, "s"),
            ("fence_margin_m", self.fence_margin_m, 0.0, 100.0, "m"),
            ("launch_zone_m", self.launch_zone_m, 0.0, 1000.0, "m"),
        ]
        for name, value, lo, hi, unit in checks:
            if not (math.isfinite(value) and lo <= value <= hi):
                raise ChemistryConfigError(
                    f"{name} {value:g}: must be within [{lo:g}, {hi:g}] {unit}"
                )
        if self.comm_range_m <= 4.0 * self.safety_radius_m:
            raise ChemistryConfigError(
                f"--comm-range {self.comm_range_m:g}: must be more than 4 × --safety-radius "
                f"({4.0 * self.safety_radius_m:g} m)"
            )
        if not 0.0 < self.resume_margin_s < self.max_correction_s / 2:
            raise ChemistryConfigError(
                f"resume_margin_s {self.resume_margin_s:g}: must be in (0, max_correction_s / 2)"
            )


# --------------------------------------------------------------------------- prediction


def closest_approach(
    pos_a: np.ndarray,
    vel_a: np.ndarray,
    pos_b: np.ndarray,
    vel_b: np.ndarray,
    horizon_s: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Straight-line closest approach of every a (M rows) to every b (N rows) within
    ``horizon_s``: (horizontal distance now, time of closest approach in [0, horizon], horizontal
    distance then, height difference then), each (M, N). Positions (·, 3) ENU metres,
    velocities (·, 3) m/s."""
    p = pos_a[:, None, :] - pos_b[None, :, :]
    u = vel_a[:, None, :] - vel_b[None, :, :]
    ph, uh = p[..., :2], u[..., :2]
    uu = np.einsum("mnk,mnk->mn", uh, uh)
    pu = np.einsum("mnk,mnk->mn", ph, uh)
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.where(uu > 1e-9, -pu / uu, 0.0)
    t = np.clip(t, 0.0, horizon_s)
    at = ph + uh * t[..., None]
    d_now = np.hypot(ph[..., 0], ph[..., 1])
    d_cpa = np.hypot(at[..., 0], at[..., 1])
    dz_cpa = p[..., 2] + u[..., 2] * t
    return d_now, t, d_cpa, dz_cpa


def priority_over(scanning: np.ndarray, order: np.ndarray, correctable: np.ndarray) -> np.ndarray:
    """(N, N) boolean: vehicle i has priority over j (j yields to i). A vehicle that cannot be
    corrected has priority over every correctable one; otherwise scanning beats transit, then
    the lower fleet ``order`` wins."""
    rank = np.where(correctable, 0, 2) + np.where(scanning, 1, 0)
    ri, rj = rank[:, None], rank[None, :]
    return (ri > rj) | ((ri == rj) & (order[:, None] < order[None, :]))


def straying(
    pos: np.ndarray, airborne: np.ndarray, home_en: np.ndarray, comm_range_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """Vehicles out of the swarm's reach: (N,) boolean, and for each the point (N, 2) of the
    nearest node that is in reach (home or an airborne vehicle linked to home, possibly through
    relays), NaN where not straying. The graph: home plus the airborne vehicles, linked where
    the 3D distance is within ``comm_range_m`` (home at height 0)."""
    n = len(pos)
    stray = np.zeros(n, dtype=bool)
    target = np.full((n, 2), np.nan)
    idx = np.flatnonzero(airborne)
    if len(idx) == 0:
        return stray, target
    p = pos[idx]
    to_home = np.sqrt((p[:, 0] - home_en[0]) ** 2 + (p[:, 1] - home_en[1]) ** 2 + p[:, 2] ** 2)
    reach = to_home <= comm_range_m
    if reach.all():
        return stray, target
    diff = p[:, None, :] - p[None, :, :]
    dist = np.sqrt(np.einsum("ijk,ijk->ij", diff, diff))
    linked = dist <= comm_range_m
    while True:  # grow the ground station's component through relays
        grown = reach | (linked & reach[None, :]).any(axis=1)
        if (grown == reach).all():
            break
        reach = grown
    for k in np.flatnonzero(~reach):
        i = idx[k]
        stray[i] = True
        d = np.where(reach, dist[k], np.inf)
        j = int(np.argmin(d))
        target[i] = p[j, :2] if d[j] < to_home[k] else home_en
    return stray, target


def planned_stray_time(
    routes: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
    altitudes: np.ndarray,
    home_en: np.ndarray,
    comm_range_m: float,
    step_s: float = 5.0,
) -> float | None:
    """The first time (s from launch) a vehicle's planned position is out of the swarm's
    reach, None if the plan stays within ``comm_range_m`` throughout. ``routes``: per vehicle
    (points (P, 2) ENU metres, segment start times (P-1,), segment end times (P-1,)), the
    vehicles flying at ``altitudes`` (N,) m; a vehicle counts while its route lasts."""
    if not routes:
        return None
    end = max(float(t_end[-1]) for _, _, t_end in routes if len(t_end))
    for t in np.arange(0.0, end + step_s, step_s):
        pos = np.zeros((len(routes), 3))
        flying = np.zeros(len(routes), dtype=bool)
        for i, (points, t_start, t_end) in enumerate(routes):
            if not len(t_end) or t > t_end[-1]:
                continue
            k = int(np.clip(np.searchsorted(t_end, t), 0, len(t_end) - 1))
            span = max(float(t_end[k] - t_start[k]), 1e-9)
            f = float(np.clip((t - t_start[k]) / span, 0.0, 1.0))
            pos[i, :2] = points[k] + f * (points[k + 1] - points[k])
            pos[i, 2] = altitudes[i]
            flying[i] = True
        stray, _ = straying(pos, flying, home_en, comm_range_m)
        if stray.any():
            return float(t)
    return None


# -------------------------------------------------------------------------- velocities


def path_velocity(
    pos: np.ndarray, a: np.ndarray, b: np.ndarray, s_exit: float, speed: float, tol: float
) -> tuple[np.ndarray, float, bool]:
    """Desired horizontal velocity (2,) to fly a leg from ``a`` to ``b`` (ENU metres) at
    ``speed`` without leaving any part of it unflown: on the line (within ``tol``) at or beyond
    ``s_exit`` (metres along the leg already flown), follow it, slowing to stop at ``b``;
    elsewhere fly back to the point ``s_exit`` along the leg, where the vehicle left it (at most
    ``b``). Returns the velocity, the updated
    ``s_exit`` and whether the vehicle is on the line."""
    seg = b - a
    length = float(np.hypot(*seg))
    if length < 1e-6:
        to = b - pos
        dist = float(np.hypot(*to))
        v = to / dist * min(speed, 0.5 * dist) if dist > 1e-6 else np.zeros(2)
        return v, s_exit, dist <= tol
    u = seg / length
    rel = pos - a
    s = float(rel @ u)
    cross = rel - u * s
    e = float(np.hypot(*cross))
    on_line = e <= tol and s >= s_exit - tol
    if on_line:
        s_exit = min(max(s_exit, s), length)
        # brake for the leg's end: past it lies what the mission, not the correction, flies
        # (beyond the last leg's end, home, may lie the fence)
        along = max(min(speed, 0.5 * (length - s)), -speed)  # past it: back to it
        return u * along - 0.5 * cross, s_exit, True
    target = a + u * min(max(s_exit, 0.0), length)
    to = target - pos
    dist = float(np.hypot(*to))
    v = to / dist * min(speed, 0.5 * dist) if dist > 1e-6 else np.zeros(2)
    return v, s_exit, False


_HEADINGS = np.radians(np.arange(0.0, 360.0, 30.0))  # candidate turns from the desired one
_SPEEDS = np.array([1.0, 0.75, 0.5, 0.25])  # candidate speeds, share of the desired speed
_STEP_S = 0.5  # time step of the predicted trajectories
_LEFT_COST = 0.05  # extra cost (share of speed²) of turning left: head-on, both go right


def choose_velocity(
    pos_i: np.ndarray,
    vel_i: np.ndarray,
    v_des: np.ndarray,
    speed: np.ndarray,
    vmax: np.ndarray,
    accel: np.ndarray,
    pos_j: np.ndarray,
    vel_j: np.ndarray,
    neighbours: np.ndarray,
    keep_m: np.ndarray,
    horizon_s: float,
    limits: FenceLimits | None = None,
    fence_horizon_s: float = 5.0,
) -> tuple[np.ndarray, np.ndarray]:
    """The horizontal velocity (M, 2) each correcting vehicle i should fly: of candidate
    velocities (the desired ``v_des`` (M, 2), zero, and 12 headings × 4 speeds up to
    ``speed`` (M,) m/s, never above ``vmax`` (M,)), the one closest to ``v_des`` whose predicted
    track keeps at least ``keep_m`` (M, N) from every neighbour j (``neighbours`` (M, N) over
    ``pos_j``/``vel_j`` (N, 2)) for ``horizon_s``, and whose points ``fence_horizon_s`` ahead
    (and half-way) are allowed by ``limits``. Vehicle i reaches a candidate at ``accel`` (M,)
    m/s² from ``vel_i``; neighbours keep their velocity. Among equal candidates, right turns
    win (head-on, both sidestep to their right). Where no candidate keeps the distance, the one
    with the smallest shortfall is taken. Also returns each row's predicted smallest distance
    (M,) for its choice (inf without neighbours)."""
    m = len(v_des)
    if m == 0:
        return np.zeros((0, 2)), np.zeros(0)
    des_speed = np.hypot(v_des[:, 0], v_des[:, 1])
    base = np.where(des_speed > 0.1, np.arctan2(v_des[:, 1], v_des[:, 0]), 0.0)
    cap = np.minimum(np.maximum(speed, des_speed), vmax)
    ang = base[:, None, None] + _HEADINGS[None, :, None]  # (M, H, 1)
    mag = cap[:, None, None] * _SPEEDS[None, None, :]  # (M, 1, S)
    grid = np.stack([np.cos(ang) * mag, np.sin(ang) * mag], axis=-1).reshape(
        m, -1, 2
    )  # (M, H*S, 2)
    cands = np.concatenate(
        [limit_speed(v_des, vmax)[:, None, :], np.zeros((m, 1, 2)), grid], axis=1
    )  # (M, K, 2)
    k = cands.shape[1]
    # predicted track of i for each candidate: constant acceleration to it, then constant
    t = np.arange(_STEP_S, horizon_s + 1e-9, _STEP_S)  # (T,)
    dv = cands - vel_i[:, None, :]
    dvn = np.hypot(dv[..., 0], dv[..., 1])
    t_r = dvn / np.maximum(accel, 1e-3)[:, None]  # (M, K) time to reach the candidate
    with np.errstate(invalid="ignore", divide="ignore"):
        acc = np.where(t_r[..., None] > 1e-9, dv / t_r[..., None], 0.0)  # (M, K, 2)
    tt = np.minimum(t[None, None, :], t_r[..., None])  # (M, K, T)
    track = (
        pos_i[:, None, None, :]
        + vel_i[:, None, None, :] * tt[..., None]
        + 0.5 * acc[:, :, None, :] * tt[..., None] ** 2
        + cands[:, :, None, :] * (t[None, None, :] - tt)[..., None]
    )  # (M, K, T, 2)
    cost = np.sum((cands - v_des[:, None, :]) ** 2, axis=-1)  # (M, K)
    # > 0: the candidate turns left of v_des
    left = v_des[:, None, 0] * cands[..., 1] - v_des[:, None, 1] * cands[..., 0]
    cost += np.where(left > 1e-6, _LEFT_COST * cap[:, None] ** 2, 0.0)
    dmin = np.full((m, k), np.inf)
    shortfall = np.zeros((m, k))
    if neighbours.any():
        rows, cols = np.nonzero(neighbours)
        other = pos_j[cols][:, None, :] + vel_j[cols][:, None, :] * t[None, :, None]  # (P, T, 2)
        diff = track[rows] - other[:, None, :, :]  # (P, K, T, 2)
        d = np.hypot(diff[..., 0], diff[..., 1]).min(axis=-1)  # (P, K)
        now = np.hypot(*(pos_i[rows] - pos_j[cols]).T)[:, None]
        d = np.minimum(d, now)  # (P, K)
        miss = np.maximum(keep_m[rows, cols][:, None] - d, 0.0)
        np.minimum.at(dmin, rows, d)
        np.add.at(shortfall, rows, miss)
    ok_fence = np.ones((m, k), dtype=bool)
    if limits is not None:
        stop = _stopping_offset(cands, np.broadcast_to(accel[:, None], (m, k)))
        for frac in (0.5, 1.0):
            ahead = pos_i[:, None, :] + cands * (frac * fence_horizon_s) + stop
            ok_fence &= limits.ok(ahead.reshape(-1, 2)).reshape(m, k)
    score = np.where(shortfall > 0, 1e6 + 1e3 * shortfall, 0.0) + cost
    score = np.where(ok_fence, score, np.inf)
    best = np.argmin(score, axis=1)
    rows_m = np.arange(m)
    none_ok = ~np.isfinite(score[rows_m, best])
    chosen = cands[rows_m, best]
    chosen[none_ok] = 0.0  # nothing in the fence: stop (fence_filter steers back inside)
    return chosen, dmin[rows_m, best]


def limit_speed(v: np.ndarray, vmax: np.ndarray) -> np.ndarray:
    """Velocities (M, k) scaled down to at most ``vmax`` (M,) m/s."""
    speed = np.linalg.norm(v, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = np.where(speed > vmax, vmax / speed, 1.0)
    return v * scale[:, None]


@dataclass(frozen=True)
class FenceLimits:
    """Where a corrected vehicle may be headed (ENU metres): inside ``allowed`` (the plan's
    geofence inclusion shrunk by the margin) and outside ``forbidden`` (the no-fly zones grown
    by it; may be empty)."""

    allowed: BaseGeometry
    forbidden: BaseGeometry

    @classmethod
    def from_polygons(
        cls, inclusion: BaseGeometry, exclusions: list[BaseGeometry], margin_m: float
    ) -> FenceLimits:
        allowed = inclusion.buffer(-margin_m)
        if allowed.is_empty:
            allowed = inclusion
        forbidden = shapely.unary_union([z.buffer(margin_m) for z in exclusions])
        shapely.prepare(allowed)
        if not forbidden.is_empty:
            shapely.prepare(forbidden)
        return cls(allowed, forbidden)

    def ok(self, xy: np.ndarray) -> np.ndarray:
        """(K,) bool for points (K, 2): allowed and not forbidden."""
        inside = shapely.contains_xy(self.allowed, xy[:, 0], xy[:, 1])
        if not self.forbidden.is_empty:
            inside &= ~shapely.contains_xy(self.forbidden, xy[:, 0], xy[:, 1])
        return inside


_SCALES = np.array([1.0, 0.75, 0.5, 0.25, 0.0])


def _stopping_offset(v: np.ndarray, accel: np.ndarray) -> np.ndarray:
    """Where a vehicle flying ``v`` (..., 2) m/s comes to a stop at ``accel`` (...) m/s²,
    relative to where it brakes: |v|² / 2a along v (metres). A correction ends at any moment
    (cleared, or at its bound) and the autopilot then turns for its mission's next waypoint:
    what it covers meanwhile must be inside the fence too."""
    speed = np.hypot(v[..., 0], v[..., 1])
    scale = speed / (2.0 * np.maximum(accel, 1e-3))  # |v|²/2a ÷ |v|
    return v * scale[..., None]


def fence_filter(
    pos: np.ndarray,
    v: np.ndarray,
    limits: FenceLimits | None,
    horizon_s: float,
    accel: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Velocities (M, 2) scaled down (1, ¾, ½, ¼, 0) until the points ``horizon_s`` ahead
    (and half-way), and with ``accel`` (M,) m/s² the stopping distance beyond them, are
    allowed; a vehicle already outside is sent toward the nearest allowed point instead. Also
    returns which rows were changed."""
    if limits is None or len(v) == 0:
        return v, np.zeros(len(v), dtype=bool)
    m = len(v)
    scaled = v[:, None, :] * _SCALES[None, :, None]  # (M, S, 2)
    stop = np.zeros_like(scaled)
    if accel is not None:
        stop = _stopping_offset(scaled, np.broadcast_to(accel[:, None], scaled.shape[:2]))
    steps = pos[:, None, :] + scaled * horizon_s + stop
    halves = pos[:, None, :] + scaled * (horizon_s / 2) + stop
    ok = limits.ok(steps.reshape(-1, 2)).reshape(m, -1) & limits.ok(halves.reshape(-1, 2)).reshape(
        m, -1
    )
    first = np.argmax(ok, axis=1)  # the largest scale that is fine (index 0 = full speed)
    any_ok = ok.any(axis=1)
    out = v * np.where(any_ok, _SCALES[first], 0.0)[:, None]
    changed = ~any_ok | (first > 0)
    for i in np.flatnonzero(~any_ok):  # outside already: head back in
        point = shapely.Point(pos[i])
        nearest = nearest_points(limits.allowed, point)[0]
        to = np.array([nearest.x, nearest.y]) - pos[i]
        dist = float(np.hypot(*to))
        if dist > 1e-6:
            out[i] = to / dist * min(float(np.hypot(*v[i])), dist)
    return out, changed
