"""The command client against a scripted vehicle on a real UDP socket."""

from __future__ import annotations

import asyncio
import contextlib
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from fleetctl.client.command import CommandClient, CommandPolicy, CommandTimeout
from tests.fleetctl.test_client_mission import _ScriptedVehicle, scripted


@pytest.mark.asyncio
async def test_command_ack_wait_stretches_to_measured_round_trips() -> None:
    """A vehicle that acknowledges 0.6 s late: with the 0.2 s policy the client gives up;
    once TIMESYNC measured a 0.5 s round trip it waits 1.5 s and the first send is accepted."""
    policy = CommandPolicy(ack_timeout_s=0.2, retries=1)

    async def ack_late(vehicle: _ScriptedVehicle) -> None:
        while True:
            cmd = await vehicle.next("COMMAND_LONG", 10.0)
            await asyncio.sleep(0.6)
            vehicle.mav.command_ack_send(cmd.command, mav.MAV_RESULT_ACCEPTED, 0, 0, 255, 190)

    async with scripted() as (link, vehicle):
        client = CommandClient(link, policy)
        late = asyncio.create_task(ack_late(vehicle))
        with pytest.raises(CommandTimeout, match=r"2 tries, 0\.2 s each"):
            await client.long(mav.MAV_CMD_DO_SET_MODE, 1, 4)
        await asyncio.sleep(1.0)  # the late ACKs of that attempt arrive and are ignored
        link.rtt_s = 0.5
        sent = client.sent
        assert await client.long(mav.MAV_CMD_DO_SET_MODE, 1, 4) == mav.MAV_RESULT_ACCEPTED
        assert client.sent == sent + 1
        late.cancel()


def test_retries_grow_with_the_measured_loss_so_few_commands_go_unanswered() -> None:
    from fleetctl.link import MAX_RETRIES, MISS_ODDS, retries_for_loss

    assert retries_for_loss(3, 0.0) == retries_for_loss(3, 0.02) == 3
    for loss in (0.1, 0.2, 0.3):
        tries = retries_for_loss(3, loss) + 1
        round_trip_fails = 1 - (1 - loss) ** 2
        assert round_trip_fails**tries <= MISS_ODDS  # all tries lost: rare
        assert round_trip_fails ** (tries - 1) > MISS_ODDS  # and no more tries than that
    assert retries_for_loss(3, 0.9) == MAX_RETRIES
    assert retries_for_loss(20, 0.3) == 20  # a caller's own larger count stays


@pytest.mark.asyncio
async def test_a_mode_change_is_sent_again_until_the_heartbeat_shows_it() -> None:
    """Over a lossy link a mode change may be lost while a late ACK of an earlier change of the
    same command id arrives and is taken for its own (seen in bench/soak.py: the swap's hold
    "accepted", the vehicle flying on in its mission). Here an ArduCopter acknowledges every
    DO_SET_MODE but ignores the first LOITER: ``set_mode_seen`` sends it again and sees it."""
    from fleetctl.autopilots.base import HOLD
    from fleetctl.vehicle import MODE_RESEND_S, Vehicle

    auto, loiter = 3, 5  # ArduCopter custom modes
    mode = {"now": auto, "ignored": 0}

    async def autopilot(vehicle: _ScriptedVehicle) -> None:
        while True:
            with contextlib.suppress(TimeoutError):
                cmd = await vehicle.next("COMMAND_LONG", 0.2)
                if cmd.command == mav.MAV_CMD_DO_SET_MODE:
                    if int(cmd.param2) == loiter and not mode["ignored"]:
                        mode["ignored"] += 1  # as if lost; the ACK below as if a stale one
                    else:
                        mode["now"] = int(cmd.param2)
                vehicle.mav.command_ack_send(cmd.command, mav.MAV_RESULT_ACCEPTED, 0, 0, 255, 190)
            vehicle.mav.heartbeat_send(
                mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_ARDUPILOTMEGA,
                mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mav.MAV_MODE_FLAG_SAFETY_ARMED,
                mode["now"], mav.MAV_STATE_ACTIVE,
            )  # fmt: skip

    async with scripted() as (link, scripted_vehicle):
        vehicle = Vehicle.attach(link, "ardupilot")
        running = asyncio.create_task(autopilot(scripted_vehicle))
        try:
            await vehicle.wait_until(lambda s: s.mode == "AUTO", 2.0, "AUTO")
            started = time.monotonic()
            await vehicle.set_mode_seen(HOLD, 5.0)
            assert vehicle.state.mode_role == HOLD and mode["ignored"] == 1
            assert MODE_RESEND_S <= time.monotonic() - started < MODE_RESEND_S + 1.5
        finally:
            running.cancel()


