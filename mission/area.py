"""The scan area: GeoJSON in WGS84 → validated polygons in a local metric frame.

Operators draw the area (and no-fly zones) in WGS84 lon/lat GeoJSON. ``parse_geojson_polygons``
reads the text, ``build_area`` validates the polygons, converts them to the local east/north
metre frame (``mission.geo.LocalFrame`` centred on the area) and subtracts the no-fly zones
there, giving the zone P to cover. ``check_coverable`` rejects an area the fleet cannot scan on
one battery. Every problem is reported as one ``AreaError`` line: what, where, how to fix.

This module does no I/O: callers pass the file text and a ``source`` name for messages.
"""

from __future__ import annotations

import json
import math
import re
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import shapely
from pyproj import Geod
from shapely.geometry import MultiPolygon, Point, Polygon
from shapely.geometry.base import BaseGeometry
from shapely.geometry.polygon import orient
from shapely.ops import nearest_points

from mission.errors import AreaError
from mission.geo import LocalFrame, straddles_antimeridian
from mission.recipes import Fleet

__all__ = [
    "MIN_PART_WIDTH_M",
    "MIN_SCAN_AREA_M2",
    "SWAP_DISTANCE_M",
    "Area",
    "build_area",
    "check_coverable",
    "check_home_clear",
    "parse_geojson_polygons",
]

MIN_SCAN_AREA_M2 = 1.0
"""Rings enclosing less than this (m²) are rejected, and scan-zone fragments this small left by
subtracting no-fly zones (numerical slivers) are dropped."""

MIN_PART_WIDTH_M = 0.5
"""Scan-zone parts narrower than this everywhere (m) are dropped: slivers left where a no-fly
zone's edge almost follows the area's edge."""

SWAP_DISTANCE_M = 100_000.0
"""An area farther than this from the reference (home) whose [lat, lon]-swapped version is
nearer than this is reported as swapped."""

_GEOD = Geod(ellps="WGS84")
_SUPPORTED = "Polygon, MultiPolygon, GeometryCollection, Feature or FeatureCollection"
_POLYGONAL = ("Polygon", "MultiPolygon", "GeometryCollection")
_POINT_IN_REASON = re.compile(r"\[\s*(\S+)\s+(\S+?)\s*\]")


@dataclass(frozen=True, eq=False)
class Area:
    """A validated scan area in its local frame.

    All ``_en`` geometries are in ``frame``'s east/north metres, polygons oriented with
    counter-clockwise exteriors and clockwise holes.
    """

    frame: LocalFrame
    boundary_en: Polygon | MultiPolygon
    """The drawn area (holes kept), ENU metres."""
    no_fly_en: MultiPolygon
    """Union of the no-fly zones (possibly an empty MultiPolygon), ENU metres; may extend beyond
    the area (transits must avoid them too)."""
    scan_en: Polygon | MultiPolygon
    """The zone P to cover: boundary minus no-fly zones, valid, ENU metres."""
    source: str
    """File name(s) the area came from, for messages."""

    @property
    def area_m2(self) -> float:
        """Area of the scan zone P, m²."""
        return float(self.scan_en.area)

    def to_lonlat(self, geom_en: BaseGeometry) -> BaseGeometry:
        """A geometry in this area's ENU metres → WGS84 lon/lat degrees."""
        return self.frame.geometry_to_lonlat(geom_en)


# --------------------------------------------------------------------------- locations


@dataclass(frozen=True)
class _RingLoc:
    """Names a ring (and its positions) in messages: a JSON path or 'polygon k'."""

    path: str
    index: int  # 0 = outer ring, j = hole j
    json_path: bool
    feature_name: str | None = None

    @property
    def kind(self) -> str:
        return "outer ring" if self.index == 0 else f"hole {self.index}"

    def __str__(self) -> str:
        if self.json_path:
            of = f" of feature '{self.feature_name}'" if self.feature_name else ""
            return f"{self.path}[{self.index}] ({self.kind}{of})"
        return f"{self.path} {self.kind}"

    def point(self, i: int) -> str:
        if self.json_path:
            return f"{self.path}[{self.index}][{i}]"
        return f"{self} position {i}"


