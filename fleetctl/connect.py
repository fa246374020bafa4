"""Connecting a fleet: open each vehicle's connection string and learn its system id.

A fleet file names vehicles by id and connection, not by system id: the system id is whatever
the vehicle's HEARTBEAT on that connection says. ``attach_links`` opens every connection and
waits (wall seconds) until each has a vehicle with a HEARTBEAT; ``open_connections`` and
``heard_sysids`` are its two halves, for callers that poll in their own loop.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Iterable

from fleetctl.link import ConnectionUrl, MavNetwork

__all__ = ["CONNECT_TIMEOUT_S", "attach_links", "heard_sysids", "open_connections"]

CONNECT_TIMEOUT_S = 20.0


async def open_connections(
    network: MavNetwork, connections: Iterable[tuple[str, str]]
) -> dict[str, ConnectionUrl]:
    """Open the endpoint of every (vehicle id, connection string); LinkError if one fails."""
    urls = {}
    for vehicle_id, connection in connections:
        urls[vehicle_id] = await network.open(connection)
    return urls


def heard_sysids(
    network: MavNetwork, urls: dict[str, ConnectionUrl], sysids: dict[str, int] | None = None
) -> dict[str, int]:
    """Add to ``sysids`` (vehicle id -> system id) each vehicle heard with a HEARTBEAT on its
    connection; an id already mapped keeps its system id."""
    sysids = {} if sysids is None else sysids
    for vehicle_id, url in urls.items():
        for link in network.vehicles.values():
            if link.endpoint is not None and link.endpoint.url == url and link.heartbeat:
                sysids.setdefault(vehicle_id, link.sysid)
    return sysids


async def attach_links(
    network: MavNetwork,
    connections: list[tuple[str, str]],
    timeout_s: float = CONNECT_TIMEOUT_S,
) -> dict[str, int]:
    """Open every connection and map vehicle id -> the system id heard on it, waiting up to
    ``timeout_s`` wall seconds for all of them (the missing ones are left out)."""
    urls = await open_connections(network, connections)
    deadline = time.monotonic() + timeout_s
    sysids: dict[str, int] = {}
    while len(sysids) < len(urls) and time.monotonic() < deadline:
        heard_sysids(network, urls, sysids)
        await asyncio.sleep(0.1)
    return sysids
