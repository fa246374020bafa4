"""Ground-truth log: every vehicle's true state at a fixed simulated rate (CSV or JSONL).

Columns: t (simulated s since boot), sysid, lat, lon (degrees WGS84), alt (m AMSL), vn, ve, vd
(m/s NED), mode (the stack's mode name), armed (0/1), battery (fraction 0..1), plus crashed.
A path ending in ``.jsonl`` or ``.json`` writes JSON lines, anything else CSV.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Sequence
from typing import IO, TYPE_CHECKING

if TYPE_CHECKING:
    from fakevehicle.vehicle import Vehicle

FIELDS = (
    "t",
    "sysid",
    "lat",
    "lon",
    "alt",
    "vn",
    "ve",
    "vd",
    "mode",
    "armed",
    "battery",
    "crashed",
)


class TruthLog:
    """Writes ground-truth rows every ``1 / rate_hz`` simulated seconds."""

    def __init__(self, path: str, rate_hz: float = 10.0) -> None:
        self.path = path
        self.interval_s = 1.0 / rate_hz
        self.jsonl = path.endswith((".jsonl", ".json"))
        self._file: IO[str] = open(path, "w", encoding="utf-8", newline="")  # noqa: SIM115
        self._csv = None if self.jsonl else csv.writer(self._file)
        if self._csv is not None:
            self._csv.writerow(FIELDS)
        self._next_t = 0.0
        self.rows = 0

    def maybe_write(self, t: float, vehicles: Sequence[Vehicle]) -> None:
        if t < self._next_t or not vehicles:
            return
        self._next_t = max(self._next_t + self.interval_s, t)
        world, frame = vehicles[0].world, vehicles[0].frame
        lat, lon, alt = frame.to_geodetic(world.pos_ned)
        battery = world.battery_fraction()
        for v in vehicles:
            i = v.i
            vel = world.vel_ned[i]
            row = (
                round(t, 3),
                v.sysid,
                round(float(lat[i]), 8),
                round(float(lon[i]), 8),
                round(float(alt[i]), 3),
                round(float(vel[0]), 3),
                round(float(vel[1]), 3),
                round(float(vel[2]), 3),
                v.mode,
                int(v.armed),
                round(float(battery[i]), 4),
                int(v.crashed),
            )
            if self._csv is not None:
                self._csv.writerow(row)
            else:
                self._file.write(json.dumps(dict(zip(FIELDS, row, strict=True))) + "\n")
            self.rows += 1

    def flush(self) -> None:
        self._file.flush()

    def close(self) -> None:
        self._file.close()
