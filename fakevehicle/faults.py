"""Fault injection: scheduled faults from flags, and a JSON-over-UDP control channel.

Control channel (``--control udp://127.0.0.1:PORT``): each datagram is one JSON object, each
answered with one JSON object ``{"ok": true, ...}`` or ``{"ok": false, "error": "..."}``:

- ``{"op": "link", "sysid": 2, "loss": 0.3, "latency_ms": 80, "jitter_ms": 20,
  "duplicate": 0.05, "reorder": 0.1}`` (any subset; sysid 0 = every vehicle)
- ``{"op": "cut", "sysid": 2, "seconds": 5}``: the link is dead both ways for 5 wall seconds
- ``{"op": "crash", "sysid": 3}``: the vehicle falls and never talks again
- ``{"op": "battery_fail", "sysid": 1}``: the remaining energy drops to 3 %
- ``{"op": "safety_on", "sysid": 2}`` / ``"safety_off"``: the hardware safety switch is
  engaged (arming refused with the stack's text; pre-arm health in SYS_STATUS stays good, as
  on a real vehicle whose switch nobody pressed) or released
- ``{"op": "status"}``: every vehicle's true state and link settings

``send_control(host, port, {...})`` is a small client for tests and scripts.
Scheduled flags use ``SYSID@T`` (T simulated seconds after start), ``--cut SYSID@T+SECONDS``.
"""

from __future__ import annotations

import asyncio
import json
import re
import socket
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from fakevehicle.sim import Simulation

_LINK_KEYS = {
    "loss": 1.0,
    "latency_ms": 60000.0,
    "jitter_ms": 60000.0,
    "duplicate": 1.0,
    "reorder": 1.0,
}


@dataclass
class ScheduledFault:
    """A fault that fires at simulated time ``at_s``."""

    op: str
    sysid: int
    at_s: float
    seconds: float = 0.0
    done: bool = False


def parse_scheduled(op: str, text: str, with_duration: bool = False) -> ScheduledFault:
    """Parse ``SYSID@T`` (or ``SYSID@T+SECONDS`` when ``with_duration``)."""
    pattern = r"(\d+)@([0-9.]+)\+([0-9.]+)" if with_duration else r"(\d+)@([0-9.]+)"
    m = re.fullmatch(pattern, text.strip())
    if not m:
        form = "SYSID@T+SECONDS, e.g. 2@30+5" if with_duration else "SYSID@T, e.g. 2@30"
        raise ValueError(f"--{op.replace('_', '-')} {text!r}: expected {form}")
    return ScheduledFault(
        op, int(m.group(1)), float(m.group(2)), float(m.group(3)) if with_duration else 0.0
    )


def apply(sim: Simulation, request: dict[str, Any]) -> dict[str, Any]:
    """Carry out one control request; the reply object."""
    op = request.get("op")
    if op == "status":
        return {"ok": True, "vehicles": sim.status()}
    sysid = request.get("sysid", 0)
    if not isinstance(sysid, int) or isinstance(sysid, bool):
        return {"ok": False, "error": "sysid must be an integer (0 = every vehicle)"}
    nodes = sim.nodes if sysid == 0 else [n for n in sim.nodes if n.sysid == sysid]
    if not nodes:
        return {"ok": False, "error": f"no vehicle with sysid {sysid}"}
    if op == "link":
        updates = {}
        for key, limit in _LINK_KEYS.items():
            if key in request:
                value = request[key]
                if not isinstance(value, int | float) or not 0 <= value <= limit:
                    return {"ok": False, "error": f"{key} must be a number in 0..{limit:g}"}
                updates[key] = float(value)
        for node in nodes:
            imp = node.impair
            imp.loss = updates.get("loss", imp.loss)
            imp.duplicate = updates.get("duplicate", imp.duplicate)
            imp.reorder = updates.get("reorder", imp.reorder)
            if "latency_ms" in updates:
                imp.latency_s = updates["latency_ms"] / 1000.0
            if "jitter_ms" in updates:
                imp.jitter_s = updates["jitter_ms"] / 1000.0
        return {"ok": True, "link": {n.sysid: n.impair.settings() for n in nodes}}
    if op == "cut":
        seconds = request.get("seconds")
        if not isinstance(seconds, int | float) or not 0 <= seconds <= 86400:
            return {"ok": False, "error": "seconds must be a number in 0..86400"}
        for node in nodes:
            node.impair.cut(float(seconds))
        return {"ok": True}
    if op == "crash":
        for node in nodes:
            node.vehicle.crash()
        return {"ok": True}
    if op == "battery_fail":
        for node in nodes:
            node.vehicle.fail_battery()
        return {"ok": True}
    if op in ("safety_on", "safety_off"):
        for node in nodes:
            node.vehicle.safety_engaged = op == "safety_on"
        return {"ok": True}
    return {
        "ok": False,
        "error": f"unknown op {op!r} (link, cut, crash, battery_fail, safety_on, safety_off, "
        "status)",
    }


def fire_due(sim: Simulation, t: float) -> None:
    """Fire the scheduled faults whose time has come."""
    for fault in sim.scheduled:
        if fault.done or t < fault.at_s:
            continue
        fault.done = True
        request: dict[str, Any] = {"op": fault.op, "sysid": fault.sysid}
        if fault.op == "cut":
            request["seconds"] = fault.seconds
        apply(sim, request)


class ControlProtocol(asyncio.DatagramProtocol):
    """The control channel's UDP server."""

    def __init__(self, sim: Simulation) -> None:
        self.sim = sim
        self.transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        try:
            request = json.loads(data.decode("utf-8"))
            if not isinstance(request, dict):
                raise ValueError("not an object")
            reply = apply(self.sim, request)
        except (ValueError, UnicodeDecodeError) as exc:
            reply = {"ok": False, "error": f"bad request: {exc}"}
        if self.transport is not None:
            self.transport.sendto(json.dumps(reply).encode("utf-8"), addr)


def send_control(host: str, port: int, request: dict[str, Any], timeout_s: float = 2.0) -> dict:
    """Send one control request and return the reply (blocking; for tests and scripts)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.settimeout(timeout_s)
        sock.sendto(json.dumps(request).encode("utf-8"), (host, port))
        data, _ = sock.recvfrom(65535)
    return json.loads(data.decode("utf-8"))
