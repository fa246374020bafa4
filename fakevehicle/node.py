"""One vehicle's MAVLink presence: codec, addressing, services and outgoing traffic.

A ``VehicleNode`` owns a pymavlink MAVLink 2 codec with the vehicle's system id (component 1,
MAV_COMP_ID_AUTOPILOT1), routes every incoming message to the service that handles its type
(after dropping messages addressed to another system), runs the services' periodic work and
sends through its ``Port`` with the vehicle's link impairments. It also implements the
vehicle's ``Events`` (STATUSTEXT, MISSION_ITEM_REACHED, MISSION_CURRENT, HOME_POSITION).
"""

from __future__ import annotations

import math
import struct
import time
from collections.abc import Callable
from typing import Any, Protocol

from pymavlink.dialects.v20 import ardupilotmega as mav

from fakevehicle.clock import SimClock
from fakevehicle.impair import Impairments
from fakevehicle.signing import now_timestamp
from fakevehicle.vehicle import Vehicle

Handler = Callable[[Any], None]

COMP_ID = mav.MAV_COMP_ID_AUTOPILOT1


class Port(Protocol):
    """Where a node's datagrams go (a UDP endpoint)."""

    def send_datagram(self, data: bytes, node: VehicleNode) -> None: ...


class _Sink:
    """File-like target for the pymavlink codec: hands each packed frame to the node."""

    def __init__(self, node: VehicleNode) -> None:
        self.node = node

    def write(self, data: bytes) -> None:
        self.node.impair.outgoing(bytes(data), self.node._transmit)


class VehicleNode:
    """The MAVLink side of one simulated vehicle."""

    def __init__(
        self,
        vehicle: Vehicle,
        clock: SimClock,
        port: Port,
        impair: Impairments,
        phase: float = 0.0,
    ) -> None:
        self.vehicle = vehicle
        self.sysid = vehicle.sysid
        self.clock = clock
        self.port = port
        self.impair = impair
        self.mav = mav.MAVLink(_Sink(self), srcSystem=self.sysid, srcComponent=COMP_ID)
        self.gcs_sysid = 255
        self.gcs_compid = mav.MAV_COMP_ID_MISSIONPLANNER
        self.peer_seen = False
        self.phase = phase  # 0..1: where in each interval this vehicle's periodic sends fall
        self.handlers: dict[str, Handler] = {}
        self.services: list[Any] = []
        self._ticks: list[Callable[[float, float], None]] = []
        self.sent = 0
        self.received = 0
        self.last_received_wall = -math.inf  # monotonic s of the latest message taken in
        self._reached_repeat: list[float] = []  # [seq, repeats left, next simulated time]
        self.handler_errors = 0
        self.last_handler_error = ""
        vehicle.events = self

    def add_service(self, service: Any) -> None:
        self.services.append(service)
        tick = getattr(service, "tick", None)
        if tick is not None:
            self._ticks.append(tick)
        for msg_type, handler in service.handlers().items():
            self.handlers[msg_type] = handler

    # --------------------------------------------------------------------------- traffic
    def _transmit(self, data: bytes) -> None:
        self.sent += 1
        self.port.send_datagram(data, self)

    def send(self, msg: Any) -> None:
        """Encode and send one message from this vehicle (dropped once it has crashed)."""
        if self.vehicle.crashed:
            return
        if self.mav.signing.sign_outgoing:  # the signing clock follows the wall clock
            self.mav.signing.timestamp = max(self.mav.signing.timestamp, now_timestamp())
        try:
            self.mav.send(msg)
        except (struct.error, ValueError, OverflowError) as exc:  # a field out of its range
            self.handler_errors += 1
            self.last_handler_error = f"{msg.get_type()}: {exc!r}"

    def receive(self, msg: Any) -> None:
        """Handle one decoded incoming message (after the inbound impairments)."""
        if self.vehicle.crashed:
            return
        target = getattr(msg, "target_system", None)
        if target not in (None, 0, self.sysid):
            return
        comp = getattr(msg, "target_component", None)
        if target == self.sysid and comp not in (None, 0, COMP_ID, mav.MAV_COMP_ID_ALL):
            return
        msg_type = msg.get_type()
        if msg_type != "HEARTBEAT" or msg.type == mav.MAV_TYPE_GCS:
            src = msg.get_srcSystem()
            if msg_type == "HEARTBEAT" or target == self.sysid:
                self.gcs_sysid, self.gcs_compid = src, msg.get_srcComponent()
        self.received += 1
        self.last_received_wall = time.monotonic()
        handler = self.handlers.get(msg_type)
        if handler is None:
            return
        try:
            handler(msg)
        except Exception as exc:  # a hostile message must never stop the vehicle
            self.handler_errors += 1
            self.last_handler_error = f"{msg_type}: {exc!r}"

    def tick(self, t: float, wall: float) -> None:
        """Periodic work of every service (telemetry streams, protocol timers)."""
        if self.vehicle.crashed:
            return
        for tick in self._ticks:
            tick(t, wall)
        rep = self._reached_repeat
        if rep and t >= rep[2]:
            self.send(self.mav.mission_item_reached_encode(int(rep[0])))
            rep[1] -= 1
            rep[2] = t + 1.0
            if rep[1] <= 0:
                self._reached_repeat = []

    # --------------------------------------------------------------------- vehicle events
    def statustext(self, severity: int, text: str) -> None:
        data = text.encode("utf-8")[:50]
        self.send(self.mav.statustext_encode(severity, data))

    def item_reached(self, seq: int) -> None:
        self.send(self.mav.mission_item_reached_encode(seq))
        repeats = self.vehicle.profile.reached_repeats
        if repeats:  # PX4 repeats the latest MISSION_ITEM_REACHED at 1 Hz
            self._reached_repeat = [seq, repeats, self.clock.now_s() + 1.0]

    def mission_current(self) -> None:
        telemetry = self.service("telemetry")
        if telemetry is not None:
            telemetry.send_now(mav.MAVLINK_MSG_ID_MISSION_CURRENT)

    def home_position(self) -> None:
        telemetry = self.service("telemetry")
        if telemetry is not None:
            telemetry.send_now(mav.MAVLINK_MSG_ID_HOME_POSITION)

    def service(self, name: str) -> Any:
        for service in self.services:
            if getattr(service, "name", "") == name:
                return service
        return None
