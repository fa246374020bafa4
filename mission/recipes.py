"""Recipes (the paper's 10 kinetic parameters per drone type) and the fleet configuration.

A fleet YAML gives the swarm's home/entry point, the mission altitude, the lane sidelap, the
recipes and the vehicles (each with a recipe and an autopilot connection string). Every kinetic
parameter (KP1..KP10) is either a number (fixed) or ``{min, max, default}`` (tunable by the
later GA); both become a ``ParamRange``. ``parse_fleet`` validates the text with pydantic and
resolves it into a ``Fleet`` of concrete ``VehicleSpec`` values (the recipe defaults) that the
planner uses. Every problem is one ``FleetConfigError`` line naming the file, the key path, the
offending value and the allowed range or choices.

Units: metres, seconds, m/s, m/s², watts; home in WGS84 degrees (altitude metres AMSL).
This module does no I/O: callers pass the file text and a ``source`` name for messages.
"""

from __future__ import annotations

import dataclasses
import math
import re
import types
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Annotated, Any, Union, get_args, get_origin

import yaml
from pydantic import BaseModel, ConfigDict, Field, PlainValidator, ValidationError, model_validator

from mission.errors import FleetConfigError

__all__ = [
    "AUTOPILOTS",
    "KINETIC_PARAMETERS",
    "Fleet",
    "FleetFile",
    "Home",
    "ParamRange",
    "Recipe",
    "VehicleEntry",
    "VehicleSpec",
    "layer_altitude_m",
    "parse_fleet",
]

KINETIC_PARAMETERS: tuple[str, ...] = (
    "perception_radius_m",  # KP1 R
    "speed_mps",  # KP2 Vn
    "min_speed_mps",  # KP3 Vmin
    "max_speed_mps",  # KP4 Vmax
    "cohesion",  # KP5 c1
    "alignment",  # KP6 c2
    "separation",  # KP7 c3
    "random_steering",  # KP8 c4
    "self_propulsion",  # KP9 c5
    "scan_width_m",  # KP10 s
)
"""The recipe field names of the paper's kinetic parameters, in KP1..KP10 order."""

AUTOPILOTS: tuple[str, ...] = ("auto", "px4", "ardupilot")
ON_REAPPEAR: tuple[str, ...] = ("rtl", "rejoin")
"""What a vehicle lost in flight (silent for good) does when it is heard again: ``rtl``, return
to launch (its work stays with the others), or ``rejoin``, take a share of what is left."""

_VEHICLE_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
_NO_VALUE = object()


# --------------------------------------------------------------------------- value types


@dataclass(frozen=True)
class ParamRange:
    """Allowed range and default of one kinetic parameter, in that parameter's unit.

    A fixed parameter has ``min == max == default``. Invariant: min ≤ default ≤ max.
    """

    min: float
    max: float
    default: float

    def __post_init__(self) -> None:
        if not (self.min <= self.default <= self.max):
            raise ValueError(
                f"ParamRange needs min ≤ default ≤ max, got {self.min}, {self.default}, {self.max}"
            )

    @classmethod
    def fixed(cls, value: float) -> ParamRange:
        """A non-tunable parameter."""
        return cls(value, value, value)

    @property
    def is_fixed(self) -> bool:
        return self.min == self.max

    def contains(self, value: float) -> bool:
        return self.min <= value <= self.max

    def clip(self, value: float) -> float:
        """``value`` limited to [min, max]."""
        return min(self.max, max(self.min, value))


class _Problem(ValueError):
    """A validation problem at ``subpath`` (relative to the pydantic location) with a message."""

    def __init__(self, subpath: tuple[str | int, ...], value: Any, text: str) -> None:
        super().__init__(text)
        self.subpath = subpath
        self.value = value
        self.text = text


