"""Fast seeded simulation of a fleet scanning an area under swarm chemistry, batched.

Two ways to fly, both over one batch of B individuals (a GA population, or B seeded runs) with
state arrays of shape (B, N, 2) — local ENU metres and m/s — advanced by ``mission.chemistry``:

* **Planned routes** (``simulate_routes``, ``simulate_plan``). Each vehicle tracks a guide point
  that moves along its planned route on the planner's timing (seconds from launch, climb
  included): Δv/dt = kp·(guide − x) + kd·(guide velocity − v) plus ``drift_weight`` × the
  chemistry acceleration of its recipe; pace-keeping aims at the guide's speed. The chemistry
  makes the "drift" around the route (cohesion, alignment and separation towards the vehicles
  within R, random steering), stabilisation pulls back a vehicle beyond communication range.
  A vehicle is on the ground (not simulated, no chemistry) before its climb ends and after its
  route ends; the camera is on along the route's scanning segments.
* **The unoptimised flock** (``simulate_flock``, the paper's first experiment): one flock under
  swarm chemistry with the fleet's default recipes, no routes, subregions, strips or GA. Every
  vehicle steers at its normal speed towards one shared goal, the unscanned cell of the scan
  zone nearest to the flock's centroid (chosen again every ``retarget_s`` or when it is
  scanned), Δv/dt = kv·(Vn·unit(goal − x) − v) plus the full chemistry acceleration; cameras
  are on whenever a vehicle is over the scan zone. It ends at the target coverage or at
  ``max_time_s``.

Geofence (clip, not reflect): a step that would end in a no-fly zone, or leave the scan zone
for a vehicle that is inside it while its guide is inside too (planned routes) or once it has
entered it (flock), is refused: the vehicle keeps its previous position and takes the guide's
velocity (planned) or stops (flock). So the chemistry never takes a vehicle outside the area or
into a no-fly zone; ``SimResult.fence_clips`` counts the refused steps.

Coverage: a raster of square cells (``cell_m``, default the smallest scan width / 4, as
``mission.coverage``); a cell is in the scan zone when its centre is. Each step every scanning
vehicle sweeps the capsule of its scan width around the segment it flew; a cell gets a new pass
when a vehicle sweeps it and did not sweep it on the step before (a pass is one uninterrupted
sweep by one vehicle). Time to target = the moment the target fraction of the
zone's cells is seen, a cell being seen when a vehicle passes its centre (interpolated within
the step). Energy = Σ cruise power × (time airborne + climb + descent), joules.
Minimum separation = the smallest horizontal distance between two airborne vehicles (altitude
layers are ignored), metres.

Randomness: one ``numpy.random.Generator`` per batch, seeded by ``seed``; individual b always
draws the same slice of it, so a seed and a batch shape give identical results (common random
numbers across a GA generation). Pure: no I/O.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from mission.area import Area
from mission.chemistry import Kinetics, nearest_distance, step
from mission.model import Plan, Route
from mission.recipes import VehicleSpec
from mission.timing import vertical_time

__all__ = [
    "FLOCK_DEFINITION",
    "SimOptions",
    "SimResult",
    "simulate_flock",
    "simulate_plan",
    "simulate_routes",
]

FLOCK_DEFINITION = (
    "unoptimised baseline: one flock of the whole fleet under swarm chemistry with the default "
    "recipes (full chemistry, no planned routes, no subregions, no capability-sized strips, no "
    "GA); every drone steers at its normal speed towards one shared goal, the unscanned cell "
    "nearest to the flock's centroid (re-chosen every {retarget:g} s or once scanned), cameras "
    "on over the scan zone, launched together from home after the climb; time = launch until "
    "{target:.0%} of the zone is seen"
)

_OUTSIDE, _ZONE, _NOFLY, _EDGE = 0, 1, 2, 3
HOME_CLEAR_M = 50.0
"""Vehicles within this distance (m) of home (taking off and landing in their altitude layers)
do not count for the minimum separation."""
_SAMPLE = 0.95 / math.sqrt(2.0)  # swath sample spacing / cell: every covered cell gets a sample


@dataclass(frozen=True)
class SimOptions:
    """Knobs of the simulation (seconds, metres, 1/s, 1/s²)."""

    dt_s: float = 1.0
    target_coverage: float = 0.95
    cell_m: float | None = None
    """Raster cell (m); None = smallest scan width / 4."""
    drift_weight: float = 0.05
    """Share of the chemistry acceleration added around planned routes (the flock uses 1)."""
    track_kp: float = 0.25
    """Route tracking: position gain, 1/s² (natural frequency 0.5 rad/s)."""
    track_kd: float = 1.0
    """Route tracking: velocity gain, 1/s (critically damped with kp = 0.25)."""
    flock_kv: float = 0.5
    """Flock: velocity gain towards the goal, 1/s."""
    retarget_s: float = 5.0
    max_time_s: float = 7200.0
    """Give up after this long, seconds from launch (then time_to_target_s may be inf)."""
    stop_at_target: bool = False
    """Planned routes: stop when every individual reached the target (faster; the final
    coverage and overlap are then those at that moment)."""
    comm_range_m: float = 1000.0
    keep_rasters: bool = True
    count_passes: bool = True
    """False: only first-seen times (coverage, time to target); overlap is then NaN."""


@dataclass(frozen=True, eq=False)
class SimResult:
    """One individual's simulated mission (times in seconds from launch, energy in joules)."""

    time_to_target_s: float
    """Launch until the target coverage (inf: never reached)."""
    coverage: float
    """Fraction of the scan zone seen at the end."""
    overlap: float
    """Fraction of the scan zone swept by two or more passes."""
    energy_j: float
    min_separation_m: float
    end_s: float
    """Simulated time at the end (last landing, the target, or the time limit)."""
    max_drift_m: float
    """Largest distance between a vehicle and its guide (planned routes; 0 for the flock)."""
    fence_clips: int
    target_coverage: float
    cell_m: float
    x0_m: float
    y0_m: float
    inside: np.ndarray | None
    pass_count: np.ndarray | None
    """(rows, cols) passes per cell (0 outside the zone); None unless keep_rasters."""
    tracks: np.ndarray | None = None
    """(steps, N, 2) positions of the first individual's vehicles, metres (keep_rasters)."""


