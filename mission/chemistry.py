"""Swarm chemistry (Sayama 2009) per drone, in metres and seconds, vectorised.

Definition followed: the per-step update of Sayama's SwarmChemistry 1.2.0 as specified in
``shared/research/swarm_chemistry.md`` §1.3 (our own code, written from that specification).
For agent i with its own recipe (R, Vn, Vmin, Vmax, c1..c5), synchronously (every agent reads
the others' current state; all move after every velocity is computed):

1. neighbours N_i = {j ≠ i : |x_j − x_i|² < R_i²} (each agent its own R, so not symmetric);
2. no neighbours ("straying"): a = U[−0.5, 0.5)² (no c4 test on this branch);
3. otherwise a = c1·(x̄ − x_i) + c2·(v̄ − v_i) + c3·Σ_j (x_i − x_j)/d²_ij (d² := 0.001 when 0),
   x̄, v̄ the neighbours' mean position and velocity, and with probability c4 a kick
   U[−5, 5)²;
4. v' = v + a, clamped to Vmax; pace-keeping v' += c5·(Vn − |v'|)·v'/|v'|, clamped to Vmax;
5. (the paper's extension) a floor at Vmin: |v'| < Vmin → v' scaled up to Vmin;
6. x ← x + v'.

Units and rescaling. Sayama's pixels and steps become metres and seconds: 1 pixel = 1 m and one
step = 1 s. Then c1 is in 1/s², c2 in 1/s, c3 in m²/s², c4 a probability per second, c5 a
fraction per second; R, Vn, Vmin, Vmax keep their recipe units (m, m/s). With a time step
``dt_s`` the rule is integrated as an acceleration: ``swarm_acceleration`` returns m/s² (the
velocity change per second of Sayama's step), ``step`` applies Δv = a·dt_s. The random kick
keeps its per-second statistics: it fires with probability 1 − (1 − c4)^dt_s per step and
changes the velocity by U[−5, 5)² m/s at once (an impulse; returned as that Δv / dt_s).
Straying is U[−0.5, 0.5)² m/s². Pace-keeping relaxes the speed by 1 − (1 − c5)^dt_s per step.
So at ``dt_s = 1`` (and with no Vmin floor, no stabilisation and no extra acceleration)
``step`` is exactly Sayama's update.

Stabilisation (the paper's "corrective forces of mutual attraction"): an agent whose nearest
other agent is farther than its communication range is pulled towards that agent with
``stabilisation_gain × (distance − range)`` m/s², until it is back within range.

Shapes: positions and velocities are (..., N, 2) arrays (local ENU metres, m/s) with any
leading batch axes (e.g. B individuals of a GA population × N drones); the ``Kinetics``
arrays are (N,) or broadcastable to (..., N). Dense pairwise arrays are used for batches and
small swarms; an unbatched swarm of more than ``KDTREE_MIN_AGENTS`` agents uses scipy's
cKDTree for its neighbours. This module is pure (no I/O); randomness comes only from the
``numpy.random.Generator`` passed in, so a seed makes every run identical.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

__all__ = [
    "DEFAULT_COMM_RANGE_M",
    "DEFAULT_STABILISATION_GAIN",
    "KDTREE_MIN_AGENTS",
    "SAYAMA_RANGES",
    "Kinetics",
    "nearest_distance",
    "step",
    "swarm_acceleration",
]

SAYAMA_RANGES: dict[str, tuple[float, float]] = {
    "perception_radius_m": (0.0, 300.0),
    "speed_mps": (0.0, 20.0),
    "max_speed_mps": (0.0, 40.0),
    "cohesion": (0.0, 1.0),
    "alignment": (0.0, 1.0),
    "separation": (0.0, 100.0),
    "random_steering": (0.0, 0.5),
    "self_propulsion": (0.0, 1.0),
}
"""Sayama's published parameter ranges (pixels/steps; here metres/seconds)."""

