"""fleetctl's link layer and vehicle clients against real fakevehicle processes over UDP."""

from __future__ import annotations

import asyncio
import random
import socket
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from fakevehicle.faults import send_control
from fleetctl.client.command import CommandDenied, CommandPolicy
from fleetctl.link import ADDRESS_HOLD_S, REORDER_WINDOW_S, LinkError, MavNetwork, VehicleLink
from fleetctl.vehicle import Vehicle
from tests.fakevehicle.conftest import FakeVehicleProcess, free_udp_ports


def _fake(*flags: str, count: int = 1) -> tuple[FakeVehicleProcess, int]:
    port = free_udp_ports(1)
    proc = FakeVehicleProcess(
        ["--connect", f"udp://127.0.0.1:{port}", "--same-port", *flags], count=count
    )
    return proc, port


async def _connect(port: int, sysids: set[int], **kw) -> tuple[MavNetwork, list[Vehicle]]:
    network = MavNetwork()
    await network.open(f"udpin://127.0.0.1:{port}")
    missing = await network.wait_for_vehicles(sysids, 10.0)
    assert not missing, f"no heartbeat from {missing}"
    return network, [Vehicle.attach(network.vehicles[s], **kw) for s in sorted(sysids)]


async def _fly_and_return(vehicle: Vehicle) -> None:
    await vehicle.prepare()
    await vehicle.wait_until(
        lambda s: s.global_position_ok and s.prearm_ok and s.home is not None, 15.0, "ready"
    )
    await vehicle.arm()
    await vehicle.wait_until(lambda s: s.armed, 5.0, "armed")
    await vehicle.takeoff(8.0)
    await vehicle.wait_until(lambda s: s.rel_alt_m > 7.5 and s.in_air, 20.0, "takeoff to 8 m")
    await vehicle.return_to_launch()
    await vehicle.wait_until(
        lambda s: not s.armed and s.landed_state == mav.MAV_LANDED_STATE_ON_GROUND,
        40.0,
        "landed and disarmed",
    )


@pytest.mark.slow
@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_three_vehicles_on_one_port_take_off_and_return(autopilot: str) -> None:
    proc, port = _fake("--autopilot", autopilot, "--speedup", "10", count=3)

    async def run() -> list[Vehicle]:
        network, vehicles = await _connect(port, {1, 2, 3})
        try:
            assert {v.autopilot.name for v in vehicles} == {autopilot}
            await asyncio.gather(*(_fly_and_return(v) for v in vehicles))
            # the default streams fleetctl switched off (prepare) stay off
            off = [mav.mavlink_map[m].msgname for m in vehicles[0].autopilot.streams_off]
            heard: list[str] = []
            undo = [
                vehicles[0].link.subscribe(n, lambda m: heard.append(m.get_type())) for n in off
            ]
            await asyncio.sleep(1.0)  # 10 vehicle seconds: 150 ATTITUDE at PX4's default rate
            for unsubscribe in undo:
                unsubscribe()
            assert not heard, heard
            return vehicles
        finally:
            await network.close()

    try:
        vehicles = asyncio.run(asyncio.wait_for(run(), 120))
    finally:
        rc, _, err = proc.stop()
    assert rc == 0 and "Traceback" not in err
    for v in vehicles:
        assert v.state.mode_role == "rtl"
        assert v.link.loss_fraction() == 0.0
        assert abs(v.state.rel_alt_m) < 0.3
        assert not v.telemetry.refused_streams


@pytest.mark.parametrize(
    ("autopilot", "result", "words"),
    [
        ("px4", mav.MAV_RESULT_TEMPORARILY_REJECTED, "global position"),
        ("ardupilot", mav.MAV_RESULT_FAILED, "Need Position Estimate"),
    ],
)
def test_arm_refusal_carries_the_autopilots_reason(autopilot: str, result: int, words: str) -> None:
    proc, port = _fake("--autopilot", autopilot, "--gps-lock-s", "600")

    async def run() -> CommandDenied:
        network, (vehicle,) = await _connect(port, {1})
        try:
            with pytest.raises(CommandDenied) as denied:
                await vehicle.arm()
            return denied.value
        finally:
            await network.close()

    try:
        denial = asyncio.run(run())
    finally:
        proc.stop()
    assert denial.result == result
    assert words in denial.reason and words in str(denial)
    assert str(denial).startswith("vehicle 1: COMPONENT_ARM_DISARM")


def _over_impaired_link(
    flags: tuple[str, ...], requests: int, policy: CommandPolicy | None = None
) -> tuple[Vehicle, dict]:
    """A PX4 fake with link ``flags``: prepared, ``requests`` REQUEST_MESSAGE commands sent,
    then 2 s more of telemetry; the vehicle (its link's counters) after, and the fake's own
    link counters then (its control channel's status: what it really dropped)."""
    control = free_udp_ports(1)
    proc, port = _fake("--autopilot", "px4", "--control", f"udp://127.0.0.1:{control}", *flags)

    async def run() -> tuple[Vehicle, dict]:
        network, (vehicle,) = await _connect(port, {1}, policy=policy)
        try:
            await vehicle.prepare()
            for _ in range(requests):
                await vehicle.commands.long(
                    mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION
                )
            await asyncio.sleep(2.0)
            status = await asyncio.to_thread(send_control, "127.0.0.1", control, {"op": "status"})
            return vehicle, status["vehicles"][0]["link"]
        finally:
            await network.close()

    try:
        return asyncio.run(asyncio.wait_for(run(), 90))
    finally:
        proc.stop()


