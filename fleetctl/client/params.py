"""Parameter microservice, client side: read and set one parameter, verified by its echo.

PX4 carries integer parameters bytewise in PARAM_VALUE's float (it advertises
MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE); ArduPilot casts them. ``bytewise`` selects the
encoding. A set is retried until the vehicle echoes the new value; an unknown name gets no
answer from either stack, which ends in ``ParamError``.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav

from fleetctl.link import LinkTimeout, VehicleLink

__all__ = ["ParamError", "ParamPolicy", "ParamsClient"]

_REAL_TYPES = (mav.MAV_PARAM_TYPE_REAL32, mav.MAV_PARAM_TYPE_REAL64)


class ParamError(Exception):
    """A parameter that could not be read or set."""


@dataclass(frozen=True)
class ParamPolicy:
    """Per-try timeout (wall s; at least three measured round trips) and retries."""

    timeout_s: float = 1.0
    retries: int = 5  # 6 tries: at 10 % loss each way one try fails 19 % of the time


def _name(raw: Any) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0]


class ParamsClient:
    """Reads and sets parameters of one vehicle."""

    def __init__(
        self, link: VehicleLink, bytewise: bool, policy: ParamPolicy | None = None
    ) -> None:
        self.link = link
        self.bytewise = bytewise
        self.policy = policy or ParamPolicy()
        self.retransmissions = 0

    def _decode(self, msg: Any) -> float:
        if msg.param_type in _REAL_TYPES or not self.bytewise:
            return float(msg.param_value)
        return float(struct.unpack("<i", struct.pack("<f", msg.param_value))[0])

    def _encode(self, value: float, ptype: int) -> float:
        if ptype in _REAL_TYPES or not self.bytewise:
            return float(value)
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]

    async def _exchange(self, name: str, send: Any) -> Any:
        retries = self.link.retries(self.policy.retries)
        for attempt in range(retries + 1):
            if attempt:
                self.retransmissions += 1
            send()
            try:
                return await self.link.wait_for(
                    "PARAM_VALUE",
                    self.link.answer_timeout(self.policy.timeout_s),
                    lambda m: _name(m.param_id) == name,
                )
            except LinkTimeout:
                continue
        raise ParamError(
            f"vehicle {self.link.sysid}: parameter {name} not answered "
            f"({retries + 1} tries); is it a parameter of this autopilot?"
        )

    async def get(self, name: str) -> float:
        """The value of parameter ``name``."""
        msg = await self._exchange(
            name,
            lambda: self.link.send(
                self.link.mav.param_request_read_encode(
                    self.link.sysid, self.link.compid, name.encode("ascii"), -1
                )
            ),
        )
        return self._decode(msg)

    async def set(self, name: str, value: float, ptype: int = mav.MAV_PARAM_TYPE_REAL32) -> float:
        """Set ``name`` to ``value`` (of MAV_PARAM_TYPE ``ptype``); returns the echoed value."""
        if not math.isfinite(value):
            raise ParamError(f"parameter {name}: {value} is not a number")
        msg = await self._exchange(
            name,
            lambda: self.link.send(
                self.link.mav.param_set_encode(
                    self.link.sysid,
                    self.link.compid,
                    name.encode("ascii"),
                    self._encode(value, ptype),
                    ptype,
                )
            ),
        )
        echoed = self._decode(msg)
        if not math.isclose(echoed, value, rel_tol=1e-6, abs_tol=1e-6):
            raise ParamError(
                f"vehicle {self.link.sysid}: parameter {name} set to {value:g} but reads {echoed:g}"
            )
        return echoed