DEFAULT_COMM_RANGE_M = 1000.0
"""Communication range (m) used when a vehicle gives none: beyond it from every other agent,
stabilisation pulls the agent back."""

DEFAULT_STABILISATION_GAIN = 0.05
"""Stabilisation pull per metre beyond the communication range, 1/s² (m/s² per m)."""

KDTREE_MIN_AGENTS = 300
"""Unbatched swarms above this many agents find neighbours with a KD-tree."""

_ZERO_D2 = 0.001  # Sayama: a squared distance of 0 counts as 0.001 (pixels² → m²)
_ZERO_SPEED = 0.001
_STRAY_HALF = 0.5  # straying acceleration U[-0.5, 0.5) m/s²
_KICK_HALF = 5.0  # random steering kick U[-5, 5) m/s


@dataclass(frozen=True, eq=False)
class Kinetics:
    """Per-agent chemistry parameters, each an array of shape (N,) or broadcastable to (B, N).

    Units (see the module docstring for the rescaling of Sayama's pixels and steps):
    ``perception_radius_m`` R (m), ``speed_mps`` Vn, ``min_speed_mps`` Vmin and
    ``max_speed_mps`` Vmax (m/s), ``cohesion`` c1 (1/s²), ``alignment`` c2 (1/s),
    ``separation`` c3 (m²/s²), ``random_steering`` c4 (probability per second),
    ``self_propulsion`` c5 (fraction per second), ``comm_range_m`` (m, inf: no stabilisation),
    ``stabilisation_gain`` (1/s²).
    """

    perception_radius_m: np.ndarray
    speed_mps: np.ndarray
    min_speed_mps: np.ndarray
    max_speed_mps: np.ndarray
    cohesion: np.ndarray
    alignment: np.ndarray
    separation: np.ndarray
    random_steering: np.ndarray
    self_propulsion: np.ndarray
    comm_range_m: np.ndarray
    stabilisation_gain: np.ndarray

    def __post_init__(self) -> None:
        for f in fields(self):
            value = np.asarray(getattr(self, f.name), dtype=float)
            if not np.all(np.isfinite(value) | (f.name == "comm_range_m")):
                raise ValueError(f"Kinetics.{f.name} has a non-finite value")
            if np.any(value < 0):
                raise ValueError(f"Kinetics.{f.name} has a negative value")
            object.__setattr__(self, f.name, value)
        if np.any(self.min_speed_mps > self.max_speed_mps):
            raise ValueError("Kinetics.min_speed_mps exceeds max_speed_mps")

    @classmethod
    def from_vehicles(
        cls,
        vehicles: Sequence[Any],
        *,
        comm_range_m: float | Sequence[float] = DEFAULT_COMM_RANGE_M,
        stabilisation_gain: float = DEFAULT_STABILISATION_GAIN,
    ) -> Kinetics:
        """Kinetics of ``vehicles`` (``mission.recipes.VehicleSpec``: their recipe defaults),
        in fleet order, shape (N,)."""
        if not vehicles:
            raise ValueError("Kinetics.from_vehicles needs at least one vehicle")

        def col(name: str) -> np.ndarray:
            return np.array([float(getattr(v, name)) for v in vehicles])

        n = len(vehicles)
        return cls(
            perception_radius_m=col("perception_radius_m"),
            speed_mps=col("speed_mps"),
            min_speed_mps=col("min_speed_mps"),
            max_speed_mps=np.maximum(col("max_speed_mps"), col("speed_mps")),
            cohesion=col("cohesion"),
            alignment=col("alignment"),
            separation=col("separation"),
            random_steering=col("random_steering"),
            self_propulsion=col("self_propulsion"),
            comm_range_m=np.broadcast_to(np.asarray(comm_range_m, dtype=float), (n,)).copy(),
            stabilisation_gain=np.full(n, float(stabilisation_gain)),
        )

    @classmethod
    def uniform(cls, n: int, **values: float) -> Kinetics:
        """N agents with the same parameters (keyword per field; unnamed ones default to
        Sayama-like values: R 50 m, Vn 5, Vmin 0, Vmax 10 m/s, c1..c5 0, no stabilisation)."""
        base = {
            "perception_radius_m": 50.0,
            "speed_mps": 5.0,
            "min_speed_mps": 0.0,
            "max_speed_mps": 10.0,
            "cohesion": 0.0,
            "alignment": 0.0,
            "separation": 0.0,
            "random_steering": 0.0,
            "self_propulsion": 0.0,
            "comm_range_m": math.inf,
            "stabilisation_gain": DEFAULT_STABILISATION_GAIN,
        }
        unknown = set(values) - set(base)
        if unknown:
            raise TypeError(f"unknown Kinetics fields: {', '.join(sorted(unknown))}")
        base.update(values)
        return cls(**{k: np.full(n, float(v)) for k, v in base.items()})

    def replace(self, **arrays: Any) -> Kinetics:
        """A copy with some fields changed (e.g. a GA individual's (B, N) speeds)."""
        current = {f.name: getattr(self, f.name) for f in fields(self)}
        current.update(arrays)
        return Kinetics(**current)


