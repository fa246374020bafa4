"""Offboard / guided control: SET_POSITION_TARGET_LOCAL_NED and SET_POSITION_TARGET_GLOBAL_INT.

Setpoints are never acknowledged. ``type_mask`` bits set mean *ignore*: position (1, 2, 4),
velocity (8, 16, 32), acceleration (64, 128, 256, not simulated), yaw (1024), yaw rate (2048).
Local frames: LOCAL_NED (positions from the vehicle's EKF origin), LOCAL_OFFSET_NED (from the
current position), BODY_NED / BODY_OFFSET_NED (velocities rotated by the heading). A setpoint
with NaN or absurd values in a used field is dropped. What the vehicle does with them (PX4
OFFBOARD needs a stream and fails over to Hold after COM_OF_LOSS_T; ArduPilot GUIDED holds a
velocity for GUID_TIMEOUT) is in ``vehicle.py``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

if TYPE_CHECKING:
    from fakevehicle.node import VehicleNode

_IGNORE_POS = 0b111
_IGNORE_VEL = 0b111 << 3
_IGNORE_YAW = 1 << 10
_BODY_FRAMES = (mav.MAV_FRAME_BODY_NED, mav.MAV_FRAME_BODY_OFFSET_NED, mav.MAV_FRAME_BODY_FRD)
_LOCAL_FRAMES = (mav.MAV_FRAME_LOCAL_NED, mav.MAV_FRAME_LOCAL_OFFSET_NED, *_BODY_FRAMES)
_GLOBAL_FRAMES = {
    mav.MAV_FRAME_GLOBAL: False,
    mav.MAV_FRAME_GLOBAL_INT: False,
    mav.MAV_FRAME_GLOBAL_RELATIVE_ALT: True,
    mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: True,
    mav.MAV_FRAME_GLOBAL_TERRAIN_ALT: True,
    mav.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT: True,
}


class OffboardService:
    """Turns position-target messages into vehicle setpoints (world NED)."""

    name = "offboard"

    def __init__(self, node: VehicleNode) -> None:
        self.node = node
        self.v = node.vehicle
        self.ignored = 0

    def handlers(self) -> dict[str, Callable[[Any], None]]:
        return {
            "SET_POSITION_TARGET_LOCAL_NED": self.on_local,
            "SET_POSITION_TARGET_GLOBAL_INT": self.on_global,
        }

    def _rotate(self, vec: np.ndarray) -> np.ndarray:
        if not np.all(np.isfinite(vec)):
            return vec  # dropped later by the setpoint checks
        c, s = math.cos(self.v.yaw_rad), math.sin(self.v.yaw_rad)
        return np.array([c * vec[0] - s * vec[1], s * vec[0] + c * vec[1], vec[2]])

    def _velocity(self, msg: Any, body: bool) -> np.ndarray | None:
        if msg.type_mask & _IGNORE_VEL == _IGNORE_VEL:
            return None
        vel = np.array([msg.vx, msg.vy, msg.vz], dtype=float)
        for bit, axis in ((8, 0), (16, 1), (32, 2)):
            if msg.type_mask & bit:
                vel[axis] = 0.0
        return self._rotate(vel) if body else vel

    def _yaw(self, msg: Any) -> float | None:
        return None if msg.type_mask & _IGNORE_YAW else float(msg.yaw)

    def _store(self, pos: np.ndarray | None, vel: np.ndarray | None, yaw: float | None) -> None:
        if pos is not None and vel is not None:
            vel = None  # position and velocity together: fly to the position (feed-forward dropped)
        if not self.v.accept_setpoint(pos, vel, yaw, self.node.clock.wall_s()):
            self.ignored += 1

    def on_local(self, msg: Any) -> None:
        frame = msg.coordinate_frame
        if frame not in _LOCAL_FRAMES:
            self.ignored += 1
            return
        v = self.v
        pos = None
        if msg.type_mask & _IGNORE_POS != _IGNORE_POS:
            raw = np.array([msg.x, msg.y, msg.z], dtype=float)
            if frame == mav.MAV_FRAME_LOCAL_NED:
                pos = v.origin_ned + raw
            else:
                offset = self._rotate(raw) if frame in _BODY_FRAMES else raw
                pos = v.pos_ned + offset
            for bit, axis in ((1, 0), (2, 1), (4, 2)):
                if msg.type_mask & bit:
                    pos[axis] = v.pos_ned[axis]
        self._store(pos, self._velocity(msg, frame in _BODY_FRAMES), self._yaw(msg))

    def on_global(self, msg: Any) -> None:
        frame = msg.coordinate_frame
        if frame not in _GLOBAL_FRAMES:
            self.ignored += 1
            return
        v = self.v
        pos = None
        if msg.type_mask & _IGNORE_POS != _IGNORE_POS:
            lat, lon, alt = msg.lat_int / 1e7, msg.lon_int / 1e7, float(msg.alt)
            if not (-90 <= lat <= 90 and -180 <= lon <= 180 and math.isfinite(alt)):
                self.ignored += 1
                return
            if _GLOBAL_FRAMES[frame]:
                alt += v.home_geodetic()[2]
            pos = v.frame.to_ned(lat, lon, alt)
            for bit, axis in ((1, 0), (2, 1), (4, 2)):
                if msg.type_mask & bit:
                    pos[axis] = v.pos_ned[axis]
        self._store(pos, self._velocity(msg, False), self._yaw(msg))