def _fmt(x: Any) -> str:
    if isinstance(x, bool):
        return str(x).lower()
    if isinstance(x, int):
        return str(x)
    if isinstance(x, float):
        if math.isfinite(x) and x.is_integer() and abs(x) < 1e15:
            return str(int(x))
        return f"{x:g}" if math.isfinite(x) else str(x)
    if isinstance(x, str):
        return repr(x)
    if x is None:
        return "null (empty)"
    text = repr(x)
    return text if len(text) <= 60 else text[:57] + "..."


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _span(lo: float, hi: float, unit: str, hi_open: bool = False) -> str:
    close = ")" if hi_open else "]"
    return f"[{_fmt(lo)}, {_fmt(hi)}{close}" + (f" {unit}" if unit else "")


def _kp_converter(lo: float, hi: float, unit: str) -> Callable[[Any], ParamRange]:
    """Converter for a kinetic parameter: number or {min, max, default} within [lo, hi]."""

    def convert(v: Any) -> ParamRange:
        if isinstance(v, ParamRange):
            values: dict[str, float] = dataclasses.asdict(v)
            fixed = v.is_fixed
        elif _is_number(v):
            values = {"min": float(v), "max": float(v), "default": float(v)}
            fixed = True
        elif isinstance(v, dict):
            for key in v:
                if key not in ("min", "max", "default"):
                    raise _Problem(
                        (str(key),),
                        _NO_VALUE,
                        "is not a known key; a range has exactly min, max and default",
                    )
            for key in ("min", "max", "default"):
                if key not in v:
                    raise _Problem(
                        (key,),
                        _NO_VALUE,
                        "is missing; a range needs min, max and default (or give one number)",
                    )
                if not _is_number(v[key]):
                    raise _Problem((key,), v[key], "is not a number; give a number")
            values = {k: float(v[k]) for k in ("min", "max", "default")}
            fixed = False
        else:
            raise _Problem(
                (), v, "is not a number or a {min, max, default} mapping; give one of those"
            )
        for key in ("min", "max", "default"):
            x = values[key]
            if not (lo <= x <= hi):
                raise _Problem(
                    () if fixed else (key,),
                    x,
                    f"is outside the allowed range {_span(lo, hi, unit)}; set it within the range",
                )
        if values["min"] > values["max"]:
            raise _Problem(
                ("min",),
                values["min"],
                f"is greater than max = {_fmt(values['max'])}; swap min and max",
            )
        if not (values["min"] <= values["default"] <= values["max"]):
            raise _Problem(
                ("default",),
                values["default"],
                f"is outside min..max [{_fmt(values['min'])}, {_fmt(values['max'])}]; "
                "set it within the range",
            )
        return ParamRange(values["min"], values["max"], values["default"])

    return convert


def _kp(lo: float, hi: float, unit: str) -> PlainValidator:
    """Pydantic validator for a kinetic parameter within [lo, hi]."""
    return PlainValidator(_kp_converter(lo, hi, unit))


def _scalar(lo: float, hi: float, unit: str, *, hi_open: bool = False) -> PlainValidator:
    """Validator for a plain number within [lo, hi] (or [lo, hi) when hi_open)."""

    def convert(v: Any) -> float:
        if not _is_number(v):
            raise _Problem((), v, "is not a number; give a number")
        x = float(v)
        if not (lo <= x <= hi) or (hi_open and x >= hi):
            raise _Problem(
                (),
                x,
                f"is outside the allowed range {_span(lo, hi, unit, hi_open)}; "
                "set it within the range",
            )
        return x

    return PlainValidator(convert)


def _integer(lo: int, hi: int) -> PlainValidator:
    """Validator for a whole number within [lo, hi]."""

    def convert(v: Any) -> int:
        if not _is_number(v) or not math.isfinite(v) or float(v) != int(v):
            raise _Problem((), v, "is not a whole number; give an integer")
        x = int(v)
        if not lo <= x <= hi:
            raise _Problem(
                (), x, f"is outside the allowed range {lo}..{hi}; set it within the range"
            )
        return x

    return PlainValidator(convert)


