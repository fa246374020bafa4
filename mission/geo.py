"""WGS84 lon/lat ↔ local metric frame (east/north metres) around an area.

Planning happens in a flat local frame: ``x`` = east, ``y`` = north, in metres (ENU without
the up axis) around a WGS84 origin. The projection is a transverse Mercator with scale factor 1
centred on the origin (exact Poder/Engsager algorithm in PROJ), so distances and areas within a
few tens of kilometres of the origin are true to better than 1e-5 relative.

All conversions go through pyproj, longitude first (like GeoJSON and ``always_xy=True``). One
``pyproj.Transformer`` is built per origin and cached at module level, so ``LocalFrame`` stays a
small frozen, hashable and picklable value that can be sent to worker processes.
Transformers are not thread-safe: use frames from one thread per process (processes are fine).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import shapely
from numpy.typing import ArrayLike
from pyproj import Transformer
from pyproj.enums import TransformDirection
from shapely.geometry.base import BaseGeometry

__all__ = ["LocalFrame"]


@lru_cache(maxsize=256)
def _transformer(origin_lon_deg: float, origin_lat_deg: float) -> Transformer:
    """The WGS84 lon/lat (degrees) → local tmerc east/north (metres) transformer for an origin.

    Built as an explicit PROJ pipeline (input: lon, lat in degrees; output: east, north in
    metres) rather than via ``Transformer.from_crs``: the CRS route rounds the projection
    parameters (an origin latitude of 3.7e-9° became 0), the pipeline keeps them exact.
    """
    pipeline = (
        "+proj=pipeline +step +proj=unitconvert +xy_in=deg +xy_out=rad "
        f"+step +proj=tmerc +lat_0={origin_lat_deg!r} +lon_0={origin_lon_deg!r} +k=1 "
        "+x_0=0 +y_0=0 +ellps=WGS84"
    )
    return Transformer.from_pipeline(pipeline)


def straddles_antimeridian(geom_lonlat: BaseGeometry) -> bool:
    """True when the geometry (WGS84 lon/lat degrees) has parts on both sides of ±180°
    longitude and lies nearer to it than to 0°: its lon/lat bounds span more than 180°."""
    if geom_lonlat.is_empty:
        return False
    min_lon, _, max_lon, _ = geom_lonlat.bounds
    if max_lon - min_lon <= 180.0:
        return False
    lon = shapely.get_coordinates(geom_lonlat)[:, 0]
    east = np.where(lon < 0.0, lon + 360.0, lon)
    return float(east.max() - east.min()) < max_lon - min_lon


@dataclass(frozen=True)
class LocalFrame:
    """Local metric frame: east/north metres (ENU, x=east, y=north) around a WGS84 origin.

    ``origin_lon_deg``/``origin_lat_deg`` are WGS84 degrees; the origin maps to (0, 0).
    """

    origin_lon_deg: float
    origin_lat_deg: float

    def __post_init__(self) -> None:
        lon, lat = float(self.origin_lon_deg), float(self.origin_lat_deg)
        if not (np.isfinite(lon) and np.isfinite(lat) and -180 <= lon <= 180 and -90 < lat < 90):
            raise ValueError(
                f"LocalFrame origin lon {lon}, lat {lat} is outside lon ±180 / lat ±90 degrees"
            )
        # Normalise to plain floats so equal origins share one cached transformer.
        object.__setattr__(self, "origin_lon_deg", lon)
        object.__setattr__(self, "origin_lat_deg", lat)

    @classmethod
    def around(cls, geom_lonlat: BaseGeometry) -> LocalFrame:
        """The frame whose origin is the centre of the geometry's lon/lat bounds (degrees).

        Parts either side of the antimeridian (split there, as GeoJSON asks) are centred
        across it, not on the far side of the globe."""
        if geom_lonlat.is_empty:
            raise ValueError("cannot centre a LocalFrame on an empty geometry")
        min_lon, min_lat, max_lon, max_lat = geom_lonlat.bounds
        lat0 = (min_lat + max_lat) / 2.0
        if straddles_antimeridian(geom_lonlat):
            lon = shapely.get_coordinates(geom_lonlat)[:, 0]
            east = np.where(lon < 0.0, lon + 360.0, lon)  # 0..360: continuous across ±180°
            lon0 = (float(east.min()) + float(east.max())) / 2.0
            return cls(lon0 - 360.0 if lon0 > 180.0 else lon0, lat0)
        return cls((min_lon + max_lon) / 2.0, lat0)

    @property
    def _tf(self) -> Transformer:
        return _transformer(self.origin_lon_deg, self.origin_lat_deg)

    def to_en(self, lon_deg: ArrayLike, lat_deg: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """WGS84 lon/lat (degrees) → (east, north) metres in this frame, element-wise."""
        lon = np.asarray(lon_deg, dtype=float)
        lat = np.asarray(lat_deg, dtype=float)
        east, north = self._tf.transform(lon, lat)
        return np.asarray(east, dtype=float), np.asarray(north, dtype=float)

    def to_lonlat(self, east_m: ArrayLike, north_m: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """(east, north) metres in this frame → WGS84 lon/lat (degrees), element-wise."""
        east = np.asarray(east_m, dtype=float)
        north = np.asarray(north_m, dtype=float)
        lon, lat = self._tf.transform(east, north, direction=TransformDirection.INVERSE)
        return np.asarray(lon, dtype=float), np.asarray(lat, dtype=float)

    def geometry_to_en(self, geom_lonlat: BaseGeometry) -> BaseGeometry:
        """A shapely geometry in WGS84 lon/lat degrees → the same geometry in east/north metres.

        Structure (parts, holes, ring order) is kept; only x/y are transformed (z is dropped).
        """

        def fwd(xy: np.ndarray) -> np.ndarray:
            east, north = self.to_en(xy[:, 0], xy[:, 1])
            return np.column_stack([east, north])

        return shapely.transform(geom_lonlat, fwd)

    def geometry_to_lonlat(self, geom_en: BaseGeometry) -> BaseGeometry:
        """A shapely geometry in east/north metres → the same geometry in WGS84 lon/lat degrees."""

        def inv(xy: np.ndarray) -> np.ndarray:
            lon, lat = self.to_lonlat(xy[:, 0], xy[:, 1])
            return np.column_stack([lon, lat])

        return shapely.transform(geom_en, inv)
