"""``fakevehicle --signing-key``: MAVLink 2 signing as the MAVLink guide specifies it.

A signing vehicle obeys its signed ground station; an attacker's socket that sends DISARM
unsigned, as MAVLink 1, with the wrong key, or replayed (a genuine frame sent again, or one
with a timestamp from before the stream's last) is ignored: the vehicle, by the simulator's
own state, keeps flying. Forged frames cannot lock the genuine station out.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from fakevehicle.signing import sign_outgoing
from tests.fakevehicle.test_robustness import (
    SYSID,
    M,
    armed,
    encoder,
    frame,
    heartbeat,
    land,
    running,
    takeoff,
    takeoff_height,
)

GCS_LINK_ID = 7


def _disarm() -> mav.MAVLink_command_long_message:
    # param2 21196: force, as a GCS disarms in the air
    return mav.MAVLink_command_long_message(
        SYSID, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0
    )


def _signed(msg: mav.MAVLink_message, key: bytes, timestamp: int | None = None) -> bytes:
    """``msg`` as the ground station (255/190, link GCS_LINK_ID) signs it with ``key``."""
    enc = encoder()
    sign_outgoing(enc, key, GCS_LINK_ID)
    if timestamp is not None:
        enc.signing.timestamp = timestamp
    return frame(msg, enc)


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_a_signing_vehicle_ignores_unsigned_wrongly_signed_and_replayed_commands(
    tmp_path: Path, autopilot: str
) -> None:
    key = os.urandom(32)
    key_file = tmp_path / "fleet.key"
    key_file.write_text(key.hex() + "\n")
    with running(autopilot, "--signing-key", str(key_file)) as sim:
        gcs = sim.gcs
        gcs.link.setup_signing(key, sign_outgoing=True, link_id=GCS_LINK_ID)
        gcs.drain(0.2)
        assert heartbeat(sim)._signed  # what the vehicle sends is signed with the key
        takeoff(sim, takeoff_height(autopilot))  # the signed ground station is obeyed
        assert sim.status()["armed"]

        # a genuine signed frame, once: accepted; the same bytes again: a replay
        request = mav.MAVLink_command_long_message(
            SYSID, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
            0, 0, 0, 0, 0, 0,
        )  # fmt: skip
        genuine_ts = gcs.mav.signing.timestamp + 1000
        genuine = _signed(request, key, genuine_ts)
        sim.send_raw(genuine)
        gcs.wait("AUTOPILOT_VERSION", 3.0, lambda m: m.get_srcSystem() == SYSID)
        before = sim.status()["signing"]

        sim.send_raw(genuine)  # replayed as captured
        sim.send_raw(frame(_disarm()))  # unsigned MAVLink 2
        sim.send_raw(frame(_disarm(), mavlink1=True))  # MAVLink 1
        # the wrong key, on the ground station's stream with a timestamp far ahead: were that
        # timestamp taken before the signature was checked, the genuine station would be
        # locked out (its land below would be dropped as a replay)
        sim.send_raw(_signed(_disarm(), os.urandom(32), gcs.mav.signing.timestamp + 10**9))
        # the right key, but a timestamp from before what the stream last carried (the
        # genuine frame's: the station's own clock has moved on since, and a timestamp taken
        # from it now could be newer than anything the stream carried, i.e. valid)
        sim.send_raw(_signed(_disarm(), key, genuine_ts - 500))
        time.sleep(1.0)

        after = sim.status()
        assert after["armed"] and not after["crashed"], after  # ground truth: still flying
        assert after["alt"] > 488.0 + takeoff_height(autopilot) - 0.5, after
        counted = after["signing"]
        assert counted["replayed"] - before["replayed"] == 2, (before, counted)
        assert counted["unsigned"] - before["unsigned"] == 2, (before, counted)
        assert counted["bad_signature"] - before["bad_signature"] == 1, (before, counted)
        gcs.drain(0.2)
        assert armed(heartbeat(sim))
        land(sim)  # and the signed ground station still is obeyed


def test_a_vehicle_without_a_key_takes_signed_and_unsigned_frames() -> None:
    with running("px4") as sim:
        assert sim.status()["signing"] is None
        assert not heartbeat(sim)._signed


@pytest.mark.parametrize(
    ("content", "reason"),
    [
        (None, "cannot read it"),
        (b"0123", "expected a 32-byte key"),
        (b"zz" * 32, "expected a 32-byte key"),
    ],
)
def test_a_bad_key_file_is_one_line_and_exit_2(
    tmp_path: Path, content: bytes | None, reason: str
) -> None:
    path = tmp_path / "fleet.key"
    if content is not None:
        path.write_bytes(content)
    proc = subprocess.run(
        [sys.executable, "-m", "fakevehicle", "--signing-key", str(path), "--duration", "1"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr
    assert f"--signing-key {path}: {reason}" in proc.stderr


def test_a_malformed_signing_store_is_one_line_and_exit_2(tmp_path: Path) -> None:
    store = tmp_path / "keys.txt"
    store.write_text("1 not-a-key\n")
    proc = subprocess.run(
        [sys.executable, "-m", "fakevehicle", "--signing-store", str(store), "--duration", "1"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr
    assert f"--signing-store {store}: line 1 is not 'SYSID HEXKEY'" in proc.stderr
