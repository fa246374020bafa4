"""Protocol behaviour of fakevehicle through pymavlink, over real UDP: mission, params,
commands, telemetry rates, offboard/guided semantics, addressing.
"""

from __future__ import annotations

import math
import time

import pytest
from pymavlink import mavutil

from tests.fakevehicle.conftest import Gcs, vehicle_and_gcs

mav = mavutil.mavlink
LAT0, LON0 = 47.397742, 8.545594


def _upload(
    gcs: Gcs, items: list[tuple], mission_type: int = 0, request_type: str = "MISSION_REQUEST_INT"
) -> int:
    """Upload (frame, command, p1..p4, lat, lon, z) tuples; returns the MISSION_ACK type."""
    gcs.mav.mission_count_send(1, 1, len(items), mission_type)
    while True:
        msg = gcs.wait(["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], 3.0)
        if msg.get_type() == "MISSION_ACK":
            return msg.type
        assert msg.get_type() == request_type
        frame, command, p1, p2, p3, p4, lat, lon, z = items[msg.seq]
        gcs.mav.mission_item_int_send(
            1,
            1,
            msg.seq,
            frame,
            command,
            1 if msg.seq == 0 else 0,
            1,
            p1,
            p2,
            p3,
            p4,
            round(lat * 1e7),
            round(lon * 1e7),
            z,
            mission_type,
        )


def _waypoints(n: int, z: float = 20.0) -> list[tuple]:
    return [
        (
            mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            mav.MAV_CMD_NAV_WAYPOINT,
            0,
            0,
            0,
            0,
            LAT0 + 0.0002 * k,
            LON0 + 0.0001 * (k % 2),
            z,
        )
        for k in range(n)
    ]


def _position(gcs: Gcs, timeout_s: float = 3.0):
    return gcs.wait("GLOBAL_POSITION_INT", timeout_s)


def _wait_gps(gcs: Gcs) -> None:
    gcs.wait(
        "SYS_STATUS",
        10.0,
        lambda m: m.onboard_control_sensors_health & mav.MAV_SYS_STATUS_PREARM_CHECK,
    )


def _takeoff_px4(gcs: Gcs, height_m: float = 10.0) -> None:
    _wait_gps(gcs)
    gcs.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", height_m, mav.MAV_PARAM_TYPE_REAL32)
    gcs.wait("PARAM_VALUE", 3.0, lambda m: m.param_id == "MIS_TAKEOFF_ALT")
    assert gcs.command(1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
    assert gcs.command(1, mav.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 7) == mav.MAV_RESULT_ACCEPTED
    gcs.wait("GLOBAL_POSITION_INT", 20.0, lambda m: m.relative_alt > (height_m - 0.5) * 1000)


# ----------------------------------------------------------------------------------- mission
def test_px4_mission_round_trip_with_mavutil_download(px4_vehicle) -> None:
    _, gcs, _ = px4_vehicle
    items = _waypoints(12)
    assert _upload(gcs, items) == mav.MAV_MISSION_ACCEPTED
    # mavutil/MAVProxy style download: legacy MISSION_REQUEST answered with float MISSION_ITEM
    gcs.link.waypoint_request_list_send()
    count = gcs.wait("MISSION_COUNT").count
    assert count == 12
    got = []
    for seq in range(count):
        gcs.link.waypoint_request_send(seq)
        got.append(gcs.wait("MISSION_ITEM", 2.0, lambda m, s=seq: m.seq == s))
    for item, (frame, command, *_p, lat, lon, z) in zip(got, items, strict=True):
        assert (item.frame, item.command) == (frame, command)
        # float32 MISSION_ITEM: about 4e-6 degrees of resolution at this latitude
        assert abs(item.x - lat) < 5e-6 and abs(item.y - lon) < 5e-6 and abs(item.z - z) < 1e-3
    gcs.mav.mission_ack_send(1, 1, mav.MAV_MISSION_ACCEPTED, 0)


def test_mavutil_reads_and_sets_parameters(px4_vehicle) -> None:
    _, gcs, _ = px4_vehicle
    gcs.link.param_fetch_all()
    names = {}
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline:
        msg = gcs.link.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.2)
        if msg is not None:
            names[msg.param_id] = msg
            if len(names) == msg.param_count:
                break
    assert {"MIS_TAKEOFF_ALT", "MPC_XY_CRUISE", "COM_OF_LOSS_T", "MAV_SYS_ID"} <= set(names)
    assert sorted(m.param_index for m in names.values()) == list(range(len(names)))
    assert names["MIS_TAKEOFF_ALT"].param_value == pytest.approx(2.5)
    gcs.link.param_set_send("MPC_XY_CRUISE", 8.0)
    echo = gcs.wait("PARAM_VALUE", 2.0, lambda m: m.param_id == "MPC_XY_CRUISE")
    assert echo.param_value == pytest.approx(8.0) and echo.param_type == mav.MAV_PARAM_TYPE_REAL32
    gcs.link.param_fetch_one("MPC_XY_CRUISE")
    assert gcs.wait(
        "PARAM_VALUE", 2.0, lambda m: m.param_id == "MPC_XY_CRUISE"
    ).param_value == pytest.approx(8.0)


def test_ardupilot_mission_home_seq0_and_frame_rewrite(ardupilot_vehicle) -> None:
    _, gcs, _ = ardupilot_vehicle
    gcs.wait("HOME_POSITION", 10.0)  # sent once, unsolicited, when the EKF origin is set
    items = _waypoints(5)
    assert _upload(gcs, items, request_type="MISSION_REQUEST") == mav.MAV_MISSION_ACCEPTED
    gcs.mav.mission_request_list_send(1, 1, 0)
    assert gcs.wait("MISSION_COUNT").count == 5
    gcs.mav.mission_request_int_send(1, 1, 0, 0)
    home = gcs.wait("MISSION_ITEM_INT", 2.0, lambda m: m.seq == 0)
    assert home.frame == mav.MAV_FRAME_GLOBAL and abs(home.z - 488.0) < 0.1  # home, absolute alt
    gcs.mav.mission_request_int_send(1, 1, 1, 0)
    wp = gcs.wait("MISSION_ITEM_INT", 2.0, lambda m: m.seq == 1)
    assert wp.frame == mav.MAV_FRAME_GLOBAL_RELATIVE_ALT and wp.current == 0
    gcs.mav.mission_clear_all_send(1, 1, 0)
    assert gcs.wait("MISSION_ACK").type == mav.MAV_MISSION_ACCEPTED
    gcs.mav.mission_request_list_send(1, 1, 0)
    assert gcs.wait("MISSION_COUNT").count == 0


@pytest.mark.parametrize(
    ("item", "expected"),
    [
        (
            (mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 31999, 0, 0, 0, 0, LAT0, LON0, 10),
            mav.MAV_MISSION_UNSUPPORTED,
        ),
        (
            (mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 16, 0, 0, 0, 0, 95.0, LON0, 10),
            mav.MAV_MISSION_INVALID_PARAM5_X,
        ),
        (
            (mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 16, 0, 0, 0, 0, LAT0, 190.0, 10),
            mav.MAV_MISSION_INVALID_PARAM6_Y,
        ),
        (
            (mav.MAV_FRAME_LOCAL_NED, 16, 0, 0, 0, 0, LAT0, LON0, 10),
            mav.MAV_MISSION_UNSUPPORTED_FRAME,
        ),
    ],
)
def test_bad_mission_item_is_refused_and_old_mission_kept(px4_vehicle, item, expected) -> None:
    _, gcs, _ = px4_vehicle
    assert _upload(gcs, _waypoints(3)) == mav.MAV_MISSION_ACCEPTED
    assert _upload(gcs, [*_waypoints(2), item]) == expected
    gcs.mav.mission_request_list_send(1, 1, 0)
    assert gcs.wait("MISSION_COUNT").count == 3


def test_ardupilot_item_out_of_sequence_is_invalid_sequence(ardupilot_vehicle) -> None:
    _, gcs, _ = ardupilot_vehicle
    gcs.mav.mission_count_send(1, 1, 4, 0)
    req = gcs.wait("MISSION_REQUEST")
    assert req.seq == 0
    gcs.mav.mission_item_int_send(
        1, 1, 2, 6, 16, 0, 1, 0, 0, 0, 0, round(LAT0 * 1e7), round(LON0 * 1e7), 10, 0
    )
    assert gcs.wait("MISSION_ACK").type == mav.MAV_MISSION_INVALID_SEQUENCE


@pytest.mark.slow
def test_px4_upload_rerequests_then_times_out(px4_vehicle) -> None:
    _, gcs, _ = px4_vehicle
    gcs.mav.mission_count_send(1, 1, 3, 0)
    start = time.monotonic()
    requests = []
    while True:
        msg = gcs.wait(["MISSION_REQUEST_INT", "MISSION_ACK"], 8.0)
        if msg.get_type() == "MISSION_ACK":
            break
        requests.append(time.monotonic() - start)
    elapsed = time.monotonic() - start
    assert msg.type == mav.MAV_MISSION_OPERATION_CANCELLED
    assert 4.5 < elapsed < 6.5
    assert len(requests) >= 15  # every 250 ms


# ---------------------------------------------------------------------------------- commands
def test_arm_refused_with_reason_until_gps(px4_vehicle_slow_gps) -> None:
    _, gcs, _ = px4_vehicle_slow_gps
    assert (
        gcs.command(1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_TEMPORARILY_REJECTED
    )
    text = gcs.wait("STATUSTEXT", 2.0, lambda m: "global position" in m.text, backlog=True)
    assert text.severity == mav.MAV_SEVERITY_CRITICAL
    hb = gcs.wait("HEARTBEAT")
    assert not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED


@pytest.fixture
def px4_vehicle_slow_gps():
    with vehicle_and_gcs("--autopilot", "px4", "--gps-lock-s", "600") as handles:
        yield handles


def test_unknown_command_unsupported_and_other_sysid_ignored(px4_vehicle) -> None:
    _, gcs, _ = px4_vehicle
    assert gcs.command(1, 31999) == mav.MAV_RESULT_UNSUPPORTED
    gcs.command_long(7, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    acks = [m for m in gcs.drain(0.6) if m.get_type() == "COMMAND_ACK"]
    assert acks == []


def test_broadcast_command_acked_by_every_vehicle() -> None:
    with vehicle_and_gcs("--autopilot", "ardupilot", count=3) as (_, gcs, _):
        gcs.command_long(0, mav.MAV_CMD_DO_SET_MODE, 1, 5)  # LOITER on every vehicle
        acks = {m.get_srcSystem() for m in gcs.drain(1.0) if m.get_type() == "COMMAND_ACK"}
        assert acks == {1, 2, 3}
        gcs.command_long(2, mav.MAV_CMD_DO_SET_MODE, 1, 99)
        ack = gcs.wait("COMMAND_ACK")
        assert (ack.get_srcSystem(), ack.result) == (2, mav.MAV_RESULT_FAILED)
        gcs.command_long(2, mav.MAV_CMD_DO_SET_MODE, 0, 5)
        assert gcs.wait("COMMAND_ACK").result == mav.MAV_RESULT_DENIED


def test_message_interval_and_request_message(ardupilot_vehicle) -> None:
    _, gcs, _ = ardupilot_vehicle
    assert not [
        m for m in gcs.drain(1.0) if m.get_type() == "GLOBAL_POSITION_INT"
    ]  # off until asked
    assert gcs.command(1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 33, 100_000) == mav.MAV_RESULT_ACCEPTED
    gcs.drain(0.3)
    window = gcs.drain(2.0)
    n = sum(1 for m in window if m.get_type() == "GLOBAL_POSITION_INT")
    # 10 Hz simulated at --speedup 5 = 50 per wall second
    assert 60 <= n <= 120, n
    assert gcs.command(1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 33, -1) == mav.MAV_RESULT_ACCEPTED
    assert gcs.command(1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 12345, 100_000) == mav.MAV_RESULT_DENIED
    assert gcs.command(1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 30, 1000) == mav.MAV_RESULT_DENIED
    gcs.command_long(1, mav.MAV_CMD_REQUEST_MESSAGE, 148)
    first = gcs.wait(["AUTOPILOT_VERSION", "COMMAND_ACK"])
    assert first.get_type() == "AUTOPILOT_VERSION"  # the message comes before its ACK
    assert first.capabilities & mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    assert gcs.wait("COMMAND_ACK").result == mav.MAV_RESULT_ACCEPTED
    assert gcs.command(1, mav.MAV_CMD_REQUEST_MESSAGE, 300) == mav.MAV_RESULT_FAILED


# --------------------------------------------------------------------------- flight behaviour
def test_px4_offboard_needs_stream_and_fails_safe_to_hold(px4_vehicle) -> None:
    _, gcs, _ = px4_vehicle
    _takeoff_px4(gcs)
    offboard = (1 | 128, 6, 0)
    assert gcs.command(1, mav.MAV_CMD_DO_SET_MODE, *offboard) == mav.MAV_RESULT_TEMPORARILY_REJECTED
    mask = 0x0DC7  # velocity only
    for _ in range(5):
        gcs.mav.set_position_target_local_ned_send(
            0, 1, 1, mav.MAV_FRAME_LOCAL_NED, mask, 0, 0, 0, 3.0, 0, 0, 0, 0, 0, 0, 0
        )
        time.sleep(0.05)
    assert gcs.command(1, mav.MAV_CMD_DO_SET_MODE, *offboard) == mav.MAV_RESULT_ACCEPTED
    end = time.monotonic() + 1.0
    while time.monotonic() < end:
        gcs.mav.set_position_target_local_ned_send(
            0, 1, 1, mav.MAV_FRAME_LOCAL_NED, mask, 0, 0, 0, 3.0, 0, 0, 0, 0, 0, 0, 0
        )
        time.sleep(0.05)
    gcs.drain(0.05)
    pos = _position(gcs)
    assert pos.vx == pytest.approx(300, abs=30)  # 3 m/s north, in cm/s
    # stream stops: after COM_OF_LOSS_T (1 s) PX4 falls back to Hold (AUTO_LOITER)
    gcs.wait("STATUSTEXT", 3.0, lambda m: "offboard" in m.text.lower())
    hb = gcs.wait("HEARTBEAT", 2.0, lambda m: m.custom_mode == (4 << 16 | 3 << 24))
    assert hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED


def test_ardupilot_guided_velocity_holds_three_seconds_then_stops() -> None:
    with vehicle_and_gcs("--autopilot", "ardupilot", "--stream-rate", "10") as (_, gcs, _):
        _wait_gps(gcs)
        assert gcs.command(1, mav.MAV_CMD_DO_SET_MODE, 1, 4) == mav.MAV_RESULT_ACCEPTED
        assert gcs.command(1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
        assert (
            gcs.command(1, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10) == mav.MAV_RESULT_ACCEPTED
        )
        gcs.wait("GLOBAL_POSITION_INT", 30.0, lambda m: m.relative_alt > 9500)
        gcs.mav.set_position_target_local_ned_send(
            0, 1, 1, mav.MAV_FRAME_LOCAL_NED, 0x0DC7, 0, 0, 0, 0, 3.0, 0, 0, 0, 0, 0, 0
        )
        sent = time.monotonic()
        moving = gcs.wait("GLOBAL_POSITION_INT", 3.0, lambda m: m.vy > 250)
        assert moving
        stopped = gcs.wait("GLOBAL_POSITION_INT", 10.0, lambda m: abs(m.vy) < 20)
        held_sim_s = (time.monotonic() - sent) * 1.0  # speedup 1: wall = simulated
        assert 3.0 <= held_sim_s <= 6.5, held_sim_s
        assert stopped


def test_speed_change_and_mission_progress_px4(px4_vehicle) -> None:
    _, gcs, _ = px4_vehicle
    far = [(mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 16, 0, 0, 0, 0, LAT0 + 0.01, LON0, 20.0)]
    assert _upload(gcs, far) == mav.MAV_MISSION_ACCEPTED
    _takeoff_px4(gcs)
    assert gcs.command(1, mav.MAV_CMD_DO_SET_MODE, 129, 4, 4) == mav.MAV_RESULT_ACCEPTED
    gcs.wait("VFR_HUD", 10.0, lambda m: abs(m.groundspeed - 5.0) < 0.2)  # MPC_XY_CRUISE
    assert gcs.command(1, mav.MAV_CMD_DO_CHANGE_SPEED, 1, 9.0, -1) == mav.MAV_RESULT_ACCEPTED
    gcs.wait("VFR_HUD", 10.0, lambda m: abs(m.groundspeed - 9.0) < 0.2)
    current = gcs.wait("MISSION_CURRENT", 3.0)
    assert (current.seq, current.total, current.mission_state) == (0, 1, 3)


def test_time_follows_speedup() -> None:
    with vehicle_and_gcs("--autopilot", "px4", "--speedup", "8") as (_, gcs, _):
        a = gcs.wait("SYSTEM_TIME")
        wall_a = time.monotonic()
        gcs.drain(4.0)  # read on for 4 s (averages out short stalls; nothing queues up stale)
        b = gcs.wait("SYSTEM_TIME")
        wall_b = time.monotonic()
        ratio = (b.time_boot_ms - a.time_boot_ms) / 1000.0 / (wall_b - wall_a)
        assert 6.5 < ratio < 9.0, ratio
        assert (b.time_unix_usec - a.time_unix_usec) / 1e3 == pytest.approx(
            b.time_boot_ms - a.time_boot_ms, abs=2
        )


def test_overloaded_the_clock_slips_and_commands_are_answered_at_once() -> None:
    """60 vehicles at 1000x cannot be simulated on one core (60 000 vehicle steps of physics a
    wall second): simulated time slips behind wall x speedup, and a command is still answered
    within a fraction of a second (a burst catching up would leave it waiting ever longer)."""
    with vehicle_and_gcs("--autopilot", "px4", "--speedup", "1000", count=60) as (_, gcs, _):
        gcs.catch_up()
        a = gcs.wait("SYSTEM_TIME", cond=lambda m: m.get_srcSystem() == 1)
        wall_a = time.monotonic()
        worst = 0.0
        for _ in range(5):
            gcs.catch_up()
            sent = time.monotonic()
            result = gcs.command(
                1, mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION
            )
            assert result == mav.MAV_RESULT_ACCEPTED
            worst = max(worst, time.monotonic() - sent)
        gcs.catch_up()
        b = gcs.wait("SYSTEM_TIME", cond=lambda m: m.get_srcSystem() == 1)
        ratio = (b.time_boot_ms - a.time_boot_ms) / 1000.0 / (time.monotonic() - wall_a)
        assert ratio < 900, ratio  # slipped
        assert worst < 0.5, worst


# --------------------------------------------------------------------- links, plans, physics
def test_listen_mode_answers_whoever_talks() -> None:
    from tests.fakevehicle.conftest import FakeVehicleProcess, free_udp_ports

    port = free_udp_ports(2)
    proc = FakeVehicleProcess(["--listen", f"udp://127.0.0.1:{port}"], count=2)
    try:
        link = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port + 1}", source_system=255)
        deadline = time.monotonic() + 5
        hb = None
        while hb is None and time.monotonic() < deadline:
            link.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            hb = link.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
        assert hb is not None and hb.get_srcSystem() == 2  # vehicle 1 listens on PORT+1
        link.mav.param_request_read_send(2, 1, b"MAV_SYS_ID", -1)
        value = link.recv_match(type="PARAM_VALUE", blocking=True, timeout=3)
        assert value is not None and value.param_id == "MAV_SYS_ID"
        link.close()
    finally:
        rc, _, err = proc.stop()
    assert rc == 0 and "Traceback" not in err


def test_rally_plan_round_trip_and_set_home(px4_vehicle) -> None:
    _, gcs, _ = px4_vehicle
    rally = [
        (
            mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            mav.MAV_CMD_NAV_RALLY_POINT,
            0,
            0,
            0,
            0,
            LAT0 + 0.001,
            LON0,
            30.0,
        )
    ]
    assert _upload(gcs, rally, mission_type=mav.MAV_MISSION_TYPE_RALLY) == mav.MAV_MISSION_ACCEPTED
    # a rally point is not a mission item
    wrong = [
        (
            mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            mav.MAV_CMD_NAV_RALLY_POINT,
            0,
            0,
            0,
            0,
            LAT0,
            LON0,
            30.0,
        )
    ]
    assert _upload(gcs, wrong) == mav.MAV_MISSION_UNSUPPORTED
    gcs.mav.mission_request_list_send(1, 1, mav.MAV_MISSION_TYPE_RALLY)
    assert gcs.wait("MISSION_COUNT", cond=lambda m: m.mission_type == 2).count == 1
    gcs.mav.mission_request_int_send(1, 1, 0, mav.MAV_MISSION_TYPE_RALLY)
    item = gcs.wait("MISSION_ITEM_INT")
    assert item.command == mav.MAV_CMD_NAV_RALLY_POINT and item.x == round((LAT0 + 0.001) * 1e7)
    gcs.mav.mission_request_list_send(1, 1, mav.MAV_MISSION_TYPE_MISSION)
    assert gcs.wait("MISSION_COUNT", cond=lambda m: m.mission_type == 0).count == 0

    gcs.mav.command_int_send(
        1,
        1,
        mav.MAV_FRAME_GLOBAL,
        mav.MAV_CMD_DO_SET_HOME,
        0,
        0,
        0,
        0,
        0,
        0,
        round((LAT0 + 0.002) * 1e7),
        round(LON0 * 1e7),
        490.0,
    )
    assert gcs.wait("COMMAND_ACK", cond=lambda m: m.command == mav.MAV_CMD_DO_SET_HOME).result == 0
    home = gcs.wait(
        "HOME_POSITION", 3.0, lambda m: m.latitude == round((LAT0 + 0.002) * 1e7), backlog=True
    )
    assert home.altitude == 490_000


def test_land_command_descends_and_disarms(px4_vehicle) -> None:
    _, gcs, _ = px4_vehicle
    _takeoff_px4(gcs, 6.0)
    assert gcs.command(1, mav.MAV_CMD_NAV_LAND, *[math.nan] * 7) == mav.MAV_RESULT_ACCEPTED
    gcs.wait("EXTENDED_SYS_STATE", 10.0, lambda m: m.landed_state == mav.MAV_LANDED_STATE_LANDING)
    gcs.wait("HEARTBEAT", 40.0, lambda m: not m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
    assert gcs.wait("EXTENDED_SYS_STATE").landed_state == mav.MAV_LANDED_STATE_ON_GROUND


def test_headwind_limits_ground_speed() -> None:
    # 8 m/s wind from the north; the vehicle's air speed is capped at 12 m/s
    with vehicle_and_gcs("--speedup", "5", "--wind", "8@0") as (_, gcs, _):
        _takeoff_px4(gcs, 5.0)
        gcs.command(1, mav.MAV_CMD_DO_CHANGE_SPEED, 1, 12.0, -1)
        gcs.command_long(1, mav.MAV_CMD_DO_REPOSITION, -1, 1, 0, math.nan, LAT0 + 0.02, LON0, 493)
        hud = gcs.wait("VFR_HUD", 15.0, lambda m: m.groundspeed > 3.0 and m.airspeed > 11.5)
        assert hud.groundspeed == pytest.approx(4.0, abs=0.5)


def test_gps_noise_moves_reported_position_not_truth(tmp_path) -> None:
    truth = tmp_path / "truth.csv"
    with vehicle_and_gcs("--speedup", "10", "--gps-noise", "3", "--truth-log", str(truth)) as (
        _,
        gcs,
        _,
    ):
        gcs.wait(
            "SYS_STATUS",
            10.0,
            lambda m: m.onboard_control_sensors_health & mav.MAV_SYS_STATUS_PREARM_CHECK,
        )
        gcs.drain(2.0)
        lats = [m.lat for m in gcs.drain(2.0) if m.get_type() == "GLOBAL_POSITION_INT"]
    spread_m = (max(lats) - min(lats)) / 1e7 * 111_132
    assert 0.5 < spread_m < 40, spread_m  # the reported position wanders by metres
    true_lats = {line.split(",")[2] for line in truth.read_text().splitlines()[1:]}
    assert len(true_lats) == 1  # the vehicle itself never moved


def test_ardupilot_auto_mission_from_the_ground_with_speed_change_and_rtl() -> None:
    """seq 0 home, NAV_TAKEOFF, waypoint, DO_CHANGE_SPEED, waypoint, RTL: flown in AUTO."""
    home = (mav.MAV_FRAME_GLOBAL, 16, 0, 0, 0, 0, LAT0, LON0, 488.0)
    rel = mav.MAV_FRAME_GLOBAL_RELATIVE_ALT
    items = [
        home,
        (rel, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10.0),
        (rel, mav.MAV_CMD_NAV_WAYPOINT, 0, 0, 0, 0, LAT0 + 0.0005, LON0, 10.0),
        (mav.MAV_FRAME_MISSION, mav.MAV_CMD_DO_CHANGE_SPEED, 1, 4.0, -1, 0, 0, 0, 0),
        (rel, mav.MAV_CMD_NAV_WAYPOINT, 0, 0, 0, 0, LAT0 + 0.0010, LON0, 10.0),
        (mav.MAV_FRAME_MISSION, mav.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0, 0, 0, 0, 0, 0, 0),
    ]
    with vehicle_and_gcs("--autopilot", "ardupilot", "--speedup", "10", "--stream-rate", "5") as (
        _,
        gcs,
        _,
    ):
        assert _upload(gcs, items, request_type="MISSION_REQUEST") == mav.MAV_MISSION_ACCEPTED
        _wait_gps(gcs)
        assert gcs.command(1, mav.MAV_CMD_DO_SET_MODE, 1, 4) == mav.MAV_RESULT_ACCEPTED  # GUIDED
        assert gcs.command(1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
        assert gcs.command(1, mav.MAV_CMD_DO_SET_MODE, 1, 3) == mav.MAV_RESULT_ACCEPTED  # AUTO
        assert gcs.command(1, mav.MAV_CMD_MISSION_START) == mav.MAV_RESULT_ACCEPTED
        reached = []
        slow_seen = False
        deadline = time.monotonic() + 40
        while time.monotonic() < deadline:
            msg = gcs.wait(["MISSION_ITEM_REACHED", "VFR_HUD", "HEARTBEAT"], 5.0)
            if msg.get_type() == "MISSION_ITEM_REACHED" and msg.seq not in reached:
                reached.append(msg.seq)
            elif msg.get_type() == "VFR_HUD" and reached == [1, 2]:
                slow_seen = slow_seen or abs(msg.groundspeed - 4.0) < 0.2
            elif msg.get_type() == "HEARTBEAT" and 5 in reached:
                break
        assert reached == [1, 2, 4, 5]  # navigation items only, as ArduPilot reports them
        assert slow_seen
        hb = gcs.wait("HEARTBEAT", cond=lambda m: not m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
        assert hb.custom_mode == 3  # ArduPilot stays in AUTO after the mission's RTL landed


def test_set_current_item(px4_vehicle) -> None:
    _, gcs, _ = px4_vehicle
    assert _upload(gcs, _waypoints(4)) == mav.MAV_MISSION_ACCEPTED
    gcs.mav.mission_set_current_send(1, 1, 2)
    assert gcs.wait("MISSION_CURRENT", cond=lambda m: m.seq == 2).mission_state == 2  # not started
    assert gcs.command(1, mav.MAV_CMD_DO_SET_MISSION_CURRENT, 3) == mav.MAV_RESULT_ACCEPTED
    assert gcs.wait("MISSION_CURRENT", cond=lambda m: m.seq == 3, backlog=True)
    assert gcs.command(1, mav.MAV_CMD_DO_SET_MISSION_CURRENT, 9) == mav.MAV_RESULT_DENIED
