"""Mission client (``fleetctl.client.mission``) against real ``fakevehicle`` processes (PX4 and
ArduPilot profiles), plus a scripted in-process vehicle for the protocol corner cases and the
pure item/verify logic.

Every transfer goes over UDP on 127.0.0.1 through ``fleetctl.link.MavNetwork``: the vehicle
sends to PORT (``--connect udp://127.0.0.1:PORT``), the orchestrator listens on
``udpin://127.0.0.1:PORT``.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import socket
import time
from collections.abc import AsyncIterator, Iterator
from dataclasses import replace
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from fakevehicle.faults import send_control
from fleetctl.autopilots import autopilot_for
from fleetctl.client.mission import (
    MissionTransferError,
    TransferPolicy,
    WireItem,
    clear,
    download,
    fence_polygon_items,
    rally_point_item,
    upload,
    verify,
    with_home_seq0,
)
from fleetctl.link import MavNetwork, VehicleLink
from fleetctl.mission_items import (
    MissionItem,
    build_mission_items,
    change_speed_item,
    return_to_launch_item,
    takeoff_item,
    waypoint_item,
)
from tests.fakevehicle.conftest import FakeVehicleProcess, free_udp_ports

ROOT = Path(__file__).resolve().parents[2]
HOME_LAT, HOME_LON, HOME_ALT = 50.4501, 30.5234, 0.0  # configs/fleet_heterogeneous5.yaml
HOME_FLAG = f"{HOME_LAT},{HOME_LON},{HOME_ALT}"
FENCE = mav.MAV_MISSION_TYPE_FENCE
RALLY = mav.MAV_MISSION_TYPE_RALLY
STACKS = ("px4", "ardupilot")


# ---------------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def mission40() -> list[MissionItem]:
    """40 items of a real plan: the pentagon for the heterogeneous fleet with the paper's
    swarm strategy (every vehicle visits every subregion: 50-110 items each, where the
    regions strategy gives 20-35), the longest mission cut to 39 items plus its return to
    launch."""
    from mission.area import build_area, parse_geojson_polygons
    from mission.plan import PlanOptions, plan
    from mission.recipes import parse_fleet

    fleet = parse_fleet((ROOT / "configs/fleet_heterogeneous5.yaml").read_text(), "fleet")
    area = build_area(
        parse_geojson_polygons((ROOT / "configs/pentagon.geojson").read_text(), "pentagon"),
        reference_lonlat=fleet.home_lonlat,
    )
    result = plan(area, fleet, PlanOptions(strategy="swarm"))
    items = max((build_mission_items(result, vp) for vp in result.vehicles), key=len)
    assert len(items) >= 40
    items = [*items[:39], items[-1]]
    assert items[-1].command == mav.MAV_CMD_NAV_RETURN_TO_LAUNCH
    return items


def _vehicle(stack: str, *flags: str) -> tuple[FakeVehicleProcess, int]:
    port = free_udp_ports(1)
    args = ["--autopilot", stack, "--connect", f"udp://127.0.0.1:{port}", "--speedup", "5"]
    return FakeVehicleProcess([*args, "--home", HOME_FLAG, *flags]), port


@pytest.fixture(scope="module", params=STACKS)
def stack(request: pytest.FixtureRequest) -> Iterator[tuple[str, int]]:
    """One fakevehicle per stack for the whole module: (stack name, port)."""
    proc, port = _vehicle(request.param)
    try:
        yield request.param, port
    finally:
        proc.stop()


@contextlib.asynccontextmanager
async def connected(port: int, *, booted: bool = True) -> AsyncIterator[VehicleLink]:
    """A MavNetwork listening on ``port`` and the link of vehicle 1 once it was heard (and,
    with ``booted``, once its HEARTBEAT left MAV_STATE_BOOT)."""
    network = MavNetwork()
    await network.open(f"udpin://127.0.0.1:{port}")
    try:
        assert not await network.wait_for_vehicles([1], 10.0)
        link = network.vehicle(1)
        deadline = time.monotonic() + 10.0
        while booted and link.heartbeat.system_status == mav.MAV_STATE_BOOT:
            assert time.monotonic() < deadline, "vehicle never left BOOT"
            await asyncio.sleep(0.05)
        yield link
    finally:
        await network.close()


def _for_stack(stack: str, items: list[MissionItem]) -> list[MissionItem]:
    return with_home_seq0(items, HOME_LAT, HOME_LON, HOME_ALT) if stack == "ardupilot" else items


# ------------------------------------------------------------------- against fakevehicle
@pytest.mark.asyncio
async def test_mission_round_trip(stack: tuple[str, int], mission40: list[MissionItem]) -> None:
    name, port = stack
    items = _for_stack(name, mission40)
    async with connected(port) as link:
        legacy_requests: list[int] = []
        unsubscribe = link.subscribe("MISSION_REQUEST", lambda m: legacy_requests.append(m.seq))
        result = await upload(link, items)
        unsubscribe()
        assert result.count == len(items) == (41 if name == "ardupilot" else 40)
        assert result.item_sends >= result.count and result.count_sends >= 1
        # ArduPilot pulls with legacy MISSION_REQUEST, PX4 with MISSION_REQUEST_INT
        assert (len(legacy_requests) >= 41) if name == "ardupilot" else not legacy_requests

        down = await download(link)
        assert verify(items, down, link.autopilot) == []
        assert verify(items, down, name) == []
        assert verify(items, down, autopilot_for(link.autopilot)) == []
        k = 1 if name == "ardupilot" else 0  # the takeoff
        first = down[k]
        assert first.command == mav.MAV_CMD_NAV_TAKEOFF and math.isnan(first.param4)
        assert (first.x, first.y) == (items[k].x_int, items[k].y_int)  # degE7, exact
        if name == "ardupilot":
            assert first.frame == mav.MAV_FRAME_GLOBAL_RELATIVE_ALT  # 6 came back as 3
            assert down[0].frame == mav.MAV_FRAME_GLOBAL  # seq 0: the vehicle's home
            assert down[0].command == mav.MAV_CMD_NAV_WAYPOINT
            # without the ArduPilot rules the rewrites show up as differences
            assert any(d.field == "frame" for d in verify(items, down, "px4"))
        else:
            assert first.frame == mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT

        # a real difference is reported, and only that one
        wrong = list(down)
        wrong[5] = replace(wrong[5], z=wrong[5].z + 1.0)
        diffs = verify(items, wrong, name)
        assert [(d.seq, d.field) for d in diffs] == [(5, "z")]
        assert [(d.seq, d.field) for d in verify(items, down[:-1], name)] == [(None, "count")]


@pytest.mark.asyncio
async def test_fence_and_rally_plans(stack: tuple[str, int]) -> None:
    name, port = stack
    d = 0.004  # degrees, about 300-450 m
    inclusion = fence_polygon_items(
        [
            (HOME_LAT - d, HOME_LON - d),
            (HOME_LAT + d, HOME_LON - d),
            (HOME_LAT + d, HOME_LON + d),
            (HOME_LAT - d, HOME_LON + d),
        ],
        inclusion=True,
    )
    exclusion = fence_polygon_items(
        [
            (HOME_LAT + 0.001, HOME_LON + 0.001),
            (HOME_LAT + 0.002, HOME_LON + 0.001),
            (HOME_LAT + 0.0015, HOME_LON + 0.002),
        ],
        inclusion=False,
    )
    fence = inclusion + exclusion
    rally = [
        rally_point_item(HOME_LAT + 0.002, HOME_LON - 0.002, 30.0),
        rally_point_item(HOME_LAT - 0.002, HOME_LON + 0.0025, 25.5),
    ]
    async with connected(port) as link:
        result = await upload(link, fence, FENCE)
        assert result.count == 7 and result.mission_type == FENCE
        down = await download(link, FENCE)
        assert [it.command for it in down] == [it.command for it in fence]
        assert all(it.mission_type == FENCE for it in down)
        assert verify(fence, down, name) == []

        await upload(link, rally, RALLY)
        down = await download(link, RALLY)
        assert verify(rally, down, name) == []
        assert len(await download(link, FENCE)) == 7  # plan types are stored apart

        await clear(link, FENCE)
        assert await download(link, FENCE) == []
        assert len(await download(link, RALLY)) == 2


@pytest.mark.asyncio
async def test_unsupported_command_is_refused_and_the_next_upload_works(
    stack: tuple[str, int],
) -> None:
    name, port = stack
    good = _for_stack(
        name,
        [
            takeoff_item(HOME_LAT, HOME_LON, 20.0),
            waypoint_item(HOME_LAT + 0.001, HOME_LON, 20.0, acceptance_radius_m=2.0),
            return_to_launch_item(),
        ],
    )
    bad = [*good[:2], replace(good[1], command=60000), *good[2:]]
    async with connected(port) as link:
        with pytest.raises(MissionTransferError) as caught:
            await upload(link, bad)
        err = caught.value
        assert err.result == mav.MAV_MISSION_UNSUPPORTED and err.result_name == "UNSUPPORTED"
        assert "UNSUPPORTED" in str(err) and f"vehicle {link.sysid}" in str(err)
        # ArduPilot keeps re-requesting after its NACK; a new COUNT restarts cleanly
        await upload(link, good)
        assert verify(good, await download(link), name) == []

        await clear(link)
        assert await download(link) == []  # ArduPilot too: after CLEAR_ALL the count is 0
        await upload(link, [rally_point_item(HOME_LAT, HOME_LON + 0.001, 20.0)], RALLY)
        await clear(link, mav.MAV_MISSION_TYPE_ALL)
        assert await download(link, RALLY) == []


@pytest.mark.asyncio
async def test_upload_over_a_lossy_link_retransmits_and_arrives_intact(
    mission40: list[MissionItem],
) -> None:
    control = free_udp_ports(1)
    proc, port = _vehicle(
        "px4", "--loss", "0.2", "--seed", "7", "--control", f"udp://127.0.0.1:{control}"
    )
    try:
        async with connected(port) as link:
            result = await upload(link, mission40)
            assert result.count == 40
            assert result.retransmissions > 0
            assert result.retransmissions == result.count_resends + result.repeated_items
            # read it back over a clean link (a lossy download is just slower)
            reply = await asyncio.to_thread(
                send_control, "127.0.0.1", control, {"op": "link", "sysid": 0, "loss": 0.0}
            )
            assert reply["ok"]
            assert verify(mission40, await download(link), "px4") == []
    finally:
        proc.stop()


@pytest.mark.asyncio
async def test_ardupilot_refuses_uploads_while_booting() -> None:
    proc, port = _vehicle("ardupilot", "--boot-s", "30")
    try:
        async with connected(port, booted=False) as link:
            assert link.heartbeat.system_status == mav.MAV_STATE_BOOT
            items = with_home_seq0([takeoff_item(HOME_LAT, HOME_LON, 20.0)], HOME_LAT, HOME_LON, 0)
            with pytest.raises(MissionTransferError) as caught:
                await upload(link, items)
    finally:
        proc.stop()
    err = caught.value
    assert err.result == mav.MAV_MISSION_NO_SPACE
    assert "Only 0 items are supported" in err.statustexts
    assert "NO_SPACE" in str(err) and "booting" in str(err)
    assert "Only 0 items are supported" in str(err)


# -------------------------------------------------------------- scripted in-process vehicle
class _ScriptedVehicle(asyncio.DatagramProtocol):
    """A minimal vehicle (sysid 1) that answers the ground station as a test scripts it."""

    def __init__(self) -> None:
        self.mav = mav.MAVLink(self, srcSystem=1, srcComponent=1)
        self.parser = mav.MAVLink(None)
        self.transport: asyncio.DatagramTransport | None = None
        self.gcs: tuple[str, int] | None = None
        self.inbox: asyncio.Queue = asyncio.Queue()

    def write(self, data: bytes) -> None:
        assert self.transport is not None and self.gcs is not None
        self.transport.sendto(data, self.gcs)

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        for msg in self.parser.parse_buffer(data) or []:
            if msg.get_type() != "HEARTBEAT":
                self.inbox.put_nowait(msg)

    async def next(self, msg_type: str, timeout_s: float = 2.0) -> object:
        async with asyncio.timeout(timeout_s):
            while True:
                msg = await self.inbox.get()
                if msg.get_type() == msg_type:
                    return msg


@contextlib.asynccontextmanager
async def scripted() -> AsyncIterator[tuple[VehicleLink, _ScriptedVehicle]]:
    port = free_udp_ports(1)
    network = MavNetwork()
    await network.open(f"udpin://127.0.0.1:{port}")
    loop = asyncio.get_running_loop()
    transport, vehicle = await loop.create_datagram_endpoint(
        _ScriptedVehicle, local_addr=("127.0.0.1", 0), family=socket.AF_INET
    )
    vehicle.gcs = ("127.0.0.1", port)
    try:
        vehicle.mav.heartbeat_send(
            mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, mav.MAV_STATE_STANDBY
        )
        assert not await network.wait_for_vehicles([1], 2.0)
        yield network.vehicle(1), vehicle
    finally:
        transport.close()
        await network.close()


def _small_mission() -> list[MissionItem]:
    return [
        takeoff_item(HOME_LAT, HOME_LON, 20.0),
        change_speed_item(5.0),
        waypoint_item(HOME_LAT + 0.001, HOME_LON, 20.0, acceptance_radius_m=2.0),
        return_to_launch_item(),
    ]


FAST = TransferPolicy(count_timeout_s=0.2, count_retries=2, idle_timeout_s=0.4)


@pytest.mark.asyncio
async def test_scripted_stale_requests_repeats_and_a_lost_final_ack() -> None:
    items = _small_mission()
    async with scripted() as (link, vehicle):
        task = asyncio.create_task(upload(link, items, policy=FAST))
        count = await vehicle.next("MISSION_COUNT")
        assert count.count == 4
        req = vehicle.mav.mission_request_send
        req(255, 190, 3, 0)  # left over from an older upload: must not be answered
        req(255, 190, 0, 0)
        req(255, 190, 0, 0)  # a repeated request is answered again
        got = [await vehicle.next("MISSION_ITEM_INT"), await vehicle.next("MISSION_ITEM_INT")]
        assert [m.seq for m in got] == [0, 0]
        for seq in (1, 2, 3):
            req(255, 190, seq, 0)
            assert (await vehicle.next("MISSION_ITEM_INT")).seq == seq
        # the final ACK is "lost": the client re-sends COUNT and serves the items again
        assert (await vehicle.next("MISSION_COUNT", 1.0)).count == 4
        for seq in range(4):
            vehicle.mav.mission_request_int_send(255, 190, seq, 0)
            item = await vehicle.next("MISSION_ITEM_INT")
            assert item.seq == seq
        assert item.frame == mav.MAV_FRAME_MISSION and item.command == 20
        vehicle.mav.mission_ack_send(255, 190, mav.MAV_MISSION_ACCEPTED, 0)
        result = await asyncio.wait_for(task, 2.0)
    assert result.count_sends == 2 and result.count_resends == 1
    assert result.ignored == 1
    assert result.item_sends == 9 and result.repeated_items == 5
    assert result.retransmissions == 6


@pytest.mark.asyncio
async def test_scripted_silence_times_out_after_the_count_retries() -> None:
    async with scripted() as (link, vehicle):
        start = time.monotonic()
        with pytest.raises(MissionTransferError) as caught:
            await upload(link, _small_mission(), policy=FAST)
        elapsed = time.monotonic() - start
        counts = 0
        while not vehicle.inbox.empty():
            counts += vehicle.inbox.get_nowait().get_type() == "MISSION_COUNT"
    assert caught.value.result is None and caught.value.result_name == "TIMEOUT"
    assert counts == 3  # the first and two retries
    assert 0.2 * 2 + 0.4 - 0.05 <= elapsed < 2.0


@pytest.mark.asyncio
async def test_scripted_invalid_sequence_is_tolerated_and_download_retries() -> None:
    items = _small_mission()[:2]
    async with scripted() as (link, vehicle):
        task = asyncio.create_task(upload(link, items, policy=FAST))
        await vehicle.next("MISSION_COUNT")
        vehicle.mav.mission_request_send(255, 190, 0, 0)
        await vehicle.next("MISSION_ITEM_INT")
        vehicle.mav.mission_ack_send(255, 190, mav.MAV_MISSION_INVALID_SEQUENCE, 0)
        vehicle.mav.mission_request_send(255, 190, 1, 0)
        await vehicle.next("MISSION_ITEM_INT")
        vehicle.mav.mission_ack_send(255, 190, mav.MAV_MISSION_ACCEPTED, 0)
        result = await asyncio.wait_for(task, 2.0)
        assert result.tolerated_nacks == 1

        # download: the first request for item 0 goes unanswered, the retry is answered
        task = asyncio.create_task(download(link, policy=FAST))
        await vehicle.next("MISSION_REQUEST_LIST")
        vehicle.mav.mission_count_send(255, 190, 1, 0)
        await vehicle.next("MISSION_REQUEST_INT")
        assert (await vehicle.next("MISSION_REQUEST_INT", 1.0)).seq == 0
        takeoff = items[0]  # answered as a float MISSION_ITEM, as old stacks do
        vehicle.mav.mission_item_send(
            255, 190, 0, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, takeoff.command, 0, 1,
            *takeoff.params, 0,
        )  # fmt: skip
        down = await asyncio.wait_for(task, 2.0)
        assert (await vehicle.next("MISSION_ACK")).type == mav.MAV_MISSION_ACCEPTED
    assert down[0].from_float and abs(down[0].x - takeoff.x_int) < 40
    assert verify(items[:1], down, "ardupilot") == []
    assert verify(items[:1], down, "px4") == []  # float items cannot say _INT
    assert [d.field for d in verify(items[:1], [replace(down[0], x=down[0].x + 50)], "px4")] == [
        "x"
    ]


@pytest.mark.asyncio
async def test_scripted_slow_link_stretches_the_item_timeout_to_its_round_trip() -> None:
    """A radio with a 0.5 s round trip answers every MISSION_REQUEST_INT 0.6 s late: the spec's
    0.25 s x 6 requests would give up first; waiting three round trips downloads it."""
    takeoff = _small_mission()[0]
    policy = TransferPolicy(count_timeout_s=0.2, count_retries=2, item_retries=1)

    async def answer_late(vehicle: _ScriptedVehicle, items: int) -> None:
        await vehicle.next("MISSION_REQUEST_LIST")
        vehicle.mav.mission_count_send(255, 190, items, 0)
        for seq in range(items):
            req = await vehicle.next("MISSION_REQUEST_INT")
            assert req.seq == seq
            await asyncio.sleep(0.6)
            vehicle.mav.mission_item_int_send(
                255, 190, seq, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, takeoff.command, 0, 1,
                *takeoff.params[:4], takeoff.x_int, takeoff.y_int, takeoff.alt_m, 0,
            )  # fmt: skip

    async with scripted() as (link, vehicle):
        assert link.rtt_s is None  # unmeasured: the policy's own timeout
        late = asyncio.create_task(answer_late(vehicle, 1))
        with pytest.raises(MissionTransferError, match="no item 0"):
            await download(link, policy=policy)
        late.cancel()
        while not vehicle.inbox.empty():
            vehicle.inbox.get_nowait()
        link.rtt_s = 0.5  # as TIMESYNC would measure it on this radio
        late = asyncio.create_task(answer_late(vehicle, 3))
        down = await asyncio.wait_for(download(link, policy=policy), 10.0)
        await late
    assert [d.seq for d in down] == [0, 1, 2]


# ------------------------------------------------------------------------------- pure logic
def test_wire_items_are_mission_item_int() -> None:
    item = waypoint_item(50.123456789, -3.98765432, 41.25, acceptance_radius_m=3.0)
    wire = WireItem.from_mission_item(item, 7, 0)
    assert (wire.seq, wire.frame, wire.command) == (7, 6, mav.MAV_CMD_NAV_WAYPOINT)
    assert (wire.x, wire.y, wire.z) == (501234568, -39876543, 41.25)
    assert math.isnan(wire.param4) and wire.param2 == 3.0 and wire.autocontinue == 1
    back = wire.to_mission_item()
    assert back.lat_deg == pytest.approx(50.1234568, abs=1e-9) and back.frame == 6
    speed = WireItem.from_mission_item(change_speed_item(7.5), 1, 0)
    assert (speed.frame, speed.x, speed.y) == (mav.MAV_FRAME_MISSION, 0, 0)


def test_with_home_seq0_prepends_an_absolute_home_waypoint() -> None:
    items = _small_mission()
    out = with_home_seq0(items, 47.1, 8.2, 488.5)
    assert out[1:] == items and len(out) == 5
    home = out[0]
    assert (home.command, home.frame) == (mav.MAV_CMD_NAV_WAYPOINT, mav.MAV_FRAME_GLOBAL)
    assert (home.lat_deg, home.lon_deg, home.alt_m) == (47.1, 8.2, 488.5)


def test_verify_tolerances_and_ardupilot_rules() -> None:
    items = with_home_seq0(_small_mission(), 47.1, 8.2, 488.5)
    items[3] = waypoint_item(47.1003, 8.2001, 41.37, acceptance_radius_m=2.3)
    sent = [WireItem.from_mission_item(it, k, 0) for k, it in enumerate(items)]
    f32 = [replace(w, z=_f32(w.z), param2=_f32(w.param2)) for w in sent]
    assert f32[3].z != 41.37 and verify(items, f32, "px4") == []  # float32 rounding: equal
    off = [*f32[:3], replace(f32[3], z=41.38), f32[4]]
    assert [(d.seq, d.field) for d in verify(items, off, "px4")] == [(3, "z")]  # 1 cm is not
    # ArduPilot: seq 0 becomes the vehicle's home, frames lose _INT, waypoint param2 is 0
    ardu = [replace(sent[0], x=0, y=0, z=0.0)] + [
        replace(
            w,
            frame={5: 0, 6: 3, 11: 10}.get(w.frame, w.frame),
            param2=0.0 if w.command == mav.MAV_CMD_NAV_WAYPOINT else w.param2,
        )
        for w in sent[1:]
    ]
    assert verify(items, ardu, mav.MAV_AUTOPILOT_ARDUPILOTMEGA) == []
    fields = {(d.seq, d.field) for d in verify(items, ardu, mav.MAV_AUTOPILOT_PX4)}
    assert fields == {(0, "x"), (0, "y"), (0, "z"), (1, "frame"), (3, "frame"), (3, "param2")}
    nan_lost = [ardu[0], replace(ardu[1], param4=0.0), *ardu[2:]]
    diffs = verify(items, nan_lost, "ardupilot")
    assert [(d.seq, d.field) for d in diffs] == [(1, "param4")]
    assert str(diffs[0]).startswith("item 1: param4 uploaded nan")
    with pytest.raises(ValueError):
        verify(items, ardu, "betaflight")


def test_transfer_policy_defaults_and_validation() -> None:
    policy = TransferPolicy()
    assert (policy.count_timeout_s, policy.count_retries) == (1.5, 5)
    assert (policy.item_timeout_s, policy.item_retries, policy.idle_timeout_s) == (0.25, 5, 5.0)
    with pytest.raises(ValueError):
        TransferPolicy(idle_timeout_s=0)
    with pytest.raises(ValueError):
        fence_polygon_items([(0.0, 0.0), (1.0, 1.0)], inclusion=True)


def _f32(value: float) -> float:
    import struct

    return struct.unpack("<f", struct.pack("<f", value))[0]
