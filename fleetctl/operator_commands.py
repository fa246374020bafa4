"""Operator commands sent to a flying mission over the bus: models, validation, JSON Schema.

Every command is one JSON object with a client-chosen ``id`` (a string that correlates the
reply, 1..64 printable characters) and a ``type``:

==================== =====================================================================
type                 other keys
==================== =====================================================================
add_no_fly_zone      ``zone_id`` (the zone's name), ``polygon`` (GeoJSON Polygon)
remove_no_fly_zone   ``zone_id``
expand_area          ``polygon``: added to the scan area (union)
shrink_area          ``polygon``: removed from the scan area (difference)
abort                none: every vehicle returns to launch
rtl                  ``vehicle``: that vehicle returns to launch
pause / resume       ``vehicle`` (optional; absent or null: every vehicle)
==================== =====================================================================

Polygons are GeoJSON ``Polygon`` geometries in WGS84 degrees, positions ``[lon, lat]`` (an
optional third number, altitude, is ignored): an outer ring and optional holes, each closed
(first position repeated at the end) with at least 4 positions. A polygon must be valid
(no self-intersection; shapely's rules), have a non-zero area, lie within lon [-180, 180] and
lat [-90, 90], and span at most ``MAX_SPAN_DEG`` degrees (a drone mission's zone, not a
country: catches swapped or mistyped coordinates).

``parse_command(raw)`` turns the raw payload (bytes or str) into a ``Verdict``: the validated
command, or the reason it was rejected in one line, with the ``id`` and ``type`` when those
could be read (so the rejection can still be correlated). It never raises for bad input.
``command_schema()`` is the JSON Schema (draft 2020-12, from pydantic) of the same models.
This module does no I/O.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from typing import Annotated, Any, Literal

from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    TypeAdapter,
    ValidationError,
)

__all__ = [
    "COMMAND_TYPES",
    "MAX_COMMAND_BYTES",
    "MAX_SPAN_DEG",
    "Abort",
    "AddNoFlyZone",
    "ExpandArea",
    "OperatorCommand",
    "Pause",
    "Polygon",
    "RemoveNoFlyZone",
    "Resume",
    "Rtl",
    "ShrinkArea",
    "Verdict",
    "command_schema",
    "parse_command",
]

MAX_SPAN_DEG = 2.0
"""Largest lon or lat extent of a command's polygon, degrees (about 220 km of latitude)."""

MAX_COMMAND_BYTES = 256 * 1024
"""Largest accepted command payload, bytes."""

MAX_POSITIONS = 10_000
"""Most positions in one polygon (all rings)."""

_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
_NAME_HINT = "1-64 letters, digits, '_', '.', '-', starting with a letter or digit"
_COMMAND_ID = re.compile(r"^[\x21-\x7e]{1,64}$")


def _check_polygon(p: Polygon) -> Polygon:
    """Geometry checks beyond the schema; raises ValueError with the reason."""
    count = sum(len(ring) for ring in p.coordinates)
    if count > MAX_POSITIONS:
        raise ValueError(f"has {count} positions; at most {MAX_POSITIONS} are accepted")
    for r, ring in enumerate(p.coordinates):
        where = "the outer ring" if r == 0 else f"hole {r}"
        if len(ring) < 4:
            raise ValueError(
                f"{where} has {len(ring)} positions; a closed ring needs at least 4 "
                "(3 corners and the first one repeated)"
            )
        for i, pos in enumerate(ring):
            lon, lat = pos[0], pos[1]
            if not (math.isfinite(lon) and math.isfinite(lat)):
                raise ValueError(f"{where} position {i} is not finite: {pos}")
            if not (-180.0 <= lon <= 180.0 and -90.0 <= lat <= 90.0):
                raise ValueError(
                    f"{where} position {i} [{lon:g}, {lat:g}] is outside lon [-180, 180], "
                    "lat [-90, 90]; positions are [lon, lat] in WGS84 degrees"
                )
        if tuple(ring[0][:2]) != tuple(ring[-1][:2]):
            raise ValueError(
                f"{where} is not closed: its first position {list(ring[0][:2])} differs from "
                f"its last {list(ring[-1][:2])}; repeat the first position at the end"
            )
    lons = [pos[0] for pos in p.coordinates[0]]
    lats = [pos[1] for pos in p.coordinates[0]]
    span = max(max(lons) - min(lons), max(lats) - min(lats))
    if span > MAX_SPAN_DEG:
        raise ValueError(
            f"spans {span:.3g} degrees; at most {MAX_SPAN_DEG:g} are plausible for a mission "
            "(check for swapped or mistyped coordinates)"
        )
    import shapely
    from shapely.geometry import Polygon as ShapelyPolygon

    shape = ShapelyPolygon(
        [pos[:2] for pos in p.coordinates[0]], [[q[:2] for q in h] for h in p.coordinates[1:]]
    )
    if not shape.is_valid:
        reason = shapely.is_valid_reason(shape)
        raise ValueError(f"is not a valid polygon: {reason}; fix the rings")
    if shape.area <= 0.0:
        raise ValueError("is empty (zero area); give a polygon with an area")
    return p


