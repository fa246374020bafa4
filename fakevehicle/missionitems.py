"""Stored mission, geofence and rally items, and what each MAV_CMD means to the executor.

Items are kept exactly as uploaded (so a download returns them unchanged, up to the stack's
own rewrites) plus their position decoded to WGS84 degrees and an altitude reference.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mav

NAV_WAYPOINT_LIKE = frozenset({mav.MAV_CMD_NAV_WAYPOINT, mav.MAV_CMD_NAV_SPLINE_WAYPOINT})
NAV_LOITERS = frozenset(
    {mav.MAV_CMD_NAV_LOITER_UNLIM, mav.MAV_CMD_NAV_LOITER_TURNS, mav.MAV_CMD_NAV_LOITER_TIME}
)
NAV_COMMANDS = (
    NAV_WAYPOINT_LIKE
    | NAV_LOITERS
    | frozenset(
        {
            mav.MAV_CMD_NAV_RETURN_TO_LAUNCH,
            mav.MAV_CMD_NAV_LAND,
            mav.MAV_CMD_NAV_TAKEOFF,
            mav.MAV_CMD_NAV_DELAY,
        }
    )
)
# DO / CONDITION commands the executor runs or passes over (camera, gimbal, servo: no-ops here)
DO_COMMANDS = frozenset(
    {
        mav.MAV_CMD_DO_CHANGE_SPEED,
        mav.MAV_CMD_DO_JUMP,
        mav.MAV_CMD_DO_SET_HOME,
        mav.MAV_CMD_CONDITION_DELAY,
        mav.MAV_CMD_CONDITION_YAW,
        mav.MAV_CMD_DO_SET_CAM_TRIGG_DIST,
        mav.MAV_CMD_DO_DIGICAM_CONTROL,
        mav.MAV_CMD_DO_SET_ROI,
        mav.MAV_CMD_DO_SET_ROI_LOCATION,
        mav.MAV_CMD_DO_SET_ROI_NONE,
        mav.MAV_CMD_DO_SET_SERVO,
        mav.MAV_CMD_DO_MOUNT_CONTROL,
        mav.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW,
        mav.MAV_CMD_DO_LAND_START,
        mav.MAV_CMD_IMAGE_START_CAPTURE,
        mav.MAV_CMD_IMAGE_STOP_CAPTURE,
        mav.MAV_CMD_VIDEO_START_CAPTURE,
        mav.MAV_CMD_VIDEO_STOP_CAPTURE,
        mav.MAV_CMD_SET_CAMERA_MODE,
        mav.MAV_CMD_DO_SET_CAM_TRIGG_INTERVAL,
    }
)
FENCE_COMMANDS = frozenset(
    {
        mav.MAV_CMD_NAV_FENCE_RETURN_POINT,
        mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
        mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
        mav.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
        mav.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION,
    }
)
RALLY_COMMANDS = frozenset({mav.MAV_CMD_NAV_RALLY_POINT})
ALLOWED = {
    mav.MAV_MISSION_TYPE_MISSION: NAV_COMMANDS | DO_COMMANDS,
    mav.MAV_MISSION_TYPE_FENCE: FENCE_COMMANDS,
    mav.MAV_MISSION_TYPE_RALLY: RALLY_COMMANDS,
}
POSITIONAL = NAV_COMMANDS - {mav.MAV_CMD_NAV_DELAY, mav.MAV_CMD_NAV_RETURN_TO_LAUNCH}

INT_FRAMES = frozenset(
    {
        mav.MAV_FRAME_GLOBAL_INT,
        mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        mav.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
    }
)
ABSOLUTE_FRAMES = frozenset({mav.MAV_FRAME_GLOBAL, mav.MAV_FRAME_GLOBAL_INT})
RELATIVE_FRAMES = frozenset(
    {
        mav.MAV_FRAME_GLOBAL_RELATIVE_ALT,
        mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        mav.MAV_FRAME_GLOBAL_TERRAIN_ALT,
        mav.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
    }
)
GLOBAL_FRAMES = ABSOLUTE_FRAMES | RELATIVE_FRAMES
SUPPORTED_FRAMES = GLOBAL_FRAMES | {mav.MAV_FRAME_MISSION}


MAX_ABS_ALT_M = 100_000.0  # altitudes beyond this are refused (INVALID_PARAM7 / DENIED)


def valid_position(lat_deg: float, lon_deg: float, alt_m: float | None) -> bool:
    """True for a usable WGS84 position: finite, lat in ±90, lon in ±180, |alt| ≤ 100 km."""
    if not (math.isfinite(lat_deg) and math.isfinite(lon_deg)):
        return False
    if not (-90.0 <= lat_deg <= 90.0 and -180.0 <= lon_deg <= 180.0):
        return False
    return alt_m is None or (math.isfinite(alt_m) and abs(alt_m) <= MAX_ABS_ALT_M)


@dataclass(frozen=True)
class StoredItem:
    """One plan item as received (MISSION_ITEM_INT fields; ``x``/``y`` are degE7 integers)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int

    @property
    def lat_deg(self) -> float:
        return self.x / 1e7

    @property
    def lon_deg(self) -> float:
        return self.y / 1e7

    @property
    def has_position(self) -> bool:
        return self.frame in GLOBAL_FRAMES and not (self.x == 0 and self.y == 0)

    @property
    def alt_is_relative(self) -> bool:
        return self.frame in RELATIVE_FRAMES


