"""Faults on demand in simulation: ``mission fly --sim --sim-fault VEHICLE:KIND@PROGRESS``.

An operator rehearsing a mission, or a test scripting a loss, names a vehicle of the fleet, what
happens to it and when: ``uav3:crash@0.3`` crashes uav3 once the mission's measured coverage
(from telemetry, as the live view shows it) reaches 30 %. Kinds:

- ``crash``: the vehicle falls and never talks again;
- ``battery``: its remaining energy drops to 3 % (the autopilot's battery failsafe acts);
- ``linkcut=SECONDS``: its link is dead both ways for SECONDS of vehicle time (divided by the
  simulation's speedup for the simulator, which counts wall seconds); the autopilot flies on.

Faults go to the simulators' control channel (fakevehicle ``--control``: one JSON request per UDP
datagram, one JSON reply), the same one the fakevehicle tests drive.
"""

from __future__ import annotations

import asyncio
import json
import math
import re
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

__all__ = ["FaultInjector", "FaultTarget", "SimFault", "SimFaultError", "parse_sim_fault"]

KINDS = ("crash", "battery", "linkcut")
_PATTERN = re.compile(r"(?P<vehicle>[^:@=\s]+):(?P<kind>[a-z]+)(=(?P<arg>[^@]*))?@(?P<at>\S+)")
_REPLY_TIMEOUT_S = 2.0


class SimFaultError(ValueError):
    """A ``--sim-fault`` that cannot be parsed or names no vehicle of the fleet."""


@dataclass(frozen=True)
class SimFault:
    """One scripted fault: ``kind`` on ``vehicle_id`` when coverage reaches ``at_progress``."""

    vehicle_id: str
    kind: str  # crash | battery | linkcut
    at_progress: float  # coverage fraction 0..1 that triggers it
    seconds: float = 0.0  # linkcut: vehicle seconds without a link

    @property
    def label(self) -> str:
        kind = f"linkcut={self.seconds:g}" if self.kind == "linkcut" else self.kind
        return f"{self.vehicle_id}:{kind}@{self.at_progress:g}"


def parse_sim_fault(text: str, vehicle_ids: Iterable[str] | None = None) -> SimFault:
    """Parse ``VEHICLE:KIND@PROGRESS``; raises ``SimFaultError`` with a one-line reason.
    With ``vehicle_ids``, VEHICLE must be one of them."""
    where = f"--sim-fault {text!r}"
    m = _PATTERN.fullmatch(text.strip())
    if m is None:
        raise SimFaultError(
            f"{where}: expected VEHICLE:KIND@PROGRESS, e.g. uav3:crash@0.3 or uav2:linkcut=20@0.5"
        )
    vehicle, kind, arg = m["vehicle"], m["kind"], m["arg"]
    ids = None if vehicle_ids is None else list(vehicle_ids)
    if ids is not None and vehicle not in ids:
        raise SimFaultError(f"{where}: no vehicle {vehicle!r} in the fleet ({', '.join(ids)})")
    if kind not in KINDS:
        raise SimFaultError(f"{where}: unknown kind {kind!r} (crash, battery, linkcut=SECONDS)")
    seconds = 0.0
    if kind == "linkcut":
        try:
            seconds = float(arg or "")
        except ValueError:
            seconds = math.nan
        if not (math.isfinite(seconds) and 0.0 < seconds <= 86400.0):
            raise SimFaultError(f"{where}: linkcut needs SECONDS in (0, 86400], e.g. linkcut=20")
    elif arg is not None:
        raise SimFaultError(f"{where}: {kind} takes no value (only linkcut=SECONDS does)")
    try:
        at = float(m["at"])
    except ValueError:
        at = math.nan
    if not (math.isfinite(at) and 0.0 <= at <= 1.0):
        raise SimFaultError(f"{where}: PROGRESS must be a coverage fraction in [0, 1], e.g. 0.3")
    return SimFault(vehicle, kind, at, seconds)


@dataclass(frozen=True)
class FaultTarget:
    """Where a simulated vehicle's faults go: its simulator's control port and its sysid."""

    control_port: int
    sysid: int


@dataclass
class FaultInjector:
    """Fires scripted faults as the mission's coverage grows."""

    faults: list[SimFault]
    targets: dict[str, FaultTarget]
    speedup: float = 1.0
    fired: list[SimFault] = field(default_factory=list)

    @property
    def pending(self) -> bool:
        return len(self.fired) < len(self.faults)

    def _request(self, fault: SimFault) -> dict[str, Any]:
        sysid = self.targets[fault.vehicle_id].sysid
        if fault.kind == "crash":
            return {"op": "crash", "sysid": sysid}
        if fault.kind == "battery":
            return {"op": "battery_fail", "sysid": sysid}
        return {"op": "cut", "sysid": sysid, "seconds": fault.seconds / max(self.speedup, 1e-6)}

    async def progress(self, coverage: float) -> list[tuple[SimFault, str | None]]:
        """Fire every fault due at ``coverage`` (0..1); each with None or why it failed."""
        due = [f for f in self.faults if f not in self.fired and coverage >= f.at_progress]
        results = []
        for fault in due:
            self.fired.append(fault)
            error = await _send(self.targets[fault.vehicle_id].control_port, self._request(fault))
            results.append((fault, error))
        return results


class _Reply(asyncio.DatagramProtocol):
    def __init__(self) -> None:
        self.answer: asyncio.Future[bytes] = asyncio.get_running_loop().create_future()

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        if not self.answer.done():
            self.answer.set_result(data)


async def _send(port: int, request: dict[str, Any]) -> str | None:
    """One control request to 127.0.0.1:``port``; None when done, else the reason."""
    loop = asyncio.get_running_loop()
    transport, protocol = await loop.create_datagram_endpoint(
        _Reply, remote_addr=("127.0.0.1", port)
    )
    try:
        transport.sendto(json.dumps(request).encode("utf-8"))
        async with asyncio.timeout(_REPLY_TIMEOUT_S):
            reply = json.loads(await protocol.answer)
    except TimeoutError:
        return f"simulator control channel: no reply within {_REPLY_TIMEOUT_S:g} s"
    except (ValueError, OSError) as exc:
        return f"simulator control channel: {exc}"
    finally:
        transport.close()
    return None if reply.get("ok") else str(reply.get("error", "refused"))
