"""Connecting a fleet: open each vehicle's connection string and learn its system id.

A fleet file names vehicles by id and connection, and optionally by system id (needed when one
connection, e.g. a mavlink-router port, carries several vehicles): otherwise the system id is
whatever the vehicle's HEARTBEAT on that connection says. ``attach_links`` opens every
connection and waits (wall seconds) until each has a vehicle with a HEARTBEAT;
``open_connections`` and ``heard_sysids`` are its two halves, for callers that poll in their
own loop.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Iterable

from fleetctl.link import ConnectionUrl, LinkError, MavNetwork

__all__ = ["CONNECT_TIMEOUT_S", "Connection", "attach_links", "heard_sysids", "open_connections"]

CONNECT_TIMEOUT_S = 20.0


Connection = tuple[str, str, int | None]
"""(vehicle id, connection string, the system id expected there or None: the first heard)."""


async def open_connections(
    network: MavNetwork, connections: Iterable[Connection]
) -> dict[str, tuple[ConnectionUrl, int | None]]:
    """Open the endpoint of every connection string once (vehicles behind a router share
    one); vehicle id -> (its endpoint, its expected system id). LinkError if one fails."""
    opened: dict[str, ConnectionUrl] = {}
    urls = {}
    for vehicle_id, connection, sysid in connections:
        if connection not in opened:
            try:
                opened[connection] = await network.open(connection)
            except LinkError as exc:
                raise LinkError(f"vehicle {vehicle_id}: {exc}") from None
        urls[vehicle_id] = (opened[connection], sysid)
    return urls


def heard_sysids(
    network: MavNetwork,
    urls: dict[str, tuple[ConnectionUrl, int | None]],
    sysids: dict[str, int] | None = None,
) -> dict[str, int]:
    """Add to ``sysids`` (vehicle id -> system id) each vehicle heard with a HEARTBEAT on its
    connection (with its expected system id, when the fleet names one); an id already mapped
    keeps its system id."""
    sysids = {} if sysids is None else sysids
    for vehicle_id, (url, want) in urls.items():
        if vehicle_id in sysids:
            continue
        for link in network.vehicles.values():
            on_url = link.endpoint is not None and link.endpoint.url == url
            if on_url and link.heartbeat and want in (None, link.sysid):
                sysids[vehicle_id] = link.sysid
                break
    return sysids


async def attach_links(
    network: MavNetwork,
    connections: list[Connection],
    timeout_s: float = CONNECT_TIMEOUT_S,
    needed: Iterable[str] | None = None,
) -> dict[str, int]:
    """Open every connection and map vehicle id -> the system id heard on it, waiting up to
    ``timeout_s`` wall seconds for all of them, or for the ``needed`` ones (those heard by
    then are in too; the missing ones are left out)."""
    urls = await open_connections(network, connections)
    deadline = time.monotonic() + timeout_s
    sysids: dict[str, int] = {}
    wanted = set(urls) if needed is None else set(needed) & set(urls)
    while not wanted <= set(sysids) and time.monotonic() < deadline:
        heard_sysids(network, urls, sysids)
        await asyncio.sleep(0.1)
    heard_sysids(network, urls, sysids)
    return sysids
