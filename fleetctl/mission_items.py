"""Neutral, MAVLink-numbered mission items: one list per vehicle, built from its planned route.

The same list feeds the file exports (QGroundControl ``.plan``, QGC WPL 110 ``.waypoints``) and
the MAVLink mission upload (``MISSION_ITEM_INT``), so what an operator loads into a ground station
is exactly what fleetctl would upload itself.

A vehicle's mission is::

    NAV_TAKEOFF        above the route's first point (the launch point above home), at the
                       fleet's mission altitude
    DO_CHANGE_SPEED    ground speed of the first leg
    NAV_WAYPOINT × n   one per remaining route point, hold 0 s, acceptance radius = the
                       vehicle's corner tolerance (the corner cut the timing model assumes);
                       after a waypoint where the planned cruise speed changes (transits fly at
                       the vehicle's maximum speed, scanning at its scan speed), a
                       DO_CHANGE_SPEED to the next leg's speed
    NAV_RETURN_TO_LAUNCH

so ``len(items) == len(route.points_en) + 2 + (number of speed changes)``. Positioned items use
``MAV_FRAME_GLOBAL_RELATIVE_ALT`` (WGS84 lat/lon, altitude above home); the two commands without
a position use ``MAV_FRAME_MISSION`` with lat/lon/alt 0, as QGroundControl writes them.
Parameters the MAVLink spec marks "NaN to use the current system default" (the yaw angles) are
NaN. Command and frame numbers come from pymavlink's common dialect, never literals.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from mission.model import Plan, VehiclePlan

__all__ = [
    "POSITION_FRAMES",
    "MissionItem",
    "build_mission_items",
    "change_speed_item",
    "return_to_launch_item",
    "takeoff_item",
    "waypoint_item",
]

NAN = float("nan")

POSITION_FRAMES = frozenset(
    {
        mavlink.MAV_FRAME_GLOBAL,
        mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
        mavlink.MAV_FRAME_GLOBAL_INT,
        mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
        mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
    }
)
"""Frames in which x/y/z are latitude, longitude and altitude."""


@dataclass(frozen=True)
class MissionItem:
    """One mission (plan) item, MAVLink numbering: ``MISSION_ITEM_INT`` without seq/target.

    ``command`` is a ``MAV_CMD``, ``frame`` a ``MAV_FRAME``. ``lat_deg``/``lon_deg`` are WGS84
    degrees and ``alt_m`` is metres in ``frame`` (above home for
    ``MAV_FRAME_GLOBAL_RELATIVE_ALT``); for commands without a position they are 0.
    NaN in a parameter means "use the vehicle's current setting" where the spec allows it.
    """

    command: int
    frame: int
    param1: float
    param2: float
    param3: float
    param4: float
    lat_deg: float
    lon_deg: float
    alt_m: float
    autocontinue: bool = True

    @property
    def has_position(self) -> bool:
        """True when x/y/z are a WGS84 position (the frame is a global one)."""
        return self.frame in POSITION_FRAMES

    @property
    def params(self) -> tuple[float, float, float, float, float, float, float]:
        """The seven parameters in MAVLink order: param1..4, x (lat), y (lon), z (alt)."""
        return (
            self.param1,
            self.param2,
            self.param3,
            self.param4,
            self.lat_deg,
            self.lon_deg,
            self.alt_m,
        )

    @property
    def x_int(self) -> int:
        """``MISSION_ITEM_INT.x``: latitude in degrees × 1e7 for global frames, else as is."""
        return _int_coord(self.lat_deg, self.has_position)

    @property
    def y_int(self) -> int:
        """``MISSION_ITEM_INT.y``: longitude in degrees × 1e7 for global frames, else as is."""
        return _int_coord(self.lon_deg, self.has_position)


def _int_coord(value: float, scaled: bool) -> int:
    if not math.isfinite(value):
        return 0
    return round(value * 1e7) if scaled else round(value)


def takeoff_item(lat_deg: float, lon_deg: float, alt_m: float) -> MissionItem:
    """``MAV_CMD_NAV_TAKEOFF`` to ``alt_m`` above home at lat/lon (pitch 0, yaw unchanged)."""
    return MissionItem(
        command=mavlink.MAV_CMD_NAV_TAKEOFF,
        frame=mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
        param1=0.0,  # minimum pitch: fixed wing only
        param2=0.0,  # empty
        param3=0.0,  # option flags: none
        param4=NAN,  # yaw: keep the vehicle's heading mode
        lat_deg=float(lat_deg),
        lon_deg=float(lon_deg),
        alt_m=float(alt_m),
    )


def change_speed_item(ground_speed_mps: float) -> MissionItem:
    """``MAV_CMD_DO_CHANGE_SPEED``: set the ground speed, leave the throttle alone."""
    return MissionItem(
        command=mavlink.MAV_CMD_DO_CHANGE_SPEED,
        frame=mavlink.MAV_FRAME_MISSION,
        param1=float(mavlink.SPEED_TYPE_GROUNDSPEED),
        param2=float(ground_speed_mps),
        param3=-1.0,  # throttle: no change
        param4=0.0,  # reserved
        lat_deg=0.0,
        lon_deg=0.0,
        alt_m=0.0,
    )


def waypoint_item(
    lat_deg: float, lon_deg: float, alt_m: float, *, acceptance_radius_m: float, hold_s: float = 0.0
) -> MissionItem:
    """``MAV_CMD_NAV_WAYPOINT``: fly through (pass radius 0), yaw left to the vehicle."""
    return MissionItem(
        command=mavlink.MAV_CMD_NAV_WAYPOINT,
        frame=mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
        param1=float(hold_s),
        param2=float(acceptance_radius_m),
        param3=0.0,  # pass through the waypoint
        param4=NAN,  # yaw: keep the vehicle's heading mode
        lat_deg=float(lat_deg),
        lon_deg=float(lon_deg),
        alt_m=float(alt_m),
    )


def return_to_launch_item() -> MissionItem:
    """``MAV_CMD_NAV_RETURN_TO_LAUNCH`` (no parameters)."""
    return MissionItem(
        command=mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH,
        frame=mavlink.MAV_FRAME_MISSION,
        param1=0.0,
        param2=0.0,
        param3=0.0,
        param4=0.0,
        lat_deg=0.0,
        lon_deg=0.0,
        alt_m=0.0,
    )


def build_mission_items(plan: Plan, vehicle_plan: VehiclePlan) -> list[MissionItem]:
    """The mission of one vehicle of ``plan``: takeoff, speed, one waypoint per route point after
    the first (with a speed change wherever the planned speed changes), return to launch."""
    points = vehicle_plan.route.points_en
    if len(points) == 0:
        raise ValueError(f"vehicle {vehicle_plan.vehicle.id}: the route has no points")
    vehicle = vehicle_plan.vehicle
    altitude_m = vehicle.altitude_or(plan.fleet.altitude_m)
    lon, lat = plan.area.frame.to_lonlat(points[:, 0], points[:, 1])
    lon = lon.reshape(-1)
    lat = lat.reshape(-1)

    speeds = vehicle_plan.route.segment_speeds(vehicle.speed_mps)
    first_speed = float(speeds[0]) if len(speeds) else float(vehicle.speed_mps)
    items = [
        takeoff_item(lat[0], lon[0], altitude_m),
        change_speed_item(first_speed),
    ]
    radius = float(vehicle.corner_tolerance_m)
    for i in range(1, len(points)):
        items.append(waypoint_item(lat[i], lon[i], altitude_m, acceptance_radius_m=radius))
        if i < len(speeds) and abs(speeds[i] - speeds[i - 1]) > 1e-6:
            items.append(change_speed_item(float(speeds[i])))
    items.append(return_to_launch_item())
    return items