def test_lossy_link_counts_loss_and_retransmits() -> None:
    policy = CommandPolicy(ack_timeout_s=0.3, retries=8)
    vehicle, truth = _over_impaired_link(("--loss", "0.2", "--seed", "3"), 12, policy)
    true_loss = truth["sent_dropped"] / truth["sent_offered"]
    assert 0.1 < true_loss < 0.3
    assert abs(vehicle.link.loss_fraction() - true_loss) < 0.03, (
        vehicle.link.loss_fraction(),
        truth,
    )
    assert vehicle.retransmissions > 0


def test_reordered_and_duplicated_packets_are_not_counted_lost() -> None:
    """10 % lost, 20 % reordered and 10 % duplicated: the link measures what the fake really
    dropped (about 10 %), not the 37 % that counting every overtaken packet as lost (twice)
    gave; the retries follow that figure. (Against the fake's own count: how many of some
    hundreds of packets a seeded 10 % drops depends on the machine's pace, 15 % in a loaded
    CI run.)"""
    flags = ("--loss", "0.1", "--reorder", "0.2", "--duplicate", "0.1", "--seed", "5")
    flags += ("--speedup", "5")  # five times the telemetry: a steadier figure
    vehicle, truth = _over_impaired_link(flags, 1)
    true_loss = truth["sent_dropped"] / truth["sent_offered"]
    assert 0.05 < true_loss < 0.18, truth
    assert abs(vehicle.link.loss_fraction() - true_loss) < 0.02, (
        vehicle.link.loss_fraction(),
        truth,
    )


def test_udpout_reaches_a_listening_vehicle() -> None:
    port = free_udp_ports(1)
    proc = FakeVehicleProcess(["--listen", f"udp://127.0.0.1:{port}", "--autopilot", "ardupilot"])

    async def run() -> str:
        network = MavNetwork()
        await network.open(f"udpout://127.0.0.1:{port}")
        try:
            assert not await network.wait_for_vehicles({1}, 5.0)  # our heartbeat made it answer
            vehicle = Vehicle.attach(network.vehicles[1])
            await vehicle.set_mode("hold")
            await vehicle.wait_until(lambda s: s.mode == "LOITER", 3.0, "LOITER")
            return vehicle.autopilot.name
        finally:
            await network.close()

    try:
        assert asyncio.run(run()) == "ardupilot"
    finally:
        proc.stop()


@pytest.mark.parametrize(
    "text",
    ["tcp://1.2.3.4:5760", "udpin://127.0.0.1", "udpin://127.0.0.1:70000", "serial:///dev/x"],
)
def test_bad_connection_strings_are_one_line_errors(text: str) -> None:
    async def run() -> None:
        network = MavNetwork()
        try:
            await network.open(text)
        finally:
            await network.close()

    with pytest.raises(LinkError) as err:
        asyncio.run(run())
    assert "\n" not in str(err.value) and "connection" in str(err.value)


@pytest.mark.parametrize(
    ("autopilot", "latency_ms", "low_s", "high_s"),
    [
        ("px4", 0.0, 0.0, 0.05),
        # fakevehicle delays both directions (fakevehicle/impair.py): 100 ms each way
        ("ardupilot", 100.0, 0.18, 0.30),
    ],
)
def test_round_trip_from_timesync(
    autopilot: str, latency_ms: float, low_s: float, high_s: float
) -> None:
    # two vehicles behind one port: one TIMESYNC request per destination, both answer it
    proc, port = _fake("--autopilot", autopilot, "--latency-ms", str(latency_ms), count=2)

    async def run() -> dict[int, float | None]:
        network, _ = await _connect(port, {1, 2})
        try:
            links = [network.vehicles[1], network.vehicles[2]]
            async with asyncio.timeout(5.0):
                while any(link.rtt_s is None for link in links):
                    await asyncio.sleep(0.05)
            return {link.sysid: link.rtt_s for link in links}
        finally:
            await network.close()

    try:
        rtts = asyncio.run(run())
    finally:
        proc.stop()
    for sysid, rtt in rtts.items():
        assert rtt is not None and low_s < rtt < high_s, (sysid, rtt)


class _Frame:
    """Just what the link reads of a received frame: type, component, sequence number."""

    def __init__(self, seq: int, msg_type: str = "GLOBAL_POSITION_INT") -> None:
        self.seq, self.msg_type = seq, msg_type

    def get_srcComponent(self) -> int:
        return 1

    def get_seq(self) -> int:
        return self.seq

    def get_type(self) -> str:
        return self.msg_type