def _text(pattern: re.Pattern[str] | None = None, hint: str = "") -> PlainValidator:
    def convert(v: Any) -> str:
        if not isinstance(v, str):
            raise _Problem((), v, "is not a text string; quote it")
        if not v.strip():
            raise _Problem((), v, "is empty; give a value")
        if pattern is not None and not pattern.match(v):
            raise _Problem((), v, f"is not allowed: {hint}")
        return v

    return PlainValidator(convert)


def _choice(choices: tuple[str, ...]) -> PlainValidator:
    def convert(v: Any) -> str:
        if v not in choices:
            raise _Problem((), v, f"is not one of {', '.join(choices)}; use one of them")
        return str(v)

    return PlainValidator(convert)


# --------------------------------------------------------------------------- pydantic models


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


_SPEED_LIMITS = (0.1, 40.0, "m/s")
_Radius = Annotated[ParamRange, _kp(0, 1000, "m")]
_Speed = Annotated[ParamRange, _kp(*_SPEED_LIMITS)]
_MinSpeed = Annotated[ParamRange, _kp(0, 40, "m/s")]
_Unit = Annotated[ParamRange, _kp(0, 1, "")]
_Separation = Annotated[ParamRange, _kp(0, 100, "")]
_Steering = Annotated[ParamRange, _kp(0, 0.5, "")]
_Width = Annotated[ParamRange, _kp(1, 500, "m")]
_speed_range = _kp_converter(*_SPEED_LIMITS)


class Home(_Model):
    """The swarm's entry point p0 (launch/home position)."""

    lat: Annotated[float, _scalar(-90, 90, "degrees"), Field(description="WGS84 latitude, deg")]
    lon: Annotated[float, _scalar(-180, 180, "degrees"), Field(description="WGS84 longitude, deg")]
    alt: Annotated[float, _scalar(-500, 9000, "m"), Field(description="altitude, metres AMSL")] = (
        0.0
    )


class Recipe(_Model):
    """One drone type: the 10 kinetic parameters (as ranges) plus physical scalars.

    Speeds in m/s, lengths in metres, endurance in seconds, acceleration m/s², power watts.
    The chemistry strengths c1..c5 are dimensionless (Sayama's ranges). ``min_speed_mps`` and
    ``max_speed_mps`` are filled in when omitted: Vmin = min(0.2 × speed default, speed min),
    Vmax = max(min(1.25 × speed max, 40), speed max).
    """

    perception_radius_m: _Radius = Field(description="KP1 R: radius of local perception, m")
    speed_mps: _Speed = Field(description="KP2 Vn: normal (cruise/scan) speed, m/s")
    min_speed_mps: _MinSpeed = Field(description="KP3 Vmin: minimum speed, m/s")
    max_speed_mps: _Speed = Field(description="KP4 Vmax: physical maximum speed, m/s")
    cohesion: _Unit = Field(description="KP5 c1: strength of the cohesive force")
    alignment: _Unit = Field(description="KP6 c2: strength of the aligning force")
    separation: _Separation = Field(description="KP7 c3: strength of the separating force")
    random_steering: _Steering = Field(description="KP8 c4: probability of random steering")
    self_propulsion: _Unit = Field(description="KP9 c5: tendency of self-propulsion")
    scan_width_m: _Width = Field(description="KP10 s: scanning width on the ground, m")
    endurance_s: Annotated[
        float, _scalar(10, 86400, "s"), Field(description="flight time on a full battery, s")
    ]
    accel_mps2: Annotated[
        float, _scalar(0.1, 20, "m/s²"), Field(description="horizontal acceleration limit")
    ] = 3.0
    climb_rate_mps: Annotated[
        float, _scalar(0.1, 20, "m/s"), Field(description="climb/descent rate, m/s")
    ] = 3.0
    corner_tolerance_m: Annotated[
        float, _scalar(0, 100, "m"), Field(description="acceptance radius at corners, m")
    ] = 2.0
    cruise_power_w: Annotated[
        float, _scalar(1, 100_000, "W"), Field(description="electrical power in forward flight")
    ] = 400.0

    @model_validator(mode="before")
    @classmethod
    def _fill_speed_limits(cls, data: Any) -> Any:
        if not isinstance(data, dict) or "speed_mps" not in data:
            return data
        try:
            speed = _speed_range(data["speed_mps"])
        except _Problem:
            return data  # reported by the field itself
        data = dict(data)
        if "min_speed_mps" not in data:
            data["min_speed_mps"] = min(round(0.2 * speed.default, 9), speed.min)
        if "max_speed_mps" not in data:
            data["max_speed_mps"] = max(min(1.25 * speed.max, 40.0), speed.max)
        return data

    @model_validator(mode="after")
    def _check_speed_order(self) -> Recipe:
        vmin, vn, vmax = self.min_speed_mps, self.speed_mps, self.max_speed_mps
        if vmin.max > vn.min:
            raise _Problem(
                ("min_speed_mps",) if vmin.is_fixed else ("min_speed_mps", "max"),
                vmin.max,
                f"is above the lowest normal speed speed_mps{'' if vn.is_fixed else '.min'} = "
                f"{_fmt(vn.min)}; the minimum speed must not exceed the normal speed",
            )
        if vmax.min < vn.max:
            raise _Problem(
                ("max_speed_mps",) if vmax.is_fixed else ("max_speed_mps", "min"),
                vmax.min,
                f"is below the highest normal speed speed_mps{'' if vn.is_fixed else '.max'} = "
                f"{_fmt(vn.max)}; the physical maximum speed must be at least the normal speed",
            )
        return self

    def kinetic(self) -> dict[str, ParamRange]:
        """The 10 kinetic parameters, KP1..KP10 order."""
        return {name: getattr(self, name) for name in KINETIC_PARAMETERS}