def _fmt_lonlat(lon: float, lat: float) -> str:
    return f"lon {lon:.6f}, lat {lat:.6f}"


def _fmt_num(x: Any) -> str:
    if isinstance(x, int | float | np.number) and not isinstance(x, bool):
        x = float(x)
        if x.is_integer() and abs(x) < 1e15:
            return str(int(x))
        return repr(x)
    return str(x)


# --------------------------------------------------------------------------- GeoJSON parsing


def parse_geojson_polygons(text: str, source: str, role: str = "area") -> MultiPolygon:
    """GeoJSON text (Polygon, MultiPolygon, Feature, FeatureCollection of those; WGS84 lon/lat)
    → MultiPolygon in lon/lat, holes kept. role ('area' or 'no-fly zone') is used in messages.

    A GeometryCollection of polygons is accepted too. In a FeatureCollection or
    GeometryCollection, members that are not polygons (e.g. a Point marking home) are ignored;
    at least one polygon is required. A third coordinate (altitude) is ignored. Every ring is
    validated (coordinate ranges, [lat, lon] order, ≥ 3 distinct points, non-zero area, no
    self-intersection) and reported by its JSON path. Overlapping polygons are merged.

    Raises AreaError (one line) on any problem.
    """
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise AreaError(
            f"{source}: not valid JSON at line {exc.lineno}, column {exc.colno}: {exc.msg}; "
            f"the {role} file must be GeoJSON (fix the syntax there)"
        ) from None
    except (RecursionError, ValueError) as exc:
        raise AreaError(
            f"{source}: not valid JSON ({exc}); the {role} file must be GeoJSON"
        ) from None

    found: list[tuple[Polygon, list[_RingLoc]]] = []
    _collect(doc, "", source, role, found, top=True, feature_name=None)
    for poly, locs in found:
        _check_polygon(poly, locs, source, role)
    return _merge([p for p, _ in found])


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def _type_name(obj: Any) -> str:
    if isinstance(obj, dict):
        t = obj.get("type")
        return repr(t) if t is not None else "an object without 'type'"
    return {list: "an array", str: "a string", bool: "a boolean", type(None): "null"}.get(
        type(obj), "a number"
    )


