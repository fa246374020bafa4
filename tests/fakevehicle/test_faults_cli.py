"""Fault injection (flags and the control channel), failsafes, the truth log and the CLI."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink import mavutil

from fakevehicle.faults import send_control
from tests.fakevehicle.conftest import FakeVehicleProcess, Gcs, free_udp_ports, vehicle_and_gcs

mav = mavutil.mavlink
LAT0, LON0 = 47.397742, 8.545594


def _fly_up(gcs: Gcs, sysid: int = 1, height_m: float = 10.0) -> None:
    """PX4: arm and take off to ``height_m`` above home."""
    gcs.wait(
        "SYS_STATUS",
        10.0,
        lambda m: (
            m.get_srcSystem() == sysid
            and m.onboard_control_sensors_health & mav.MAV_SYS_STATUS_PREARM_CHECK
        ),
    )
    gcs.mav.param_set_send(sysid, 1, b"MIS_TAKEOFF_ALT", height_m, mav.MAV_PARAM_TYPE_REAL32)
    assert gcs.command(sysid, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
    assert (
        gcs.command(sysid, mav.MAV_CMD_NAV_TAKEOFF, *[float("nan")] * 7) == mav.MAV_RESULT_ACCEPTED
    )
    gcs.wait(
        "GLOBAL_POSITION_INT",
        20.0,
        lambda m: m.get_srcSystem() == sysid and m.relative_alt > (height_m - 0.5) * 1000,
    )


def test_control_channel_crash_battery_cut_and_link_settings() -> None:
    control = free_udp_ports(1)
    with vehicle_and_gcs(
        "--autopilot",
        "px4",
        "--speedup",
        "5",
        "--control",
        f"udp://127.0.0.1:{control}",
        count=3,
    ) as (_, gcs, _):
        status = send_control("127.0.0.1", control, {"op": "status"})
        assert [v["sysid"] for v in status["vehicles"]] == [1, 2, 3]

        # battery failure in flight -> the low-battery failsafe returns and lands
        _fly_up(gcs, 2)
        assert send_control("127.0.0.1", control, {"op": "battery_fail", "sysid": 2})["ok"]
        gcs.wait(
            "STATUSTEXT", 5.0, lambda m: m.get_srcSystem() == 2 and "battery" in m.text.lower()
        )
        gcs.wait(
            "HEARTBEAT",
            5.0,
            lambda m: (
                m.get_srcSystem() == 2 and m.custom_mode in (4 << 16 | 5 << 24, 4 << 16 | 6 << 24)
            ),
        )

        # link cut: vehicle 3 is silent for the cut, then talks again
        assert send_control("127.0.0.1", control, {"op": "cut", "sysid": 3, "seconds": 1.5})["ok"]
        gcs.drain(0.1)
        during = gcs.drain(1.0)
        assert not [m for m in during if m.get_srcSystem() == 3]
        assert [m for m in during if m.get_srcSystem() == 1]
        gcs.wait("HEARTBEAT", 3.0, lambda m: m.get_srcSystem() == 3)

        # crash: vehicle 1 never talks again, the truth says it is on the ground
        assert send_control("127.0.0.1", control, {"op": "crash", "sysid": 1})["ok"]
        gcs.drain(0.2)
        after = gcs.drain(1.5)
        assert not [m for m in after if m.get_srcSystem() == 1]
        crashed = send_control("127.0.0.1", control, {"op": "status"})["vehicles"][0]
        assert crashed["crashed"] is True

        # loss: about half of vehicle 3's traffic disappears
        reply = send_control("127.0.0.1", control, {"op": "link", "sysid": 3, "loss": 0.5})
        assert reply["ok"] and reply["link"]["3"]["loss"] == 0.5
        gcs.drain(0.1)
        window = gcs.drain(2.0)
        n3 = sum(1 for m in window if m.get_srcSystem() == 3 and m.get_type() == "ATTITUDE")
        n2 = sum(1 for m in window if m.get_srcSystem() == 2 and m.get_type() == "ATTITUDE")
        assert 0.3 < n3 / n2 < 0.7, (n3, n2)

        bad = send_control("127.0.0.1", control, {"op": "link", "sysid": 3, "loss": 2})
        assert not bad["ok"] and "loss" in bad["error"]
        assert not send_control("127.0.0.1", control, {"op": "warp"})["ok"]


def test_scheduled_crash_flag_and_jsonl_truth_log(tmp_path: Path) -> None:
    truth = tmp_path / "truth.jsonl"
    with vehicle_and_gcs(
        "--autopilot",
        "px4",
        "--speedup",
        "5",
        "--crash",
        "2@4",
        "--truth-log",
        str(truth),
        count=2,
    ) as (_, gcs, _):
        # 4 simulated s are 0.8 wall s at 5x, or later on a loaded machine (the simulator's
        # clock slips rather than bursting): wait for a second of silence from vehicle 2
        deadline = time.monotonic() + 15.0
        window = gcs.drain(1.0)
        while [m for m in window if m.get_srcSystem() == 2] and time.monotonic() < deadline:
            window = gcs.drain(1.0)
        assert [m for m in window if m.get_srcSystem() == 1]
        assert not [m for m in window if m.get_srcSystem() == 2]
    rows = [json.loads(line) for line in truth.read_text().splitlines()]
    assert {r["sysid"] for r in rows} == {1, 2}
    crashed = [r for r in rows if r["sysid"] == 2 and r["crashed"]]
    assert crashed and crashed[0]["t"] == pytest.approx(4.0, abs=0.2)


def test_geofence_exclusion_breach_triggers_hold() -> None:
    with vehicle_and_gcs("--autopilot", "px4", "--speedup", "5") as (_, gcs, _):
        # a 40 m square exclusion zone centred 60 m north of home
        d_lat = 1 / 111_132.0
        d_lon = d_lat / 0.677
        corners = [(60 - 20, -20), (60 - 20, 20), (60 + 20, 20), (60 + 20, -20)]
        gcs.mav.mission_count_send(1, 1, 4, mav.MAV_MISSION_TYPE_FENCE)
        for _ in range(4):
            req = gcs.wait("MISSION_REQUEST_INT")
            n, e = corners[req.seq]
            gcs.mav.mission_item_int_send(
                1,
                1,
                req.seq,
                mav.MAV_FRAME_GLOBAL,
                mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
                0,
                1,
                4,
                0,
                0,
                0,
                round((LAT0 + n * d_lat) * 1e7),
                round((LON0 + e * d_lon) * 1e7),
                0,
                mav.MAV_MISSION_TYPE_FENCE,
            )
        assert gcs.wait("MISSION_ACK").type == mav.MAV_MISSION_ACCEPTED
        _fly_up(gcs)
        # fly north through the zone with a reposition
        target = round((LAT0 + 120 * d_lat) * 1e7)
        gcs.mav.command_int_send(
            1,
            1,
            mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            mav.MAV_CMD_DO_REPOSITION,
            0,
            0,
            -1,
            1,
            0,
            float("nan"),
            target,
            round(LON0 * 1e7),
            10,
        )
        gcs.wait("STATUSTEXT", 15.0, lambda m: "geofence" in m.text.lower())
        stopped = gcs.wait("GLOBAL_POSITION_INT", 10.0, lambda m: abs(m.vx) < 10)
        north = (stopped.lat / 1e7 - LAT0) / d_lat
        assert 35 < north < 60, north  # held at the zone's edge, never reached the target


def test_sigterm_and_sigint_exit_cleanly() -> None:
    for sig in (signal.SIGTERM, signal.SIGINT):
        port = free_udp_ports(2)
        proc = FakeVehicleProcess(["--connect", f"udp://127.0.0.1:{port}"], count=2)
        time.sleep(0.3)
        proc.proc.send_signal(sig)
        # wait for it (stop() would send a second SIGTERM, which may land once the loop has
        # given its handlers back during the interpreter's shutdown: -15 under load)
        out, err = proc.proc.communicate(timeout=10)
        rc = proc.proc.returncode
        assert rc == 0, err
        assert "stopped after" in out and "Traceback" not in err


def test_exit_with_stops_once_that_process_is_gone() -> None:
    """``--exit-with PID``: a simulator never outlives the orchestrator that started it."""
    parent = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    port = free_udp_ports(1)
    proc = FakeVehicleProcess(
        ["--connect", f"udp://127.0.0.1:{port}", "--exit-with", str(parent.pid)]
    )
    try:
        time.sleep(1.5)
        assert proc.proc.poll() is None  # runs while the process lives
        parent.kill()
        parent.wait()
        proc.proc.wait(timeout=5.0)  # then stops by itself within about a second
        assert proc.proc.returncode == 0
    finally:
        parent.kill()
        proc.stop()


def test_idle_exit_flies_on_after_the_orchestrator_is_gone_then_stops() -> None:
    """``--idle-exit S``: with the orchestrator gone the vehicle flies on (its mission is on
    board); once it has landed and no ground station talked for S wall s, it stops."""
    parent = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    with vehicle_and_gcs(
        "--autopilot", "px4", "--speedup", "5", "--exit-with", str(parent.pid),
        "--idle-exit", "1.0",
    ) as (proc, gcs, _port):  # fmt: skip
        _fly_up(gcs)
        parent.kill()
        parent.wait()
        time.sleep(2.5)  # airborne, nobody talking: it flies on
        assert proc.proc.poll() is None
        assert gcs.command(1, mav.MAV_CMD_NAV_LAND, *[float("nan")] * 7) == mav.MAV_RESULT_ACCEPTED
        gcs.wait("EXTENDED_SYS_STATE", 30.0,
                 lambda m: m.landed_state == mav.MAV_LANDED_STATE_ON_GROUND)  # fmt: skip
        for _ in range(20):  # a ground station talking keeps it going, landed
            gcs.heartbeat()
            time.sleep(0.1)
        assert proc.proc.poll() is None
        proc.proc.wait(timeout=10.0)  # quiet for a second, disarmed: it stops by itself
        assert proc.proc.returncode == 0


def test_quiet_until_gcs_sends_heartbeats_only_until_a_ground_station_is_heard() -> None:
    """``--quiet-until-gcs`` (as PX4 on a UDP link without a partner): no stream but the
    HEARTBEAT (one-off event messages aside) until a ground station has sent something, then
    the default streams."""
    with vehicle_and_gcs("--autopilot", "px4", "--speedup", "10", "--quiet-until-gcs") as (
        _proc,
        gcs,
        _port,
    ):
        heard = {m.get_type() for m in gcs.drain(1.0)}
        assert "HEARTBEAT" in heard and heard <= {"HEARTBEAT", "STATUSTEXT", "HOME_POSITION"}
        gcs.heartbeat()  # heard: the streams start
        gcs.wait("GLOBAL_POSITION_INT", 5.0)
        gcs.wait("SYS_STATUS", 5.0)


@pytest.mark.parametrize(
    ("flags", "expect"),
    [
        (["--count", "0"], "--count"),
        (["--connect", "tcp://1.2.3.4:5"], "udp://HOST:PORT"),
        (["--connect", "udp://127.0.0.1:99999"], "port"),
        (["--connect", "udp://127.0.0.1:14540", "--listen", "udp://0.0.0.0:14550"], "either"),
        (["--home", "47.3,8.5"], "LAT,LON,ALT"),
        (["--home", "147.3,8.5,400"], "latitude"),
        (["--speedup", "0"], "--speedup"),
        (["--loss", "1.5"], "--loss"),
        (["--crash", "7@10"], "sysid 7"),
        (["--cut", "1@10"], "SYSID@T+SECONDS"),
        (["--wind", "fast"], "--wind"),
        (["--autopilot", "inav"], "invalid choice"),
        (["--config", "/nonexistent/v.yaml"], "cannot read"),
        (["--count", "300", "--same-port"], "--same-port"),
    ],
)
def test_bad_flags_give_one_line_and_exit_2(flags: list[str], expect: str) -> None:
    run = subprocess.run(
        [sys.executable, "-m", "fakevehicle", *flags], capture_output=True, text=True, timeout=20
    )
    assert run.returncode == 2
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("fakevehicle: error: "), run.stderr
    assert expect in lines[0]


@pytest.mark.parametrize(
    ("text", "expect"),
    [
        ("vehicles:\n  1: {max_speed_mps: -3}\n", "vehicles.1.max_speed_mps"),
        ("defaults: {warp: 9}\n", "defaults.warp"),
        ("vehicles:\n  9: {scan_width_m: 30}\n", "system id 9"),
        ("defaults: [1, 2\n", "not valid YAML"),
    ],
)
def test_bad_vehicle_config_is_one_line(tmp_path: Path, text: str, expect: str) -> None:
    path = tmp_path / "vehicles.yaml"
    path.write_text(text)
    run = subprocess.run(
        [sys.executable, "-m", "fakevehicle", "--count", "2", "--config", str(path)],
        capture_output=True,
        text=True,
        timeout=20,
    )
    assert run.returncode == 2
    assert run.stderr.count("\n") == 1 and expect in run.stderr, run.stderr


def test_config_sets_per_vehicle_speed(tmp_path: Path) -> None:
    path = tmp_path / "vehicles.yaml"
    path.write_text("defaults: {max_speed_mps: 12}\nvehicles:\n  2: {max_speed_mps: 4}\n")
    with vehicle_and_gcs("--speedup", "5", "--config", str(path), count=2) as (_, gcs, _):
        for sysid in (1, 2):
            _fly_up(gcs, sysid, 5.0)
            gcs.command(sysid, mav.MAV_CMD_DO_CHANGE_SPEED, 1, 10.0, -1)
            # COMMAND_LONG DO_REPOSITION: param5/6 degrees, param7 metres AMSL (home is 488 m)
            gcs.command_long(
                sysid, mav.MAV_CMD_DO_REPOSITION, -1, 1, 0, float("nan"), LAT0 + 0.01, LON0, 493
            )
        fast = gcs.wait("VFR_HUD", 10.0, lambda m: m.get_srcSystem() == 1 and m.groundspeed > 9.5)
        slow = gcs.wait("VFR_HUD", 10.0, lambda m: m.get_srcSystem() == 2 and m.groundspeed > 3.5)
        assert fast.groundspeed <= 10.2 and slow.groundspeed <= 4.1