class VehicleEntry(_Model):
    """One vehicle line of the fleet file."""

    id: Annotated[
        str,
        _text(_VEHICLE_ID, "use 1-64 letters, digits, '_', '.', '-' (it names output files)"),
        Field(description="unique vehicle id"),
    ]
    recipe: Annotated[str, _text(), Field(description="name of a recipe under recipes")]
    connection: Annotated[
        str, _text(), Field(description="MAVLink connection string, e.g. udpin://0.0.0.0:14541")
    ]
    autopilot: Annotated[
        str, _choice(AUTOPILOTS), Field(description="autopilot: auto, px4 or ardupilot")
    ] = "auto"
    sysid: Annotated[
        int | None,
        _integer(1, 250),
        Field(
            description="MAVLink system id expected on the connection (needed when one "
            "connection, e.g. a mavlink-router port, carries several vehicles)"
        ),
    ] = None
    on_reappear: Annotated[
        str | None,
        _choice(ON_REAPPEAR),
        Field(description="heard again after it was lost: rtl or rejoin (default: the fleet's)"),
    ] = None


_ENV_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


class SigningEntry(_Model):
    """``signing:`` of the fleet file: where the fleet's MAVLink 2 signing key is (exactly one
    of a file, relative to the fleet file, or an environment variable; never the key itself)."""

    key_file: Annotated[
        str | None, _text(), Field(description="file with the 32-byte key (raw or 64 hex digits)")
    ] = None
    key_env: Annotated[
        str | None,
        _text(_ENV_NAME, "an environment variable name (letters, digits, '_')"),
        Field(description="environment variable holding the key as 64 hex digits"),
    ] = None

    @model_validator(mode="after")
    def _one_source(self) -> SigningEntry:
        if (self.key_file is None) == (self.key_env is None):
            raise _Problem((), _NO_VALUE, "needs exactly one of key_file and key_env")
        return self