Position = Annotated[list[float], Field(min_length=2, max_length=3)]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Polygon(_Model):
    """A GeoJSON Polygon, WGS84 degrees, positions [lon, lat] (or [lon, lat, alt])."""

    type: Literal["Polygon"]
    coordinates: list[list[Position]] = Field(
        min_length=1, description="Outer ring, then holes; each ring closed, ≥ 4 positions."
    )

    def exterior_lonlat(self) -> list[tuple[float, float]]:
        """The outer ring as (lon, lat) pairs."""
        return [(pos[0], pos[1]) for pos in self.coordinates[0]]

    def holes_lonlat(self) -> list[list[tuple[float, float]]]:
        """The holes as lists of (lon, lat) pairs."""
        return [[(pos[0], pos[1]) for pos in ring] for ring in self.coordinates[1:]]

    def to_geojson(self) -> dict[str, Any]:
        return self.model_dump()


CheckedPolygon = Annotated[Polygon, AfterValidator(_check_polygon)]
CommandId = Annotated[
    str,
    Field(
        pattern=_COMMAND_ID.pattern,
        description="Client-chosen id, echoed in the reply (1-64 printable ASCII characters).",
    ),
]
Name = Annotated[str, Field(pattern=_NAME.pattern, description=_NAME_HINT)]


class AddNoFlyZone(_Model):
    """A new no-fly zone: no vehicle enters it once the reply says accepted."""

    id: CommandId
    type: Literal["add_no_fly_zone"]
    zone_id: Name
    polygon: CheckedPolygon


class RemoveNoFlyZone(_Model):
    """Remove the no-fly zone ``zone_id`` (added by a command or given at the start)."""

    id: CommandId
    type: Literal["remove_no_fly_zone"]
    zone_id: Name


class ExpandArea(_Model):
    """Add ``polygon`` to the scan area (union with the current area)."""

    id: CommandId
    type: Literal["expand_area"]
    polygon: CheckedPolygon


class ShrinkArea(_Model):
    """Remove ``polygon`` from the scan area (difference with the current area)."""

    id: CommandId
    type: Literal["shrink_area"]
    polygon: CheckedPolygon


class Abort(_Model):
    """Every vehicle returns to launch; the mission ends."""

    id: CommandId
    type: Literal["abort"]


class Rtl(_Model):
    """One vehicle returns to launch; its remaining work may be reassigned."""

    id: CommandId
    type: Literal["rtl"]
    vehicle: Name


class Pause(_Model):
    """Hold position: ``vehicle``, or every vehicle when absent or null."""

    id: CommandId
    type: Literal["pause"]
    vehicle: Name | None = None


class Resume(_Model):
    """Continue the mission after a pause: ``vehicle``, or every vehicle."""

    id: CommandId
    type: Literal["resume"]
    vehicle: Name | None = None


