"""Mission (plan) microservice, client side: upload, download, clear and verify mission, fence
and rally plans over a lossy link, on PX4 and ArduPilot.

Upload (``upload``). The vehicle is the server and pulls the items; fleetctl only answers:

1. ``MISSION_COUNT(count, mission_type)``. Re-sent after ``count_timeout_s`` (1.5 s) of silence,
   ``count_retries`` (5, more on a link measured lossy: ``VehicleLink.retries``) times in a row,
   while the vehicle has not started pulling, and again
   when the last item was served but no ``MISSION_ACK`` came (a lost final ACK: the re-sent
   COUNT restarts the transfer, which both stacks allow from the same ground station).
2. Every ``MISSION_REQUEST_INT`` (PX4) *and* legacy ``MISSION_REQUEST`` (ArduPilot pulls with
   it) for a seq in range is answered with ``MISSION_ITEM_INT``, repeats included. Items are
   never pushed unasked. Until the vehicle asked for seq 0 after our COUNT, requests for a
   later seq are taken as left over from an earlier transfer and ignored (answering them could
   feed our items into another upload).
3. ``MISSION_ACK`` ACCEPTED ends it (ignored as stale if the last item was never served). Any
   other result raises ``MissionTransferError`` with the result and the STATUSTEXTs the vehicle
   sent during the transfer ("Only 0 items are supported"), except INVALID_SEQUENCE, which
   ArduPilot sends for a stray item while it keeps re-requesting the right one; it is
   tolerated (``TransferPolicy.tolerate_invalid_sequence``) as long as the vehicle goes on.
4. Silence for ``idle_timeout_s`` (5 s) once the COUNT resends are used up, or in the middle
   of the transfer (the vehicle re-requests on its own every 0.25 s on PX4, 1 s on ArduPilot),
   raises ``MissionTransferError`` with result None.

After an error ACK PX4 drops the transfer, while ArduPilot keeps re-requesting until its own
8 s timeout (there is no cancel); a new ``upload`` restarts it at once, a download meanwhile
may be refused or go unanswered.

Download (``download``): ``MISSION_REQUEST_LIST`` (1.5 s × 5) → ``MISSION_COUNT`` → one
``MISSION_REQUEST_INT`` per seq (0.25 s × 5 each) → ``MISSION_ITEM_INT`` (a float
``MISSION_ITEM`` answer is accepted too) → final ``MISSION_ACK`` ACCEPTED. Clear (``clear``):
``MISSION_CLEAR_ALL`` (1.5 s × 5) → ``MISSION_ACK``.

Items: the neutral ``fleetctl.mission_items.MissionItem`` goes in; on the wire it becomes a
``MISSION_ITEM_INT`` (``WireItem``): lat/lon as degE7 integers, the global frames as their
``_INT`` variants (GLOBAL 0→5, GLOBAL_RELATIVE_ALT 3→6, GLOBAL_TERRAIN_ALT 10→11), NaN
parameters sent as NaN. ArduPilot's seq 0 is home: callers for ArduPilot prepend it with
``with_home_seq0``; PX4 plans start with the first real item at seq 0.

``verify`` compares an uploaded plan with its download item for item, with the stack's
documented rewrites (``ARDUPILOT_RULES``, from ``shared/research/ardupilot_sitl_facts.md`` §7
and §12) and float32 tolerances, and returns the differences (empty: the vehicle holds what was
sent). ArduPilot uploads are not atomic, so an upload should always be followed by a download
and a ``verify``.

Timeouts are wall seconds (``time.monotonic()``); nothing blocks the event loop.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav

from fleetctl.link import IDEMPOTENT_ROUND_TRIPS, VehicleLink
from fleetctl.mission_items import MissionItem

__all__ = [
    "ARDUPILOT_RULES",
    "PX4_RULES",
    "Difference",
    "MissionTransferError",
    "TransferPolicy",
    "UploadResult",
    "WireItem",
    "clear",
    "download",
    "fence_circle_item",
    "fence_polygon_items",
    "mission_result_name",
    "rally_point_item",
    "upload",
    "verify",
    "with_home_seq0",
]

MISSION = mav.MAV_MISSION_TYPE_MISSION
FENCE = mav.MAV_MISSION_TYPE_FENCE
RALLY = mav.MAV_MISSION_TYPE_RALLY
ALL = mav.MAV_MISSION_TYPE_ALL

_TO_INT_FRAME = {
    mav.MAV_FRAME_GLOBAL: mav.MAV_FRAME_GLOBAL_INT,
    mav.MAV_FRAME_GLOBAL_RELATIVE_ALT: mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    mav.MAV_FRAME_GLOBAL_TERRAIN_ALT: mav.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
}
_FROM_INT_FRAME = {v: k for k, v in _TO_INT_FRAME.items()}
_GLOBAL_FRAMES = frozenset(_TO_INT_FRAME) | frozenset(_FROM_INT_FRAME)
_MAX_STATUSTEXTS = 8  # kept per transfer for the error message (newest)


def mission_result_name(result: int | None) -> str:
    """``MAV_MISSION_RESULT`` name without its prefix ("NO_SPACE"); "TIMEOUT" for None."""
    if result is None:
        return "TIMEOUT"
    entry = mav.enums["MAV_MISSION_RESULT"].get(result)
    return entry.name.removeprefix("MAV_MISSION_") if entry is not None else f"result {result}"


def _type_name(mission_type: int) -> str:
    return {MISSION: "mission", FENCE: "fence", RALLY: "rally", ALL: "all plans"}.get(
        mission_type, f"plan type {mission_type}"
    )


class MissionTransferError(Exception):
    """A plan transfer that did not succeed.

    ``result`` is the vehicle's ``MAV_MISSION_RESULT`` (None: no answer in time), ``result_name``
    its name ("UNSUPPORTED", "TIMEOUT"), ``statustexts`` what the vehicle said meanwhile.
    """

    def __init__(
        self,
        sysid: int,
        operation: str,
        mission_type: int,
        result: int | None,
        statustexts: Sequence[str] = (),
        detail: str = "",
    ) -> None:
        self.sysid = sysid
        self.operation = operation
        self.mission_type = mission_type
        self.result = result
        self.result_name = mission_result_name(result)
        self.statustexts = tuple(statustexts)
        self.detail = detail
        text = f"vehicle {sysid}: {_type_name(mission_type)} {operation} failed: {self.result_name}"
        if detail:
            text += f" ({detail})"
        if self.statustexts:
            text += ": vehicle says " + "; ".join(f'"{t}"' for t in self.statustexts)
        super().__init__(text)


@dataclass(frozen=True)
class TransferPolicy:
    """Timeouts (wall seconds) and retries of the mission protocol, client side.

    Defaults are the spec's and QGroundControl's (``shared/research/mavlink_protocol_facts.md``
    §1): 1.5 s for COUNT / REQUEST_LIST / CLEAR_ALL answers, 0.25 s per item on download,
    5 retries each, and an upload given up after 5 s without a word (Skybrush's choice; the
    vehicles give up after 5 s on PX4, 8 s on ArduPilot).
    """

    count_timeout_s: float = 1.5
    count_retries: int = 5
    item_timeout_s: float = 0.25
    item_retries: int = 5
    idle_timeout_s: float = 5.0
    statustext_grace_s: float = 0.3  # error ACK and no STATUSTEXT yet: wait this long for one
    tolerate_invalid_sequence: bool = True

    def __post_init__(self) -> None:
        for name in ("count_timeout_s", "item_timeout_s", "idle_timeout_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"TransferPolicy.{name} must be > 0")
        if self.count_retries < 0 or self.item_retries < 0 or self.statustext_grace_s < 0:
            raise ValueError("TransferPolicy: retries and statustext_grace_s must be >= 0")


@dataclass(frozen=True)
class UploadResult:
    """How an accepted upload went.

    ``count_sends`` counts every MISSION_COUNT sent (the first included), ``item_sends`` every
    MISSION_ITEM_INT; ``repeated_items`` the items sent again for a seq already served;
    ``ignored`` requests and ACKs taken as left over from another transfer;
    ``tolerated_nacks`` INVALID_SEQUENCE ACKs the vehicle recovered from; ``duration_s`` wall
    seconds from the first COUNT to the ACK; ``opaque_id`` the plan id from the ACK (MAVLink 2
    extension; None if absent or 0); ``statustexts`` what the vehicle said meanwhile.
    """

    sysid: int
    mission_type: int
    count: int
    duration_s: float
    count_sends: int
    item_sends: int
    repeated_items: int
    ignored: int = 0
    tolerated_nacks: int = 0
    opaque_id: int | None = None
    statustexts: tuple[str, ...] = ()

    @property
    def count_resends(self) -> int:
        """MISSION_COUNT sent more than once (timeouts)."""
        return max(self.count_sends - 1, 0)

    @property
    def retransmissions(self) -> int:
        """COUNT resends plus repeated item sends."""
        return self.count_resends + self.repeated_items


@dataclass(frozen=True)
class WireItem:
    """One ``MISSION_ITEM_INT`` as sent or received (``x``/``y`` degE7 in global frames).

    ``from_float`` marks an item that arrived as a float ``MISSION_ITEM`` (lat/lon then carry
    float32 rounding, up to about 0.5 m).
    """

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int = MISSION
    from_float: bool = False

    @classmethod
    def from_mission_item(cls, item: MissionItem, seq: int, mission_type: int) -> WireItem:
        """The ``MISSION_ITEM_INT`` for ``item``: _INT frame, degE7 lat/lon, current 0."""
        return cls(
            seq=seq,
            frame=_TO_INT_FRAME.get(item.frame, item.frame),
            command=item.command,
            current=0,
            autocontinue=int(bool(item.autocontinue)),
            param1=float(item.param1),
            param2=float(item.param2),
            param3=float(item.param3),
            param4=float(item.param4),
            x=item.x_int,
            y=item.y_int,
            z=float(item.alt_m),
            mission_type=mission_type,
        )

    @classmethod
    def from_message(cls, msg: Any) -> WireItem:
        """From a received ``MISSION_ITEM_INT`` or float ``MISSION_ITEM``."""
        is_float = msg.get_type() == "MISSION_ITEM"
        if is_float and msg.frame in _GLOBAL_FRAMES:
            x, y = _degE7(msg.x), _degE7(msg.y)
        elif is_float:
            x, y = _int_or_zero(msg.x), _int_or_zero(msg.y)
        else:
            x, y = int(msg.x), int(msg.y)
        return cls(
            seq=msg.seq,
            frame=msg.frame,
            command=msg.command,
            current=msg.current,
            autocontinue=msg.autocontinue,
            param1=msg.param1,
            param2=msg.param2,
            param3=msg.param3,
            param4=msg.param4,
            x=x,
            y=y,
            z=msg.z,
            mission_type=getattr(msg, "mission_type", MISSION),
            from_float=is_float,
        )

    def to_mission_item(self) -> MissionItem:
        """The neutral item (frame as received: a download keeps the stack's frame numbers)."""
        scaled = self.frame in _GLOBAL_FRAMES
        return MissionItem(
            command=self.command,
            frame=self.frame,
            param1=self.param1,
            param2=self.param2,
            param3=self.param3,
            param4=self.param4,
            lat_deg=self.x / 1e7 if scaled else float(self.x),
            lon_deg=self.y / 1e7 if scaled else float(self.y),
            alt_m=self.z,
            autocontinue=bool(self.autocontinue),
        )

    def encode(self, link: VehicleLink) -> Any:
        return link.mav.mission_item_int_encode(
            link.sysid,
            link.compid,
            self.seq,
            self.frame,
            self.command,
            self.current,
            self.autocontinue,
            self.param1,
            self.param2,
            self.param3,
            self.param4,
            self.x,
            self.y,
            self.z,
            self.mission_type,
        )


def _degE7(value: float) -> int:
    return round(value * 1e7) if math.isfinite(value) else 0


def _int_or_zero(value: float) -> int:
    return round(value) if math.isfinite(value) else 0


# ------------------------------------------------------------------------------- item helpers
def with_home_seq0(
    items: Sequence[MissionItem], home_lat: float, home_lon: float, home_alt_amsl: float
) -> list[MissionItem]:
    """``items`` behind an ArduPilot home item at seq 0.

    ArduPilot keeps home at mission seq 0 and runs the mission from seq 1; whatever is uploaded
    at seq 0 is replaced by the vehicle's home. The item is NAV_WAYPOINT in MAV_FRAME_GLOBAL
    (absolute altitude) at ``home_lat``/``home_lon`` (WGS84 degrees), ``home_alt_amsl`` metres
    above mean sea level, parameters 0, as ArduPilot itself reports it.
    """
    home = MissionItem(
        command=mav.MAV_CMD_NAV_WAYPOINT,
        frame=mav.MAV_FRAME_GLOBAL,
        param1=0.0,
        param2=0.0,
        param3=0.0,
        param4=0.0,
        lat_deg=float(home_lat),
        lon_deg=float(home_lon),
        alt_m=float(home_alt_amsl),
    )
    return [home, *items]


def fence_polygon_items(
    vertices_latlon: Sequence[tuple[float, float]], *, inclusion: bool
) -> list[MissionItem]:
    """A geofence polygon (``mission_type=FENCE``): one vertex item per (lat, lon) in degrees.

    NAV_FENCE_POLYGON_VERTEX_INCLUSION / _EXCLUSION, MAV_FRAME_GLOBAL, param1 = the vertex
    count (at least 3, the ring open: no repeated first vertex), altitude 0 (unused).
    """
    if len(vertices_latlon) < 3:
        raise ValueError("a fence polygon needs at least 3 vertices")
    command = (
        mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
        if inclusion
        else mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION
    )
    n = float(len(vertices_latlon))
    return [
        MissionItem(command, mav.MAV_FRAME_GLOBAL, n, 0.0, 0.0, 0.0, float(lat), float(lon), 0.0)
        for lat, lon in vertices_latlon
    ]


def fence_circle_item(
    lat_deg: float, lon_deg: float, radius_m: float, *, inclusion: bool
) -> MissionItem:
    """A geofence circle (``mission_type=FENCE``): centre in degrees, param1 = radius (m)."""
    if not radius_m > 0:
        raise ValueError("a fence circle needs a radius > 0 m")
    command = (
        mav.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION
        if inclusion
        else mav.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION
    )
    return MissionItem(
        command, mav.MAV_FRAME_GLOBAL, float(radius_m), 0.0, 0.0, 0.0, lat_deg, lon_deg, 0.0
    )


def rally_point_item(lat_deg: float, lon_deg: float, alt_m: float) -> MissionItem:
    """A rally point (``mission_type=RALLY``): NAV_RALLY_POINT, ``alt_m`` above home."""
    return MissionItem(
        mav.MAV_CMD_NAV_RALLY_POINT,
        mav.MAV_FRAME_GLOBAL_RELATIVE_ALT,
        0.0,
        0.0,
        0.0,
        0.0,
        float(lat_deg),
        float(lon_deg),
        float(alt_m),
    )


# ------------------------------------------------------------------------------------ inbox
class _Inbox:
    """Mission messages (and STATUSTEXT) from one vehicle's autopilot, queued in arrival order.

    Only messages from the autopilot component and addressed to this ground station's
    component (or to every component) are kept, so a second ground station's transfer with the
    same vehicle is not mistaken for ours.
    """

    TYPES = (
        "MISSION_REQUEST_INT",
        "MISSION_REQUEST",
        "MISSION_ACK",
        "MISSION_COUNT",
        "MISSION_ITEM_INT",
        "MISSION_ITEM",
    )

    def __init__(self, link: VehicleLink) -> None:
        self.link = link
        self.queue: asyncio.Queue[Any] = asyncio.Queue()
        self.texts: list[str] = []
        self._last_id = 0
        self._unsubscribe = [link.subscribe(t, self._on_message) for t in self.TYPES]
        self._unsubscribe.append(link.subscribe("STATUSTEXT", self._on_text))

    def _on_message(self, msg: Any) -> None:
        if msg.get_srcComponent() != self.link.compid:
            return
        target = getattr(msg, "target_component", 0)
        if target not in (0, self.link.network.gcs_compid):
            return
        self.queue.put_nowait(msg)

    def _on_text(self, msg: Any) -> None:
        if msg.get_srcComponent() != self.link.compid:
            return
        text = msg.text if isinstance(msg.text, str) else bytes(msg.text).decode(errors="replace")
        text = text.rstrip("\x00").strip()
        text_id = getattr(msg, "id", 0) or 0
        if text_id and getattr(msg, "chunk_seq", 0) and self._last_id == text_id and self.texts:
            self.texts[-1] += text  # a long text in chunks: one line
            return
        self._last_id = text_id
        if text:
            self.texts.append(text)
            del self.texts[:-_MAX_STATUSTEXTS]

    async def get(self, timeout_s: float) -> Any | None:
        """The next message, or None after ``timeout_s`` of nothing."""
        if timeout_s <= 0:
            return self.queue.get_nowait() if not self.queue.empty() else None
        try:
            async with asyncio.timeout(timeout_s):
                return await self.queue.get()
        except TimeoutError:
            return None

    def close(self) -> None:
        for unsubscribe in self._unsubscribe:
            unsubscribe()


@contextlib.contextmanager
def _inbox(link: VehicleLink) -> Iterator[_Inbox]:
    box = _Inbox(link)
    try:
        yield box
    finally:
        box.close()


def _mission_type_of(msg: Any) -> int:
    return getattr(msg, "mission_type", MISSION)


def _require_link(link: VehicleLink) -> None:
    if link.endpoint is None:
        raise MissionTransferError(
            link.sysid, "transfer", MISSION, None, detail="the vehicle has not been heard yet"
        )


async def _error(
    box: _Inbox,
    link: VehicleLink,
    operation: str,
    mission_type: int,
    result: int | None,
    policy: TransferPolicy,
    detail: str = "",
) -> MissionTransferError:
    """The error to raise, after a short wait for the STATUSTEXT that explains it."""
    if result is not None and not box.texts and policy.statustext_grace_s > 0:
        deadline = time.monotonic() + policy.statustext_grace_s
        while not box.texts and time.monotonic() < deadline:
            await asyncio.sleep(0.02)
    if (
        result == mav.MAV_MISSION_NO_SPACE
        and link.heartbeat is not None
        and link.heartbeat.system_status == mav.MAV_STATE_BOOT
    ):
        detail = detail or "the vehicle is still booting; retry once it is ready"
    return MissionTransferError(link.sysid, operation, mission_type, result, box.texts, detail)


# ----------------------------------------------------------------------------------- upload
async def upload(
    link: VehicleLink,
    items: Sequence[MissionItem],
    mission_type: int = MISSION,
    policy: TransferPolicy | None = None,
) -> UploadResult:
    """Upload ``items`` as the vehicle's plan of ``mission_type`` (MAV_MISSION_TYPE 0/1/2).

    For ArduPilot missions, pass ``with_home_seq0(...)`` (seq 0 is home there). Returns an
    ``UploadResult`` once the vehicle ACKs ACCEPTED; raises ``MissionTransferError`` on an error
    ACK or after the timeouts of ``policy`` (see the module doc).
    """
    policy = policy or TransferPolicy()
    _require_link(link)
    if mission_type not in (MISSION, FENCE, RALLY):
        raise ValueError(f"cannot upload mission_type {mission_type}")
    wire = [WireItem.from_mission_item(it, seq, mission_type) for seq, it in enumerate(items)]
    count = len(wire)
    start = time.monotonic()
    count_sends = item_sends = repeated = ignored = tolerated = 0
    served: set[int] = set()
    last_served = False  # the last item went out at least once (an ACCEPTED can be ours)
    started = False  # the vehicle asked for seq 0 since our latest COUNT
    round_done = False  # the last item went out since our latest COUNT: waiting for the ACK
    count_in_row = 0  # COUNTs sent since the vehicle last asked for an item
    count_retries = link.retries(policy.count_retries)
    last_event = start  # last COUNT sent or mission message of ours received

    def send_count() -> None:
        nonlocal count_sends, count_in_row, started, round_done, last_event
        link.send(link.mav.mission_count_encode(link.sysid, link.compid, count, mission_type))
        count_sends += 1
        count_in_row += 1
        started = round_done = False
        last_event = time.monotonic()

    with _inbox(link) as box:
        send_count()
        while True:
            # before the vehicle pulls, and after the last item without an ACK: re-send COUNT;
            # mid-transfer the vehicle re-requests by itself, so only wait
            resend = (not started or round_done) and count_in_row <= count_retries
            timeout_s = link.answer_timeout(
                policy.count_timeout_s if resend else policy.idle_timeout_s
            )
            left = last_event + timeout_s - time.monotonic()
            if left <= 0:
                if resend:
                    send_count()
                    continue
                raise await _error(
                    box,
                    link,
                    "upload",
                    mission_type,
                    None,
                    policy,
                    f"nothing from the vehicle for {policy.idle_timeout_s:g} s after "
                    f"{count_sends} MISSION_COUNT and {item_sends} items",
                )
            msg = await box.get(left)
            if msg is None or _mission_type_of(msg) != mission_type:
                continue
            kind = msg.get_type()
            if kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
                seq = msg.seq
                if not 0 <= seq < count or (not started and seq != 0):
                    ignored += 1  # left over from an earlier transfer
                    continue
                started = True
                count_in_row = 0
                last_event = time.monotonic()
                if seq in served:
                    repeated += 1
                served.add(seq)
                link.send(wire[seq].encode(link))
                item_sends += 1
                if seq == count - 1:
                    last_served = round_done = True
            elif kind == "MISSION_ACK":
                result = msg.type
                if result == mav.MAV_MISSION_ACCEPTED:
                    if count > 0 and not last_served:
                        ignored += 1  # an ACK of someone else's or an older transfer
                        continue
                    opaque = getattr(msg, "opaque_id", 0) or None
                    return UploadResult(
                        sysid=link.sysid,
                        mission_type=mission_type,
                        count=count,
                        duration_s=time.monotonic() - start,
                        count_sends=count_sends,
                        item_sends=item_sends,
                        repeated_items=repeated,
                        ignored=ignored,
                        tolerated_nacks=tolerated,
                        opaque_id=opaque,
                        statustexts=tuple(box.texts),
                    )
                if result == mav.MAV_MISSION_INVALID_SEQUENCE and policy.tolerate_invalid_sequence:
                    tolerated += 1  # ArduPilot: a stray item; it re-requests the right one
                    last_event = time.monotonic()
                    continue
                raise await _error(box, link, "upload", mission_type, result, policy)


# --------------------------------------------------------------------------------- download
async def _request_count(
    box: _Inbox, link: VehicleLink, mission_type: int, policy: TransferPolicy
) -> int:
    retries = link.retries(policy.count_retries)
    for _attempt in range(retries + 1):
        link.send(link.mav.mission_request_list_encode(link.sysid, link.compid, mission_type))
        deadline = time.monotonic() + link.answer_timeout(policy.count_timeout_s)
        while (left := deadline - time.monotonic()) > 0:
            msg = await box.get(left)
            if msg is None or _mission_type_of(msg) != mission_type:
                continue
            if msg.get_type() == "MISSION_COUNT":
                return int(msg.count)
            if msg.get_type() == "MISSION_ACK" and msg.type != mav.MAV_MISSION_ACCEPTED:
                raise await _error(box, link, "download", mission_type, msg.type, policy)
    raise await _error(
        box,
        link,
        "download",
        mission_type,
        None,
        policy,
        f"no MISSION_COUNT after {retries + 1} MISSION_REQUEST_LIST",
    )


async def _request_item(
    box: _Inbox, link: VehicleLink, mission_type: int, seq: int, policy: TransferPolicy
) -> WireItem:
    retries = link.retries(policy.item_retries)
    for _attempt in range(retries + 1):
        link.send(link.mav.mission_request_int_encode(link.sysid, link.compid, seq, mission_type))
        deadline = time.monotonic() + link.answer_timeout(
            policy.item_timeout_s, IDEMPOTENT_ROUND_TRIPS
        )
        while (left := deadline - time.monotonic()) > 0:
            msg = await box.get(left)
            if msg is None or _mission_type_of(msg) != mission_type:
                continue
            kind = msg.get_type()
            if kind in ("MISSION_ITEM_INT", "MISSION_ITEM") and msg.seq == seq:
                return WireItem.from_message(msg)
            if kind == "MISSION_ACK" and msg.type != mav.MAV_MISSION_ACCEPTED:
                raise await _error(box, link, "download", mission_type, msg.type, policy)
    _cancel(link, mission_type)
    raise await _error(
        box,
        link,
        "download",
        mission_type,
        None,
        policy,
        f"no item {seq} after {retries + 1} MISSION_REQUEST_INT",
    )


def _cancel(link: VehicleLink, mission_type: int) -> None:
    """Tell the vehicle we gave up (the spec's cancel; ArduPilot times out instead)."""
    link.send(
        link.mav.mission_ack_encode(
            link.sysid, link.compid, mav.MAV_MISSION_OPERATION_CANCELLED, mission_type
        )
    )


async def download(
    link: VehicleLink, mission_type: int = MISSION, policy: TransferPolicy | None = None
) -> list[WireItem]:
    """The vehicle's plan of ``mission_type``, item by item as it reports them.

    ArduPilot's seq 0 is its home (missions only) and its frames come back without _INT; see
    ``verify``. Raises ``MissionTransferError`` on an error ACK or after the retries.
    """
    policy = policy or TransferPolicy()
    _require_link(link)
    if mission_type not in (MISSION, FENCE, RALLY):
        raise ValueError(f"cannot download mission_type {mission_type}")
    with _inbox(link) as box:
        count = await _request_count(box, link, mission_type, policy)
        items = [await _request_item(box, link, mission_type, seq, policy) for seq in range(count)]
        link.send(
            link.mav.mission_ack_encode(
                link.sysid, link.compid, mav.MAV_MISSION_ACCEPTED, mission_type
            )
        )
    return items


# ------------------------------------------------------------------------------------ clear
async def clear(
    link: VehicleLink, mission_type: int = MISSION, policy: TransferPolicy | None = None
) -> None:
    """Clear the vehicle's plan of ``mission_type`` (0/1/2, or 255 = ALL) with MISSION_CLEAR_ALL.

    Re-sent after ``count_timeout_s`` up to ``count_retries`` times (clearing twice is harmless).
    Raises ``MissionTransferError`` on an error ACK (ArduPilot refuses while flying AUTO) or
    silence.
    """
    policy = policy or TransferPolicy()
    _require_link(link)
    retries = link.retries(policy.count_retries)
    with _inbox(link) as box:
        for _attempt in range(retries + 1):
            link.send(link.mav.mission_clear_all_encode(link.sysid, link.compid, mission_type))
            deadline = time.monotonic() + link.answer_timeout(policy.count_timeout_s)
            while (left := deadline - time.monotonic()) > 0:
                msg = await box.get(left)
                if msg is None or msg.get_type() != "MISSION_ACK":
                    continue
                if _mission_type_of(msg) != mission_type:
                    continue
                if msg.type == mav.MAV_MISSION_ACCEPTED:
                    return
                raise await _error(box, link, "clear", mission_type, msg.type, policy)
        raise await _error(
            box,
            link,
            "clear",
            mission_type,
            None,
            policy,
            f"no MISSION_ACK after {retries + 1} MISSION_CLEAR_ALL",
        )


# ----------------------------------------------------------------------------------- verify
@dataclass(frozen=True)
class Difference:
    """One disagreement between the uploaded and the downloaded plan."""

    seq: int | None  # None: the plan as a whole (the item count)
    field: str
    uploaded: Any
    downloaded: Any

    def __str__(self) -> str:
        where = "plan" if self.seq is None else f"item {self.seq}"
        return f"{where}: {self.field} uploaded {self.uploaded!r}, downloaded {self.downloaded!r}"


@dataclass(frozen=True)
class _Rules:
    name: str
    home_is_seq0: bool = False
    frame_rewrites: dict[int, int] = field(default_factory=dict)  # uploaded -> reported
    compare_current: bool = False
    waypoint_param2_zeroed: bool = False


PX4_RULES = _Rules(name="px4")
"""PX4 reports items as stored: _INT frames stay, lat/lon exact. ``current`` is not compared
(PX4 flags the item it is executing with current=1)."""

ARDUPILOT_RULES = _Rules(
    name="ardupilot",
    home_is_seq0=True,
    frame_rewrites=dict(_FROM_INT_FRAME),
    waypoint_param2_zeroed=True,
)
"""ArduPilot's documented rewrites (``shared/research/ardupilot_sitl_facts.md`` §7, §12):

1. Mission seq 0 is home: whatever was uploaded there comes back as the vehicle's current home
   (NAV_WAYPOINT, frame GLOBAL, absolute altitude; zeros before home is set), so only its
   presence is checked. Fence and rally plans have no such item.
2. Frames come back without _INT: GLOBAL_INT 5 → GLOBAL 0, GLOBAL_RELATIVE_ALT_INT 6 →
   GLOBAL_RELATIVE_ALT 3, GLOBAL_TERRAIN_ALT_INT 11 → GLOBAL_TERRAIN_ALT 10 (MISSION_ITEM_INT
   download, ``AP_Mission::mission_cmd_to_mavlink_int``).
3. ``current`` is 0 on every item (outside AUTO); it is not compared.
4. NAV_WAYPOINT param2 (acceptance radius) comes back 0.
After an ACCEPTED upload everything else must match (a failed ArduPilot upload can leave a mix
of the old and the new plan: the item-for-item check is what catches it)."""

_FLOAT_FIELDS = ("param1", "param2", "param3", "param4", "z")


def _rules_for(autopilot: int | str | Any) -> _Rules:
    if not isinstance(autopilot, int | str):  # a fleetctl.autopilots.Autopilot
        autopilot = getattr(autopilot, "name", None)
        if not isinstance(autopilot, str):
            raise ValueError("autopilot: expected a MAV_AUTOPILOT, 'px4'/'ardupilot' or Autopilot")
    if isinstance(autopilot, str):
        key = autopilot.lower()
        if key in ("ardupilot", "arducopter", "apm"):
            return ARDUPILOT_RULES
        if key == "px4":
            return PX4_RULES
        raise ValueError(f"unknown autopilot {autopilot!r}: expected 'px4' or 'ardupilot'")
    if autopilot == mav.MAV_AUTOPILOT_ARDUPILOTMEGA:
        return ARDUPILOT_RULES
    return PX4_RULES


def _float32_equal(a: float, b: float) -> bool:
    """Equal after float32 rounding on the wire (NaN equals NaN)."""
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    if math.isinf(a) or math.isinf(b):
        return a == b
    return abs(a - b) <= 1e-6 * max(abs(a), abs(b)) + 1e-6


def _coord_tolerance(item: WireItem) -> int:
    """degE7 tolerance: exact over MISSION_ITEM_INT; float32 rounding over MISSION_ITEM."""
    if not item.from_float:
        return 0
    biggest = max(abs(item.x), abs(item.y)) / 1e7
    return int(math.ulp(max(biggest, 1.0)) * 2**29 * 1e7) + 1  # float32 ulp = 2^29 double ulps


def verify(
    uploaded: Sequence[MissionItem | WireItem],
    downloaded: Sequence[WireItem],
    autopilot: int | str | Any,
    mission_type: int | None = None,
) -> list[Difference]:
    """Compare a plan as uploaded with its download, item for item.

    ``uploaded``: the ``MissionItem`` list given to ``upload`` (with the ArduPilot home item
    when there was one) or its ``WireItem`` form. ``autopilot``: a MAV_AUTOPILOT number
    (``link.autopilot``), "px4" / "ardupilot" or a ``fleetctl.autopilots.Autopilot``, which
    selects ``PX4_RULES`` or ``ARDUPILOT_RULES`` (any other MAV_AUTOPILOT: PX4's).
    ``mission_type`` defaults to that of the downloaded items (0 if none).
    Floats (param1..4, altitude) match within float32 rounding, NaN matches NaN; lat/lon match
    exactly in degE7 (within float32 rounding if an item came as float MISSION_ITEM). Returns
    the differences; an empty list means the vehicle holds the plan that was sent.
    """
    rules = _rules_for(autopilot)
    if mission_type is None:
        mission_type = downloaded[0].mission_type if downloaded else MISSION
    sent = [
        it if isinstance(it, WireItem) else WireItem.from_mission_item(it, seq, mission_type)
        for seq, it in enumerate(uploaded)
    ]
    diffs: list[Difference] = []
    if len(sent) != len(downloaded):
        diffs.append(Difference(None, "count", len(sent), len(downloaded)))
    for seq, (up, down) in enumerate(zip(sent, downloaded, strict=False)):
        if down.seq != seq:
            diffs.append(Difference(seq, "seq", seq, down.seq))
        if rules.home_is_seq0 and mission_type == MISSION and seq == 0:
            continue  # rule 1: the vehicle's home, whatever was sent
        diffs.extend(_compare(seq, up, down, rules))
    return diffs


def _compare(seq: int, up: WireItem, down: WireItem, rules: _Rules) -> list[Difference]:
    diffs: list[Difference] = []
    if up.command != down.command:
        diffs.append(Difference(seq, "command", up.command, down.command))
    expected_frame = rules.frame_rewrites.get(up.frame, up.frame)
    if down.frame != expected_frame and not (
        down.from_float and _FROM_INT_FRAME.get(expected_frame) == down.frame
    ):
        diffs.append(Difference(seq, "frame", expected_frame, down.frame))
    if rules.compare_current and up.current != down.current:
        diffs.append(Difference(seq, "current", up.current, down.current))
    if bool(up.autocontinue) != bool(down.autocontinue):
        diffs.append(Difference(seq, "autocontinue", up.autocontinue, down.autocontinue))
    for name in _FLOAT_FIELDS:
        a, b = getattr(up, name), getattr(down, name)
        if (
            name == "param2"
            and rules.waypoint_param2_zeroed
            and up.command == mav.MAV_CMD_NAV_WAYPOINT
        ):
            a = 0.0  # rule 4
        if not _float32_equal(float(a), float(b)):
            diffs.append(Difference(seq, name, a, b))
    tolerance = _coord_tolerance(down)
    for name in ("x", "y"):
        a, b = getattr(up, name), getattr(down, name)
        if abs(a - b) > tolerance:
            diffs.append(Difference(seq, name, a, b))
    return diffs
