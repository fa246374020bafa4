"""Per-vehicle physical configuration (``--config vehicles.yaml``).

File format (YAML; every key optional, units in the names)::

    defaults:                 # applies to every vehicle
      max_speed_mps: 15       # horizontal speed limit, m/s
      accel_mps2: 3.0         # horizontal acceleration limit, m/s²
      climb_rate_mps: 3.0     # vertical speed limits, m/s
      descent_rate_mps: 1.5
      vertical_accel_mps2: 2.0
      battery_wh: 90.0        # usable battery energy, watt-hours
      hover_power_w: 180.0    # electrical power in hover, watts
      drag_power_w_per_mps2: 0.6   # extra power per (air speed)², W/(m/s)²
      scan_width_m: 40.0      # camera footprint width (reported in the truth log)
      gps_lock_s: 3           # simulated s until the GPS fix (default: --gps-lock-s)
      safety_on: false        # hardware safety switch engaged at start: arming is refused
    vehicles:                 # overrides by system id
      1: {max_speed_mps: 8, scan_width_m: 20}
      3: {battery_wh: 40}

Errors are one line naming the file, the key path and what is allowed.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from pathlib import Path

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError


class ConfigError(Exception):
    """A bad ``--config`` file or flag value (one line, for the CLI)."""


@dataclass(frozen=True)
class VehiclePhysics:
    """Physical limits and energy model of one simulated vehicle (SI units)."""

    max_speed_mps: float = 15.0
    accel_mps2: float = 3.0
    climb_rate_mps: float = 3.0
    descent_rate_mps: float = 1.5
    vertical_accel_mps2: float = 2.0
    battery_wh: float = 90.0
    hover_power_w: float = 180.0
    drag_power_w_per_mps2: float = 0.6
    scan_width_m: float = 40.0
    gps_lock_s: float | None = None  # simulated s until GPS fix (None: the --gps-lock-s flag)
    safety_on: bool = False  # safety switch engaged at start (arming refused until released)


class _PhysicsModel(BaseModel):
    model_config = ConfigDict(extra="forbid")
    max_speed_mps: float | None = Field(None, gt=0, le=100)
    accel_mps2: float | None = Field(None, gt=0, le=50)
    climb_rate_mps: float | None = Field(None, gt=0, le=30)
    descent_rate_mps: float | None = Field(None, gt=0, le=30)
    vertical_accel_mps2: float | None = Field(None, gt=0, le=50)
    battery_wh: float | None = Field(None, gt=0, le=100000)
    hover_power_w: float | None = Field(None, gt=0, le=100000)
    drag_power_w_per_mps2: float | None = Field(None, ge=0, le=1000)
    scan_width_m: float | None = Field(None, gt=0, le=10000)
    gps_lock_s: float | None = Field(None, ge=0, le=1e6)
    safety_on: bool | None = None


class _FileModel(BaseModel):
    model_config = ConfigDict(extra="forbid")
    defaults: _PhysicsModel = _PhysicsModel()
    vehicles: dict[int, _PhysicsModel] = {}


def _apply(base: VehiclePhysics, model: _PhysicsModel) -> VehiclePhysics:
    given = {f.name: getattr(model, f.name) for f in fields(VehiclePhysics)}
    return replace(base, **{k: v for k, v in given.items() if v is not None})


def load_physics(path: str | None, count: int) -> list[VehiclePhysics]:
    """The physics of vehicles with system ids 1..count, from ``path`` (or defaults)."""
    if path is None:
        return [VehiclePhysics() for _ in range(count)]
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read the vehicle config ({exc.strerror})") from None
    try:
        raw = yaml.safe_load(text) or {}
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML ({str(exc).splitlines()[0]})") from None
    try:
        model = _FileModel.model_validate(raw)
    except ValidationError as exc:
        err = exc.errors()[0]
        where = ".".join(str(p) for p in err["loc"]) or "(top level)"
        raise ConfigError(
            f"{path}: {where}: {err['msg']} (got {err.get('input')!r}); keys and ranges are "
            "listed in fakevehicle/config.py"
        ) from None
    unknown = sorted(set(model.vehicles) - set(range(1, count + 1)))
    if unknown:
        raise ConfigError(
            f"{path}: vehicles: system id {unknown[0]} is not simulated (ids are 1..{count}); "
            "raise --count or remove the entry"
        )
    base = _apply(VehiclePhysics(), model.defaults)
    return [
        _apply(base, model.vehicles[i]) if i in model.vehicles else base
        for i in range(1, count + 1)
    ]