def _collect(
    obj: Any,
    path: str,
    source: str,
    role: str,
    out: list[tuple[Polygon, list[_RingLoc]]],
    *,
    top: bool,
    feature_name: str | None,
) -> None:
    where = path or "top level"
    if not isinstance(obj, dict) or not isinstance(obj.get("type"), str):
        raise AreaError(
            f"{source}: not GeoJSON: {where} is {_type_name(obj)}; the {role} must be a GeoJSON "
            f'object with "type" {_SUPPORTED}'
        )
    gtype = obj["type"]
    if gtype == "Polygon":
        out.append(
            _polygon_from_json(
                obj.get("coordinates"), _join(path, "coordinates"), source, role, feature_name
            )
        )
    elif gtype == "MultiPolygon":
        coords = obj.get("coordinates")
        cpath = _join(path, "coordinates")
        if not isinstance(coords, list) or not coords:
            raise AreaError(
                f"{source}: {role} {cpath} must be a non-empty array of polygons; "
                "write [[[[lon, lat], ...]], ...]"
            )
        for k, part in enumerate(coords):
            out.append(_polygon_from_json(part, f"{cpath}[{k}]", source, role, feature_name))
    elif gtype == "Feature":
        geom = obj.get("geometry")
        name = _feature_name(obj)
        gpath = _join(path, "geometry")
        if geom is None:
            raise AreaError(
                f"{source}: {role} Feature at {where} has no geometry; give it a Polygon "
                "or MultiPolygon geometry"
            )
        if isinstance(geom, dict) and geom.get("type") not in _POLYGONAL:
            raise AreaError(
                f"{source}: {role} Feature at {where} has a {_type_name(geom)} geometry; the "
                f"{role} must be a Polygon or MultiPolygon (draw it as a closed polygon)"
            )
        _collect(geom, gpath, source, role, out, top=top, feature_name=name)
    elif gtype in ("FeatureCollection", "GeometryCollection"):
        key = "features" if gtype == "FeatureCollection" else "geometries"
        members = obj.get(key)
        if not isinstance(members, list):
            raise AreaError(f'{source}: {role} {gtype} at {where} has no "{key}" array; add one')
        before = len(out)
        skipped: Counter[str] = Counter()
        for i, member in enumerate(members):
            mpath = _join(path, f"{key}[{i}]")
            if gtype == "FeatureCollection":
                if not (isinstance(member, dict) and member.get("type") == "Feature"):
                    raise AreaError(
                        f"{source}: {role} {mpath} is {_type_name(member)}, not a Feature; "
                        "every member of a FeatureCollection must be a Feature"
                    )
                geom = member.get("geometry")
                gpath, name = _join(mpath, "geometry"), _feature_name(member)
            else:
                geom, gpath, name = member, mpath, feature_name
            gt = geom.get("type") if isinstance(geom, dict) else None
            if gt in _POLYGONAL:
                try:
                    _collect(geom, gpath, source, role, out, top=False, feature_name=name)
                except _NoPolygon:
                    skipped["GeometryCollection without polygons"] += 1
            else:
                skipped[repr(gt) if gt else "null geometry"] += 1
        if len(out) == before:
            found = ", ".join(f"{n} {t}" for t, n in skipped.items()) or "nothing"
            if not top:
                raise _NoPolygon()
            raise AreaError(
                f"{source}: {gtype} has no Polygon or MultiPolygon (found: {found}); the {role} "
                "must contain at least one polygon"
            )
    else:
        raise AreaError(
            f"{source}: GeoJSON type {gtype!r} at {where} is not supported for the {role}; "
            f"use a {_SUPPORTED} of polygons"
        )


class _NoPolygon(Exception):
    """A nested collection had no polygon (reported by the enclosing collection)."""


def _feature_name(feature: dict[str, Any]) -> str | None:
    props = feature.get("properties")
    if isinstance(props, dict):
        for key in ("name", "title", "id"):
            value = props.get(key)
            if isinstance(value, str | int) and not isinstance(value, bool):
                name = " ".join(str(value).split())[:40]
                return name or None
    return None


def _polygon_from_json(
    coords: Any, path: str, source: str, role: str, feature_name: str | None
) -> tuple[Polygon, list[_RingLoc]]:
    if not isinstance(coords, list) or not coords:
        raise AreaError(
            f"{source}: {role} {path} must be a non-empty array of rings; "
            "write [[[lon, lat], [lon, lat], ...]] (outer ring first, then holes)"
        )
    rings: list[np.ndarray] = []
    locs: list[_RingLoc] = []
    for j, ring in enumerate(coords):
        loc = _RingLoc(path, j, True, feature_name)
        if not isinstance(ring, list):
            raise AreaError(
                f"{source}: {role} ring {loc} is {_type_name(ring)}, not an array of "
                '[lon, lat] positions; check the nesting depth of "coordinates"'
            )
        pts = np.empty((len(ring), 2), dtype=float)
        for i, pos in enumerate(ring):
            if (
                not isinstance(pos, list)
                or len(pos) < 2
                or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in pos)
            ):
                shown = json.dumps(pos)[:60]
                raise AreaError(
                    f"{source}: {role} position {loc.point(i)} = {shown} is not a [lon, lat] "
                    "pair of numbers; write each position as [lon, lat] in WGS84 degrees"
                )
            pts[i] = (float(pos[0]), float(pos[1]))
        rings.append(pts)
        locs.append(loc)
    for pts, loc in zip(rings, locs, strict=True):
        _check_ring_coords(pts, loc, source, role)
    return Polygon(rings[0], rings[1:]), locs


