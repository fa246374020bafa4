"""The MAVLink link layer: asyncio UDP endpoints, pymavlink as codec only, routing by system id.

``MavNetwork`` owns every UDP endpoint the orchestrator uses and one ``VehicleLink`` per system
id it hears from. Endpoints come from connection strings:

- ``udpin://HOST:PORT`` (also ``udp://``): bind and listen; each vehicle is answered at the
  address it last sent from (PX4 SITL toward a ground station, ArduPilot ``udpclient``);
- ``udpout://HOST:PORT``: send to that address from an ephemeral port (a vehicle or router
  that listens).

One endpoint may carry many system ids (behind mavlink-router, or ``fakevehicle --same-port``);
several vehicles naming the same connection string share it. Each datagram is decoded on its
own (a truncated or garbled frame never spoils the next). The network sends a GCS HEARTBEAT at
1 Hz to every vehicle it knows (ArduPilot's GCS failsafe needs it) and tracks per vehicle: last
HEARTBEAT, autopilot and vehicle type, packets received and lost (from MAVLink sequence
numbers), when it last heard anything, and the round-trip time. Nothing here blocks the event
loop.

Round trip: every ``TIMESYNC_INTERVAL_S`` (every heartbeat tick while a vehicle has no sample
yet) the network sends one TIMESYNC request (``tc1=0``, ``ts1`` = its monotonic clock in ns) per
destination, like the heartbeat: vehicles behind one router all answer the same request. A
reply (``tc1`` = the vehicle's clock, ``ts1`` echoed) whose ``ts1`` is one of our recent
requests gives ``now - ts1``; ``VehicleLink.rtt_s`` is an exponentially weighted average of
those samples. Replies to other ground stations (unknown ``ts1``), duplicated replies and
vehicle-initiated requests (ArduPilot's, ``tc1=0``) are ignored.

Wall times are ``time.monotonic()`` seconds.
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import math
import socket
import struct
import time
from collections import defaultdict
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO
from urllib.parse import urlsplit

from pymavlink.dialects.v20 import ardupilotmega as mav

from fleetctl.signing import Verifier, signing_time

__all__ = [
    "GCS_COMPID",
    "GCS_SYSID",
    "HEARTBEAT_TIMEOUT_S",
    "TIMESYNC_INTERVAL_S",
    "ConnectionUrl",
    "LinkError",
    "LinkTimeout",
    "MavNetwork",
    "VehicleLink",
]

GCS_SYSID = 255
GCS_COMPID = mav.MAV_COMP_ID_MISSIONPLANNER  # 190
HEARTBEAT_INTERVAL_S = 1.0
ADDRESS_HOLD_S = 3.0
"""Wall seconds a vehicle's address holds against other senders of its system id (it moves
to a new address only once silent at the old one this long)."""
HEARTBEAT_TIMEOUT_S = 5.0  # a vehicle silent (any message) this long counts as lost
TIMESYNC_INTERVAL_S = 5.0  # one round-trip probe per destination this often (MAVSDK: 5 s)
TIMESYNC_REPLY_TIMEOUT_S = 5.0  # a TIMESYNC reply later than this is not counted
RTT_SMOOTHING = 0.25  # weight of a new round-trip sample in the moving average
RTT_TIMEOUT_FACTOR = 3.0
"""A wait for an answer lasts at least this many measured round trips (TIMESYNC)."""
_NEW, _LATE, _DUPLICATE = "new", "late", "duplicate"
REORDER_WINDOW_S = 2.0
"""A frame behind the newest is late (or a duplicate) only this soon (wall s) after the number
was skipped (or received): later, the sender restarted (a reboot)."""
STREAMED = frozenset(
    {
        "HEARTBEAT", "SYS_STATUS", "EXTENDED_SYS_STATE", "GPS_RAW_INT", "GLOBAL_POSITION_INT",
        "LOCAL_POSITION_NED", "ATTITUDE", "VFR_HUD", "BATTERY_STATUS", "HOME_POSITION",
        "MISSION_CURRENT", "SYSTEM_TIME",
    }
)  # fmt: skip
"""Periodic telemetry: a sample overtaken by a newer one is stale and dropped (a late
HEARTBEAT from before the arming read as disarmed again)."""
IDEMPOTENT_ROUND_TRIPS = 1.5
"""The same for a request that does no harm when answered twice: over a slow, lossy radio a
mission download at three round trips per lost request took 3 s an item."""
_ANY = "*"
_RECEIVE_BUFFER_BYTES = 4 << 20


class LinkError(Exception):
    """A connection string or socket problem (one line, for the CLI)."""


class LinkTimeout(LinkError):
    """Nothing matching arrived in time."""


@dataclass(frozen=True)
class ConnectionUrl:
    """A parsed connection string: ``listen`` (udpin) or send-to (udpout)."""

    listen: bool
    host: str
    port: int

    @classmethod
    def parse(cls, text: str) -> ConnectionUrl:
        parts = urlsplit(text)
        scheme = parts.scheme.lower()
        if scheme not in ("udp", "udpin", "udpout") or not parts.hostname:
            raise LinkError(
                f"connection {text!r}: expected udpin://HOST:PORT or udpout://HOST:PORT"
            )
        try:
            port = parts.port
        except ValueError:
            port = None
        if port is None or not 1 <= port <= 65535:
            raise LinkError(f"connection {text!r}: the port must be 1..65535")
        return cls(scheme != "udpout", parts.hostname, port)

    def __str__(self) -> str:
        return f"{'udpin' if self.listen else 'udpout'}://{self.host}:{self.port}"


def _resolve_error(url: ConnectionUrl, exc: OSError) -> LinkError:
    return LinkError(
        f"{url}: cannot resolve host '{url.host}' ({exc.strerror or exc}); check the "
        "connection's host name or give an IP address"
    )


def _socket_error(url: ConnectionUrl, exc: OSError) -> LinkError:
    hint = (
        "another program (a ground station?) holds that port: close it or give the vehicle "
        "another port"
        if exc.errno == errno.EADDRINUSE
        else "check the connection's address and port"
    )
    return LinkError(f"{url}: cannot open the UDP socket ({exc.strerror or exc}); {hint}")


def check_connection(text: str) -> ConnectionUrl:
    """The connection string parsed, its host resolved (udpout) or its port free to listen on
    (udpin), without keeping a socket: a bad connection fails at once, before any planning.
    LinkError (one line) otherwise. Blocking (name resolution): call it outside the loop."""
    url = ConnectionUrl.parse(text)
    try:
        if not url.listen:
            socket.getaddrinfo(url.host, url.port, type=socket.SOCK_DGRAM)
    except OSError as exc:
        raise _resolve_error(url, exc) from None
    if url.listen:
        try:
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
                probe.bind((url.host, url.port))
        except OSError as exc:
            raise _socket_error(url, exc) from None
    return url


MAX_RETRIES = 15  # retries of one request on the lossiest link
MISS_ODDS = 1e-4  # the chance of a request going unanswered that the retries aim for


def retries_for_loss(base: int, loss: float) -> int:
    """Retries of a request (a command, a parameter) on a link losing ``loss`` (0..1) of its
    packets each way: a round trip fails with 1 - (1 - loss)², so enough tries that all of
    them fail less often than ``MISS_ODDS``; at least ``base``, at most ``MAX_RETRIES``
    (10 % loss: 5, 30 %: 13). Four tries on a 10 % link leave one command in 770 unanswered:
    a few in a flight of five vehicles."""
    fail = 1.0 - (1.0 - min(max(loss, 0.0), 0.95)) ** 2
    if fail <= 0.0:
        return base
    tries = math.ceil(math.log(MISS_ODDS) / math.log(fail))
    return min(max(tries - 1, base), max(MAX_RETRIES, base))


class _Endpoint(asyncio.DatagramProtocol):
    """One UDP socket; decodes datagrams and hands messages to the network."""

    def __init__(self, network: MavNetwork, url: ConnectionUrl) -> None:
        self.network = network
        self.url = url
        self.transport: asyncio.DatagramTransport | None = None
        self.parser = mav.MAVLink(None)
        self.parser.robust_parsing = True
        self.codec = mav.MAVLink(self, srcSystem=network.gcs_sysid, srcComponent=network.gcs_compid)
        if network.signing_key is not None:
            self.codec.signing.secret_key = network.signing_key
            self.codec.signing.timestamp = signing_time()
            self.codec.signing.sign_outgoing = True
        self.fixed_peer = None if url.listen else (url.host, url.port)
        self._out_addr: tuple[str, int] | None = None
        self.bad_datagrams = 0
        self.closed = asyncio.Event()  # the socket is closed (connection_lost)

    # pymavlink's codec writes packed frames here
    def write(self, data: bytes) -> None:
        if self.transport is not None and self._out_addr is not None:
            with contextlib.suppress(OSError):
                self.transport.sendto(data, self._out_addr)

    def send(self, msg: Any, addr: tuple[str, int] | None, link_id: int = 0) -> bool:
        target = addr or self.fixed_peer
        if target is None or self.transport is None or self.transport.is_closing():
            return False
        self._out_addr = target
        signing = self.codec.signing
        if signing.sign_outgoing:  # one link id per vehicle; the clock never goes back
            signing.link_id = link_id & 0xFF
            signing.timestamp = max(signing.timestamp, signing_time())
        self.codec.send(msg)
        return True

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]
        sock = transport.get_extra_info("socket")
        if sock is not None:  # many vehicles on one port: room for bursts (best effort)
            with contextlib.suppress(OSError):
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, _RECEIVE_BUFFER_BYTES)

    def error_received(self, exc: Exception) -> None:
        pass  # ICMP unreachable while a vehicle is down: keep listening

    def connection_lost(self, exc: Exception | None) -> None:
        self.closed.set()

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        p = self.parser
        p.buf = bytearray()
        p.buf_index = 0
        p.expected_length = mav.HEADER_LEN_V1 + 2
        try:
            msgs = p.parse_buffer(data) or []
        except Exception:  # pymavlink raises assorted errors on hostile input
            self.bad_datagrams += 1
            return
        verifier = self.network.verifier
        for msg in msgs:
            if isinstance(msg, mav.MAVLink_bad_data):
                self.bad_datagrams += 1
                continue
            if verifier is not None and verifier.reason_to_drop(msg) is not None:
                self.network.unsigned_dropped[msg.get_srcSystem()] += 1
                continue
            self.network._dispatch(msg, self, addr)


class VehicleLink:
    """What the orchestrator knows of one vehicle's link, and how to talk to it.

    Handlers: ``subscribe(type, fn)`` calls ``fn(msg)`` for every message of that MAVLink type
    (``"*"`` for all) from this vehicle; ``wait_for`` awaits the next matching one.
    """

    def __init__(self, network: MavNetwork, sysid: int, endpoint: _Endpoint | None) -> None:
        self.network = network
        self.sysid = sysid
        self.compid = mav.MAV_COMP_ID_AUTOPILOT1
        self.endpoint = endpoint
        self.addr: tuple[str, int] | None = None
        self.heartbeat: Any = None
        self.last_heartbeat_wall: float | None = None
        self.last_heard_wall: float | None = None
        self.first_heard_wall: float | None = None
        self.received = 0
        self.lost = 0
        self.duplicates = 0  # packets received twice (a radio's retransmission, a loop)
        self.other_source_dropped = 0  # its system id from another address while it is heard
        self._addr_heard_wall = -math.inf  # when its current address was last heard (wall s)
        self.sent = 0
        self.sources: dict[tuple[str, int], float] = {}  # address -> last heard (wall s)
        self.handler_errors = 0
        self.last_handler_error = ""
        self.tlog: BinaryIO | None = None
        self.latest: dict[str, Any] = {}
        self.rtt_s: float | None = None  # smoothed TIMESYNC round trip (wall s), None: unmeasured
        self.rtt_samples = 0
        self._last_seq: dict[int, int] = {}
        # per component: sequence numbers skipped, and received (the newest 128), with when
        self._missing: dict[int, dict[int, float]] = {}
        self._seen: dict[int, dict[int, float]] = {}
        self._restart_at: dict[int, int] = {}  # per component: a seq that may begin anew
        self._timesync_ts1 = 0  # ts1 (ns) of the newest reply counted
        self._handlers: dict[str, list[Callable[[Any], None]]] = defaultdict(list)

    # ------------------------------------------------------------------------------ state
    @property
    def autopilot(self) -> int | None:
        """MAV_AUTOPILOT from the last HEARTBEAT (None before one arrived)."""
        return None if self.heartbeat is None else self.heartbeat.autopilot

    def answer_timeout(self, timeout_s: float, round_trips: float = RTT_TIMEOUT_FACTOR) -> float:
        """``timeout_s`` (wall s), longer on a link whose measured round trip needs it: a slow
        radio, or a vehicle (or this process) lagging behind its queue, answers after the
        protocol's nominal timeout, and resending at that pace only adds traffic until the
        retries run out. At least ``round_trips`` measured round trips (TIMESYNC): by default
        ``RTT_TIMEOUT_FACTOR``; a request that does no harm twice (a mission item asked for
        again) may use ``IDEMPOTENT_ROUND_TRIPS``."""
        if self.rtt_s is None:
            return timeout_s
        return max(timeout_s, round_trips * self.rtt_s)

    def connected(self, now: float | None = None) -> bool:
        """Heard from within ``HEARTBEAT_TIMEOUT_S`` (any message counts, as libmav does)."""
        if self.last_heard_wall is None:
            return False
        now = time.monotonic() if now is None else now
        return now - self.last_heard_wall <= HEARTBEAT_TIMEOUT_S

    def recent_sources(self, window_s: float = 3.0) -> int:
        """How many addresses sent this system id within ``window_s``: more than one means
        two vehicles share the id (a vehicle that restarts on a new port ages out)."""
        now = time.monotonic()
        return sum(1 for t in self.sources.values() if now - t <= window_s)

    def retries(self, base: int) -> int:
        """Retries for a request on this link: ``base``, more once it is measured lossy
        (``retries_for_loss``)."""
        return retries_for_loss(base, self.loss_fraction())

    def loss_fraction(self) -> float:
        """Share of this vehicle's packets lost on the way in (from sequence gaps)."""
        total = self.received - self.duplicates + self.lost
        return self.lost / total if total > 0 else 0.0

    # ---------------------------------------------------------------------------- traffic
    def send(self, msg: Any) -> bool:
        """Send ``msg`` to this vehicle; False if its address is not known yet."""
        if self.endpoint is None:
            return False
        ok = self.endpoint.send(msg, self.addr, link_id=self.sysid)
        if ok:
            self.sent += 1
            self._log(msg)
        return ok

    def open_tlog(self, path: Path, append: bool = False) -> None:
        """Log every message to and from this vehicle to ``path`` in the ``.tlog`` format
        (each packet behind its 64-bit big-endian UNIX time in microseconds); ``append``:
        after what is there (a resumed mission)."""
        path.parent.mkdir(parents=True, exist_ok=True)
        self.tlog = path.open("ab" if append else "wb")

    def close_tlog(self) -> None:
        if self.tlog is not None:
            self.tlog.close()
            self.tlog = None

    def _log(self, msg: Any) -> None:
        if self.tlog is not None and msg.get_type() != "SETUP_SIGNING":  # it holds the key
            buf = msg.get_msgbuf()
            if buf:
                self.tlog.write(struct.pack(">Q", int(time.time() * 1e6)) + bytes(buf))

    @property
    def mav(self) -> Any:
        """The pymavlink codec, for building messages (``link.mav.command_long_encode(...)``)."""
        assert self.endpoint is not None, "vehicle not heard yet"
        return self.endpoint.codec

    def subscribe(self, msg_type: str, handler: Callable[[Any], None]) -> Callable[[], None]:
        """Call ``handler(msg)`` for each ``msg_type`` message; returns the unsubscribe."""
        self._handlers[msg_type].append(handler)

        def unsubscribe() -> None:
            with contextlib.suppress(ValueError):
                self._handlers[msg_type].remove(handler)

        return unsubscribe

    async def wait_for(
        self,
        msg_types: str | Iterable[str],
        timeout_s: float,
        predicate: Callable[[Any], bool] | None = None,
    ) -> Any:
        """The next message of one of ``msg_types`` (matching ``predicate``); LinkTimeout."""
        types = [msg_types] if isinstance(msg_types, str) else list(msg_types)
        future: asyncio.Future = asyncio.get_running_loop().create_future()

        def handler(msg: Any) -> None:
            if not future.done() and (predicate is None or predicate(msg)):
                future.set_result(msg)

        unsubscribers = [self.subscribe(t, handler) for t in types]
        try:
            async with asyncio.timeout(timeout_s):
                return await future
        except TimeoutError:
            raise LinkTimeout(
                f"vehicle {self.sysid}: no {'/'.join(types)} within {timeout_s:g} s"
            ) from None
        finally:
            for unsubscribe in unsubscribers:
                unsubscribe()

    def _timesync_reply(self, ts1: int) -> None:
        """Count a TIMESYNC reply echoing ``ts1`` (ns, our monotonic clock) if we sent it."""
        if ts1 <= self._timesync_ts1 or ts1 not in self.network._timesync_sent:
            return  # a duplicate, an older reply overtaken, or another station's request
        self._timesync_ts1 = ts1
        sample = max(time.monotonic_ns() - ts1, 0) / 1e9
        if self.rtt_s is None:
            self.rtt_s = sample
        else:
            self.rtt_s += RTT_SMOOTHING * (sample - self.rtt_s)
        self.rtt_samples += 1

    def _sequence(self, comp: int, seq: int, now: float) -> str:
        """Where a frame's sequence number falls for its component: ``_NEW`` (ahead: what it
        skipped is lost, unless it comes late), ``_LATE`` (one overtaken, within
        ``REORDER_WINDOW_S``: at 10x telemetry by dozens; no longer lost), ``_DUPLICATE``
        (received within that window). Anything else behind is a restarted sender once the
        next frame follows it (new), else one frame very late (late: a sender stalled under
        load let 128 newer ones overtake it; taken for a restart, the frames after it were
        counted lost twice)."""
        last = self._last_seq.get(comp)
        missing = self._missing.setdefault(comp, {})
        seen = self._seen.setdefault(comp, {})
        gap = 0 if last is None else (seq - last - 1) % 256
        if gap < 128:
            self.lost += gap
            for k in range(gap):
                missing[(seq - 1 - k) % 256] = now
            # half the sequence space behind now: never coming, and soon a new number
            for k in range(gap + 1):
                missing.pop((seq - 128 - k) % 256, None)
                seen.pop((seq - 128 - k) % 256, None)
            seen[seq] = now
            self._last_seq[comp] = seq
            self._restart_at.pop(comp, None)
            return _NEW
        if now - missing.get(seq, -math.inf) <= REORDER_WINDOW_S:
            del missing[seq]
            seen[seq] = now
            self.lost -= 1
            return _LATE
        if now - seen.get(seq, -math.inf) <= REORDER_WINDOW_S:
            return _DUPLICATE
        if self._restart_at.get(comp) != (seq - 1) % 256:
            self._restart_at[comp] = seq
            return _LATE
        del self._restart_at[comp]
        missing.clear()
        seen.clear()
        seen[seq] = now
        self._last_seq[comp] = seq
        return _NEW

    def _receive(self, msg: Any, endpoint: _Endpoint, addr: tuple[str, int]) -> None:
        now = time.monotonic()
        self.sources[addr] = now
        if endpoint.url.listen:
            # The vehicle's address is kept while it is heard from: another sender claiming
            # its system id meanwhile (a spoofer, a second vehicle with the same id) is not
            # followed, nor believed. Silent there for ADDRESS_HOLD_S, the vehicle may have
            # moved (a restart on a new port, a router's new path): the new address is taken.
            if (
                self.addr is not None
                and addr != self.addr
                and self.endpoint is endpoint
                and now - self._addr_heard_wall < ADDRESS_HOLD_S
            ):
                self.other_source_dropped += 1
                return
            self.addr = addr
            self._addr_heard_wall = now
        else:
            self.addr = None
        self.endpoint = endpoint
        if self.first_heard_wall is None:
            self.first_heard_wall = now
        self.last_heard_wall = now
        self.received += 1
        msg_type = msg.get_type()
        comp = msg.get_srcComponent()
        order = self._sequence(comp, msg.get_seq(), now)
        if order == _DUPLICATE:  # the same frame again (a radio's retry, a loop): done
            self.duplicates += 1
            self._log(msg)
            return
        if order == _LATE and msg_type in STREAMED:  # overtaken by a newer sample: stale
            self._log(msg)
            return
        if msg_type == "HEARTBEAT" and comp == self.compid:
            self.heartbeat = msg
            self.last_heartbeat_wall = now
        elif msg_type == "TIMESYNC" and msg.tc1 != 0:
            self._timesync_reply(msg.ts1)
        self.latest[msg_type] = msg
        self._log(msg)
        for handler in (*self._handlers.get(msg_type, ()), *self._handlers.get(_ANY, ())):
            try:
                handler(msg)
            except Exception as exc:  # one broken handler must not starve the others
                self.handler_errors += 1
                self.last_handler_error = f"{msg_type}: {exc!r}"