OperatorCommand = Annotated[
    AddNoFlyZone | RemoveNoFlyZone | ExpandArea | ShrinkArea | Abort | Rtl | Pause | Resume,
    Field(discriminator="type"),
]
"""Any operator command (a pydantic discriminated union on ``type``)."""

COMMAND_TYPES: tuple[str, ...] = (
    "add_no_fly_zone",
    "remove_no_fly_zone",
    "expand_area",
    "shrink_area",
    "abort",
    "rtl",
    "pause",
    "resume",
)

_ADAPTER: TypeAdapter[Any] = TypeAdapter(OperatorCommand)


def command_schema() -> dict[str, Any]:
    """The JSON Schema of an operator command (every type), as a JSON-ready dict."""
    schema = _ADAPTER.json_schema()
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": "fleetctl operator command",
        **schema,
    }


@dataclass(frozen=True)
class Verdict:
    """The outcome of ``parse_command``: ``command`` when valid, else ``reason``.

    ``id`` and ``type`` are whatever could be read from the payload (None when not), so a
    rejection can be correlated by the sender."""

    command: Any | None
    id: str | None
    type: str | None
    reason: str

    @property
    def ok(self) -> bool:
        return self.command is not None


def _loc(loc: tuple[str | int, ...]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        elif part in COMMAND_TYPES or part.startswith("function-"):
            continue  # the union's tag and validator wrappers are no place a sender can see
        else:
            out += f".{part}" if out else str(part)
    return out


def _reason(exc: ValidationError, command_type: str | None) -> str:
    err = exc.errors(include_url=False)[0]
    kind = err["type"]
    if kind == "union_tag_invalid":
        return f"unknown command type {command_type!r}; known types: {', '.join(COMMAND_TYPES)}"
    if kind == "union_tag_not_found":
        return f"no 'type' key; give one of: {', '.join(COMMAND_TYPES)}"
    where = _loc(tuple(err["loc"])) or "the command"
    if kind == "missing":
        return f"{where}: missing; a {command_type!r} command needs it"
    if kind == "extra_forbidden":
        return f"{where}: not a key of a {command_type!r} command; remove it"
    if kind == "string_pattern_mismatch":
        hint = "1-64 printable characters" if where == "id" else _NAME_HINT
        return f"{where}: {err['input']!r} is not a valid name ({hint})"
    if kind == "value_error":
        message = str(err["msg"]).removeprefix("Value error, ")
        return f"{where}: {message}"
    return f"{where}: {err['msg']}"


def parse_command(raw: bytes | bytearray | str) -> Verdict:
    """Validate one command payload; never raises for bad input (see ``Verdict``)."""
    if len(raw) > MAX_COMMAND_BYTES:
        return Verdict(
            None,
            None,
            None,
            f"command is {len(raw)} bytes; at most {MAX_COMMAND_BYTES} are accepted",
        )
    try:
        text = raw.decode("utf-8") if isinstance(raw, bytes | bytearray) else raw
    except UnicodeDecodeError as exc:
        return Verdict(None, None, None, f"command is not UTF-8 text (byte {exc.start})")
    try:
        data = json.loads(text)
    except (json.JSONDecodeError, RecursionError) as exc:
        where = f"line {exc.lineno} column {exc.colno}" if hasattr(exc, "lineno") else "nesting"
        return Verdict(None, None, None, f"command is not JSON ({where}): {exc}")
    if not isinstance(data, dict):
        return Verdict(
            None, None, None, f"command is a JSON {type(data).__name__}; send a JSON object"
        )
    cid = data.get("id")
    cid = cid if isinstance(cid, str) and _COMMAND_ID.match(cid) else None
    ctype = data.get("type")
    ctype = ctype if isinstance(ctype, str) else None
    try:
        command = _ADAPTER.validate_python(data)
    except ValidationError as exc:
        return Verdict(None, cid, ctype, _reason(exc, ctype))
    return Verdict(command, command.id, command.type, "")