class FleetFile(_Model):
    """The whole fleet YAML file."""

    home: Annotated[Home, Field(description="{lat, lon, alt}: the swarm's entry point")]
    altitude_m: Annotated[
        float, _scalar(2, 500, "m"), Field(description="mission altitude above home, metres")
    ]
    sidelap: Annotated[
        float,
        _scalar(0, 0.5, "", hi_open=True),
        Field(description="fraction of scan width overlapped between lanes"),
    ] = 0.0
    altitude_step_m: Annotated[
        float,
        _scalar(0, 50, "m"),
        Field(description="vertical separation between altitude layers, metres"),
    ] = 3.0
    altitude_layers: Annotated[
        int,
        _integer(1, 50),
        Field(description="number of altitude layers vehicles are spread over (fleet order)"),
    ] = 5
    recipes: Annotated[
        dict[str, Recipe], Field(min_length=1, description="recipe name → kinetic parameters")
    ]
    vehicles: Annotated[
        list[VehicleEntry],
        Field(min_length=1, description="list of {id, recipe, connection}"),
    ]
    signing: Annotated[
        SigningEntry | None,
        Field(description="{key_file: PATH} or {key_env: NAME}: every vehicle signs (MAVLink 2)"),
    ] = None
    on_reappear: Annotated[
        str,
        _choice(ON_REAPPEAR),
        Field(
            description="a vehicle lost in flight and heard again: rtl (return to launch, its "
            "work stays with the others) or rejoin (it takes a share of what is left)"
        ),
    ] = "rtl"

    @model_validator(mode="after")
    def _check_vehicles(self) -> FleetFile:
        for name in self.recipes:
            if not name.strip() or not name.isprintable():
                raise _Problem(
                    ("recipes", name),
                    _NO_VALUE,
                    "is not a usable recipe name; use a short printable name such as 'wide'",
                )
        ids: dict[str, int] = {}
        connections: dict[str, int] = {}
        for i, v in enumerate(self.vehicles):
            if v.recipe not in self.recipes:
                raise _Problem(
                    ("vehicles", i, "recipe"),
                    v.recipe,
                    f"is not a recipe defined under recipes (choices: {', '.join(self.recipes)})"
                    "; use one of them or add the recipe",
                )
            if v.id in ids:
                raise _Problem(
                    ("vehicles", i, "id"),
                    v.id,
                    f"is already used by vehicles[{ids[v.id]}]; give every vehicle its own id",
                )
            ids[v.id] = i
            other = connections.get(v.connection)
            if other is not None and (v.sysid is None or self.vehicles[other].sysid is None):
                raise _Problem(
                    ("vehicles", i, "connection"),
                    v.connection,
                    f"is already used by vehicles[{other}]; give every vehicle its own "
                    "connection (port), or a sysid to each vehicle sharing one (router)",
                )
            connections.setdefault(v.connection, i)
        sysids: dict[int, int] = {}
        for i, v in enumerate(self.vehicles):
            if v.sysid is None:
                continue
            if v.sysid in sysids:
                raise _Problem(
                    ("vehicles", i, "sysid"),
                    v.sysid,
                    f"is already used by vehicles[{sysids[v.sysid]}]; every vehicle needs its "
                    "own MAVLink system id",
                )
            sysids[v.sysid] = i
        top = self.altitude_m + self.altitude_step_m * (
            min(self.altitude_layers, len(self.vehicles)) - 1
        )
        if top > 500:
            raise _Problem(
                ("altitude_layers",),
                self.altitude_layers,
                f"puts the top layer at {top:g} m above home (over 500 m); lower altitude_m, "
                "altitude_step_m or altitude_layers",
            )
        return self


# --------------------------------------------------------------------------- resolved fleet


