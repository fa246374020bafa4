"""HEARTBEAT out at 1 Hz (simulated), GCS heartbeats in, PING and TIMESYNC answered."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import ardupilotmega as mav

if TYPE_CHECKING:
    from fakevehicle.node import VehicleNode

HEARTBEAT_INTERVAL_S = 1.0


class HeartbeatService:
    """The vehicle's identity and liveness on the link."""

    name = "heartbeat"

    def __init__(self, node: VehicleNode) -> None:
        self.node = node
        self.v = node.vehicle
        self._next_s = node.phase * HEARTBEAT_INTERVAL_S
        self._next_timesync_s = node.phase * max(self.v.profile.timesync_interval_s, 1.0)

    def handlers(self) -> dict[str, Callable[[Any], None]]:
        return {"HEARTBEAT": self.on_heartbeat, "PING": self.on_ping, "TIMESYNC": self.on_timesync}

    def tick(self, t: float, wall: float) -> None:
        if t >= self._next_s:
            self._next_s = max(self._next_s + HEARTBEAT_INTERVAL_S, t)
            self.send()
        interval = self.v.profile.timesync_interval_s
        if interval and t >= self._next_timesync_s:
            self._next_timesync_s = max(self._next_timesync_s + interval, t)
            self.node.send(self.node.mav.timesync_encode(0, int(t * 1e9)))

    def send(self) -> None:
        v, p = self.v, self.v.profile
        flying = v.airborne or (v.armed and v.was_airborne)  # ACTIVE from liftoff to disarm
        status = p.system_status(
            booted=v.booted, armed=v.armed, airborne=flying, failsafe=v.failsafe is not None
        )
        guided_active = not v.booted or not v.landed_and_disarmed
        self.node.send(
            self.node.mav.heartbeat_encode(
                p.mav_type,
                p.mav_autopilot,
                p.base_mode(v.mode, v.armed, guided_active),
                p.modes[v.mode],
                status,
                3,
            )
        )

    def on_heartbeat(self, msg: Any) -> None:
        if msg.type == mav.MAV_TYPE_GCS:
            self.v.last_gcs_heartbeat_wall = self.node.clock.wall_s()

    def on_ping(self, msg: Any) -> None:
        if msg.target_system == 0:  # a ping request; answer it to the sender
            self.node.send(
                self.node.mav.ping_encode(
                    msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()
                )
            )

    def on_timesync(self, msg: Any) -> None:
        if msg.tc1 == 0:
            now_ns = int(self.node.clock.now_s() * 1e9)
            self.node.send(self.node.mav.timesync_encode(now_ns, msg.ts1))
