"""Vectorised point-mass dynamics of every simulated vehicle (numpy, local NED metres).

One ``World`` holds all N vehicles as arrays, so stepping 500 vehicles costs about as much as
stepping one. Each vehicle's flight logic (``vehicle.py``) only writes its control row:

- ``CTRL_IDLE``: on the ground (or crashed), no motion;
- ``CTRL_POSITION``: fly to ``target_ned`` at up to ``cruise_mps`` horizontally, arriving with
  ``pass_speed_mps`` (0 stops there; a waypoint that is passed through keeps some speed),
  vertical speed within ``climb_mps`` / ``descent_mps``; when ``path_remaining_m`` is set the
  target is a look-ahead point on a mission leg and braking is for the leg's end that far on;
- ``CTRL_VELOCITY``: track ``target_vel_ned`` (m/s), clipped to the vehicle's limits.

Accelerations are limited horizontally and vertically; the ground (flat, at the origin's
altitude, ``down = 0``) stops descent. Wind (m/s, NED) is compensated by the controllers (they
track ground position and velocity) but limits the ground speed: the air-relative speed never
exceeds ``max_speed_mps``, and the battery pays for air speed. Battery energy drains with hover
power plus a drag term ∝ air speed² while armed. GPS noise is a first-order Gauss-Markov error
added to the *reported* position only; ``pos_ned`` is ground truth.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from fakevehicle.config import VehiclePhysics

CTRL_IDLE = 0
CTRL_POSITION = 1
CTRL_VELOCITY = 2

_POSITION_GAIN = 1.2  # 1/s: speed per metre of error close to a target
_GPS_NOISE_TAU_S = 30.0  # correlation time of the GPS error, seconds
_FALL_SPEED_MPS = 12.0  # a crashed or unpowered vehicle drops at this speed to the ground


class World:
    """All vehicles' state and control arrays; ``step(dt)`` advances them by dt seconds."""

    def __init__(
        self,
        start_ned: np.ndarray,
        physics: Sequence[VehiclePhysics],
        *,
        wind_ned: Sequence[float] = (0.0, 0.0, 0.0),
        gust_mps: float = 0.0,
        gps_noise_m: float = 0.0,
        seed: int = 0,
    ) -> None:
        n = len(physics)
        self.n = n
        self.rng = np.random.default_rng(seed)
        self.pos_ned = np.array(start_ned, dtype=float).reshape(n, 3)
        self.vel_ned = np.zeros((n, 3))
        self.accel_ned = np.zeros((n, 3))
        self.ctrl = np.zeros(n, dtype=np.int8)
        self.target_ned = self.pos_ned.copy()
        self.target_vel_ned = np.zeros((n, 3))
        self.pass_speed_mps = np.zeros(n)
        self.path_remaining_m = np.full(n, np.nan)  # along-path distance to the leg's end
        self.max_speed_mps = np.array([p.max_speed_mps for p in physics])
        self.cruise_mps = self.max_speed_mps.copy()
        self.accel_mps2 = np.array([p.accel_mps2 for p in physics])
        self.vaccel_mps2 = np.array([p.vertical_accel_mps2 for p in physics])
        self.max_climb_mps = np.array([p.climb_rate_mps for p in physics])
        self.max_descent_mps = np.array([p.descent_rate_mps for p in physics])
        self.climb_mps = self.max_climb_mps.copy()
        self.descent_mps = self.max_descent_mps.copy()
        self.capacity_wh = np.array([p.battery_wh for p in physics])
        self.energy_wh = self.capacity_wh.copy()
        self.hover_power_w = np.array([p.hover_power_w for p in physics])
        self.drag_w = np.array([p.drag_power_w_per_mps2 for p in physics])
        self.powered = np.zeros(n, dtype=bool)
        self.alive = np.ones(n, dtype=bool)
        self.wind_ned = np.asarray(wind_ned, dtype=float)
        self.gust_mps = float(gust_mps)
        self.gps_noise_m = float(gps_noise_m)
        self.gps_error_ned = np.zeros((n, 3))
        self._gust_ned = np.zeros((n, 3))

    # ----------------------------------------------------------------------------- queries
    def battery_fraction(self) -> np.ndarray:
        """Remaining battery energy as a fraction 0..1 per vehicle."""
        return np.clip(self.energy_wh / self.capacity_wh, 0.0, 1.0)

    def reported_ned(self) -> np.ndarray:
        """Position as the vehicle's GPS/EKF reports it: truth plus the GPS error (metres)."""
        return self.pos_ned + self.gps_error_ned

    def reported_ned_of(self, i: int) -> np.ndarray:
        """The reported position of vehicle ``i`` alone (cheap for per-vehicle telemetry)."""
        return self.pos_ned[i] + self.gps_error_ned[i]

    def battery_fraction_of(self, i: int) -> float:
        """Remaining battery fraction of vehicle ``i`` alone."""
        return min(max(float(self.energy_wh[i] / self.capacity_wh[i]), 0.0), 1.0)

    def height_m(self) -> np.ndarray:
        """Height above the (flat) ground, metres."""
        return -self.pos_ned[:, 2]

    # ------------------------------------------------------------------------------- step
    def step(self, dt: float) -> None:
        """Advance every vehicle by ``dt`` simulated seconds."""
        if dt <= 0:
            return
        pos, vel = self.pos_ned, self.vel_ned
        desired = np.zeros((self.n, 3))

        # position control: brake so as to arrive at pass_speed, proportional close in
        err = self.target_ned - pos
        dist_h = np.hypot(err[:, 0], err[:, 1])
        # on a path leg the target is a point ahead on the line; brake for the leg's end
        to_go = np.where(np.isnan(self.path_remaining_m), dist_h, self.path_remaining_m)
        limit_h = np.minimum(self.cruise_mps, self.max_speed_mps)
        brake = np.sqrt(self.pass_speed_mps**2 + 1.6 * self.accel_mps2 * to_go)
        speed_h = np.minimum(
            limit_h, np.minimum(brake, _POSITION_GAIN * to_go + self.pass_speed_mps)
        )
        with np.errstate(invalid="ignore", divide="ignore"):
            unit = np.where(dist_h[:, None] > 1e-6, err[:, :2] / dist_h[:, None], 0.0)
        pos_h = unit * speed_h[:, None]
        ez = err[:, 2]
        vz_mag = np.minimum(
            np.sqrt(1.6 * self.vaccel_mps2 * np.abs(ez)), _POSITION_GAIN * np.abs(ez)
        )
        pos_vz = np.clip(np.sign(ez) * vz_mag, -self.climb_mps, self.descent_mps)

        # velocity control: track the commanded velocity within the limits
        tv = self.target_vel_ned
        tv_h = np.hypot(tv[:, 0], tv[:, 1])
        with np.errstate(invalid="ignore", divide="ignore"):
            scale = np.where(tv_h > self.max_speed_mps, self.max_speed_mps / tv_h, 1.0)
        vel_h = tv[:, :2] * scale[:, None]
        vel_vz = np.clip(tv[:, 2], -self.max_climb_mps, self.max_descent_mps)

        is_pos = self.ctrl == CTRL_POSITION
        is_vel = self.ctrl == CTRL_VELOCITY
        desired[:, :2] = np.where(is_pos[:, None], pos_h, np.where(is_vel[:, None], vel_h, 0.0))
        desired[:, 2] = np.where(is_pos, pos_vz, np.where(is_vel, vel_vz, 0.0))

        # wind: the air-relative horizontal speed is capped at max_speed
        wind = self._wind(dt)
        air = desired[:, :2] - wind[:, :2]
        air_speed = np.hypot(air[:, 0], air[:, 1])
        with np.errstate(invalid="ignore", divide="ignore"):
            over = np.where(air_speed > self.max_speed_mps, self.max_speed_mps / air_speed, 1.0)
        desired[:, :2] = wind[:, :2] + air * over[:, None]

        # acceleration limits
        dv = desired - vel
        dv_h = np.hypot(dv[:, 0], dv[:, 1])
        max_dv_h = self.accel_mps2 * dt
        with np.errstate(invalid="ignore", divide="ignore"):
            sh = np.where(dv_h > max_dv_h, max_dv_h / dv_h, 1.0)
        dv[:, :2] *= sh[:, None]
        dv[:, 2] = np.clip(dv[:, 2], -self.vaccel_mps2 * dt, self.vaccel_mps2 * dt)
        vel += dv
        self.accel_ned = dv / dt

        idle = self.ctrl == CTRL_IDLE
        vel[idle & self.alive] = 0.0
        dead = ~self.alive | (~self.powered & (pos[:, 2] < 0.0))  # crashed, or motors off aloft
        if dead.any():
            vel[dead, :2] = 0.0
            vel[dead, 2] = np.where(pos[dead, 2] < 0.0, _FALL_SPEED_MPS, 0.0)
        pos += vel * dt

        grounded = pos[:, 2] >= 0.0
        pos[grounded, 2] = 0.0
        vel[grounded, 2] = np.minimum(vel[grounded, 2], 0.0)

        # battery
        air_v = vel - wind
        air2 = np.einsum("ij,ij->i", air_v[:, :2], air_v[:, :2])
        power = np.where(self.powered & self.alive, self.hover_power_w + self.drag_w * air2, 0.0)
        self.energy_wh = np.maximum(self.energy_wh - power * dt / 3600.0, 0.0)

        if self.gps_noise_m > 0:
            a = np.exp(-dt / _GPS_NOISE_TAU_S)
            sigma = self.gps_noise_m * np.sqrt(1.0 - a * a)
            noise = self.rng.normal(0.0, sigma, (self.n, 3))
            noise[:, 2] *= 1.5
            self.gps_error_ned = a * self.gps_error_ned + noise

    def _wind(self, dt: float) -> np.ndarray:
        """Wind per vehicle this step (m/s NED): the mean wind plus gusts."""
        if self.gust_mps <= 0:
            return np.broadcast_to(self.wind_ned, (self.n, 3))
        a = np.exp(-dt / 5.0)
        self._gust_ned = a * self._gust_ned + self.rng.normal(
            0.0, self.gust_mps * np.sqrt(1.0 - a * a), (self.n, 3)
        )
        self._gust_ned[:, 2] *= 0.2
        return self.wind_ned + self._gust_ned
