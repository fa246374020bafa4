"""Preflight: every vehicle of the fleet must be ready before anything flies.

Per vehicle: its HEARTBEAT arrived (on the expected connection); no other system answers with
the same system id (two source addresses for one id); a 3D GPS fix and a global position; home
set; the autopilot's own pre-arm checks pass (SYS_STATUS PREARM_CHECK); battery enough for its
planned flight plus a reserve. ``run_preflight`` waits up to ``timeout_s`` (wall seconds) for the
fleet to become ready and returns one ``PreflightRow`` per vehicle; the mission flies only if
every row is ``ok``. Problems are the operator's words: what is missing, on which vehicle.
``vehicle_problems`` is the per-vehicle check, shared with ``fleet status`` (which has no
planned flight, so only a battery below the reserve counts there).
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mav

from fleetctl.link import MavNetwork
from fleetctl.vehicle import Vehicle

__all__ = ["BATTERY_RESERVE", "FleetMember", "PreflightRow", "run_preflight", "vehicle_problems"]

BATTERY_RESERVE = 0.20  # fraction of a full battery kept on landing


@dataclass(frozen=True)
class FleetMember:
    """A vehicle the mission expects: fleet id, system id, and its planned flight (s)."""

    vehicle_id: str
    sysid: int
    flight_time_s: float
    endurance_s: float
    autopilot: str = "auto"


@dataclass(frozen=True)
class PreflightRow:
    """The preflight result of one vehicle."""

    vehicle_id: str
    sysid: int
    autopilot: str
    gps: str
    battery_pct: float
    battery_needed_pct: float
    problems: tuple[str, ...]

    @property
    def ok(self) -> bool:
        return not self.problems


def _needed_pct(member: FleetMember) -> float:
    if member.endurance_s <= 0:
        return math.inf
    return 100.0 * (member.flight_time_s / member.endurance_s + BATTERY_RESERVE)


def vehicle_problems(
    sysid: int, vehicle: Vehicle | None, sources: int, battery_needed_pct: float | None
) -> list[str]:
    """What keeps one vehicle from flying, in the operator's words (empty: ready).

    ``sources``: addresses that sent its system id recently (more than one: a duplicate id).
    ``battery_needed_pct``: battery (percent of full) its planned flight needs including the
    reserve; None when there is no planned flight (``fleet status``): then only a battery
    below ``BATTERY_RESERVE`` counts.
    """
    if vehicle is None:
        return ["no heartbeat (not connected)"]
    problems = []
    if sources > 1:
        problems.append(f"system id {sysid} answers from {sources} addresses (duplicate id)")
    s = vehicle.state
    if s.gps_fix_type < mav.GPS_FIX_TYPE_3D_FIX or not s.global_position_ok:
        problems.append(f"no GPS fix (fix type {s.gps_fix_type}, {s.satellites} satellites)")
    if s.home is None:
        problems.append("home position not set")
    if not s.prearm_ok:
        reason = next(reversed(s.warnings), "") if s.warnings else ""
        problems.append("pre-arm checks failing" + (f": {reason}" if reason else ""))
    if math.isnan(s.battery_remaining_pct):
        problems.append("battery level unknown")
    elif battery_needed_pct is None:
        if s.battery_remaining_pct < 100.0 * BATTERY_RESERVE:
            problems.append(
                f"battery {s.battery_remaining_pct:.0f} % is below the {BATTERY_RESERVE:.0%} "
                "reserve"
            )
    elif s.battery_remaining_pct < battery_needed_pct:
        problems.append(
            f"battery {s.battery_remaining_pct:.0f} % < {battery_needed_pct:.0f} % needed for "
            f"the route plus {BATTERY_RESERVE:.0%} reserve"
        )
    return problems


def _problems(member: FleetMember, vehicle: Vehicle | None, sources: int) -> list[str]:
    return vehicle_problems(member.sysid, vehicle, sources, _needed_pct(member))


async def run_preflight(
    network: MavNetwork,
    members: Sequence[FleetMember],
    vehicles: dict[int, Vehicle],
    timeout_s: float = 30.0,
) -> list[PreflightRow]:
    """Check every member; ``vehicles`` is filled with the attached ``Vehicle`` of each sysid."""
    deadline = time.monotonic() + timeout_s
    duplicates = [m.sysid for m in members]
    repeated = {s for s in duplicates if duplicates.count(s) > 1}
    prepared: set[int] = set()

    async def prepare(vehicle: Vehicle) -> None:
        await vehicle.prepare()

    rows: list[PreflightRow] = []
    while True:
        pending = []
        for m in members:
            link = network.vehicles.get(m.sysid)
            if link is not None and link.heartbeat is not None and m.sysid not in vehicles:
                vehicles[m.sysid] = Vehicle.attach(link, m.autopilot)
            if m.sysid in vehicles and m.sysid not in prepared:
                prepared.add(m.sysid)
                pending.append(prepare(vehicles[m.sysid]))
        if pending:
            await asyncio.gather(*pending, return_exceptions=True)
        rows = []
        for m in members:
            vehicle = vehicles.get(m.sysid)
            link = network.vehicles.get(m.sysid)
            problems = _problems(m, vehicle, link.recent_sources() if link else 0)
            if m.sysid in repeated:
                problems.insert(0, f"system id {m.sysid} is given to two fleet vehicles")
            s = vehicle.state if vehicle else None
            rows.append(
                PreflightRow(
                    vehicle_id=m.vehicle_id,
                    sysid=m.sysid,
                    autopilot=vehicle.autopilot.name if vehicle else "?",
                    gps=f"{s.gps_fix_type}/{s.satellites}" if s else "-",
                    battery_pct=s.battery_remaining_pct if s else math.nan,
                    battery_needed_pct=_needed_pct(m),
                    problems=tuple(problems),
                )
            )
        if all(r.ok for r in rows) or time.monotonic() >= deadline:
            return rows
        await asyncio.sleep(0.2)