def _bare_link() -> VehicleLink:
    link = VehicleLink(MavNetwork(), 1, None)
    link._log = lambda msg: None  # type: ignore[method-assign]
    return link


class _Endpoint:
    class url:
        listen = False


@pytest.mark.parametrize(
    ("loss", "reorder", "duplicate"), [(0.1, 0.2, 0.1), (0.3, 0.05, 0.05), (0.0, 0.3, 0.3)]
)
def test_sequence_accounting_of_a_bad_radio(loss: float, reorder: float, duplicate: float) -> None:
    """20 000 frames through a radio that loses, reorders (by up to 40 frames) and duplicates:
    the loss measured is the loss, and every duplicate is recognised."""
    rng = random.Random(1)
    arrivals, copies = [], 0
    for i in range(20_000):
        if rng.random() < loss:
            continue
        for _ in range(2 if rng.random() < duplicate else 1):
            copies += 1
            late = rng.randint(1, 40) if rng.random() < reorder else 0
            arrivals.append((i + late + rng.random() * 0.1, i % 256))
    link = _bare_link()
    for _, seq in sorted(arrivals):
        link._receive(_Frame(seq), _Endpoint, ("127.0.0.1", 1))
    assert link.loss_fraction() == pytest.approx(loss, abs=0.005)
    assert link.received - link.duplicates == pytest.approx(20_000 - link.lost, abs=2)


def test_a_late_heartbeat_does_not_undo_a_newer_one() -> None:
    link = _bare_link()
    for seq in (1, 2, 4):  # 3 is overtaken
        link._receive(_Frame(seq, "HEARTBEAT"), _Endpoint, ("127.0.0.1", 1))
    newest = link.heartbeat
    link._receive(_Frame(3, "HEARTBEAT"), _Endpoint, ("127.0.0.1", 1))  # late: stale
    assert link.heartbeat is newest and link.lost == 0
    link._receive(_Frame(4, "COMMAND_ACK"), _Endpoint, ("127.0.0.1", 1))  # a duplicate
    assert link.duplicates == 1


def test_one_frame_very_late_is_not_a_restart_the_next_frame_confirms_one() -> None:
    """A frame that comes later than ``REORDER_WINDOW_S`` after it was missed (its sender, or
    the radio's queue, stalled under load) is late, not a restarted sender: the frames after
    it are not counted lost again (seen in CI: 21 % measured on a 10 % link). A sender that
    did restart is followed from its second frame."""
    link = _bare_link()
    t = 0.0
    for seq in range(1, 101):
        if seq != 60:  # lost on the way, for now
            assert link._sequence(1, seq, t) == "new"
        t += 0.01
    assert link.lost == 1
    t += REORDER_WINDOW_S + 1.0
    assert link._sequence(1, 60, t) == "late"  # far too late to be taken back
    assert link._sequence(1, 101, t) == "new"
    assert link.lost == 1  # not 41 (the old restart at 60 counted 61..100 lost)
    assert [link._sequence(1, seq, t + 0.1) for seq in (90, 91, 92)] == ["late", "new", "new"]
    assert link.lost == 1 and link._last_seq[1] == 92  # restarted at 90: followed


def test_a_vehicles_address_holds_against_another_sender_of_its_id() -> None:
    """While sysid 7 is heard at its address, frames claiming sysid 7 from elsewhere are
    dropped (its state is not theirs, commands still go to it); once it is silent there for
    ADDRESS_HOLD_S, the new address is taken (a vehicle restarted on another port)."""
    port = free_udp_ports(1)
    real, spoofer = (socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2))
    encoders = {s: mav.MAVLink(None, srcSystem=7, srcComponent=1) for s in (real, spoofer)}

    def beat(sock: socket.socket, armed: bool) -> None:
        enc = encoders[sock]  # each sender numbers its own frames
        flags = mav.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0
        msg = enc.heartbeat_encode(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4, flags, 0, 4)
        sock.sendto(bytes(msg.pack(enc)), ("127.0.0.1", port))
        enc.seq = (enc.seq + 1) % 256

    async def run() -> None:
        network = MavNetwork()
        await network.open(f"udpin://127.0.0.1:{port}")
        try:
            for _ in range(10):
                beat(real, armed=True)
                beat(spoofer, armed=False)
                await asyncio.sleep(0.05)
            link = network.vehicles[7]
            assert link.addr[1] == real.getsockname()[1]
            assert link.heartbeat.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
            assert link.other_source_dropped == 10 and link.recent_sources() == 2
            silent_until = time.monotonic() + ADDRESS_HOLD_S + 0.3
            while time.monotonic() < silent_until:  # the real one is gone
                await asyncio.sleep(0.1)
            beat(spoofer, armed=False)
            await asyncio.sleep(0.1)
            assert link.addr[1] == spoofer.getsockname()[1]
            assert not link.heartbeat.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
        finally:
            await network.close()
            real.close()
            spoofer.close()

    asyncio.run(run())