class MavNetwork:
    """Every endpoint and vehicle link of one orchestrator."""

    def __init__(
        self,
        gcs_sysid: int = GCS_SYSID,
        gcs_compid: int = GCS_COMPID,
        signing_key: bytes | None = None,
    ) -> None:
        self.gcs_sysid = gcs_sysid
        self.gcs_compid = gcs_compid
        # MAVLink 2 signing (fleetctl.signing): sign all we send, take in only signed frames
        self.signing_key = signing_key
        self.verifier = Verifier(signing_key) if signing_key is not None else None
        self.unsigned_dropped: defaultdict[int, int] = defaultdict(int)  # by claimed sysid
        self.endpoints: dict[ConnectionUrl, _Endpoint] = {}
        self.vehicles: dict[int, VehicleLink] = {}
        self.on_new_vehicle: Callable[[VehicleLink], None] | None = None
        self._heartbeat_task: asyncio.Task | None = None
        self._timesync_sent: dict[int, float] = {}  # ts1 (ns) of each recent request -> sent (s)
        self._timesync_last: dict[tuple[ConnectionUrl, tuple[str, int] | None], float] = {}
        self._last_ts1 = 0

    async def open(self, connection: str | ConnectionUrl) -> ConnectionUrl:
        """Open (or reuse) the endpoint for a connection string."""
        url = (
            connection if isinstance(connection, ConnectionUrl) else ConnectionUrl.parse(connection)
        )
        if url in self.endpoints:
            return url
        loop = asyncio.get_running_loop()
        if not url.listen:  # a host that does not resolve would swallow every datagram
            try:
                await loop.getaddrinfo(url.host, url.port, type=socket.SOCK_DGRAM)
            except OSError as exc:
                raise _resolve_error(url, exc) from None
        try:
            if url.listen:
                _, endpoint = await loop.create_datagram_endpoint(
                    lambda: _Endpoint(self, url), local_addr=(url.host, url.port)
                )
            else:
                _, endpoint = await loop.create_datagram_endpoint(
                    lambda: _Endpoint(self, url), local_addr=("0.0.0.0", 0)
                )
        except OSError as exc:
            raise _socket_error(url, exc) from None
        self.endpoints[url] = endpoint
        if self._heartbeat_task is None:
            self._heartbeat_task = asyncio.create_task(self._heartbeats(), name="gcs-heartbeat")
        return url

    def vehicle(self, sysid: int, connection: ConnectionUrl | None = None) -> VehicleLink:
        """The link of ``sysid`` (created, unheard, if new; ``connection`` names its endpoint)."""
        link = self.vehicles.get(sysid)
        endpoint = self.endpoints.get(connection) if connection is not None else None
        if link is None:
            link = self.vehicles[sysid] = VehicleLink(self, sysid, endpoint)
        elif link.endpoint is None:
            link.endpoint = endpoint
        return link

    def _dispatch(self, msg: Any, endpoint: _Endpoint, addr: tuple[str, int]) -> None:
        sysid = msg.get_srcSystem()
        if sysid == self.gcs_sysid or sysid == 0:
            return  # our own id echoed back by a router, or nonsense
        target = getattr(msg, "target_system", 0)
        if target not in (0, self.gcs_sysid):
            return  # addressed to another ground station
        new = sysid not in self.vehicles
        link = self.vehicle(sysid)
        link._receive(msg, endpoint, addr)
        if new and self.on_new_vehicle is not None:
            self.on_new_vehicle(link)

    async def _heartbeats(self) -> None:
        """1 Hz GCS HEARTBEAT, once per destination (vehicles behind one router share one),
        and the TIMESYNC round-trip probes."""
        while True:
            destinations: set[tuple[ConnectionUrl, tuple[str, int] | None]] = set()
            unmeasured: set[tuple[ConnectionUrl, tuple[str, int] | None]] = set()
            for link in self.vehicles.values():
                if link.endpoint is not None:
                    destination = (link.endpoint.url, link.addr)
                    destinations.add(destination)
                    if link.rtt_s is None:
                        unmeasured.add(destination)
            vehicle_destinations = set(destinations)
            for url, endpoint in self.endpoints.items():
                if endpoint.fixed_peer is not None:  # udpout: a listening vehicle learns us
                    destinations.add((url, None))
            for url, addr in destinations:
                endpoint = self.endpoints.get(url)
                if endpoint is not None:
                    endpoint.send(
                        endpoint.codec.heartbeat_encode(
                            mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE
                        ),
                        addr,
                    )
            self._probe_round_trips(vehicle_destinations, unmeasured)
            await asyncio.sleep(HEARTBEAT_INTERVAL_S)

    def _probe_round_trips(
        self,
        destinations: set[tuple[ConnectionUrl, tuple[str, int] | None]],
        unmeasured: set[tuple[ConnectionUrl, tuple[str, int] | None]],
    ) -> None:
        """One TIMESYNC request to each destination that is due: every
        ``TIMESYNC_INTERVAL_S``, or now if a vehicle behind it has no round trip yet."""
        now = time.monotonic()
        for ts1, sent in list(self._timesync_sent.items()):
            if now - sent > TIMESYNC_REPLY_TIMEOUT_S:
                del self._timesync_sent[ts1]
        for destination in list(self._timesync_last):
            if destination not in destinations:
                del self._timesync_last[destination]
        for destination in destinations:
            last = self._timesync_last.get(destination)
            due = last is None or now - last >= TIMESYNC_INTERVAL_S
            url, addr = destination
            endpoint = self.endpoints.get(url)
            if endpoint is None or not (due or destination in unmeasured):
                continue
            ts1 = self._last_ts1 = max(time.monotonic_ns(), self._last_ts1 + 1)  # unique
            if endpoint.send(endpoint.codec.timesync_encode(0, ts1), addr):
                self._timesync_sent[ts1] = ts1 / 1e9
                self._timesync_last[destination] = now

    async def wait_for_vehicles(self, sysids: Iterable[int], timeout_s: float) -> set[int]:
        """Wait until every sysid sent a HEARTBEAT; returns those still missing after timeout."""
        wanted = set(sysids)
        deadline = time.monotonic() + timeout_s
        while True:
            missing = {
                s
                for s in wanted
                if self.vehicles.get(s) is None or self.vehicles[s].heartbeat is None
            }
            if not missing or time.monotonic() >= deadline:
                return missing
            await asyncio.sleep(0.05)

    async def close(self) -> None:
        if self._heartbeat_task is not None:
            self._heartbeat_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._heartbeat_task
            self._heartbeat_task = None
        closing = []
        for endpoint in self.endpoints.values():
            if endpoint.transport is not None:
                endpoint.transport.close()
                closing.append(endpoint.closed.wait())
        self.endpoints.clear()
        if closing:  # the sockets are closed on a later turn of the loop: their ports free
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(asyncio.gather(*closing), 2.0)