@dataclass(frozen=True)
class VehicleSpec:
    """Concrete values the planner uses for one vehicle (its recipe's defaults).

    Speeds m/s, lengths metres, acceleration m/s², power watts, endurance seconds.
    """

    id: str
    recipe_name: str
    connection: str
    autopilot: str
    """"auto" | "px4" | "ardupilot"."""
    scan_width_m: float
    """KP10 default: scanning width on the ground."""
    speed_mps: float
    """KP2 default: planned cruise/scan speed."""
    max_scan_speed_mps: float
    """KP2 max: fastest allowed scan speed (used by the physical lower bound)."""
    min_speed_mps: float
    """KP3 default."""
    max_speed_mps: float
    """KP4 default: physical maximum speed (transits may use it)."""
    accel_mps2: float
    climb_rate_mps: float
    corner_tolerance_m: float
    cruise_power_w: float
    endurance_s: float
    altitude_m: float = math.nan
    """Mission altitude above home (m): the fleet's altitude plus this vehicle's layer offset
    (NaN: not set, use the fleet's ``altitude_m``)."""
    sysid: int | None = None
    """MAVLink system id the fleet file expects on the connection (None: learn it from the
    first HEARTBEAT heard there)."""
    perception_radius_m: float = 150.0
    """KP1 default R (m): swarm chemistry's perception radius."""
    cohesion: float = 0.0
    """KP5 default c1 (1/s² in ``mission.chemistry``'s units)."""
    alignment: float = 0.0
    """KP6 default c2 (1/s)."""
    separation: float = 0.0
    """KP7 default c3 (m²/s²)."""
    random_steering: float = 0.0
    """KP8 default c4 (probability per second)."""
    self_propulsion: float = 0.0
    """KP9 default c5 (fraction per second)."""
    on_reappear: str = "rtl"
    """Lost in flight, then heard again: "rtl" (sent home) or "rejoin" (given work again)."""

    def altitude_or(self, fleet_altitude_m: float) -> float:
        """This vehicle's mission altitude above home (m), or the fleet's when it has none."""
        return self.altitude_m if math.isfinite(self.altitude_m) else float(fleet_altitude_m)

    def with_params(self, **changes: Any) -> VehicleSpec:
        """A copy with some fields changed (``dataclasses.replace``), e.g. a GA individual."""
        return dataclasses.replace(self, **changes)


@dataclass(frozen=True, eq=False)
class Fleet:
    """A validated fleet: home (WGS84 degrees, altitude metres AMSL), mission altitude above
    home (m), lane sidelap (fraction of scan width), the recipes (KP ranges) and the vehicles."""

    source: str
    home_lat_deg: float
    home_lon_deg: float
    home_alt_m: float
    altitude_m: float
    sidelap: float
    recipes: Mapping[str, Recipe]
    vehicles: tuple[VehicleSpec, ...]
    signing_key_file: str | None = None
    """MAVLink 2 signing: the key's file (as written, relative to the fleet file), if any."""
    signing_key_env: str | None = None
    """... or the environment variable holding it (64 hex digits); None: no signing."""

    @property
    def home_lonlat(self) -> tuple[float, float]:
        """(lon, lat) of home, WGS84 degrees (GeoJSON order)."""
        return (self.home_lon_deg, self.home_lat_deg)


def layer_altitude_m(base_m: float, step_m: float, layers: int, index: int) -> float:
    """Altitude above home (m) of the ``index``-th vehicle (fleet order) when vehicles are
    spread over ``layers`` layers ``step_m`` apart from ``base_m`` up: neighbours in the fleet
    list never share a layer, so vehicles that take off together are vertically separated."""
    return float(base_m) + float(step_m) * (index % max(int(layers), 1))


def _vehicle_spec(
    entry: VehicleEntry, recipe: Recipe, altitude_m: float, on_reappear: str = "rtl"
) -> VehicleSpec:
    return VehicleSpec(
        id=entry.id,
        recipe_name=entry.recipe,
        connection=entry.connection,
        autopilot=entry.autopilot,
        scan_width_m=recipe.scan_width_m.default,
        speed_mps=recipe.speed_mps.default,
        max_scan_speed_mps=recipe.speed_mps.max,
        min_speed_mps=recipe.min_speed_mps.default,
        max_speed_mps=recipe.max_speed_mps.default,
        accel_mps2=recipe.accel_mps2,
        climb_rate_mps=recipe.climb_rate_mps,
        corner_tolerance_m=recipe.corner_tolerance_m,
        cruise_power_w=recipe.cruise_power_w,
        endurance_s=recipe.endurance_s,
        altitude_m=altitude_m,
        sysid=entry.sysid,
        perception_radius_m=recipe.perception_radius_m.default,
        cohesion=recipe.cohesion.default,
        alignment=recipe.alignment.default,
        separation=recipe.separation.default,
        random_steering=recipe.random_steering.default,
        self_propulsion=recipe.self_propulsion.default,
        on_reappear=entry.on_reappear or on_reappear,
    )