def validate_item(item: StoredItem) -> int:
    """MAV_MISSION_RESULT for one uploaded item: ACCEPTED or the reason it is refused."""
    if item.command not in ALLOWED.get(item.mission_type, frozenset()):
        return mav.MAV_MISSION_UNSUPPORTED
    needs_position = item.command in POSITIONAL or item.command in FENCE_COMMANDS | RALLY_COMMANDS
    if (
        needs_position or item.frame != mav.MAV_FRAME_MISSION
    ) and item.frame not in SUPPORTED_FRAMES:
        return mav.MAV_MISSION_UNSUPPORTED_FRAME
    for index, value in enumerate((item.param1, item.param2, item.param3, item.param4)):
        if math.isinf(value):
            return mav.MAV_MISSION_INVALID_PARAM1 + index
    if item.frame in GLOBAL_FRAMES:
        if not -90e7 <= item.x <= 90e7:
            return mav.MAV_MISSION_INVALID_PARAM5_X
        if not -180e7 <= item.y <= 180e7:
            return mav.MAV_MISSION_INVALID_PARAM6_Y
        if not math.isfinite(item.z) or abs(item.z) > MAX_ABS_ALT_M:
            return mav.MAV_MISSION_INVALID_PARAM7
    if (
        item.command
        in (
            mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
            mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
        )
        and not item.param1 >= 3
    ):
        return mav.MAV_MISSION_INVALID_PARAM1
    if (
        item.command
        in (
            mav.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
            mav.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION,
        )
        and not item.param1 > 0
    ):
        return mav.MAV_MISSION_INVALID_PARAM1
    return mav.MAV_MISSION_ACCEPTED


_POLYGON_VERTICES = (
    mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
    mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
)


def validate_fence(items: list[StoredItem]) -> int:
    """MAV_MISSION_RESULT for a whole fence plan: every polygon has exactly param1 vertices."""
    i = 0
    while i < len(items):
        item = items[i]
        if item.command in _POLYGON_VERTICES:
            count = int(item.param1) if math.isfinite(item.param1) else 0
            group = items[i : i + count]
            if (
                count < 3
                or len(group) < count
                or any(g.command != item.command or g.param1 != item.param1 for g in group)
            ):
                return mav.MAV_MISSION_INVALID_PARAM1
            i += count
        else:
            i += 1
    return mav.MAV_MISSION_ACCEPTED