# ------------------------------------------------------------------------------ neighbours


def _dense_terms(
    pos: np.ndarray, vel: np.ndarray, kin: Kinetics
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(cohesion Δ, alignment Δ, separation sum, neighbour count, nearest distance) by dense
    pairwise arrays over the last-but-one axis; any leading batch axes."""
    n = pos.shape[-2]
    d = pos[..., None, :, :] - pos[..., :, None, :]  # d[..., i, j] = x_j − x_i
    d2 = np.einsum("...k,...k->...", d, d)
    eye = np.eye(n, dtype=bool)
    radius = np.broadcast_to(kin.perception_radius_m, pos.shape[:-1])
    w = (d2 < (radius * radius)[..., :, None]) & ~eye
    count = w.sum(axis=-1)
    safe = np.maximum(count, 1)[..., None]
    wf = w.astype(float)
    cohesion = np.einsum("...ij,...ijk->...ik", wf, d) / safe  # x̄ − x_i
    alignment = np.einsum("...ij,...jk->...ik", wf, vel) / safe - vel  # v̄ − v_i
    inv = wf / np.where(d2 == 0.0, _ZERO_D2, d2)
    separation = -np.einsum("...ij,...ijk->...ik", inv, d)  # Σ (x_i − x_j)/d²
    nearest = np.sqrt(np.min(np.where(eye, np.inf, d2), axis=-1)) if n > 1 else None
    if nearest is None:
        nearest = np.full(pos.shape[:-1], np.inf)
    return cohesion, alignment, separation, count, nearest


def _tree_terms(
    pos: np.ndarray, vel: np.ndarray, kin: Kinetics
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The same terms as ``_dense_terms`` for one unbatched swarm (N, 2), via a KD-tree."""
    n = pos.shape[0]
    radius = np.broadcast_to(kin.perception_radius_m, (n,))
    tree = cKDTree(pos)
    pairs = tree.sparse_distance_matrix(tree, float(radius.max()), output_type="ndarray")
    i, j = pairs["i"], pairs["j"]
    d2 = pairs["v"] ** 2
    keep = (i != j) & (d2 < radius[i] ** 2)
    i, j, d2 = i[keep], j[keep], d2[keep]
    count = np.bincount(i, minlength=n)
    safe = np.maximum(count, 1)[:, None]
    diff = pos[j] - pos[i]

    def rowsum(values: np.ndarray) -> np.ndarray:
        out = np.zeros((n, 2))
        out[:, 0] = np.bincount(i, weights=values[:, 0], minlength=n)
        out[:, 1] = np.bincount(i, weights=values[:, 1], minlength=n)
        return out

    cohesion = rowsum(diff) / safe
    alignment = rowsum(vel[j]) / safe - vel
    separation = -rowsum(diff / np.where(d2 == 0.0, _ZERO_D2, d2)[:, None])
    if n > 1:
        dist, _ = tree.query(pos, k=2)
        nearest = dist[:, 1]
    else:
        nearest = np.full(n, np.inf)
    return cohesion, alignment, separation, count, nearest


def _terms(
    pos: np.ndarray, vel: np.ndarray, kin: Kinetics
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    if pos.ndim == 2 and pos.shape[0] > KDTREE_MIN_AGENTS:
        return _tree_terms(pos, vel, kin)
    return _dense_terms(pos, vel, kin)


def nearest_distance(pos: np.ndarray) -> np.ndarray:
    """Distance (m) from each agent to its nearest other agent, shape pos.shape[:-1]
    (inf for a lone agent)."""
    pos = np.asarray(pos, dtype=float)
    n = pos.shape[-2]
    if n < 2:
        return np.full(pos.shape[:-1], np.inf)
    if pos.ndim == 2 and n > KDTREE_MIN_AGENTS:
        dist, _ = cKDTree(pos).query(pos, k=2)
        return dist[:, 1]
    d = pos[..., None, :, :] - pos[..., :, None, :]
    d2 = np.einsum("...k,...k->...", d, d)
    return np.sqrt(np.min(np.where(np.eye(n, dtype=bool), np.inf, d2), axis=-1))


# ------------------------------------------------------------------------------ the rule


def _acceleration(
    pos: np.ndarray, vel: np.ndarray, kin: Kinetics, rng: np.random.Generator, dt_s: float
) -> tuple[np.ndarray, np.ndarray]:
    cohesion, alignment, separation, count, nearest = _terms(pos, vel, kin)
    shape = pos.shape[:-1]
    # Always draw the same numbers in the same order, whichever branch applies (determinism).
    u_stray = rng.random((*shape, 2))
    u_fire = rng.random(shape)
    u_kick = rng.random((*shape, 2))
    c1 = kin.cohesion[..., None]
    c2 = kin.alignment[..., None]
    c3 = kin.separation[..., None]
    a = c1 * cohesion + c2 * alignment + c3 * separation
    p_kick = 1.0 - (1.0 - np.broadcast_to(kin.random_steering, shape)) ** dt_s
    kick = (u_fire < p_kick)[..., None] * (2.0 * _KICK_HALF * u_kick - _KICK_HALF) / dt_s
    stray = 2.0 * _STRAY_HALF * u_stray - _STRAY_HALF
    alone = (count == 0)[..., None]
    return np.where(alone, stray, a + kick), nearest


def swarm_acceleration(
    pos: np.ndarray,
    vel: np.ndarray,
    kin: Kinetics,
    rng: np.random.Generator,
    dt_s: float = 1.0,
) -> np.ndarray:
    """Sayama's chemistry acceleration of every agent, m/s², shape pos.shape.

    ``pos`` (..., N, 2) local ENU metres, ``vel`` (..., N, 2) m/s. The result is the velocity
    change per second of Sayama's step (1 pixel = 1 m, 1 step = 1 s); the random-steering kick
    (probability 1 − (1 − c4)^dt_s per call) is returned as its Δv / dt_s, so that
    ``vel + a·dt_s`` applies it at once. Speed clamps, pace-keeping and stabilisation are
    ``step``'s job.
    """
    pos = np.asarray(pos, dtype=float)
    vel = np.asarray(vel, dtype=float)
    a, _ = _acceleration(pos, vel, kin, rng, float(dt_s))
    return a


def _clamp_max(v: np.ndarray, vmax: np.ndarray) -> np.ndarray:
    s = np.sqrt(np.einsum("...k,...k->...", v, v))
    scale = np.where(s > vmax, vmax / np.maximum(s, 1e-300), 1.0)
    return v * scale[..., None]


def step(
    pos: np.ndarray,
    vel: np.ndarray,
    kin: Kinetics,
    dt_s: float,
    rng: np.random.Generator,
    *,
    extra_accel: np.ndarray | None = None,
    chemistry_weight: float | np.ndarray = 1.0,
    cruise_mps: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Advance every agent by ``dt_s`` seconds → (new positions m, new velocities m/s).

    Δv = (chemistry_weight · swarm_acceleration + stabilisation + extra_accel) · dt_s, then
    clamped to Vmax, pace-kept towards the normal speed (``cruise_mps`` when given, else Vn) by
    1 − (1 − c5)^dt_s, clamped to Vmax again, and floored at Vmin; positions advance by the new
    velocity × dt_s. ``extra_accel`` (m/s², broadcastable to pos.shape) lets a caller add its
    own steering, e.g. tracking a planned route; ``chemistry_weight`` (scalar or (..., N))
    scales the chemistry part. A zero velocity cannot be floored (it has no direction) and
    stays zero. Geofencing is the caller's: this moves agents freely in the plane.
    """
    pos = np.asarray(pos, dtype=float)
    vel = np.asarray(vel, dtype=float)
    dt_s = float(dt_s)
    if not dt_s > 0:
        raise ValueError(f"dt_s = {dt_s}; the time step must be positive")
    a, nearest = _acceleration(pos, vel, kin, rng, dt_s)
    a = a * np.asarray(chemistry_weight, dtype=float)[..., None]
    comm = np.broadcast_to(kin.comm_range_m, nearest.shape)
    beyond = np.isfinite(nearest) & (nearest > comm)
    if np.any(beyond):
        a = a + _stabilisation(pos, nearest, comm, kin.stabilisation_gain, beyond)
    if extra_accel is not None:
        a = a + extra_accel
    shape = pos.shape[:-1]
    vmax = np.broadcast_to(kin.max_speed_mps, shape)
    v = _clamp_max(vel + a * dt_s, vmax)
    s = np.sqrt(np.einsum("...k,...k->...", v, v))
    s_safe = np.where(s == 0.0, _ZERO_SPEED, s)
    vn = np.broadcast_to(kin.speed_mps if cruise_mps is None else cruise_mps, shape)
    k5 = 1.0 - (1.0 - np.broadcast_to(kin.self_propulsion, shape)) ** dt_s
    v = _clamp_max(v + (k5 * (vn - s) / s_safe)[..., None] * v, vmax)
    s = np.sqrt(np.einsum("...k,...k->...", v, v))
    vmin = np.broadcast_to(kin.min_speed_mps, shape)
    floor = (s < vmin) & (s > 0.0)
    v = v * np.where(floor, vmin / np.where(s > 0.0, s, 1.0), 1.0)[..., None]
    return pos + v * dt_s, v


def _stabilisation(
    pos: np.ndarray,
    nearest: np.ndarray,
    comm: np.ndarray,
    gain: np.ndarray,
    beyond: np.ndarray,
) -> np.ndarray:
    """Pull (m/s²) of each agent beyond communication range towards its nearest agent."""
    n = pos.shape[-2]
    if pos.ndim == 2 and n > KDTREE_MIN_AGENTS:
        _, idx = cKDTree(pos).query(pos, k=2)
        other = pos[idx[:, 1]]
    else:
        d = pos[..., None, :, :] - pos[..., :, None, :]
        d2 = np.einsum("...k,...k->...", d, d)
        d2 = np.where(np.eye(n, dtype=bool), np.inf, d2)
        j = np.argmin(d2, axis=-1)
        other = np.take_along_axis(pos, j[..., None].repeat(2, axis=-1), axis=-2)
    direction = (other - pos) / np.maximum(nearest, 1e-9)[..., None]
    pull = np.broadcast_to(gain, nearest.shape) * np.maximum(nearest - comm, 0.0)
    return np.where(beyond[..., None], direction * pull[..., None], 0.0)