# --------------------------------------------------------------------------- parsing


class _Loader(yaml.SafeLoader):
    """SafeLoader that rejects duplicate mapping keys (PyYAML silently keeps the last)."""


def _construct_mapping(loader: _Loader, node: yaml.MappingNode, deep: bool = False) -> Any:
    seen: dict[Any, int] = {}
    for key_node, _ in node.value:
        if not isinstance(key_node, yaml.ScalarNode) or key_node.tag == "tag:yaml.org,2002:merge":
            continue
        key = loader.construct_object(key_node, deep=deep)
        try:
            first = seen.get(key)
        except TypeError:
            continue
        if first is not None:
            raise yaml.constructor.ConstructorError(
                None,
                None,
                f"duplicate key {key!r}",
                key_node.start_mark,
                f"first at line {first + 1}",
            )
        seen[key] = key_node.start_mark.line
    return yaml.SafeLoader.construct_mapping(loader, node, deep=deep)


_Loader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)


def _load_yaml(text: str, source: str) -> dict[str, Any]:
    try:
        data = yaml.load(text, Loader=_Loader)  # a SafeLoader subclass
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = " ".join(str(exc.problem or exc.context or "syntax error").split())
        if problem.startswith("duplicate key"):
            raise FleetConfigError(
                f"{source}: {problem}{where} ({exc.note}); keep only one"
            ) from None
        raise FleetConfigError(
            f"{source}: invalid YAML{where}: {problem}; fix the syntax there "
            "(indentation, ':' after keys, quotes)"
        ) from None
    except (yaml.YAMLError, ValueError, TypeError, RecursionError) as exc:
        problem = " ".join(str(exc).split())
        raise FleetConfigError(f"{source}: invalid YAML: {problem}; fix the file") from None
    if data is None:
        raise FleetConfigError(
            f"{source}: the file is empty; it must be a mapping with home, altitude_m, recipes "
            "and vehicles"
        )
    if not isinstance(data, dict):
        kind = "a list" if isinstance(data, list) else f"a single value {_fmt(data)}"
        raise FleetConfigError(
            f"{source}: the top level is {kind}; it must be a mapping with home, altitude_m, "
            "recipes and vehicles"
        )
    return data


_PLAIN_KEY = re.compile(r"^[A-Za-z_][A-Za-z0-9_-]*$")


def _key_path(loc: tuple[str | int, ...]) -> str:
    """('recipes', 'wide', 'speed_mps') → recipes.wide.speed_mps; ('vehicles', 2) → vehicles[2];
    keys that are not plain names are quoted: recipes['my drone']."""
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        elif _PLAIN_KEY.match(part):
            out += f".{part}" if out else part
        else:
            out += f"[{part!r}]"
    return out or "top level"


def _unwrap(t: Any) -> Any:
    while get_origin(t) is Annotated:
        t = get_args(t)[0]
    if get_origin(t) in (Union, types.UnionType):
        models = [a for a in get_args(t) if isinstance(a, type) and issubclass(a, BaseModel)]
        return models[0] if models else None
    return t


