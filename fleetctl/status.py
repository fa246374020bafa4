"""``fleetctl fleet status``: one look at every vehicle of a fleet, and whether it could fly.

``collect_status`` connects to each vehicle's connection string (or to the bundled fakevehicle
processes it starts with ``sim=True``), asks for the telemetry streams its stack needs and
waits up to ``timeout_s`` wall seconds (after the simulators are up) until every vehicle has
answered and is ready, and up to ``SETTLE_S`` longer for the first position and round-trip
samples (a stack may report a GPS fix a moment before its first position). It returns one
``StatusRow`` per fleet vehicle, in fleet order: identity (system id, autopilot), mode, armed,
GPS, battery, position, link quality (loss from sequence numbers, TIMESYNC round trip, age of
the last HEARTBEAT) and the last warning. ``problems`` are preflight's checks
(``fleetctl.preflight.vehicle_problems``) without a planned flight, so the battery only has to
be known and above the reserve; a vehicle that never sent a HEARTBEAT says "no heartbeat".
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import signal
import tempfile
import time
from collections import Counter
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from rich.table import Table

from fleetctl.client.command import CommandError
from fleetctl.connect import heard_sysids, open_connections
from fleetctl.link import LinkError, MavNetwork
from fleetctl.preflight import vehicle_problems
from fleetctl.signing import sim_signing
from fleetctl.sim import SimFleet
from fleetctl.vehicle import Vehicle
from mission.recipes import Fleet

__all__ = [
    "EXIT_NOT_READY",
    "StatusInterrupted",
    "StatusRow",
    "collect_status",
    "status_json",
    "status_table",
]

EXIT_NOT_READY = 3  # as mission fly's preflight refusal
SETTLE_S = 2.0  # once all are ready, wait at most this long (wall s) for position and RTT
_POLL_S = 0.2

_FIX_NAMES = {0: "no GPS", 1: "no fix", 2: "2D", 3: "3D", 4: "DGPS", 5: "RTK float", 6: "RTK"}


class StatusInterrupted(Exception):
    """SIGINT or SIGTERM arrived while collecting (the simulators were stopped)."""


@dataclass(frozen=True)
class StatusRow:
    """What ``fleet status`` knows of one fleet vehicle (None: not reported).

    Position in WGS84 degrees and metres above home; ``loss`` is the fraction of its packets
    lost on the way in; ``rtt_s`` the smoothed round trip and ``heartbeat_age_s`` the time since
    its last HEARTBEAT, both wall seconds; ``battery_pct`` percent of full.
    """

    vehicle_id: str
    connection: str
    sysid: int | None = None
    autopilot: str | None = None
    mode: str | None = None
    armed: bool | None = None
    gps_fix_type: int | None = None
    satellites: int | None = None
    battery_pct: float | None = None
    lat_deg: float | None = None
    lon_deg: float | None = None
    rel_alt_m: float | None = None
    loss: float | None = None
    rtt_s: float | None = None
    heartbeat_age_s: float | None = None
    last_warning: str | None = None
    problems: tuple[str, ...] = ()

    @property
    def ready(self) -> bool:
        """Answered and passes every check."""
        return not self.problems

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (no NaN), with ``ready``."""
        out = asdict(self)
        out["problems"] = list(self.problems)
        out["ready"] = self.ready
        return out


def _num(value: float, digits: int) -> float | None:
    return None if math.isnan(value) else round(value, digits)


def _row(
    vehicle_id: str,
    connection: str,
    vehicle: Vehicle | None,
    extra_problems: list[str],
    now: float,
) -> StatusRow:
    if vehicle is None:
        problems = [*extra_problems, "no heartbeat (not connected)"]
        return StatusRow(vehicle_id, connection, problems=tuple(problems))
    link, s = vehicle.link, vehicle.state
    problems = list(extra_problems)
    problems += vehicle_problems(link.sysid, vehicle, link.recent_sources(), None)
    heard_age = now - link.last_heard_wall if link.last_heard_wall is not None else math.inf
    if not link.connected(now):
        problems.insert(0, f"silent for {heard_age:.0f} s (link lost)")
    hb_age = now - link.last_heartbeat_wall if link.last_heartbeat_wall is not None else None
    return StatusRow(
        vehicle_id=vehicle_id,
        connection=connection,
        sysid=link.sysid,
        autopilot=vehicle.autopilot.name,
        mode=s.mode,
        armed=s.armed,
        gps_fix_type=s.gps_fix_type,
        satellites=s.satellites,
        battery_pct=_num(s.battery_remaining_pct, 1),
        lat_deg=_num(s.lat_deg, 7),
        lon_deg=_num(s.lon_deg, 7),
        rel_alt_m=_num(s.rel_alt_m, 2),
        loss=round(link.loss_fraction(), 4),
        rtt_s=None if link.rtt_s is None else round(link.rtt_s, 4),
        heartbeat_age_s=None if hb_age is None else round(hb_age, 2),
        last_warning=s.warnings[-1] if s.warnings else None,
        problems=tuple(problems),
    )


async def _prepare(vehicle: Vehicle) -> None:
    """Ask for the streams; a vehicle that does not answer shows it in its row instead."""
    with contextlib.suppress(CommandError, LinkError):
        await vehicle.prepare()