@pytest.mark.asyncio
async def test_a_newer_mode_change_wins_and_the_older_is_never_sent_again() -> None:
    """A guided-mode request whose ACK never comes is still being retried when the mission
    mode is asked for: the older one stops at once (CommandSuperseded) and no retry of it
    reaches the vehicle after the newer one, which would undo it (COMMAND_ACK names only the
    command id, so the older retry's ACK could even be taken for the newer one's)."""
    from fleetctl.client.command import CommandSuperseded

    guided, auto = 4, 3
    received: list[int] = []

    async def autopilot(vehicle: _ScriptedVehicle) -> None:
        while True:
            cmd = await vehicle.next("COMMAND_LONG", 10.0)
            received.append(int(cmd.param2))
            if int(cmd.param2) != guided:  # the guided requests are lost
                vehicle.mav.command_ack_send(cmd.command, mav.MAV_RESULT_ACCEPTED, 0, 0, 255, 190)

    async with scripted() as (link, vehicle):
        client = CommandClient(link, CommandPolicy(ack_timeout_s=0.3))
        running = asyncio.create_task(autopilot(vehicle))
        try:
            patient = CommandPolicy(ack_timeout_s=1.5, retries=3)
            older = asyncio.create_task(
                client.long(mav.MAV_CMD_DO_SET_MODE, 1, guided, policy=patient)
            )
            await asyncio.sleep(0.2)  # its first try lost, waiting for its ACK
            started = time.monotonic()
            assert await client.long(mav.MAV_CMD_DO_SET_MODE, 1, auto) == mav.MAV_RESULT_ACCEPTED
            with pytest.raises(CommandSuperseded, match="superseded by a newer command"):
                await older
            assert time.monotonic() - started < 1.0  # at once, not after its 1.5 s timeout
            await asyncio.sleep(2.0)  # its first retry would have come by now
        finally:
            running.cancel()
    assert received[0] == guided and guided in received
    assert auto in received and guided not in received[received.index(auto) :], received


@pytest.mark.asyncio
async def test_two_commands_of_one_id_are_sent_one_after_the_other() -> None:
    """Two message-interval requests at once: the second goes out only once the first is
    acknowledged, so neither takes the other's ACK for its own."""
    events: list[tuple[str, float]] = []

    async def autopilot(vehicle: _ScriptedVehicle) -> None:
        while True:
            cmd = await vehicle.next("COMMAND_LONG", 10.0)
            events.append((f"got {int(cmd.param1)}", time.monotonic()))
            await asyncio.sleep(0.3)  # slow to answer
            vehicle.mav.command_ack_send(cmd.command, mav.MAV_RESULT_ACCEPTED, 0, 0, 255, 190)
            events.append((f"acked {int(cmd.param1)}", time.monotonic()))

    async with scripted() as (link, vehicle):
        client = CommandClient(link, CommandPolicy(ack_timeout_s=1.0, retries=1))
        running = asyncio.create_task(autopilot(vehicle))
        try:
            interval = mav.MAV_CMD_SET_MESSAGE_INTERVAL
            results = await asyncio.gather(
                client.long(interval, mav.MAVLINK_MSG_ID_ATTITUDE, 100_000),
                client.long(interval, mav.MAVLINK_MSG_ID_GPS_RAW_INT, 200_000),
            )
        finally:
            running.cancel()
    assert results == [mav.MAV_RESULT_ACCEPTED] * 2 and client.retransmissions == 0
    names = [name for name, _ in events]
    first, second = mav.MAVLINK_MSG_ID_ATTITUDE, mav.MAVLINK_MSG_ID_GPS_RAW_INT
    assert names == [f"got {first}", f"acked {first}", f"got {second}", f"acked {second}"]
