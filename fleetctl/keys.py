"""``fleetctl fleet keys``: make the fleet's signing key and install it on every vehicle.

The key is 32 random bytes (``secrets``), kept as 64 hex digits in the fleet's
``signing.key_file`` (made owner-only, never overwritten; an existing file is installed as it
is). It is installed with SETUP_SIGNING over the fleet's connections *unsigned*: this is the
trusted first link (a cable, or a radio nobody else can reach) the MAVLink guide asks for,
before which a vehicle has no key to check anything with. SETUP_SIGNING goes to each vehicle
by its system id, never broadcast, and is kept out of every ``.tlog``.

The protocol has no acknowledgement: a vehicle has the key once its own frames arrive signed
with it (checked with ``fleetctl.signing.Verifier``), so SETUP_SIGNING is sent again (up to
``link.retries``) until its HEARTBEAT does, or the vehicle's time is up. A vehicle already
signing with the key is left alone; one signing with another key cannot be changed over an
unsigned link and is reported. The key itself is never printed or logged.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import secrets
import tempfile
from dataclasses import dataclass
from pathlib import Path

from fleetctl.connect import attach_links
from fleetctl.link import MavNetwork, VehicleLink
from fleetctl.signing import Verifier, signing_time
from fleetctl.sim import SimFleet
from mission.recipes import Fleet

__all__ = [
    "ALREADY",
    "INSTALLED",
    "KeyRow",
    "install_keys",
    "make_key_file",
]

INSTALLED = "installed"
ALREADY = "already signing with the key"
SETUP_TRIES = 3  # SETUP_SIGNING sends on a clean link (more on a lossy one: link.retries)
ANSWER_S = 1.0  # wall s to wait for a signed HEARTBEAT after each SETUP_SIGNING (>= 1 Hz)


@dataclass(frozen=True)
class KeyRow:
    """What became of one fleet vehicle: ``result`` is INSTALLED, ALREADY, or the problem."""

    vehicle_id: str
    connection: str
    sysid: int | None
    result: str

    @property
    def ok(self) -> bool:
        return self.result in (INSTALLED, ALREADY)


def make_key_file(path: Path) -> bool:
    """Make ``path`` hold a new random key (64 hex digits, mode 0600) unless it exists;
    True if it was made. OSError if it cannot be written."""
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        return False
    with os.fdopen(fd, "w", encoding="ascii") as f:
        f.write(secrets.token_bytes(32).hex() + "\n")
    return True


def _signed_with(link: VehicleLink, key: bytes) -> asyncio.Event:
    """An event set once ``link``'s vehicle sends a HEARTBEAT signed with ``key``."""
    verifier = Verifier(key)
    event = asyncio.Event()

    def on_heartbeat(msg: object) -> None:
        if verifier.reason_to_drop(msg) is None:
            event.set()

    link.subscribe("HEARTBEAT", on_heartbeat)
    return event


async def _install(link: VehicleLink, key: bytes) -> str:
    signed = _signed_with(link, key)
    with contextlib.suppress(TimeoutError):  # the HEARTBEAT of the next second shows it
        await asyncio.wait_for(signed.wait(), ANSWER_S * 1.5)
        return ALREADY
    raw = bytes(link.heartbeat.get_msgbuf()) if link.heartbeat is not None else b""
    if len(raw) > 2 and raw[0] == 0xFD and raw[2] & 0x01:  # MAVLink 2, signed
        return (
            "signs with another key: it takes a new one only signed with its current key "
            "(or reset its key on the vehicle)"
        )
    tries = link.retries(SETUP_TRIES)
    for _ in range(tries):
        msg = link.mav.setup_signing_encode(link.sysid, link.compid, list(key), signing_time())
        link.send(msg)
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(signed.wait(), link.answer_timeout(ANSWER_S))
            return INSTALLED
    return f"no signed HEARTBEAT after {tries} SETUP_SIGNING (does its autopilot sign?)"


async def _install_all(
    network: MavNetwork,
    connections: list[tuple[str, str, int | None]],
    key: bytes,
    timeout_s: float,
) -> list[KeyRow]:
    sysids = await attach_links(network, connections, timeout_s)
    jobs = {
        vid: asyncio.create_task(_install(network.vehicles[sysid], key))
        for vid, sysid in sysids.items()
    }
    results = dict(zip(jobs, await asyncio.gather(*jobs.values()), strict=True))
    return [
        KeyRow(
            vid,
            conn,
            sysids.get(vid),
            results.get(vid, f"no heartbeat within {timeout_s:g} s (not connected)"),
        )
        for vid, conn, _ in connections
    ]


async def install_keys(fleet: Fleet, key: bytes, *, sim: bool, timeout_s: float) -> list[KeyRow]:
    """Install ``key`` on every vehicle of ``fleet`` (fleet order), waiting up to
    ``timeout_s`` wall seconds for their heartbeats; with ``sim`` on fakevehicle processes
    started (and stopped) here, which hold the key until they stop.

    Raises LinkError (a connection string or socket problem) or SimError."""
    network = MavNetwork()  # unsigned: the trusted first link
    sim_fleet: SimFleet | None = None
    with tempfile.TemporaryDirectory(prefix="fleetctl-keys-") as work:
        try:
            if sim:
                sim_fleet = await SimFleet.start(fleet, Path(work))
                connections = [(v.vehicle_id, v.connection, v.sysid) for v in sim_fleet.vehicles]
            else:
                connections = [(v.id, v.connection, v.sysid) for v in fleet.vehicles]
            return await _install_all(network, connections, key, timeout_s)
        finally:
            await network.close()
            if sim_fleet is not None:
                await sim_fleet.stop()
