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
  undo the plan.

Who corrects: in a conflicting pair the vehicle with priority (on a scanning leg over one in
transit, then the earlier in fleet order) keeps flying its mission and the other yields,
starting when their predicted closest approach within ``horizon_s`` falls under 1.5 R and
keeping 1.3 R. The priority vehicle corrects only if the gap is about to close below 1.1 R
anyway (the yielder could not keep it). A vehicle that cannot be corrected (taking off,
returning, landing) never yields, so the other one does.

The velocity a correcting vehicle is sent is bounded three ways, in this order:
``separation_filter`` (for every conflicting neighbour, the closing speed along the line of
sight may not exceed what the vehicle can brake at half its acceleration before the kept radius:
a control-barrier condition, with a right-hand sidestep when the two meet head-on),
``limit_speed`` (the recipe's maximum speed, Vmax) and ``fence_filter`` (the position
``fence_horizon_s`` ahead must stay inside the plan's geofence less ``fence_margin_m`` and
outside every no-fly zone grown by the same margin; the speed is scaled down until it does).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components
from shapely.geometry.base import BaseGeometry
from shapely.ops import nearest_points

__all__ = [
    "ChemistryConfig",
    "ChemistryConfigError",
    "FenceLimits",
    "closest_approach",
    "fence_filter",
    "limit_speed",
    "path_velocity",
    "priority_over",
    "separation_filter",
    "straying",
]

YIELD_TRIGGER = 1.5  # × safety radius: a yielding vehicle starts when the predicted gap is below
YIELD_KEEP = 1.3  # × safety radius: the gap a yielding vehicle keeps
PRIORITY_TRIGGER = 1.1  # × safety radius: the priority vehicle corrects only below this
PRIORITY_KEEP = 1.05
CLEAR = 1.6  # × safety radius: predicted gap (flying the mission again) that ends a correction
_SIDESTEP = 0.35  # share of the desired speed added to the right when meeting head-on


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
    horizon_s: float = 12.0
    """Look-ahead for predicted conflicts (straight-line extrapolation)."""
    max_correction_s: float = 45.0
    """Bound on one correction, from its first setpoint until the mission mode is back."""
    resume_margin_s: float = 3.0
    """The resume starts this long before the bound, so the bound is never exceeded."""
    rate_hz: float = 10.0
    """Loop and setpoint rate in vehicle time (≥ 5 Hz: PX4 OFFBOARD needs > 2 Hz)."""
    fence_horizon_s: float = 5.0
    fence_margin_m: float = 5.0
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
    the 3D distance is within ``comm_range_m``."""
    n = len(pos)
    idx = np.flatnonzero(airborne)
    nodes = np.vstack([np.array([[home_en[0], home_en[1], 0.0]]), pos[idx]])
    diff = nodes[:, None, :] - nodes[None, :, :]
    dist = np.sqrt(np.einsum("ijk,ijk->ij", diff, diff))
    linked = dist <= comm_range_m
    _, labels = connected_components(csr_matrix(linked), directed=False)
    reach = labels == labels[0]
    stray = np.zeros(n, dtype=bool)
    target = np.full((n, 2), np.nan)
    if reach.all():
        return stray, target
    reached = nodes[reach]
    for k in np.flatnonzero(~reach):
        i = idx[k - 1]
        stray[i] = True
        nearest = np.argmin(dist[k, reach])
        target[i] = reached[nearest, :2]
    return stray, target


# -------------------------------------------------------------------------- velocities


def path_velocity(
    pos: np.ndarray, a: np.ndarray, b: np.ndarray, s_exit: float, speed: float, tol: float
) -> tuple[np.ndarray, float, bool]:
    """Desired horizontal velocity (2,) to fly a leg from ``a`` to ``b`` (ENU metres) at
    ``speed`` without leaving any part of it unflown: on the line (within ``tol``) at or beyond
    ``s_exit`` (metres along the leg already flown), follow it; elsewhere fly back to the point
    ``s_exit`` along the leg, where the vehicle left it. Returns the velocity, the updated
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
        return u * speed - 0.5 * cross, s_exit, True
    target = a + u * min(max(s_exit, 0.0), length)
    to = target - pos
    dist = float(np.hypot(*to))
    v = to / dist * min(speed, 0.5 * dist) if dist > 1e-6 else np.zeros(2)
    return v, s_exit, False