# --------------------------------------------------------------------------- validation


def _check_ring_coords(pts: np.ndarray, loc: _RingLoc, source: str, role: str) -> None:
    """Finite numbers, [lat, lon] order, ranges, ≥ 3 distinct points (lon/lat degrees)."""
    if len(pts) == 0:
        raise AreaError(
            f"{source}: {role} ring {loc} is empty; a ring needs at least 3 distinct [lon, lat] "
            "positions (and the first repeated at the end)"
        )
    finite = np.isfinite(pts).all(axis=1)
    if not finite.all():
        i = int(np.argmin(finite))
        raise AreaError(
            f"{source}: {role} position {loc.point(i)} = [{_fmt_num(pts[i, 0])}, "
            f"{_fmt_num(pts[i, 1])}] is not a finite number pair; give [lon, lat] in degrees"
        )
    lon, lat = pts[:, 0], pts[:, 1]
    bad_lat = np.abs(lat) > 90
    if bad_lat.any() and (np.abs(lon) <= 90).all() and (np.abs(lat) <= 180).all():
        i = int(np.argmax(bad_lat))
        raise AreaError(
            f"{source}: {role} ring {loc} has latitude {_fmt_num(lat[i])} at {loc.point(i)} "
            "(outside ±90) but every position is valid with its two numbers swapped: it looks "
            "like [lat, lon] order; GeoJSON wants [lon, lat], swap the numbers of each position"
        )
    bad = (np.abs(lon) > 180) | bad_lat
    if bad.any():
        i = int(np.argmax(bad))
        raise AreaError(
            f"{source}: {role} position {loc.point(i)} = [{_fmt_num(lon[i])}, {_fmt_num(lat[i])}]"
            " is outside lon ±180 / lat ±90; GeoJSON positions are [lon, lat] in WGS84 degrees"
        )
    jumps = np.abs(np.diff(lon)) > 180  # an edge the short way round crosses ±180°
    if jumps.any():
        i = int(np.argmax(jumps))
        raise AreaError(
            f"{source}: {role} ring {loc} crosses the antimeridian (longitude ±180°) between "
            f"{loc.point(i)} (lon {_fmt_num(lon[i])}) and {loc.point(i + 1)} "
            f"(lon {_fmt_num(lon[i + 1])}); split it there into two polygons, one each side, "
            "as GeoJSON (RFC 7946 §3.1.9) asks"
        )
    distinct = len(np.unique(pts, axis=0))
    if distinct < 3:
        raise AreaError(
            f"{source}: {role} ring {loc} has only {distinct} distinct point"
            f"{'s' if distinct != 1 else ''}; a ring needs at least 3 distinct [lon, lat] "
            "positions"
        )


def _geodesic_area_m2(geom: BaseGeometry) -> float:
    if geom.geom_type != "Polygon":
        return 0.0
    area, _ = _GEOD.geometry_area_perimeter(geom)
    return abs(float(area))


def _reason_point(reason: str) -> tuple[float, float] | None:
    m = _POINT_IN_REASON.search(reason)
    if not m:
        return None
    try:
        return float(m.group(1)), float(m.group(2))
    except ValueError:
        return None


