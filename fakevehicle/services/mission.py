"""Mission (plan) protocol, server side, for mission, geofence and rally plans.

Upload: MISSION_COUNT starts a transfer; the vehicle pulls every item (MISSION_REQUEST_INT on
PX4, MISSION_REQUEST on ArduPilot), re-requests after ``rerequest_s`` of silence and gives up
after ``upload_timeout_s`` with OPERATION_CANCELLED. Each item is validated: an unknown
command is UNSUPPORTED, a bad frame UNSUPPORTED_FRAME, out-of-range coordinates
INVALID_PARAM5_X / 6_Y / INVALID_PARAM7, an item ahead of the expected seq INVALID_SEQUENCE
(ArduPilot; PX4 ignores it and re-requests). On PX4 an error ends the transfer; ArduPilot keeps
re-requesting until the timeout. The stored plan is replaced only when the whole upload is
accepted. Download answers MISSION_REQUEST_LIST with MISSION_COUNT and each request with the
item (MISSION_ITEM_INT for _INT requests, float MISSION_ITEM for legacy ones), with the stack's
rewrites (ArduPilot: seq 0 is home, frames without _INT). Timers are wall time.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import ardupilotmega as mav

from fakevehicle.missionitems import StoredItem, validate_fence, validate_item

if TYPE_CHECKING:
    from fakevehicle.node import VehicleNode

PLAN_TYPES = (mav.MAV_MISSION_TYPE_MISSION, mav.MAV_MISSION_TYPE_FENCE, mav.MAV_MISSION_TYPE_RALLY)
_NON_INT_FRAME = {
    mav.MAV_FRAME_GLOBAL_INT: mav.MAV_FRAME_GLOBAL,
    mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: mav.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mav.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT: mav.MAV_FRAME_GLOBAL_TERRAIN_ALT,
}


@dataclass
class _Upload:
    mission_type: int
    count: int
    peer: tuple[int, int]
    last_activity_wall: float
    last_request_wall: float
    items: list[StoredItem] = field(default_factory=list)


def _stored(msg: Any, is_int: bool) -> StoredItem:
    if is_int:
        x, y = int(msg.x), int(msg.y)
    else:
        x = round(msg.x * 1e7) if abs(msg.x) < 1e3 else 2**31 - 1
        y = round(msg.y * 1e7) if abs(msg.y) < 1e3 else 2**31 - 1
    return StoredItem(
        seq=msg.seq,
        frame=msg.frame,
        command=msg.command,
        current=msg.current,
        autocontinue=msg.autocontinue,
        param1=msg.param1,
        param2=msg.param2,
        param3=msg.param3,
        param4=msg.param4,
        x=x,
        y=y,
        z=msg.z,
        mission_type=getattr(msg, "mission_type", 0),
    )


class MissionService:
    """Plan storage transfers of one vehicle."""

    name = "mission"

    def __init__(self, node: VehicleNode) -> None:
        self.node = node
        self.v = node.vehicle
        self.quirks = self.v.profile.mission
        self.upload: _Upload | None = None
        self.cleared = False  # ArduPilot: after CLEAR_ALL the mission counts 0, not 1

    def handlers(self) -> dict[str, Callable[[Any], None]]:
        return {
            "MISSION_COUNT": self.on_count,
            "MISSION_ITEM_INT": lambda m: self.on_item(m, True),
            "MISSION_ITEM": lambda m: self.on_item(m, False),
            "MISSION_REQUEST_LIST": self.on_request_list,
            "MISSION_REQUEST_INT": lambda m: self.on_request(m, True),
            "MISSION_REQUEST": lambda m: self.on_request(m, False),
            "MISSION_CLEAR_ALL": self.on_clear_all,
            "MISSION_SET_CURRENT": self.on_set_current,
            "MISSION_ACK": lambda m: None,
        }

    @property
    def wall(self) -> float:
        return self.node.clock.wall_s()

    def _text(self, severity: int, key: str) -> None:
        text = self.v.profile.text(key)
        if text:
            self.node.statustext(severity, text)

    def _ack(self, peer: tuple[int, int], result: int, mission_type: int) -> None:
        self.node.send(self.node.mav.mission_ack_encode(peer[0], peer[1], result, mission_type))

    @staticmethod
    def _peer(msg: Any) -> tuple[int, int]:
        return msg.get_srcSystem(), msg.get_srcComponent()

    # ------------------------------------------------------------------------------ upload
    def on_count(self, msg: Any) -> None:
        peer, mtype = self._peer(msg), getattr(msg, "mission_type", 0)
        if mtype not in PLAN_TYPES:
            self._ack(peer, mav.MAV_MISSION_UNSUPPORTED, mtype)
            return
        if self.upload is not None and self.upload.peer != peer:
            self._ack(peer, mav.MAV_MISSION_DENIED, mtype)
            return
        if not self.v.booted and self.quirks.refuse_upload_while_booting:
            self._text(mav.MAV_SEVERITY_WARNING, "upload_while_booting")
            self._ack(peer, mav.MAV_MISSION_NO_SPACE, mtype)
            return
        if msg.count > self.quirks.max_items:
            self._ack(peer, mav.MAV_MISSION_NO_SPACE, mtype)
            return
        if msg.count == 0:
            self.upload = None
            self._commit(mtype, [])
            self._ack(peer, mav.MAV_MISSION_ACCEPTED, mtype)
            return
        now = self.wall
        self.upload = _Upload(mtype, msg.count, peer, now, now)
        self._request(0)

    def _request(self, seq: int) -> None:
        up = self.upload
        assert up is not None
        up.last_request_wall = self.wall
        encode = (
            self.node.mav.mission_request_int_encode
            if self.quirks.request_int
            else self.node.mav.mission_request_encode
        )
        self.node.send(encode(up.peer[0], up.peer[1], seq, up.mission_type))

    def on_item(self, msg: Any, is_int: bool) -> None:
        up = self.upload
        if up is None or self._peer(msg) != up.peer:
            return
        if getattr(msg, "mission_type", 0) != up.mission_type:
            return
        if not is_int and msg.seq == 0:
            self._text(mav.MAV_SEVERITY_WARNING, "float_item")
        up.last_activity_wall = self.wall
        expected = len(up.items)
        if msg.seq < expected:
            return  # a duplicate of an item we already have
        if msg.seq > expected:
            if self.quirks.ack_out_of_sequence:
                self._ack(up.peer, mav.MAV_MISSION_INVALID_SEQUENCE, up.mission_type)
            return
        item = _stored(msg, is_int)
        if item.mission_type != up.mission_type:
            item = replace(item, mission_type=up.mission_type)
        result = validate_item(item)
        if self.v.profile.mission.home_is_seq0 and item.seq == 0:
            result = mav.MAV_MISSION_ACCEPTED  # ArduPilot replaces seq 0 with home anyway
        if result != mav.MAV_MISSION_ACCEPTED:
            self._ack(up.peer, result, up.mission_type)
            if self.quirks.nack_ends_upload:
                self.upload = None
            return
        up.items.append(item)
        if len(up.items) == up.count:
            self.upload = None
            if up.mission_type == mav.MAV_MISSION_TYPE_FENCE:
                result = validate_fence(up.items)
                if result != mav.MAV_MISSION_ACCEPTED:
                    self._ack(up.peer, result, up.mission_type)
                    return
            self._commit(up.mission_type, up.items)
            self._ack(up.peer, mav.MAV_MISSION_ACCEPTED, up.mission_type)
            if up.mission_type == mav.MAV_MISSION_TYPE_MISSION:
                self._text(mav.MAV_SEVERITY_INFO, "plan_received")
            return
        self._request(len(up.items))

    def _commit(self, mission_type: int, items: list[StoredItem]) -> None:
        if mission_type == mav.MAV_MISSION_TYPE_MISSION:
            self.cleared = not items
        self.v.replace_plan(mission_type, items)

    def tick(self, t: float, wall: float) -> None:
        up = self.upload
        if up is None:
            return
        if wall - up.last_activity_wall > self.quirks.upload_timeout_s:
            self.upload = None
            self._ack(up.peer, mav.MAV_MISSION_OPERATION_CANCELLED, up.mission_type)
            self._text(mav.MAV_SEVERITY_WARNING, "upload_timeout")
            return
        if wall - up.last_request_wall >= self.quirks.rerequest_s:
            self._request(len(up.items))

    # ---------------------------------------------------------------------------- download
    def _count(self, mission_type: int) -> int:
        items = self.v.plans[mission_type]
        if mission_type == mav.MAV_MISSION_TYPE_MISSION and self.quirks.home_is_seq0:
            return len(items) if items or self.cleared else 1
        return len(items)

    def on_request_list(self, msg: Any) -> None:
        mtype = getattr(msg, "mission_type", 0)
        peer = self._peer(msg)
        if mtype not in PLAN_TYPES:
            self._ack(peer, mav.MAV_MISSION_UNSUPPORTED, mtype)
            return
        self.node.send(
            self.node.mav.mission_count_encode(peer[0], peer[1], self._count(mtype), mtype)
        )

    def _download_item(self, mission_type: int, seq: int) -> StoredItem:
        v = self.v
        items = v.plans[mission_type]
        rewrite = self.quirks.rewrite_download
        if self.quirks.home_is_seq0 and mission_type == mav.MAV_MISSION_TYPE_MISSION and seq == 0:
            lat, lon, alt = v.home_geodetic() if v.home_set else (0.0, 0.0, 0.0)
            return StoredItem(
                0,
                mav.MAV_FRAME_GLOBAL,
                mav.MAV_CMD_NAV_WAYPOINT,
                0,
                1,
                0.0,
                0.0,
                0.0,
                0.0,
                round(lat * 1e7),
                round(lon * 1e7),
                alt,
                0,
            )
        item = items[seq]
        if not rewrite:
            current = 1 if mission_type == 0 and seq == v.executor.current else 0
            return replace(item, current=current)
        frame = _NON_INT_FRAME.get(item.frame, item.frame)
        param2 = 0.0 if item.command == mav.MAV_CMD_NAV_WAYPOINT else item.param2
        return replace(item, frame=frame, current=0, param2=param2)

    def on_request(self, msg: Any, is_int: bool) -> None:
        mtype = getattr(msg, "mission_type", 0)
        peer = self._peer(msg)
        if self.upload is not None and self.upload.peer == peer:
            return  # the GCS is uploading; a request from it makes no sense now
        if mtype not in PLAN_TYPES or not 0 <= msg.seq < self._count(mtype):
            self._ack(peer, mav.MAV_MISSION_INVALID_SEQUENCE, mtype)
            return
        item = self._download_item(mtype, msg.seq)
        if is_int:
            self.node.send(
                self.node.mav.mission_item_int_encode(
                    peer[0],
                    peer[1],
                    item.seq,
                    item.frame,
                    item.command,
                    item.current,
                    item.autocontinue,
                    item.param1,
                    item.param2,
                    item.param3,
                    item.param4,
                    item.x,
                    item.y,
                    item.z,
                    mtype,
                )
            )
            return
        if msg.seq == 0:
            self._text(mav.MAV_SEVERITY_WARNING, "float_request")
        x, y = item.x / 1e7, item.y / 1e7
        self.node.send(
            self.node.mav.mission_item_encode(
                peer[0],
                peer[1],
                item.seq,
                item.frame,
                item.command,
                item.current,
                item.autocontinue,
                item.param1,
                item.param2,
                item.param3,
                item.param4,
                x,
                y,
                item.z,
                mtype,
            )
        )

    # -------------------------------------------------------------------- clear / current
    def on_clear_all(self, msg: Any) -> None:
        mtype = getattr(msg, "mission_type", 0)
        peer = self._peer(msg)
        types = PLAN_TYPES if mtype == mav.MAV_MISSION_TYPE_ALL else (mtype,)
        if any(t not in PLAN_TYPES for t in types):
            self._ack(peer, mav.MAV_MISSION_UNSUPPORTED, mtype)
            return
        v = self.v
        if (
            self.quirks.clear_refused_in_mission
            and mav.MAV_MISSION_TYPE_MISSION in types
            and v.armed
            and v.behaviour == "mission"
        ):
            self._ack(peer, mav.MAV_MISSION_ERROR, mtype)
            return
        for t in types:
            self._commit(t, [])
        self._ack(peer, mav.MAV_MISSION_ACCEPTED, mtype)

    def on_set_current(self, msg: Any) -> None:
        if not self.v.executor.set_current(msg.seq):
            self.node.mission_current()