def separation_filter(
    v_des: np.ndarray,
    pos_i: np.ndarray,
    pos_j: np.ndarray,
    vel_j: np.ndarray,
    neighbours: np.ndarray,
    keep_m: np.ndarray,
    accel_mps2: np.ndarray,
    iterations: int = 4,
) -> tuple[np.ndarray, np.ndarray]:
    """The velocities (M, 2) closest to ``v_des`` (M, 2) that keep each correcting vehicle i
    (positions ``pos_i`` (M, 2)) from closing on any neighbour j (``neighbours`` (M, N) mask over
    ``pos_j``/``vel_j`` (N, 2)) faster than it could brake at half ``accel_mps2`` (M,) before
    ``keep_m`` (M, N): n·v_i ≥ n·v_j − √(a·(d − keep)), n the unit vector from j to i. Head-on
    (desired velocity straight at j) a sidestep to the right is added first. Also returns
    which rows were changed (M,) bool."""
    v = np.array(v_des, dtype=float, copy=True)
    if not neighbours.any():
        return v, np.zeros(len(v), dtype=bool)
    p = pos_i[:, None, :] - pos_j[None, :, :]
    d = np.hypot(p[..., 0], p[..., 1])
    with np.errstate(invalid="ignore", divide="ignore"):
        n = np.where(d[..., None] > 1e-6, p / d[..., None], 0.0)
    allowed = np.sqrt(accel_mps2[:, None] * np.maximum(d - keep_m, 0.0))
    b = np.einsum("mnk,nk->mn", n, vel_j) - allowed
    mask = neighbours & (d > 1e-6)
    # head-on: the desired velocity points at the nearest neighbour; step to the right of it
    dd = np.where(mask, d, np.inf)
    near = np.argmin(dd, axis=1)
    rows = np.arange(len(v))
    has = np.isfinite(dd[rows, near])
    n_near = n[rows, near]
    speed = np.hypot(v[:, 0], v[:, 1])
    with np.errstate(invalid="ignore", divide="ignore"):
        toward = np.where(speed > 1e-6, -(np.einsum("mk,mk->m", v, n_near)) / speed, 0.0)
    # i faces j along -n; its right is -n turned 90° clockwise: (-n_y, n_x)
    right = np.stack([-n_near[:, 1], n_near[:, 0]], axis=1)
    head_on = has & (toward > 0.9)
    v[head_on] += right[head_on] * (_SIDESTEP * speed[head_on])[:, None]
    changed = head_on.copy()
    for _ in range(iterations):
        slack = b - np.einsum("mnk,mk->mn", n, v)  # > 0: violated by that much
        slack = np.where(mask, slack, -np.inf)
        worst = np.argmax(slack, axis=1)
        need = slack[rows, worst]
        fix = need > 1e-9
        if not fix.any():
            break
        v[fix] += n[rows[fix], worst[fix]] * need[fix, None]
        changed |= fix
    return v, changed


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


def fence_filter(
    pos: np.ndarray, v: np.ndarray, limits: FenceLimits | None, horizon_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """Velocities (M, 2) scaled down (1, ¾, ½, ¼, 0) until the points ``horizon_s`` ahead
    (and half-way) are allowed; a vehicle already outside is sent toward the nearest allowed
    point instead. Also returns which rows were changed."""
    if limits is None or len(v) == 0:
        return v, np.zeros(len(v), dtype=bool)
    m = len(v)
    steps = pos[:, None, :] + v[:, None, :] * (_SCALES[None, :, None] * horizon_s)
    halves = pos[:, None, :] + v[:, None, :] * (_SCALES[None, :, None] * horizon_s / 2)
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