def _check_polygon(poly: Polygon, locs: Sequence[_RingLoc], source: str, role: str) -> None:
    """Zero-area rings, self-intersections and ring arrangement of one polygon (lon/lat)."""
    rings = [poly.exterior, *poly.interiors]
    for ring, loc in zip(rings, locs, strict=True):
        hull_area = _geodesic_area_m2(ring.convex_hull)
        if hull_area < MIN_SCAN_AREA_M2:
            raise AreaError(
                f"{source}: {role} ring {loc} encloses no area ({hull_area:.2g} m²): its points "
                "are collinear or repeated; draw a ring around a real surface or remove it"
            )
        reason = shapely.is_valid_reason(Polygon(ring))
        if reason != "Valid Geometry":
            pt = _reason_point(reason)
            at = f" at {_fmt_lonlat(*pt)}" if pt else ""
            if reason.startswith("Ring Self-intersection"):
                raise AreaError(
                    f"{source}: {role} ring {loc} touches itself{at}; split it into separate "
                    "polygons or redraw it so that it passes each point once"
                )
            raise AreaError(
                f"{source}: {role} ring {loc} is self-intersecting: its edges cross{at}; "
                "redraw it so that no two edges cross (order the points along the outline)"
            )
    reason = shapely.is_valid_reason(poly)
    if reason == "Valid Geometry":
        return
    pt = _reason_point(reason)
    at = f" at {_fmt_lonlat(*pt)}" if pt else ""
    hole_loc = locs[0]
    if pt is not None and len(rings) > 1:
        p = Point(pt)
        j = 1 + int(np.argmin([r.distance(p) for r in rings[1:]]))
        hole_loc = locs[j]
    if reason.startswith("Hole lies outside shell"):
        raise AreaError(
            f"{source}: {role} ring {hole_loc} lies outside the outer ring {locs[0]}{at}; holes "
            "must be inside the outer ring (give a separate polygon instead)"
        )
    if reason.startswith("Holes are nested"):
        raise AreaError(
            f"{source}: {role} ring {hole_loc} lies inside another hole{at}; remove it or make "
            "it a separate polygon"
        )
    if reason.startswith("Interior is disconnected"):
        raise AreaError(
            f"{source}: {role} holes of {locs[0]} cut the polygon into pieces{at}; give the "
            "pieces as separate polygons"
        )
    if "Self-intersection" in reason:
        raise AreaError(
            f"{source}: {role} ring {hole_loc} crosses the outer ring {locs[0]}{at}; keep every "
            "hole strictly inside the outer ring"
        )
    raise AreaError(f"{source}: {role} polygon {locs[0].path} is invalid ({reason}); redraw it")


def _merge(polys: Sequence[Polygon]) -> MultiPolygon:
    """Individually valid polygons → one valid MultiPolygon (overlapping ones are unioned)."""
    multi = MultiPolygon(list(polys))
    if multi.is_valid:
        return multi
    return _as_multi(shapely.union_all(list(polys)))


def _polygons_of(geom: BaseGeometry) -> list[Polygon]:
    return [
        p
        for p in shapely.get_parts(shapely.get_parts(geom))
        if isinstance(p, Polygon) and not p.is_empty
    ]


def _as_multi(geom: BaseGeometry) -> MultiPolygon:
    return MultiPolygon(_polygons_of(geom))


def _clean(
    geom: BaseGeometry, min_part_area: float = 0.0, min_part_width: float = 0.0
) -> Polygon | MultiPolygon:
    """Valid, polygonal, oriented (CCW exteriors); parts smaller than min_part_area (m²) or
    narrower than min_part_width (m) everywhere are dropped."""
    if not geom.is_valid:
        geom = shapely.make_valid(geom)
    parts = [
        orient(p, 1.0)
        for p in _polygons_of(geom)
        if p.area >= min_part_area
        and (min_part_width <= 0 or not p.buffer(-min_part_width / 2).is_empty)
    ]
    if len(parts) == 1:
        return parts[0]
    return MultiPolygon(parts)


def _validated(geom: Any, source: str, role: str) -> MultiPolygon:
    """Check shapely input polygons as parse_geojson_polygons does, labels 'polygon k'."""
    if not isinstance(geom, Polygon | MultiPolygon):
        raise AreaError(
            f"{source}: the {role} must be a Polygon or MultiPolygon, got "
            f"{getattr(geom, 'geom_type', type(geom).__name__)}; draw it as polygons"
        )
    polys = list(geom.geoms) if isinstance(geom, MultiPolygon) else [geom]
    polys = [p for p in polys if not p.is_empty]
    if not polys:
        raise AreaError(f"{source}: the {role} is empty; give at least one polygon")
    for k, poly in enumerate(polys):
        label = "polygon" if len(polys) == 1 else f"polygon {k + 1}"
        rings = [poly.exterior, *poly.interiors]
        locs = [_RingLoc(label, j, False) for j in range(len(rings))]
        for ring, loc in zip(rings, locs, strict=True):
            _check_ring_coords(np.asarray(ring.coords)[:, :2], loc, source, role)
        _check_polygon(shapely.force_2d(poly), locs, source, role)
    return _merge([shapely.force_2d(p) for p in polys])