async def _poll(
    network: MavNetwork,
    connections: list[tuple[str, str, int | None, str]],
    timeout_s: float,
) -> list[StatusRow]:
    """``connections``: (vehicle id, connection string, expected sysid or None, autopilot)."""
    urls = await open_connections(
        network, [(vid, conn, sysid) for vid, conn, sysid, _ in connections]
    )
    autopilots = {vid: autopilot for vid, _, _, autopilot in connections}
    deadline = time.monotonic() + timeout_s
    sysids: dict[str, int] = {}
    by_sysid: dict[int, Vehicle] = {}
    tasks: list[asyncio.Task] = []
    ready_at: float | None = None
    try:
        while True:
            heard_sysids(network, urls, sysids)
            for vehicle_id, sysid in sysids.items():
                if sysid not in by_sysid:
                    vehicle = Vehicle.attach(network.vehicles[sysid], autopilots[vehicle_id])
                    by_sysid[sysid] = vehicle
                    tasks.append(asyncio.create_task(_prepare(vehicle)))
            shared = {s for s, n in Counter(sysids.values()).items() if n > 1}
            now = time.monotonic()
            rows = []
            for vehicle_id, connection, _, _ in connections:
                sysid = sysids.get(vehicle_id)
                extra = []
                if sysid in shared:
                    extra.append(f"system id {sysid} is given to two fleet vehicles")
                vehicle = by_sysid.get(sysid) if sysid is not None else None
                rows.append(_row(vehicle_id, connection, vehicle, extra, now))
            if all(r.ready for r in rows):
                ready_at = now if ready_at is None else ready_at
                settled = all(r.rtt_s is not None and r.lat_deg is not None for r in rows)
                if settled or now >= ready_at + SETTLE_S:
                    return rows
            if now >= deadline:
                return rows
            await asyncio.sleep(_POLL_S)
    finally:
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)


async def collect_status(
    fleet: Fleet, *, sim: bool, timeout_s: float, signing_key: bytes | None = None
) -> list[StatusRow]:
    """One ``StatusRow`` per vehicle of ``fleet`` (fleet order), waiting up to ``timeout_s``
    wall seconds; with ``sim`` against fakevehicle processes started and stopped here.

    Raises LinkError (a connection string or socket problem), SimError (the simulators did not
    start) or StatusInterrupted (SIGINT/SIGTERM; everything started here is stopped).
    """
    loop = asyncio.get_running_loop()
    main_task = asyncio.current_task()
    interrupted = False

    def interrupt() -> None:
        nonlocal interrupted
        interrupted = True
        if main_task is not None:
            main_task.cancel()

    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, interrupt)
    network = MavNetwork(signing_key=signing_key)
    sim_fleet: SimFleet | None = None
    try:
        with tempfile.TemporaryDirectory(prefix="fleetctl-status-") as work:
            try:
                if sim:
                    flags, env = sim_signing(signing_key)
                    sim_fleet = await SimFleet.start(fleet, Path(work), extra_flags=flags, env=env)
                    specs = {spec.id: spec for spec in fleet.vehicles}
                    connections = [
                        (v.vehicle_id, v.connection, v.sysid, specs[v.vehicle_id].autopilot)
                        for v in sim_fleet.vehicles
                    ]
                else:
                    connections = [
                        (v.id, v.connection, v.sysid, v.autopilot) for v in fleet.vehicles
                    ]
                return await _poll(network, connections, timeout_s)
            finally:
                await network.close()
                if sim_fleet is not None:
                    await sim_fleet.stop()
    except asyncio.CancelledError:
        if not interrupted:
            raise
        raise StatusInterrupted("interrupted: no status collected") from None
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)


# --------------------------------------------------------------------------------- output


def _dash(value: Any, fmt: str = "{}") -> str:
    return "-" if value is None else fmt.format(value)


def status_table(rows: list[StatusRow], title: str) -> Table:
    """The rich table ``fleet status`` prints: one line per vehicle."""
    ready = sum(r.ready for r in rows)
    table = Table(title=f"{title} · {ready}/{len(rows)} ready")
    for col, justify in (
        ("vehicle", "left"),
        ("sysid", "right"),
        ("autopilot", "left"),
        ("mode", "left"),
        ("armed", "left"),
        ("gps", "left"),
        ("battery", "right"),
        ("lat, lon, rel alt", "left"),
        ("loss", "right"),
        ("rtt ms", "right"),
        ("hb age s", "right"),
    ):
        table.add_column(col, justify=justify, no_wrap=True)  # type: ignore[arg-type]
    table.add_column("last warning", overflow="fold")
    table.add_column("status", overflow="fold")
    for r in rows:
        gps = "-"
        if r.gps_fix_type is not None:
            gps = f"{_FIX_NAMES.get(r.gps_fix_type, str(r.gps_fix_type))}/{r.satellites}"
        position = "-"
        if r.lat_deg is not None and r.lon_deg is not None:
            position = f"{r.lat_deg:.6f}, {r.lon_deg:.6f}, {_dash(r.rel_alt_m, '{:.1f}')} m"
        table.add_row(
            r.vehicle_id,
            _dash(r.sysid),
            _dash(r.autopilot),
            _dash(r.mode),
            "-" if r.armed is None else "yes" if r.armed else "no",
            gps,
            _dash(r.battery_pct, "{:.0f} %"),
            position,
            _dash(None if r.loss is None else 100.0 * r.loss, "{:.1f} %"),
            _dash(None if r.rtt_s is None else 1000.0 * r.rtt_s, "{:.0f}"),
            _dash(r.heartbeat_age_s, "{:.1f}"),
            r.last_warning or "",
            "ready" if r.ready else "; ".join(r.problems),
        )
    return table


def status_json(rows: list[StatusRow], fleet_source: str, sim: bool) -> dict[str, Any]:
    """The JSON object ``fleet status --json`` prints (units as in ``StatusRow``)."""
    return {
        "fleet": fleet_source,
        "sim": sim,
        "ready": all(r.ready for r in rows),
        "vehicles": [r.to_dict() for r in rows],
    }
