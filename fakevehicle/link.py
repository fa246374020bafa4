"""UDP endpoints: where the vehicles' datagrams come from and go to.

``connect`` endpoints send to a fixed peer from an ephemeral local port and take replies on that
socket (PX4 SITL toward MAVSDK; ArduPilot ``udpclient``). ``listen`` endpoints bind a port and
answer whoever talked to them last (MAVProxy ``udpin`` style). One endpoint can carry several
vehicles (``--same-port``, as behind mavlink-router): incoming messages go to the vehicle they
address, or to all of them when broadcast. Each datagram is decoded on its own, so a garbled
or truncated frame never corrupts the next one; undecodable bytes are counted and dropped.
"""

from __future__ import annotations

import asyncio
import contextlib
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any
from urllib.parse import urlsplit

from pymavlink.dialects.v20 import ardupilotmega as mav

if TYPE_CHECKING:
    from fakevehicle.node import VehicleNode
    from fakevehicle.signing import SignatureCheck


@dataclass(frozen=True)
class UdpUrl:
    """A parsed ``udp://HOST:PORT``."""

    host: str
    port: int

    @classmethod
    def parse(cls, text: str, flag: str) -> UdpUrl:
        parts = urlsplit(text)
        if parts.scheme not in ("udp", "udpin", "udpout") or not parts.hostname:
            raise ValueError(
                f"{flag} {text!r}: expected udp://HOST:PORT, e.g. udp://127.0.0.1:14540"
            )
        try:
            port = parts.port
        except ValueError:
            port = None
        if port is None or not 1 <= port <= 65535:
            raise ValueError(f"{flag} {text!r}: the port must be 1..65535")
        return cls(parts.hostname, port)


class UdpEndpoint(asyncio.DatagramProtocol):
    """One UDP socket serving one or more vehicle nodes."""

    def __init__(self, peer: tuple[str, int] | None, learn_peer: bool) -> None:
        self.peer = peer
        self.learn_peer = learn_peer
        self.nodes: dict[int, VehicleNode] = {}
        self.transport: asyncio.DatagramTransport | None = None
        self.parser = mav.MAVLink(None)
        self.parser.robust_parsing = True
        self.bad_datagrams = 0
        self.datagrams_in = 0
        self.signing: SignatureCheck | None = None  # with a key: only signed traffic gets in

    def attach(self, node: VehicleNode) -> None:
        self.nodes[node.sysid] = node

    @property
    def local_address(self) -> tuple[str, int]:
        assert self.transport is not None
        return self.transport.get_extra_info("sockname")[:2]

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]

    def error_received(self, exc: Exception) -> None:
        pass  # ICMP port unreachable while no GCS listens: keep going, like a real vehicle

    def send_datagram(self, data: bytes, node: VehicleNode) -> None:
        if self.transport is None or self.peer is None or self.transport.is_closing():
            return
        with contextlib.suppress(OSError):
            self.transport.sendto(data, self.peer)

    def decode(self, data: bytes) -> list[Any]:
        """Every valid MAVLink message in one datagram (the parser restarts per datagram)."""
        parser = self.parser
        parser.buf = bytearray()
        parser.buf_index = 0
        parser.expected_length = mav.HEADER_LEN_V1 + 2
        try:
            msgs = parser.parse_buffer(data) or []
        except Exception:  # pymavlink raises assorted errors on hostile input
            self.bad_datagrams += 1
            return []
        good = [m for m in msgs if not isinstance(m, mav.MAVLink_bad_data)]
        if len(good) != len(msgs):
            self.bad_datagrams += 1
        return good

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.datagrams_in += 1
        if self.learn_peer:
            self.peer = addr
        for msg in self.decode(data):
            if self.signing is not None and not self.signing.accept(msg):
                continue
            target = getattr(msg, "target_system", None)
            if target in (None, 0):
                receivers = list(self.nodes.values())
            else:
                node = self.nodes.get(target)
                receivers = [node] if node is not None else []
            for node in receivers:
                node.peer_seen = True
                node.impair.incoming(msg, node.receive)

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()
