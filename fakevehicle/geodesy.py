"""WGS84 lon/lat/alt ⇄ local north-east-down metres around the simulation origin (pyproj).

The simulator keeps every vehicle in one local NED frame (metres) centred on the first home
position: an azimuthal-equidistant projection at that point, accurate to centimetres over the
tens of kilometres a swarm covers. Altitudes are metres AMSL; ``down`` is metres below the
origin's ground (flat terrain at the origin's altitude).
"""

from __future__ import annotations

import numpy as np
from pyproj import Transformer


class LocalFrame:
    """Converts between WGS84 (degrees, metres AMSL) and local NED metres."""

    def __init__(self, lat0_deg: float, lon0_deg: float, alt0_m: float) -> None:
        self.lat0_deg = float(lat0_deg)
        self.lon0_deg = float(lon0_deg)
        self.alt0_m = float(alt0_m)
        proj = (
            f"+proj=aeqd +lat_0={self.lat0_deg:.10f} +lon_0={self.lon0_deg:.10f} "
            "+ellps=WGS84 +units=m +no_defs"
        )
        self._fwd = Transformer.from_crs("EPSG:4326", proj, always_xy=True)

    def to_ned(
        self, lat_deg: np.ndarray | float, lon_deg: np.ndarray | float, alt_m: np.ndarray | float
    ) -> np.ndarray:
        """WGS84 → local NED metres; returns an array (..., 3)."""
        east, north = self._fwd.transform(np.asarray(lon_deg, float), np.asarray(lat_deg, float))
        down = self.alt0_m - np.asarray(alt_m, float)
        return np.stack(np.broadcast_arrays(north, east, down), axis=-1)

    def to_geodetic(self, ned: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Local NED metres (..., 3) → (lat degrees, lon degrees, alt metres AMSL)."""
        ned = np.asarray(ned, float)
        lon, lat = self._fwd.transform(ned[..., 1], ned[..., 0], direction="INVERSE")
        return np.asarray(lat), np.asarray(lon), self.alt0_m - ned[..., 2]