def _type_at(loc: tuple[str | int, ...]) -> Any:
    """The annotation the fleet schema has at a key path (None if unknown)."""
    t: Any = FleetFile
    for part in loc:
        t = _unwrap(t)
        if isinstance(t, type) and issubclass(t, BaseModel):
            field = t.model_fields.get(part) if isinstance(part, str) else None
            if field is None:
                return None
            t = field.annotation
        elif get_origin(t) in (dict, Mapping):
            t = get_args(t)[1]
        elif get_origin(t) in (list, tuple):
            t = get_args(t)[0]
        else:
            return None
    return _unwrap(t)


def _description(loc: tuple[str | int, ...]) -> str:
    parent = _type_at(loc[:-1])
    if isinstance(parent, type) and issubclass(parent, BaseModel) and loc:
        field = parent.model_fields.get(str(loc[-1]))
        if field is not None and field.description:
            return field.description
    return ""


def _message(exc: ValidationError, source: str) -> str:
    err = exc.errors(include_url=False)[0]
    loc = tuple(err.get("loc", ()))
    kind = err.get("type", "")
    ctx = err.get("ctx") or {}
    problem = ctx.get("error")
    if isinstance(problem, _Problem):
        full = loc + problem.subpath
        path = _key_path(full)
        if problem.value is _NO_VALUE:
            return f"{source}: {path} {problem.text}"
        return f"{source}: {path} = {_fmt(problem.value)} {problem.text}"
    value = err.get("input")
    if loc and loc[-1] == "[key]":  # a mapping key of the wrong type, e.g. a number
        return (
            f"{source}: {_key_path(loc[:-2])} has the key {_fmt(value)}, which is not a text "
            "name; quote it"
        )
    path = _key_path(loc)
    if kind == "missing":
        what = _description(loc)
        return f"{source}: {path} is missing; add it" + (f" ({what})" if what else "")
    if kind == "extra_forbidden":
        parent = _type_at(loc[:-1])
        allowed = ""
        if isinstance(parent, type) and issubclass(parent, BaseModel):
            allowed = f" (allowed here: {', '.join(parent.model_fields)})"
        return f"{source}: {path} is not a known key{allowed}; remove or rename it"
    if kind in ("model_type", "dict_type", "model_attributes_type"):
        return (
            f"{source}: {path} = {_fmt(value)} should be a mapping of key: value; "
            "write it as a YAML mapping"
        )
    if kind == "list_type":
        return f"{source}: {path} = {_fmt(value)} should be a list; write it as a YAML list"
    if kind == "too_short":
        return f"{source}: {path} is empty; give at least one entry"
    if kind == "string_type":
        return f"{source}: {path} = {_fmt(value)} is not a text string; quote it"
    msg = " ".join(str(err.get("msg", "invalid value")).split())
    return f"{source}: {path} = {_fmt(value)} is invalid: {msg}"


def parse_fleet(text: str, source: str) -> Fleet:
    """Fleet YAML text → validated Fleet. ``source`` (the file name) prefixes every message.

    Raises FleetConfigError (one line) for invalid YAML, a top level that is not a mapping,
    unknown or missing keys, values outside their physical range, min > max or a default
    outside min..max, no vehicles, duplicate vehicle ids or connections, or a vehicle whose
    recipe is not defined.
    """
    data = _load_yaml(text, source)
    try:
        model = FleetFile.model_validate(data)
    except ValidationError as exc:
        raise FleetConfigError(_message(exc, source)) from None
    vehicles = tuple(
        _vehicle_spec(
            v,
            model.recipes[v.recipe],
            layer_altitude_m(model.altitude_m, model.altitude_step_m, model.altitude_layers, i),
            model.on_reappear,
        )
        for i, v in enumerate(model.vehicles)
    )
    return Fleet(
        source=source,
        home_lat_deg=model.home.lat,
        home_lon_deg=model.home.lon,
        home_alt_m=model.home.alt,
        altitude_m=model.altitude_m,
        sidelap=model.sidelap,
        recipes=dict(model.recipes),
        vehicles=vehicles,
        signing_key_file=model.signing.key_file if model.signing is not None else None,
        signing_key_env=model.signing.key_env if model.signing is not None else None,
    )