# ---------------------------------------------------------------------------------- raster


@dataclass(frozen=True, eq=False)
class _Grid:
    cell: float
    x0: float
    y0: float
    rows: int
    cols: int
    cls: np.ndarray  # (rows*cols,) _OUTSIDE / _ZONE / _NOFLY / _EDGE (decided exactly)
    inside: np.ndarray  # (rows, cols) bool: centre in the scan zone
    zone: BaseGeometry
    no_fly: BaseGeometry | None

    def index(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(flat cell index, on-grid mask) of points (..., 2)."""
        c = np.floor((xy[..., 0] - self.x0) / self.cell).astype(np.int64)
        r = np.floor((xy[..., 1] - self.y0) / self.cell).astype(np.int64)
        ok = (c >= 0) & (c < self.cols) & (r >= 0) & (r < self.rows)
        return np.where(ok, r * self.cols + c, 0), ok

    def classify(self, xy: np.ndarray) -> np.ndarray:
        """_ZONE / _NOFLY / _OUTSIDE of points (..., 2): by the raster, exactly (shapely)
        for points in cells the zone's or a no-fly zone's boundary crosses."""
        idx, ok = self.index(xy)
        cls = np.where(ok, self.cls[idx], _OUTSIDE)
        edge = cls == _EDGE
        if edge.any():
            px, py = xy[..., 0][edge], xy[..., 1][edge]
            exact = np.where(shapely.contains_xy(self.zone, px, py), _ZONE, _OUTSIDE)
            if self.no_fly is not None:
                exact = np.where(shapely.intersects_xy(self.no_fly, px, py), _NOFLY, exact)
            cls = cls.copy()
            cls[edge] = exact
        return cls


def _grid(area: Area, extra_points: np.ndarray, cell: float, margin: float) -> _Grid:
    bounds = np.array(area.boundary_en.bounds, dtype=float)
    lo = np.minimum(bounds[:2], extra_points.min(axis=0)) - margin
    hi = np.maximum(bounds[2:], extra_points.max(axis=0)) + margin
    if not area.no_fly_en.is_empty:
        nb = np.array(area.no_fly_en.bounds, dtype=float)
        lo, hi = np.minimum(lo, nb[:2] - margin), np.maximum(hi, nb[2:] + margin)
    cols = math.ceil((hi[0] - lo[0]) / cell)
    rows = math.ceil((hi[1] - lo[1]) / cell)
    gx, gy = np.meshgrid(
        lo[0] + (np.arange(cols) + 0.5) * cell, lo[1] + (np.arange(rows) + 0.5) * cell
    )
    zone: BaseGeometry = area.scan_en
    shapely.prepare(zone)
    inside = shapely.contains_xy(zone, gx, gy)
    cls = np.where(inside, _ZONE, _OUTSIDE).astype(np.int8)
    nofly = None
    if not area.no_fly_en.is_empty:
        nofly = area.no_fly_en
        shapely.prepare(nofly)
        cls = np.where(shapely.intersects_xy(nofly, gx, gy), _NOFLY, cls).astype(np.int8)
    # cells next to a cell of another class (a boundary passes near) are decided exactly;
    # boundary features narrower than a cell between two centres can be missed
    pad = np.pad(cls, 1, mode="edge")
    edge = np.zeros(cls.shape, bool)
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            edge |= pad[1 + dr : 1 + dr + rows, 1 + dc : 1 + dc + cols] != cls
    cls = np.where(edge, _EDGE, cls).astype(np.int8)
    return _Grid(
        float(cell), float(lo[0]), float(lo[1]), rows, cols, cls.ravel(), inside, zone, nofly
    )


class _Coverage:
    """Pass-count raster of B individuals with N vehicles each."""

    def __init__(
        self,
        grid: _Grid,
        b: int,
        n: int,
        widths: np.ndarray,
        reach_m: float,
        count_passes: bool = True,
        dt: float = 1.0,
    ) -> None:
        self.g = grid
        self.dt = float(dt)
        self.count_passes = count_passes
        self.b, self.n = b, n
        cells = grid.rows * grid.cols
        self.cells = cells
        self.half = widths / 2.0  # (B, N)
        h = _SAMPLE * grid.cell
        m_along = max(math.ceil(reach_m / h), 1)
        self.along = (np.arange(m_along) + 0.5) / m_along
        m_across = max(math.ceil(2.0 * float(self.half.max()) / h), 1) + 1
        self.across = np.linspace(-1.0, 1.0, m_across)
        self.k_span = 1 << 24  # step numbers stay below this
        self.count = np.zeros(b * cells, dtype=np.int32)
        self.seen_at = np.full(b * cells, np.inf)
        self.last = np.full(b * cells * n if count_passes else 1, -2, dtype=np.int32)
        self.inside_flat = np.tile(grid.inside.ravel(), b)
        self.n_in = int(grid.inside.sum())

    def stamp(self, k0: int, times: np.ndarray, track: np.ndarray, on: np.ndarray) -> None:
        """Sweep the swaths of steps k0 .. k0 + len(on) − 1: ``track`` (S + 1, B, N, 2) holds
        the positions at the start of each step and after the last, ``on`` (S, B, N) which
        vehicles scan during each step, ``times`` (S,) the step end times (s). A lattice of
        sample points (spacing ``_SAMPLE`` × cell, so every cell wholly under the swath holds
        one) spans the scan width across each segment flown."""
        si, bi, ni = np.nonzero(on)
        if len(si) == 0:
            return
        g = self.g
        a = track[si, bi, ni]
        d = track[si + 1, bi, ni] - a
        half = self.half[bi, ni]
        length = np.sqrt((d * d).sum(axis=1))
        u = np.where(length[:, None] > 1e-9, d / np.maximum(length, 1e-9)[:, None], [1.0, 0.0])
        nrm = np.stack([-u[:, 1], u[:, 0]], axis=1) * half[:, None]
        px = (
            a[:, 0, None, None]
            + d[:, 0, None, None] * self.along[None, :, None]
            + nrm[:, 0, None, None] * self.across[None, None, :]
        )
        py = (
            a[:, 1, None, None]
            + d[:, 1, None, None] * self.along[None, :, None]
            + nrm[:, 1, None, None] * self.across[None, None, :]
        )
        c = np.floor((px - g.x0) / g.cell).astype(np.int64).reshape(len(si), -1)
        r = np.floor((py - g.y0) / g.cell).astype(np.int64).reshape(len(si), -1)
        ok = (c >= 0) & (c < g.cols) & (r >= 0) & (r < g.rows)
        # keep the cells whose centre is under the swath (as mission.coverage counts them)
        ex = g.x0 + (c + 0.5) * g.cell - a[:, 0, None]
        ey = g.y0 + (r + 0.5) * g.cell - a[:, 1, None]
        along = ex * u[:, 0, None] + ey * u[:, 1, None]
        perp = np.abs(ey * u[:, 0, None] - ex * u[:, 1, None])
        ok &= (perp <= half[:, None]) & (along >= 0.0) & (along < length[:, None] + 1e-9)
        row, col = np.nonzero(ok)
        flat = bi[row] * self.cells + r[row, col] * g.cols + c[row, col]
        # seen when the vehicle passes the cell's centre within the step (sub-step time)
        frac = np.clip(along[row, col] / np.maximum(length[row], 1e-9), 0.0, 1.0)
        np.minimum.at(self.seen_at, flat, times[si[row]] - self.dt * (1.0 - frac))
        if not self.count_passes:
            return
        slot = flat * self.n + ni[row]
        ks = k0 + si[row]
        span = np.int64(self.k_span)
        key = np.unique(slot * span + ks)  # one entry per (cell, vehicle, step), sorted
        slot, ks = key // span, key % span
        flat = slot // self.n
        first = np.ones(len(key), bool)
        first[1:] = slot[1:] != slot[:-1]
        prev = np.empty_like(ks)
        prev[1:] = ks[:-1]
        prev[first] = self.last[slot[first]]
        new_pass = ks > prev + 1
        last_of = np.ones(len(key), bool)
        last_of[:-1] = slot[1:] != slot[:-1]
        self.last[slot[last_of]] = ks[last_of]
        np.add.at(self.count, flat[new_pass], 1)

    def fraction(self) -> np.ndarray:
        seen = (self.seen_at < np.inf) & self.inside_flat
        return seen.reshape(self.b, -1).sum(axis=1) / max(self.n_in, 1)

    def time_to(self, target: float) -> np.ndarray:
        """Per individual, the first time (s) ``target`` of the zone is seen (inf: never)."""
        t = self.seen_at.reshape(self.b, -1)[:, self.g.inside.ravel()]
        need = max(math.ceil(target * self.n_in - 1e-9), 1)
        if need > t.shape[1]:
            return np.full(self.b, np.inf)
        return np.partition(t, need - 1, axis=1)[:, need - 1]

    def metrics(self, i: int) -> tuple[float, float, np.ndarray]:
        sl = slice(i * self.cells, (i + 1) * self.cells)
        count = np.where(self.g.inside.ravel(), self.count[sl], 0)
        seen = int(((self.seen_at[sl] < np.inf) & self.g.inside.ravel()).sum())
        over = int((count >= 2).sum()) / max(self.n_in, 1) if self.count_passes else math.nan
        return seen / max(self.n_in, 1), over, count.reshape(self.g.rows, -1)

    def unseen_nearest(self, centre: np.ndarray) -> np.ndarray:
        """Per individual, the centre (B, 2) of the unseen zone cell nearest ``centre``."""
        g = self.g
        r, c = np.divmod(np.arange(self.cells), g.cols)
        xs = g.x0 + (c + 0.5) * g.cell
        ys = g.y0 + (r + 0.5) * g.cell
        unseen = (np.isinf(self.seen_at) & self.inside_flat).reshape(self.b, -1)
        d2 = (xs[None, :] - centre[:, 0:1]) ** 2 + (ys[None, :] - centre[:, 1:2]) ** 2
        d2 = np.where(unseen, d2, np.inf)
        j = np.argmin(d2, axis=1)
        goal = np.stack([xs[j], ys[j]], axis=1)
        return np.where(np.isfinite(d2[np.arange(self.b), j])[:, None], goal, centre)


# ---------------------------------------------------------------------------- guide tracks


def _route_track(route: Route, times: np.ndarray, home: np.ndarray) -> tuple[np.ndarray, ...]:
    """(positions (K, 2), scanning (K,), airborne (K,)) of a guide on ``route`` at ``times``."""
    pts = route.points_en
    if route.segment_count == 0 or len(pts) < 2:
        k = len(times)
        return np.broadcast_to(home, (k, 2)).copy(), np.zeros(k, bool), np.zeros(k, bool)
    tt = np.concatenate([[route.t_start_s[0]], route.t_end_s])
    tt = np.maximum.accumulate(tt)
    x = np.interp(times, tt, pts[:, 0])
    y = np.interp(times, tt, pts[:, 1])
    seg = np.clip(np.searchsorted(route.t_end_s, times, side="left"), 0, route.segment_count - 1)
    airborne = (times >= tt[0]) & (times <= tt[-1])
    scanning = route.scanning[seg] & airborne
    return np.stack([x, y], axis=1), scanning, airborne


def _kinetics(vehicles: Sequence[Sequence[VehicleSpec]], comm_range_m: float) -> Kinetics:
    kins = [Kinetics.from_vehicles(v, comm_range_m=comm_range_m) for v in vehicles]
    names = [
        "perception_radius_m",
        "speed_mps",
        "min_speed_mps",
        "max_speed_mps",
        "cohesion",
        "alignment",
        "separation",
        "random_steering",
        "self_propulsion",
        "comm_range_m",
        "stabilisation_gain",
    ]
    return Kinetics(**{n: np.stack([getattr(k, n) for k in kins]) for n in names})


def _vertical(vehicles: Sequence[Sequence[VehicleSpec]], altitude_m: float) -> np.ndarray:
    return np.array(
        [[vertical_time(v.altitude_or(altitude_m), v) for v in row] for row in vehicles]
    )


def _power(vehicles: Sequence[Sequence[VehicleSpec]]) -> np.ndarray:
    return np.array([[v.cruise_power_w for v in row] for row in vehicles])


# -------------------------------------------------------------------------------- planned


def simulate_routes(
    area: Area,
    home_en: tuple[float, float],
    altitude_m: float,
    routes: Sequence[Sequence[Route]],
    vehicles: Sequence[Sequence[VehicleSpec]],
    options: SimOptions | None = None,
    seed: int = 0,
) -> list[SimResult]:
    """Simulate B individuals (``routes[b]`` and ``vehicles[b]``: N routes and vehicle specs in
    fleet order, the same N for all) flying their planned routes with chemistry drift."""
    opts = options or SimOptions()
    b, n = len(routes), len(routes[0])
    if any(len(r) != n for r in routes) or len(vehicles) != b:
        raise ValueError("every individual needs one route and one vehicle per vehicle slot")
    dt = float(opts.dt_s)
    home = np.asarray(home_en, dtype=float)
    t_end = max(
        (float(r.t_end_s[-1]) for row in routes for r in row if r.segment_count), default=0.0
    )
    steps = max(math.ceil(min(t_end, opts.max_time_s) / dt) + 1, 2)
    times = np.arange(steps + 1) * dt
    gpos = np.zeros((steps + 1, b, n, 2))
    scan = np.zeros((steps + 1, b, n), bool)
    air = np.zeros((steps + 1, b, n), bool)
    for i, row in enumerate(routes):
        for j, r in enumerate(row):
            gpos[:, i, j], scan[:, i, j], air[:, i, j] = _route_track(r, times, home)
    gvel = np.zeros_like(gpos)
    gvel[:-1] = np.diff(gpos, axis=0) / dt
    widths = np.array([[v.scan_width_m for v in row] for row in vehicles])
    kin = _kinetics(vehicles, opts.comm_range_m)
    cell = opts.cell_m or float(widths.min()) / 4.0
    all_pts = np.vstack([home[None], gpos.reshape(-1, 2)])
    grid = _grid(area, all_pts, cell, margin=float(widths.max()))
    vmax = float(np.max(kin.max_speed_mps))
    cov = _Coverage(grid, b, n, widths, reach_m=vmax * dt, count_passes=opts.count_passes, dt=dt)
    guide_in = grid.classify(gpos) == _ZONE  # (K, B, N)
    rng = np.random.default_rng(seed)
    track = np.empty((steps + 1, b, n, 2))
    track[0] = gpos[0]
    pos = gpos[0].copy()
    vel = np.zeros((b, n, 2))
    clips = np.zeros(b, dtype=np.int64)
    cls_old = grid.classify(pos)
    gspeed = np.sqrt((gvel * gvel).sum(axis=-1))
    chunk = max(8, min(64, 4096 // (b * n)))
    k_end = steps
    k_done = 0
    kp, kd = opts.track_kp, opts.track_kd
    for k in range(steps):
        up = air[k]
        gv = gvel[k]
        accel = kp * (gpos[k] - pos) + kd * (gv - vel)  # explicit: keep kd·dt ≤ 2
        new_pos, new_vel = step(
            pos,
            vel,
            kin,
            dt,
            rng,
            extra_accel=accel,
            chemistry_weight=opts.drift_weight,
            cruise_mps=gspeed[k],
            active=up,
        )
        grounded = ~up[..., None]
        new_pos = np.where(grounded, gpos[k + 1], new_pos)
        new_vel = np.where(grounded, 0.0, new_vel)
        cls_new = grid.classify(new_pos)
        refuse = up & (
            (cls_new == _NOFLY) | (guide_in[k] & (cls_old == _ZONE) & (cls_new != _ZONE))
        )
        if refuse.any():
            # clip: back onto the planned track (inside the zone, out of no-fly zones)
            new_pos = np.where(refuse[..., None], gpos[k + 1], new_pos)
            new_vel = np.where(refuse[..., None], gv, new_vel)
            cls_new = np.where(refuse, guide_in[k + 1] * _ZONE, cls_new)
            clips += refuse.sum(axis=1)
        pos, vel, cls_old = new_pos, new_vel, cls_new
        track[k + 1] = pos
        if k + 1 - k_done >= chunk or k + 1 == steps:
            on = scan[k_done : k + 1] & air[k_done : k + 1]
            cov.stamp(k_done, times[k_done + 1 : k + 2], track[k_done : k + 2], on)
            k_done = k + 1
            if opts.stop_at_target and np.all(cov.fraction() >= opts.target_coverage - 1e-12):
                k_end = k + 1
                break
    track = track[: k_end + 1]
    up_all = air[:k_end]
    airtime = up_all.sum(axis=0) * dt
    t_target = cov.time_to(opts.target_coverage)
    away = air[: k_end + 1] & (np.sqrt(((track - home) ** 2).sum(axis=-1)) > HOME_CLEAR_M)
    min_sep = _min_separation(track, away)
    off = np.sqrt(((track - gpos[: k_end + 1]) ** 2).sum(axis=-1))
    drift = np.where(air[: k_end + 1], off, 0.0).max(axis=(0, 2))
    energy = (_power(vehicles) * (airtime + 2 * _vertical(vehicles, altitude_m))).sum(axis=1)
    tracks = track[:, 0] if opts.keep_rasters else None
    return _results(opts, cov, grid, t_target, energy, min_sep, times[k_end], drift, clips, tracks)


def _min_separation(track: np.ndarray, present: np.ndarray) -> np.ndarray:
    """Per individual, the smallest distance (m) between two present vehicles over the track
    (K, B, N, 2); ``present`` (K, B, N)."""
    k, b, n = present.shape
    if n < 2:
        return np.full(b, np.inf)
    out = np.full(b, np.inf)
    for s0 in range(0, k, 256):
        t = track[s0 : s0 + 256]
        pr = present[s0 : s0 + 256]
        d = t[..., None, :, :] - t[..., :, None, :]
        d2 = (d * d).sum(axis=-1)
        both = pr[..., None, :] & pr[..., :, None] & ~np.eye(n, dtype=bool)
        out = np.minimum(out, np.sqrt(np.where(both, d2, np.inf).min(axis=(0, 2, 3))))
    return out


def _results(opts, cov, grid, t_target, energy, min_sep, end_s, drift, clips, tracks):
    out = []
    for i in range(cov.b):
        coverage, overlap, count = cov.metrics(i)
        out.append(
            SimResult(
                time_to_target_s=float(t_target[i]),
                coverage=coverage,
                overlap=overlap,
                energy_j=float(energy[i]),
                min_separation_m=float(min_sep[i]),
                end_s=float(end_s),
                max_drift_m=float(drift[i]),
                fence_clips=int(clips[i]),
                target_coverage=opts.target_coverage,
                cell_m=grid.cell,
                x0_m=grid.x0,
                y0_m=grid.y0,
                inside=grid.inside if opts.keep_rasters else None,
                pass_count=count if opts.keep_rasters else None,
                tracks=tracks if i == 0 else None,
            )
        )
    return out


def plan_home_en(plan: Plan) -> tuple[float, float]:
    """The plan's launch point (its first route's start), ENU metres."""
    for vp in plan.vehicles:
        if len(vp.route.points_en):
            return float(vp.route.points_en[0, 0]), float(vp.route.points_en[0, 1])
    hx, hy = plan.area.frame.to_en(*plan.fleet.home_lonlat)
    return float(hx), float(hy)


def simulate_plan(
    plans: Plan | Sequence[Plan], options: SimOptions | None = None, seed: int = 0
) -> list[SimResult]:
    """Simulate one or more plans of the same area and fleet size as one batch."""
    plans = [plans] if isinstance(plans, Plan) else list(plans)
    first = plans[0]
    return simulate_routes(
        first.area,
        plan_home_en(first),
        first.fleet.altitude_m,
        [[vp.route for vp in p.vehicles] for p in plans],
        [[vp.vehicle for vp in p.vehicles] for p in plans],
        options,
        seed,
    )


# ---------------------------------------------------------------------------------- flock


def simulate_flock(
    area: Area,
    home_en: tuple[float, float],
    altitude_m: float,
    vehicles: Sequence[VehicleSpec],
    runs: int = 1,
    options: SimOptions | None = None,
    seed: int = 0,
) -> list[SimResult]:
    """The unoptimised baseline (see ``FLOCK_DEFINITION``): ``runs`` seeded flights of one
    flock of ``vehicles`` as one batch."""
    opts = options or SimOptions()
    b, n = int(runs), len(vehicles)
    rows = [list(vehicles)] * b
    dt = float(opts.dt_s)
    kin = _kinetics(rows, opts.comm_range_m)
    widths = np.array([[v.scan_width_m for v in vehicles]] * b)
    cell = opts.cell_m or float(widths.min()) / 4.0
    home = np.asarray(home_en, dtype=float)
    grid = _grid(area, home[None], cell, margin=float(widths.max()))
    cov = _Coverage(grid, b, n, widths, reach_m=float(np.max(kin.max_speed_mps)) * dt, dt=dt)
    climb = _vertical(rows, altitude_m)
    launch = float(climb.max())  # the flock leaves together
    rng = np.random.default_rng(seed)
    pos = np.broadcast_to(home, (b, n, 2)).copy()
    vel = np.zeros((b, n, 2))
    entered = np.zeros((b, n), bool)
    min_sep = np.full(b, np.inf)
    clips = np.zeros(b, dtype=np.int64)
    tracks = [pos[0].copy()] if opts.keep_rasters else None
    k0 = math.ceil(launch / dt)
    steps = math.ceil(opts.max_time_s / dt)
    goal = cov.unseen_nearest(pos.mean(axis=1))
    next_retarget = 0.0
    vn = kin.speed_mps
    k_end = steps
    done = np.zeros(b, bool)
    for k in range(k0, steps):
        t0, t1 = k * dt, (k + 1) * dt
        centre = pos.mean(axis=1)
        gi, gok = grid.index(goal)
        goal_seen = gok & ~np.isinf(cov.seen_at[np.arange(b) * cov.cells + gi])
        if t0 >= next_retarget or np.any(goal_seen):
            goal = cov.unseen_nearest(centre)
            next_retarget = t0 + opts.retarget_s
        to_goal = goal[:, None, :] - pos
        dist = np.linalg.norm(to_goal, axis=-1, keepdims=True)
        desired = vn[..., None] * to_goal / np.maximum(dist, 1e-9)
        accel = opts.flock_kv * (desired - vel)
        new_pos, new_vel = step(pos, vel, kin, dt, rng, extra_accel=accel)
        cls_new = grid.classify(new_pos)
        refuse = (cls_new == _NOFLY) | (entered & (cls_new != _ZONE))
        refuse &= ~done[:, None]
        if np.any(refuse):
            new_pos = np.where(refuse[..., None], pos, new_pos)
            new_vel = np.where(refuse[..., None], 0.0, new_vel)
            clips += refuse.sum(axis=1)
        over = grid.classify(new_pos) == _ZONE
        entered |= over
        live = ~done[:, None]
        scanning = (over | (grid.classify(pos) == _ZONE)) & live
        cov.stamp(k, np.array([t1]), np.stack([pos, new_pos]), scanning[None])
        if n > 1:
            away = np.sqrt(((new_pos - home) ** 2).sum(axis=-1)) > HOME_CLEAR_M
            near = np.where(away, nearest_distance(new_pos, away), np.inf).min(axis=1)
            min_sep = np.where(done, min_sep, np.minimum(min_sep, near))
        pos = np.where(done[:, None, None], pos, new_pos)
        vel = np.where(done[:, None, None], vel, new_vel)
        if tracks is not None:
            tracks.append(pos[0].copy())
        if (k - k0) % 5 == 4:  # exact times come from the raster afterwards
            done |= cov.fraction() >= opts.target_coverage - 1e-12
            if np.all(done):
                k_end = k + 1
                break
    t_target = cov.time_to(opts.target_coverage)
    end = np.where(np.isfinite(t_target), t_target, k_end * dt)
    airtime = (end - launch)[:, None] * np.ones((1, n))
    energy = (_power(rows) * (airtime + 2 * climb)).sum(axis=1)
    track0 = np.array(tracks) if tracks is not None else None
    return _results(
        opts, cov, grid, t_target, energy, min_sep, k_end * dt, np.zeros(b), clips, track0
    )