def _distance_to_m(geom_lonlat: BaseGeometry, lon: float, lat: float) -> float:
    """Geodesic distance (m) from (lon, lat) to the nearest point of the geometry (0 inside).

    The nearest point is found in degree space, so this is approximate (fine for thresholds).
    """
    pt = Point(lon, lat)
    if geom_lonlat.covers(pt):
        return 0.0
    near, _ = nearest_points(geom_lonlat, pt)
    _, _, dist = _GEOD.inv(lon, lat, near.x, near.y)
    return float(dist)


def _check_not_swapped(
    geom_lonlat: MultiPolygon, reference: tuple[float, float], source: str, role: str
) -> None:
    lon, lat = reference
    dist = _distance_to_m(geom_lonlat, lon, lat)
    if dist <= SWAP_DISTANCE_M:
        return
    min_x, _, max_x, _ = geom_lonlat.bounds
    if max(abs(min_x), abs(max_x)) > 90:
        return  # swapped, longitudes would be latitudes beyond ±90: not a swap
    swapped = shapely.transform(geom_lonlat, lambda xy: xy[:, ::-1])
    swapped_dist = _distance_to_m(swapped, lon, lat)
    if swapped_dist <= SWAP_DISTANCE_M:
        raise AreaError(
            f"{source}: the {role} is {dist / 1000:,.0f} km from home (lat {lat:.5f}, lon "
            f"{lon:.5f}) but would be {swapped_dist / 1000:.1f} km away with the two numbers of "
            "each position swapped: it looks like [lat, lon] order; GeoJSON wants [lon, lat], "
            "swap them"
        )


# --------------------------------------------------------------------------- building


def _to_en(frame: LocalFrame, geom_lonlat: MultiPolygon) -> BaseGeometry:
    """Polygons in lon/lat → the local frame (metres); parts split at the antimeridian, as
    GeoJSON asks, are joined again along it (in lon/lat they lie 360° apart)."""
    geom_en = frame.geometry_to_en(geom_lonlat)
    if straddles_antimeridian(geom_lonlat):
        geom_en = shapely.union_all(_polygons_of(geom_en), grid_size=None)
    return geom_en


def build_area(
    area_lonlat: Polygon | MultiPolygon,
    no_fly_lonlat: Polygon | MultiPolygon | None = None,
    *,
    source: str = "area",
    reference_lonlat: tuple[float, float] | None = None,
    no_fly_source: str | None = None,
) -> Area:
    """Validate the area and no-fly zones (WGS84 lon/lat degrees) and build the Area.

    ``source`` and ``no_fly_source`` name the files in messages (the latter defaults to the
    former).

    The local frame is ``LocalFrame.around(area_lonlat)``; the no-fly zones are subtracted in
    metres. ``reference_lonlat`` = (lon, lat) of home, when known, lets a [lat, lon]-swapped
    file be detected by distance (> 100 km away, but within 100 km once swapped). Scan-zone
    parts under ``MIN_SCAN_AREA_M2`` or narrower than ``MIN_PART_WIDTH_M`` (slivers left by
    the subtraction) are dropped.

    Raises AreaError (one line) for invalid polygons or an empty scan zone.
    """
    nf_source = no_fly_source or source
    area_ll = _validated(area_lonlat, source, "area")
    if no_fly_lonlat is None or no_fly_lonlat.is_empty:
        no_fly_ll = MultiPolygon()
    else:
        no_fly_ll = _validated(no_fly_lonlat, nf_source, "no-fly zone")
    if reference_lonlat is not None:
        ref = (float(reference_lonlat[0]), float(reference_lonlat[1]))
        _check_not_swapped(area_ll, ref, source, "area")
        if not no_fly_ll.is_empty:
            _check_not_swapped(no_fly_ll, ref, nf_source, "no-fly zone")

    frame = LocalFrame.around(area_ll)
    boundary_en = _clean(_to_en(frame, area_ll))
    no_fly_en = (
        _as_multi(_clean(_to_en(frame, no_fly_ll))) if not no_fly_ll.is_empty else MultiPolygon()
    )
    scan = boundary_en.difference(no_fly_en) if not no_fly_en.is_empty else boundary_en
    scan_en = _clean(scan, min_part_area=MIN_SCAN_AREA_M2, min_part_width=MIN_PART_WIDTH_M)
    if scan_en.is_empty or scan_en.area < MIN_SCAN_AREA_M2:
        raise AreaError(
            f"{source}: nothing left to scan: the no-fly zones cover the whole area "
            f"({boundary_en.area / 1e6:.3f} km²); check the no-fly zones or the area file"
        )
    return Area(
        frame=frame, boundary_en=boundary_en, no_fly_en=no_fly_en, scan_en=scan_en, source=source
    )


