"""Parameter microservice: list, read (by name or index) and set, with the stack's quirks.

PX4 encodes integer parameters bytewise (the int's bits in the float field, capability
PARAM_ENCODE_BYTEWISE); ArduPilot casts them to float and answers reads by name and sets with
``param_index`` 65535. Unknown names get no reply at all, on both stacks. Setting a parameter
echoes PARAM_VALUE with the stored type and value.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import ardupilotmega as mav

from fakevehicle.autopilots.base import REAL32

if TYPE_CHECKING:
    from fakevehicle.node import VehicleNode

_INT_RANGES = {
    mav.MAV_PARAM_TYPE_INT8: (-128, 127),
    mav.MAV_PARAM_TYPE_UINT8: (0, 255),
    mav.MAV_PARAM_TYPE_INT16: (-32768, 32767),
    mav.MAV_PARAM_TYPE_UINT16: (0, 65535),
    mav.MAV_PARAM_TYPE_INT32: (-(2**31), 2**31 - 1),
    mav.MAV_PARAM_TYPE_UINT32: (0, 2**32 - 1),
}


def _name(raw: Any) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0]


class ParamsService:
    """Parameters of one vehicle (the vehicle's ``params`` dict is the store)."""

    name = "params"

    def __init__(self, node: VehicleNode) -> None:
        self.node = node
        self.v = node.vehicle
        self.names = sorted(self.v.profile.param_defs)
        self.bytewise = self.v.profile.params_bytewise

    def handlers(self) -> dict[str, Callable[[Any], None]]:
        return {
            "PARAM_REQUEST_LIST": self.on_request_list,
            "PARAM_REQUEST_READ": self.on_request_read,
            "PARAM_SET": self.on_set,
        }

    def _type(self, name: str) -> int:
        return self.v.profile.param_defs[name].type

    def _encode(self, name: str) -> float:
        value = self.v.params[name]
        ptype = self._type(name)
        if ptype == REAL32 or not self.bytewise:
            return float(value)
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]

    def _decode(self, name: str, raw: float) -> float | None:
        ptype = self._type(name)
        if ptype == REAL32:
            return raw if math.isfinite(raw) else None
        if self.bytewise:
            value = struct.unpack("<i", struct.pack("<f", raw))[0]
        else:
            if not math.isfinite(raw):
                return None
            value = round(raw)
        lo, hi = _INT_RANGES.get(ptype, (-(2**31), 2**31 - 1))
        return float(min(max(value, lo), hi))

    def send_value(self, name: str, index: int) -> None:
        self.node.send(
            self.node.mav.param_value_encode(
                name.encode("ascii"), self._encode(name), self._type(name), len(self.names), index
            )
        )

    def on_request_list(self, msg: Any) -> None:
        for line in self.v.profile.param_banner():
            self.node.statustext(mav.MAV_SEVERITY_INFO, line)
        for index, name in enumerate(self.names):
            self.send_value(name, index)

    def _index_reply(self, name: str) -> int:
        fixed = self.v.profile.param_index_by_name
        return self.names.index(name) if fixed is None else fixed

    def on_request_read(self, msg: Any) -> None:
        if msg.param_index >= 0:
            if msg.param_index < len(self.names):
                self.send_value(self.names[msg.param_index], msg.param_index)
            return
        name = _name(msg.param_id)
        if name in self.v.params:
            self.send_value(name, self._index_reply(name))

    def on_set(self, msg: Any) -> None:
        name = _name(msg.param_id)
        if name not in self.v.params:
            return
        value = self._decode(name, msg.param_value)
        if value is not None:
            self.v.params[name] = value
        self.send_value(name, self._index_reply(name))