def check_home_clear(area: Area, fleet: Fleet) -> Point:
    """Home (the launch point) in the area's local frame, ENU metres; raises AreaError (one
    line) when it lies inside a no-fly zone."""
    lon, lat = fleet.home_lonlat
    hx, hy = area.frame.to_en(lon, lat)
    home_en = Point(float(hx), float(hy))
    finite = math.isfinite(home_en.x) and math.isfinite(home_en.y)
    if finite and not area.no_fly_en.is_empty and area.no_fly_en.intersects(home_en):
        raise AreaError(
            f"{fleet.source}: home (lat {lat:.6f}, lon {lon:.6f}) lies inside a no-fly zone; "
            "move home outside the no-fly zones"
        )
    return home_en


def check_coverable(area: Area, fleet: Fleet) -> None:
    """Reject an area the fleet cannot possibly scan on one battery, or a home in a no-fly zone.

    Capacity (m²) = Σᵢ wᵢ·vᵢ·max(0, enduranceᵢ − 2·d/vᵢ), with wᵢ the vehicle's scan width (m),
    vᵢ its planned cruise speed (m/s), enduranceᵢ in seconds and d the distance (m) from home to
    the nearest point of the scan zone. This is an optimistic bound (no turns, no sidelap), so
    passing it does not guarantee a plan; failing it proves none exists.

    Raises AreaError (one line).
    """
    lon, lat = fleet.home_lonlat
    home_en = check_home_clear(area, fleet)
    finite = math.isfinite(home_en.x) and math.isfinite(home_en.y)
    dist = float(area.scan_en.distance(home_en)) if finite else math.inf
    if not dist <= SWAP_DISTANCE_M:  # far from the frame's origin: measure geodesically
        dist = _distance_to_m(area.to_lonlat(area.scan_en), lon, lat)
    capacity = 0.0
    reach = 0.0
    for v in fleet.vehicles:
        scan_time_s = max(0.0, v.endurance_s - 2.0 * dist / v.speed_mps)
        capacity += v.scan_width_m * v.speed_mps * scan_time_s
        reach = max(reach, v.speed_mps * v.endurance_s / 2.0)
    if capacity <= 0.0:
        raise AreaError(
            f"{area.source}: the area is {dist / 1000:,.1f} km from home of {fleet.source}, "
            f"farther than any vehicle can fly there and back on one battery "
            f"({reach / 1000:.1f} km at cruise speed); check the coordinates or move home closer"
        )
    if area.area_m2 > capacity:
        raise AreaError(
            f"{area.source}: the scan zone of {area.area_m2 / 1e6:.2f} km² is too big for fleet "
            f"{fleet.source}: it can scan at best {capacity / 1e6:.2f} km² on one battery "
            "(Σ scan width × speed × (endurance − round trip to the area)); split the area into "
            "smaller missions or add vehicles"
        )
