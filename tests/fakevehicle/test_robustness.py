"""Robustness of ``fakevehicle`` against hostile input (issue 3), over real UDP on 127.0.0.1.

Garbage datagrams, bad CRCs, truncated frames, unknown message ids, NaN or absurd setpoints and
out-of-range mission items must be ignored or refused with the right ACK, never crash the
process nor leave the vehicle in a stuck state. ``test_fuzz_then_fly`` sends 100 000 seeded
random and mutated datagrams to a running vehicle of each stack (from a raw socket, to the
vehicle's own UDP port learned from its first heartbeat) and then flies it; the other tests
check exact answers to single hostile messages.

Every vehicle here runs with ``--control`` so that the test can read the count of exceptions
its message handlers swallowed (``handler_errors`` of the ``status`` op): a handler that
raises has sent no answer, which is a bug even when the process survives.
"""

from __future__ import annotations

import contextlib
import math
import random
import socket
import struct
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from fakevehicle.autopilots import make_profile
from fakevehicle.autopilots.base import REAL32
from fakevehicle.faults import send_control
from tests.fakevehicle.conftest import FakeVehicleProcess, Gcs, free_udp_ports, vehicle_and_gcs

M = mavutil.mavlink
SYSID = 1
SPEEDUP = 20.0  # targeted tests
FUZZ_SPEEDUP = 4.0  # fuzzed vehicles: fewer physics steps, and less of the telemetry the fuzzed
# stream requests turn up to 50 Hz, per wall second: more CPU for the input
FAST_BOOT = ("--boot-s", "0.2", "--gps-lock-s", "0.4")
HOME_ALT_M = 488.0  # --home default: the (flat) ground is at this altitude AMSL
FUZZ_DATAGRAMS = 100_000
FUZZ_POOL = 25_000  # distinct datagrams made per stack (each sent about four times)
FUZZ_BURST = 100  # datagrams between two PING round trips (the vehicle's socket buffer holds ~250)
PING_MAGIC = 0x5EED_0000_0000

# ------------------------------------------------------------------------------------ helpers


@dataclass
class Sim:
    """One running fakevehicle with its GCS, raw hostile socket and control channel."""

    autopilot: str
    speedup: float
    proc: FakeVehicleProcess
    gcs: Gcs
    control_port: int
    addr: tuple[str, int]  # the vehicle's own UDP address (where its datagrams come from)
    raw: socket.socket

    def send_raw(self, data: bytes) -> None:
        self.raw.sendto(data, self.addr)

    def status(self) -> dict[str, Any]:
        return send_control("127.0.0.1", self.control_port, {"op": "status"})["vehicles"][0]

    def stderr_if_dead(self) -> str:
        if self.proc.proc.poll() is None:
            return ""
        assert self.proc.proc.stderr is not None
        return self.proc.proc.stderr.read()


@contextlib.contextmanager
def running(autopilot: str, *flags: str, speedup: float = SPEEDUP) -> Iterator[Sim]:
    """A vehicle of ``autopilot`` at ``speedup``; on exit: no traceback, no handler exception."""
    control_port = free_udp_ports(1)
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    raw.bind(("127.0.0.1", 0))
    args = ["--autopilot", autopilot, "--speedup", str(speedup), *FAST_BOOT]
    if autopilot == "ardupilot":
        args += ["--stream-rate", "4"]  # ArduCopter streams are off until a GCS asks
    args += ["--control", f"udp://127.0.0.1:{control_port}", *flags]
    try:
        with vehicle_and_gcs(*args) as (proc, gcs, _port):
            clients = sorted(gcs.link.clients)  # pymavlink udpin: who sent us datagrams
            assert len(clients) == 1, f"vehicle address not learned from its heartbeat: {clients}"
            sim = Sim(autopilot, speedup, proc, gcs, control_port, tuple(clients[0][:2]), raw)
            yield sim
            dead = sim.stderr_if_dead()
            assert not dead, f"fakevehicle died:\n{dead[-3000:]}"
            errors = sim.status()["handler_errors"]
            rc, _out, err = proc.stop()
            assert "Traceback" not in err, err[-3000:]
            assert rc == 0, f"exit code {rc}: {err[-2000:]}"
            assert errors == 0, f"{errors} message handler(s) raised (no answer was sent)"
    finally:
        raw.close()


def encoder(src_system: int = 255, src_component: int = 190) -> mav.MAVLink:
    enc = mav.MAVLink(None, srcSystem=src_system, srcComponent=src_component)
    return enc


def frame(msg: Any, enc: mav.MAVLink | None = None, mavlink1: bool = False) -> bytes:
    return bytes(msg.pack(enc or encoder(), force_mavlink1=mavlink1))


def wait_ack(sim: Sim, command: int, timeout_s: float = 3.0) -> int:
    ack = sim.gcs.wait(
        "COMMAND_ACK",
        timeout_s,
        lambda m: m.command == command and m.get_srcSystem() == SYSID,
    )
    return ack.result


def command(sim: Sim, cmd: int, *params: float, timeout_s: float = 3.0) -> int:
    time.sleep(0.02)  # keeps two identical commands apart on the wire
    return sim.gcs.command(SYSID, cmd, *params, timeout_s=timeout_s)


def command_int(
    sim: Sim, cmd: int, frame_: int, p: tuple[float, float, float, float], x: int, y: int, z: float
) -> int:
    sim.gcs.mav.command_int_send(SYSID, 1, frame_, cmd, 0, 0, *p, x, y, z)
    return wait_ack(sim, cmd)


def set_rate(sim: Sim, msg_id: int, hz: float) -> None:
    result = command(sim, M.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz)
    assert result == M.MAV_RESULT_ACCEPTED


def armed(hb: Any) -> bool:
    return bool(hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)


def heartbeat(sim: Sim, timeout_s: float = 3.0) -> Any:
    return sim.gcs.wait("HEARTBEAT", timeout_s, lambda m: m.get_srcSystem() == SYSID)


def position(sim: Sim, timeout_s: float = 3.0) -> Any:
    sim.gcs.drain(0.05)
    return sim.gcs.wait("GLOBAL_POSITION_INT", timeout_s, lambda m: m.get_srcSystem() == SYSID)


def wait_until(sim: Sim, what: str, timeout_s: float, done: Callable[[Any, Any], bool]) -> Any:
    """Wait for ``done(last_heartbeat, last_global_position)``; fail naming ``what``."""
    deadline = time.monotonic() + timeout_s
    hb = gpi = None
    while time.monotonic() < deadline:
        msg = sim.gcs.link.recv_match(
            type=["HEARTBEAT", "GLOBAL_POSITION_INT"], blocking=True, timeout=0.1
        )
        if msg is None or msg.get_srcSystem() != SYSID:
            continue
        if msg.get_type() == "HEARTBEAT":
            hb = msg
        else:
            gpi = msg
        if hb is not None and gpi is not None and done(hb, gpi):
            return gpi
    dead = sim.stderr_if_dead()
    state = (
        f"armed={armed(hb) if hb else None} mode={hb.custom_mode if hb else None} "
        f"alt={gpi.alt / 1000 if gpi else None} m AMSL"
    )
    pytest.fail(f"not {what} within {timeout_s} s ({state}){dead[-2000:]}")


def on_ground_disarmed(hb: Any, gpi: Any) -> bool:
    return not armed(hb) and abs(gpi.alt / 1000.0 - HOME_ALT_M) < 0.3


def set_mode(sim: Sim, *params: float) -> None:
    assert command(sim, M.MAV_CMD_DO_SET_MODE, *params) == M.MAV_RESULT_ACCEPTED


def hold_mode_params(autopilot: str) -> tuple[float, ...]:
    # PX4: AUTO (4) / LOITER (3); ArduCopter: GUIDED (4)
    return (1, 4, 3) if autopilot == "px4" else (1, 4)


def takeoff(sim: Sim, height_m: float) -> None:
    """Arm and take off to ``height_m`` above home (PX4: MIS_TAKEOFF_ALT via NaN param7)."""
    set_mode(sim, *hold_mode_params(sim.autopilot))
    assert command(sim, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    nan = math.nan
    p7 = nan if sim.autopilot == "px4" else height_m
    result = command(sim, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, nan, nan, nan, p7)
    assert result == M.MAV_RESULT_ACCEPTED
    wait_until(
        sim,
        f"at {height_m} m",
        10.0,
        lambda hb, gpi: armed(hb) and gpi.relative_alt >= (height_m - 0.4) * 1000,
    )


def land(sim: Sim, timeout_s: float = 10.0) -> None:
    assert command(sim, M.MAV_CMD_NAV_LAND) == M.MAV_RESULT_ACCEPTED
    wait_until(sim, "landed and disarmed", timeout_s, on_ground_disarmed)


def takeoff_height(autopilot: str) -> float:
    return 2.5 if autopilot == "px4" else 4.0  # PX4 MIS_TAKEOFF_ALT default


def param_defaults(autopilot: str) -> dict[str, tuple[float, int]]:
    """Every parameter's default as sent on the wire (PX4 ints bytewise) and its type."""
    profile = make_profile(autopilot)
    out = {}
    for name, d in profile.param_defs.items():
        value = float(SYSID) if name == profile.sysid_param else float(d.default)
        if autopilot == "px4" and d.type != REAL32:
            value = struct.unpack("<f", struct.pack("<i", int(value)))[0]
        out[name] = (value, d.type)
    return out


def restore_params(sim: Sim) -> None:
    """PARAM_SET every parameter back to its default and check each PARAM_VALUE echo."""
    defaults = param_defaults(sim.autopilot)
    for name, (value, ptype) in defaults.items():
        sim.gcs.mav.param_set_send(SYSID, 1, name.encode(), value, ptype)
    pending = dict(defaults)
    deadline = time.monotonic() + 5.0
    while pending and time.monotonic() < deadline:
        msg = sim.gcs.link.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.1)
        if msg is None or msg.param_id not in pending:
            continue
        want = pending[msg.param_id][0]
        if struct.pack("<f", msg.param_value) == struct.pack("<f", want):
            del pending[msg.param_id]
    assert not pending, f"parameters not restored: {sorted(pending)}"


# ------------------------------------------------------------------------------------- fuzzer

SPECIAL_FLOATS = (
    0.0,
    -0.0,
    1.0,
    -1.0,
    2.0,
    3.0,
    4.0,
    6.0,
    math.nan,
    math.inf,
    -math.inf,
    1e30,
    -1e30,
    3.4e38,
    -3.4e38,
    1e-40,
    21196.0,
    2989.0,
    47.3977,
    8.5456,
    488.0,
    500.0,
    65535.0,
    1e7,
)
KNOWN_COMMANDS = (
    M.MAV_CMD_COMPONENT_ARM_DISARM,
    M.MAV_CMD_NAV_TAKEOFF,
    M.MAV_CMD_NAV_LAND,
    M.MAV_CMD_NAV_RETURN_TO_LAUNCH,
    M.MAV_CMD_DO_SET_MODE,
    M.MAV_CMD_MISSION_START,
    M.MAV_CMD_DO_CHANGE_SPEED,
    M.MAV_CMD_DO_SET_HOME,
    M.MAV_CMD_DO_REPOSITION,
    M.MAV_CMD_DO_SET_MISSION_CURRENT,
    M.MAV_CMD_SET_MESSAGE_INTERVAL,
    M.MAV_CMD_GET_MESSAGE_INTERVAL,
    M.MAV_CMD_REQUEST_MESSAGE,
    M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
    M.MAV_CMD_GET_HOME_POSITION,
    M.MAV_CMD_NAV_LOITER_UNLIM,
    M.MAV_CMD_DO_PAUSE_CONTINUE,
    M.MAV_CMD_NAV_WAYPOINT,
    M.MAV_CMD_DO_SET_SERVO,
    M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN,
)
MISSION_COMMANDS = (
    M.MAV_CMD_NAV_WAYPOINT,
    M.MAV_CMD_NAV_TAKEOFF,
    M.MAV_CMD_NAV_LAND,
    M.MAV_CMD_NAV_RETURN_TO_LAUNCH,
    M.MAV_CMD_NAV_LOITER_TIME,
    M.MAV_CMD_NAV_LOITER_TURNS,
    M.MAV_CMD_NAV_DELAY,
    M.MAV_CMD_DO_JUMP,
    M.MAV_CMD_DO_CHANGE_SPEED,
    M.MAV_CMD_DO_SET_HOME,
    M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
    M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
    M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
    M.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION,
    M.MAV_CMD_NAV_RALLY_POINT,
)
FRAMES = (0, 3, 5, 6, 10, 11, 2, 1, 7, 8, 9, 12, 20, 21, 200, 255)
PX4_PARAMS = tuple(make_profile("px4").param_defs)
ARDUPILOT_PARAMS = tuple(make_profile("ardupilot").param_defs)


class Fuzzer:
    """Seeded stream of hostile datagrams for the vehicle with system id ``SYSID``."""

    def __init__(self, seed: int, param_names: tuple[str, ...]) -> None:
        self.rng = random.Random(seed)
        self.param_names = param_names
        self.enc = encoder(250, 190)
        self.signer = encoder(250, 190)
        self.signer.signing.secret_key = bytes(self.rng.randrange(256) for _ in range(32))
        self.signer.signing.sign_outgoing = True
        self.signer.signing.link_id = 1
        self.messages: list[Callable[[], Any]] = [
            self.command_long,
            self.command_long,
            self.command_long,
            self.command_int,
            self.command_int,
            self.setpoint_local,
            self.setpoint_local,
            self.setpoint_global,
            self.mission_count,
            self.mission_item_int,
            self.mission_item,
            self.mission_misc,
            self.param_set,
            self.param_read,
            self.heartbeat,
            self.set_mode,
            self.streams,
            self.misc,
        ]
        self.stats: dict[str, int] = {}

    # random values
    def f(self) -> float:
        r = self.rng
        roll = r.random()
        if roll < 0.6:
            return r.choice(SPECIAL_FLOATS)
        if roll < 0.9:
            return r.uniform(-1000.0, 1000.0)
        return r.uniform(-3.4e38, 3.4e38)

    def i(self, bits: int, signed: bool = False) -> int:
        r = self.rng
        lo, hi = (-(2 ** (bits - 1)), 2 ** (bits - 1) - 1) if signed else (0, 2**bits - 1)
        roll = r.random()
        if roll < 0.3:
            return r.choice([lo, hi, 0, 1, max(lo, -1), min(hi, 2)])
        if roll < 0.6:
            return min(max(r.randint(-5, 300), lo), hi)
        return r.randint(lo, hi)

    def target(self) -> int:
        roll = self.rng.random()
        return SYSID if roll < 0.65 else 0 if roll < 0.9 else self.i(8)

    def comp(self) -> int:
        return self.rng.choice((1, 1, 0, 1, self.i(8)))

    def lat(self) -> int:
        r = self.rng
        roll = r.random()
        if roll < 0.5:
            return int(47.397742e7) + r.randint(-100_000, 100_000)
        return self.i(32, signed=True)

    def lon(self) -> int:
        r = self.rng
        if r.random() < 0.5:
            return int(8.545594e7) + r.randint(-100_000, 100_000)
        return self.i(32, signed=True)

    # messages (pymavlink message objects)
    def command_long(self) -> Any:
        r = self.rng
        cmd = r.choice(KNOWN_COMMANDS) if r.random() < 0.85 else self.i(16)
        p = [self.f() for _ in range(7)]
        if cmd == M.MAV_CMD_DO_SET_MODE and r.random() < 0.5:
            p[0], p[1], p[2] = 1.0, float(r.randint(0, 17)), float(r.randint(0, 7))
        return self.enc.command_long_encode(
            self.target(), self.comp(), cmd, r.choice((0, 0, 1, self.i(8))), *p
        )

    def command_int(self) -> Any:
        r = self.rng
        cmd = r.choice(KNOWN_COMMANDS) if r.random() < 0.85 else self.i(16)
        return self.enc.command_int_encode(
            self.target(),
            self.comp(),
            r.choice(FRAMES),
            cmd,
            self.i(8),
            self.i(8),
            *(self.f() for _ in range(4)),
            self.lat(),
            self.lon(),
            self.f(),
        )

    def type_mask(self) -> int:
        r = self.rng
        return r.choice((0, 0b111111111000, 0b110111000111, 0b100111111000, self.i(16)))

    def setpoint_local(self) -> Any:
        r = self.rng
        return self.enc.set_position_target_local_ned_encode(
            self.i(32),
            self.target(),
            self.comp(),
            r.choice((1, 7, 8, 9, 12, 0, 6, self.i(8))),
            self.type_mask(),
            *(self.f() for _ in range(11)),
        )

    def setpoint_global(self) -> Any:
        r = self.rng
        return self.enc.set_position_target_global_int_encode(
            self.i(32),
            self.target(),
            self.comp(),
            r.choice(FRAMES),
            self.type_mask(),
            self.lat(),
            self.lon(),
            *(self.f() for _ in range(9)),
        )

    def mission_type(self) -> int:
        return self.rng.choice((0, 0, 1, 2, 255, self.i(8)))

    def mission_count(self) -> Any:
        r = self.rng
        count = r.choice((0, 1, 2, 3, 5, 65535, self.i(16)))
        return self.enc.mission_count_encode(self.target(), self.comp(), count, self.mission_type())

    def mission_item_args(self) -> tuple[Any, ...]:
        r = self.rng
        return (
            self.target(),
            self.comp(),
            r.choice((0, 1, 2, 3, 4, self.i(16))),
            r.choice(FRAMES),
            r.choice(MISSION_COMMANDS) if r.random() < 0.85 else self.i(16),
            self.i(8),
            self.i(8),
            *(self.f() for _ in range(4)),
        )

    def mission_item_int(self) -> Any:
        return self.enc.mission_item_int_encode(
            *self.mission_item_args(), self.lat(), self.lon(), self.f(), self.mission_type()
        )

    def mission_item(self) -> Any:
        return self.enc.mission_item_encode(
            *self.mission_item_args(), self.f(), self.f(), self.f(), self.mission_type()
        )

    def mission_misc(self) -> Any:
        r = self.rng
        t, c, mt = self.target(), self.comp(), self.mission_type()
        seq = r.choice((0, 1, 2, 65535, self.i(16)))
        kind = r.randrange(6)
        if kind == 0:
            return self.enc.mission_request_list_encode(t, c, mt)
        if kind == 1:
            return self.enc.mission_request_int_encode(t, c, seq, mt)
        if kind == 2:
            return self.enc.mission_request_encode(t, c, seq, mt)
        if kind == 3:
            return self.enc.mission_clear_all_encode(t, c, mt)
        if kind == 4:
            return self.enc.mission_set_current_encode(t, c, seq)
        return self.enc.mission_ack_encode(t, c, self.i(8), mt)

    def param_name(self) -> bytes:
        r = self.rng
        roll = r.random()
        if roll < 0.5:
            return r.choice(self.param_names).encode()
        if roll < 0.75:
            return r.randbytes(r.randint(0, 16))
        return bytes(r.randrange(32, 127) for _ in range(16))

    def param_set(self) -> Any:
        return self.enc.param_set_encode(
            self.target(), self.comp(), self.param_name(), self.f(), self.i(8)
        )

    def param_read(self) -> Any:
        r = self.rng
        if r.random() < 0.1:
            return self.enc.param_request_list_encode(self.target(), self.comp())
        index = r.choice((-1, -1, 0, 5, 200, 32767, -32768, self.i(16, signed=True)))
        return self.enc.param_request_read_encode(
            self.target(), self.comp(), self.param_name(), index
        )

    def heartbeat(self) -> Any:
        r = self.rng
        return self.enc.heartbeat_encode(
            r.choice((M.MAV_TYPE_GCS, M.MAV_TYPE_QUADROTOR, self.i(8))),
            self.i(8),
            self.i(8),
            self.i(32),
            self.i(8),
            r.choice((3, self.i(8))),
        )

    def set_mode(self) -> Any:
        r = self.rng
        custom = r.choice((self.i(32), r.randint(0, 21), (4 << 16) | (r.randint(0, 7) << 24)))
        return self.enc.set_mode_encode(self.target(), r.choice((1, 0, self.i(8))), custom)

    def streams(self) -> Any:
        return self.enc.request_data_stream_encode(
            self.target(), self.comp(), self.i(8), self.i(16), self.i(8)
        )

    def misc(self) -> Any:
        r = self.rng
        kind = r.randrange(5)
        if kind == 0:
            return self.enc.ping_encode(self.i(64), self.i(32), r.choice((0, self.i(8))), 0)
        if kind == 1:
            return self.enc.timesync_encode(r.choice((0, self.i(64, True))), self.i(64, True))
        if kind == 2:
            return self.enc.statustext_encode(self.i(8), r.randbytes(50))
        if kind == 3:
            return self.enc.manual_control_encode(
                self.target(), *(self.i(16, True) for _ in range(4)), self.i(16)
            )
        return self.enc.rc_channels_override_encode(
            self.target(), self.comp(), *(self.i(16) for _ in range(8))
        )

    # frames
    def valid_frame(self, mavlink1: bool = False, signed: bool = False) -> bytes:
        r = self.rng
        enc = self.signer if signed else self.enc
        enc.srcSystem = r.choice((250, 255, self.i(8)))
        enc.srcComponent = r.choice((190, 1, self.i(8)))
        while True:
            make = r.choice(self.messages)
            msg = make()
            name = msg.get_type()
            try:
                data = bytes(msg.pack(enc, force_mavlink1=mavlink1))
            except Exception:  # a v2-only message asked for as MAVLink 1
                if not mavlink1:
                    raise
                continue
            self.stats[name] = self.stats.get(name, 0) + 1
            return data

    def unknown_id_frame(self) -> bytes:
        r = self.rng
        while True:
            msgid = r.choice((r.randrange(256, 2**24), r.randrange(0, 256)))
            if msgid not in mav.mavlink_map:
                break
        payload = r.randbytes(r.randint(0, 255))
        header = bytes([len(payload), 0, 0, r.randrange(256), 250, 190]) + msgid.to_bytes(
            3, "little"
        )
        crc = mav.x25crc(header + payload)
        crc.accumulate(bytes([r.randrange(256)]))
        return b"\xfd" + header + payload + struct.pack("<H", crc.crc)

    def mutate(self, data: bytes) -> bytes:
        r = self.rng
        b = bytearray(data)
        kind = r.randrange(8)
        if kind == 0:  # bit flips
            for _ in range(r.randint(1, 8)):
                k = r.randrange(len(b))
                b[k] ^= 1 << r.randrange(8)
        elif kind == 1:  # truncated
            b = b[: r.randrange(len(b))]
        elif kind == 2:  # bad CRC
            b[-1 - r.randrange(2)] ^= r.randint(1, 255)
        elif kind == 3:  # wrong length byte
            b[1] = r.randrange(256)
        elif kind == 4:  # inserted bytes
            k = r.randrange(len(b) + 1)
            b[k:k] = r.randbytes(r.randint(1, 20))
        elif kind == 5:  # deleted bytes
            k = r.randrange(len(b))
            del b[k : k + r.randint(1, 10)]
        elif kind == 6:  # flags / msg id bytes
            k = r.choice((2, 3, 7, 8, 9)) if len(b) > 10 else 0
            b[k] = r.randrange(256)
        else:  # extra bytes after the frame (trailing garbage)
            b += r.randbytes(r.randint(1, 40))
        return bytes(b)

    def datagram(self) -> bytes:
        r = self.rng
        roll = r.random()
        if roll < 0.08:
            kind, data = "random", r.randbytes(r.randint(0, 300))
        elif roll < 0.12:
            start = r.choice((b"\xfd", b"\xfe"))
            kind, data = "random", start + r.randbytes(r.randint(0, 280))
        elif roll < 0.50:
            kind, data = "valid", self.valid_frame()
        elif roll < 0.78:
            kind, data = "mutated", self.mutate(self.valid_frame(mavlink1=r.random() < 0.2))
        elif roll < 0.84:
            kind, data = "unknown_id", self.unknown_id_frame()
        elif roll < 0.89:
            kind, data = "signed", self.valid_frame(signed=True)
            if r.random() < 0.3:
                data = self.mutate(data)
        elif roll < 0.94:
            kind, data = "mavlink1", self.valid_frame(mavlink1=True)
        else:
            parts = []
            for _ in range(r.randint(2, 5)):
                part = self.valid_frame()
                roll2 = r.random()
                if roll2 < 0.3:
                    part = self.mutate(part)
                elif roll2 < 0.4:
                    part = r.randbytes(r.randint(1, 30))
                parts.append(part)
            kind, data = "multi", b"".join(parts)
        self.stats[kind] = self.stats.get(kind, 0) + 1
        return data


def _ping_reply(datagram: bytes, stamp: int) -> bool:
    """Whether a vehicle datagram is a MAVLink 2 PING answering ``stamp``. Read from the raw
    frame (header byte 7..9: message id 4; payload: time_usec first), so that the telemetry the
    fuzzed stream requests turned up is skipped without decoding it."""
    return (
        len(datagram) >= 18
        and datagram[0] == 0xFD
        and datagram[7:10] == b"\x04\x00\x00"
        and int.from_bytes(datagram[10:18], "little") == stamp
    )


def ping_barrier(sim: Sim, k: int, sender: mav.MAVLink) -> None:
    """PING the vehicle through the fuzzed socket; its answer proves it handled what came before."""
    stamp = PING_MAGIC + k
    data = frame(sender.ping_encode(stamp, k & 0xFFFFFFFF, 0, 0), sender)
    sock = sim.gcs.link.port
    try:
        for _attempt in range(20):  # a loaded machine (CI) can leave the vehicle seconds behind
            sim.send_raw(data)
            deadline = time.monotonic() + 1.0
            while (left := deadline - time.monotonic()) > 0:
                sock.settimeout(min(left, 0.1))
                try:
                    datagram = sock.recv(65536)
                except (TimeoutError, BlockingIOError):
                    continue
                if _ping_reply(datagram, stamp):
                    return
            if sim.proc.proc.poll() is not None:
                break
    finally:
        sock.setblocking(False)  # as pymavlink keeps it
    dead = sim.stderr_if_dead()
    pytest.fail(f"{sim.autopilot} stopped answering PING after {k * FUZZ_BURST} datagrams\n{dead}")


FAST_DESCENT = {"px4": ("MPC_Z_VEL_MAX_DN", 25.0), "ardupilot": ("LAND_SPEED_HIGH", 2500.0)}
FUZZ_PHYSICS = "defaults:\n  descent_rate_mps: 30\n"  # lets the recovery land from far up quickly


def recover(sim: Sim) -> None:
    """Bring a fuzzed vehicle back into a known state: defaults, no plans, on the ground."""
    gcs = sim.gcs
    gcs.heartbeat()
    gcs.drain(0.1)
    set_rate(sim, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 5.0)
    restore_params(sim)
    assert command(sim, M.MAV_CMD_DO_CHANGE_SPEED, 1, -2) == M.MAV_RESULT_ACCEPTED
    hb = heartbeat(sim)
    gpi = position(sim)
    height = gpi.alt / 1000.0 - HOME_ALT_M
    if armed(hb) or abs(height) > 0.3:
        # fuzzed arming and takeoffs are legitimate: land at a fast descent rate
        name, value = FAST_DESCENT[sim.autopilot]
        gcs.mav.param_set_send(SYSID, 1, name.encode(), value, REAL32)
        gcs.wait("PARAM_VALUE", 3.0, lambda m: m.param_id == name)
        assert command(sim, M.MAV_CMD_NAV_LAND) == M.MAV_RESULT_ACCEPTED
        timeout = (max(height, 0.0) / 10.0 + 10.0) / sim.speedup + 5.0
        wait_until(sim, f"landed and disarmed from {height:.0f} m", timeout, on_ground_disarmed)
        restore_params(sim)
    # MISSION_CLEAR_ALL of every plan type (fence and rally too)
    gcs.mav.mission_clear_all_send(SYSID, 1, M.MAV_MISSION_TYPE_ALL)
    ack = gcs.wait("MISSION_ACK", 3.0, lambda m: m.get_srcSystem() == SYSID)
    assert ack.type == M.MAV_MISSION_ACCEPTED


# --------------------------------------------------------------------------------------- tests


def check_heartbeat_rate(sim: Sim) -> None:
    """Heartbeats continue at 1 Hz simulated (``speedup`` per wall second)."""
    sim.gcs.catch_up()
    t0 = time.monotonic()
    beats = 0
    while time.monotonic() - t0 < 1.0:
        msg = sim.gcs.link.recv_match(type="HEARTBEAT", blocking=True, timeout=0.1)
        if msg is not None and msg.get_srcSystem() == SYSID:
            beats += 1
    expected = 1.0 * sim.speedup
    assert 0.6 * expected <= beats <= 1.5 * expected, f"{sim.autopilot}: {beats} heartbeats in 1 s"


def _pooled(fuzzer: Fuzzer, rng: random.Random) -> Callable[[], bytes]:
    """Datagrams drawn from FUZZ_POOL of ``fuzzer``'s, half of them with one bit flipped."""
    pool = [fuzzer.datagram() for _ in range(FUZZ_POOL)]

    def draw() -> bytes:
        data = rng.choice(pool)
        if data and rng.random() < 0.5:
            flipped = bytearray(data)
            flipped[rng.randrange(len(flipped))] ^= 1 << rng.randrange(8)
            return bytes(flipped)
        return data

    return draw


@pytest.mark.slow
def test_fuzz_then_fly(tmp_path: Any) -> None:
    """100 000 random and mutated datagrams to each stack, then: alive, heartbeats, it flies.

    The PX4 and the ArduPilot vehicle (two processes) are fuzzed at the same time, burst by
    burst, each burst followed by a PING round trip through the same socket. Each fuzzer
    makes FUZZ_POOL distinct datagrams, sent in random order about four times each, half of
    the repeats with a fresh bit flip (making each one anew took a third of the test's CPU).
    """
    config = tmp_path / "vehicles.yaml"
    config.write_text(FUZZ_PHYSICS)
    flags = ("--config", str(config))
    with contextlib.ExitStack() as stack:
        sims = [
            stack.enter_context(running(ap, *flags, speedup=FUZZ_SPEEDUP))
            for ap in ("px4", "ardupilot")
        ]
        fuzzers = [
            Fuzzer(20261212, PX4_PARAMS),
            Fuzzer(20261213, ARDUPILOT_PARAMS),
        ]
        for sim in sims:
            position(sim, 5.0)  # GPS lock before the storm, so that fuzzed commands can act
        pinger = encoder(251, 190)
        sources = [_pooled(fuzzer, random.Random(n)) for n, fuzzer in enumerate(fuzzers)]
        sent = [0, 0]
        k = 0
        while min(sent) < FUZZ_DATAGRAMS:
            k += 1
            for n, (sim, source) in enumerate(zip(sims, sources, strict=True)):
                for _ in range(FUZZ_BURST):
                    sim.send_raw(source())
                sent[n] += FUZZ_BURST
            for sim in sims:
                ping_barrier(sim, k, pinger)
        assert min(sent) >= 100_000
        for sim, fuzzer in zip(sims, fuzzers, strict=True):
            assert sim.proc.proc.poll() is None, sim.stderr_if_dead()
            status = sim.status()
            errors, last = status["handler_errors"], status["last_handler_error"]
            assert errors == 0, f"{sim.autopilot}: {errors} message handler(s) raised: {last}"
            assert fuzzer.stats["valid"] > 7_500 and fuzzer.stats["mutated"] > 5_000
        for sim in sims:
            check_heartbeat_rate(sim)
            recover(sim)
            takeoff(sim, takeoff_height(sim.autopilot))
            land(sim)


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_garbage_truncated_bad_crc_then_valid(autopilot: str) -> None:
    """Each hostile datagram is dropped on its own; the valid one after it is answered."""
    with running(autopilot) as sim:
        enc = encoder()
        arm = frame(
            enc.command_long_encode(
                SYSID, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 21196, 0, 0, 0, 0, 0
            ),
            enc,
        )
        hostile = [
            b"",
            b"\xfd",
            b"\xfe\x09",
            bytes(range(256)),
            arm[: len(arm) // 2],  # truncated
            arm[:-1],  # one byte short
            arm[:-2] + bytes([arm[-2] ^ 0xFF, arm[-1]]),  # bad CRC
            b"\xfd\xff" + bytes(300),  # length beyond the datagram
            frame(
                enc.command_long_encode(
                    SYSID, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 2989, 0, 0, 0, 0, 0
                ),
                enc,
                mavlink1=True,
            )[:-3],
        ]
        for n, data in enumerate(hostile):
            sim.send_raw(data)
            probe = enc.command_long_encode(
                SYSID,
                1,
                M.MAV_CMD_REQUEST_MESSAGE,
                0,
                M.MAVLINK_MSG_ID_SYSTEM_TIME,
                n,
                0,
                0,
                0,
                0,
                0,
            )
            sim.send_raw(frame(probe, enc))
            assert wait_ack(sim, M.MAV_CMD_REQUEST_MESSAGE) == M.MAV_RESULT_ACCEPTED, n
        # none of the broken ARM frames armed the vehicle
        assert not armed(heartbeat(sim))


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_unknown_message_ids_and_commands(autopilot: str) -> None:
    """Unknown message ids are ignored; unknown commands get UNSUPPORTED (LONG and INT)."""
    with running(autopilot) as sim:
        fuzzer = Fuzzer(seed=7, param_names=())
        for _ in range(50):
            sim.send_raw(fuzzer.unknown_id_frame())
        for cmd in (31999, 65000, 1):
            assert command(sim, cmd, 1, 2, 3) == M.MAV_RESULT_UNSUPPORTED, cmd
            result = command_int(sim, cmd, M.MAV_FRAME_GLOBAL_INT, (0, 0, 0, 0), 0, 0, 0)
            assert result == M.MAV_RESULT_UNSUPPORTED, cmd
        # a signed frame (the vehicle has no key: accepted like any other) is answered too
        signer = encoder()
        signer.signing.secret_key = bytes(range(32))
        signer.signing.sign_outgoing = True
        msg = signer.command_long_encode(SYSID, 1, 31998, 0, 0, 0, 0, 0, 0, 0, 0)
        sim.send_raw(frame(msg, signer))
        assert wait_ack(sim, 31998) == M.MAV_RESULT_UNSUPPORTED


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_nan_and_absurd_command_parameters(autopilot: str) -> None:
    """NaN/inf/absurd parameters on the ground: refused, one ACK each, nothing changes."""
    nan, inf = math.nan, math.inf
    with running(autopilot) as sim:
        position(sim, 5.0)
        denied = M.MAV_RESULT_DENIED
        cases = [
            (M.MAV_CMD_SET_MESSAGE_INTERVAL, (nan, 1000), {denied}),
            (M.MAV_CMD_SET_MESSAGE_INTERVAL, (inf, 1000), {denied}),
            (M.MAV_CMD_SET_MESSAGE_INTERVAL, (33, nan), {denied}),
            (M.MAV_CMD_GET_MESSAGE_INTERVAL, (nan,), {denied}),
            (M.MAV_CMD_REQUEST_MESSAGE, (inf,), {denied}),
            (M.MAV_CMD_DO_CHANGE_SPEED, (1, nan), {denied}),
            (M.MAV_CMD_DO_SET_HOME, (0, 0, 0, 0, 95.0, 8.5, 500.0), {denied}),
            (M.MAV_CMD_DO_SET_HOME, (0, 0, 0, 0, nan, 8.5, 500.0), {denied}),
            (M.MAV_CMD_DO_SET_HOME, (0, 0, 0, 0, 47.39, 8.54, 1e30), {denied}),
            (M.MAV_CMD_DO_SET_HOME, (0, 0, 0, 0, 47.39, 8.54, -1e7), {denied}),
            (M.MAV_CMD_DO_SET_MISSION_CURRENT, (nan,), {denied}),
            (M.MAV_CMD_DO_SET_MISSION_CURRENT, (1e30,), {denied}),
        ]
        arm_nan = M.MAV_RESULT_DENIED if autopilot == "px4" else M.MAV_RESULT_UNSUPPORTED
        cases.append((M.MAV_CMD_COMPONENT_ARM_DISARM, (nan,), {arm_nan}))
        cases.append((M.MAV_CMD_COMPONENT_ARM_DISARM, (inf, 21196), {arm_nan}))
        for cmd, params, allowed in cases:
            result = command(sim, cmd, *params)
            assert result in allowed, (cmd, params, result)
        hb = heartbeat(sim)
        assert not armed(hb)
        # home did not move: HOME_POSITION (sent before the ACK) still at the ground
        sim.gcs.command_long(SYSID, M.MAV_CMD_GET_HOME_POSITION)
        home = sim.gcs.wait("HOME_POSITION", 3.0)
        assert wait_ack(sim, M.MAV_CMD_GET_HOME_POSITION) == M.MAV_RESULT_ACCEPTED
        assert abs(home.altitude / 1000.0 - HOME_ALT_M) < 0.5
        assert abs(home.latitude / 1e7 - 47.397742) < 1e-5
        # the vehicle still answers and reports sane telemetry
        gpi = position(sim)
        assert abs(gpi.alt / 1000.0 - HOME_ALT_M) < 0.3


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_absurd_reposition_in_flight_is_refused(autopilot: str) -> None:
    """DO_REPOSITION to an impossible place is DENIED and the vehicle keeps its position."""
    with running(autopilot) as sim:
        position(sim, 5.0)
        height = takeoff_height(autopilot)
        takeoff(sim, height)
        before = position(sim)
        gi = M.MAV_FRAME_GLOBAL_INT
        cases = [
            (95.0, 8.54, 500.0),  # latitude out of range
            (47.39, 200.0, 500.0),  # longitude out of range
            (47.39, 8.54, 1e30),  # absurd altitude
        ]
        for lat, lon, alt in cases:
            x, y = int(lat * 1e7), int(lon * 1e7)
            result = command_int(sim, M.MAV_CMD_DO_REPOSITION, gi, (-1, 0, 0, math.nan), x, y, alt)
            assert result == M.MAV_RESULT_DENIED, (lat, lon, alt, result)
            if autopilot == "px4":
                result = command(sim, M.MAV_CMD_DO_REPOSITION, -1, 0, 0, math.nan, lat, lon, alt)
                assert result == M.MAV_RESULT_DENIED, (lat, lon, alt, result)
        time.sleep(0.5)
        after = position(sim)
        assert abs(after.lat - before.lat) < 100 and abs(after.lon - before.lon) < 150
        assert abs(after.alt - before.alt) < 1000
        land(sim)


def _offboard_ready(sim: Sim) -> Callable[[], None]:
    """PX4: a valid hold setpoint stream and OFFBOARD; ArduPilot: GUIDED (already in it)."""
    lpos = sim.gcs.wait("LOCAL_POSITION_NED", 3.0)
    hold = (lpos.x, lpos.y, lpos.z)
    mask = 0b110111111000  # position only

    def send_hold() -> None:
        sim.gcs.mav.set_position_target_local_ned_send(
            0, SYSID, 1, M.MAV_FRAME_LOCAL_NED, mask, *hold, 0, 0, 0, 0, 0, 0, 0, 0
        )

    if sim.autopilot == "px4":
        for _ in range(5):
            send_hold()
            time.sleep(0.05)
        set_mode(sim, 1, 6)  # OFFBOARD
    else:
        send_hold()
    return send_hold


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_nan_and_absurd_setpoints_are_ignored(autopilot: str) -> None:
    """In OFFBOARD / GUIDED, NaN and absurd setpoints are dropped: the vehicle stays put."""
    nan, inf = math.nan, math.inf
    with running(autopilot) as sim:
        position(sim, 5.0)
        height = takeoff_height(autopilot)
        takeoff(sim, height)
        time.sleep(0.3)
        _offboard_ready(sim)
        before = position(sim)
        pos_only, vel_only = 0b110111111000, 0b110111000111
        local = [
            (M.MAV_FRAME_LOCAL_NED, pos_only, (nan, 0, -5), (0, 0, 0)),
            (M.MAV_FRAME_LOCAL_NED, pos_only, (0, inf, -5), (0, 0, 0)),
            (M.MAV_FRAME_LOCAL_NED, pos_only, (1e30, 0, -5), (0, 0, 0)),
            (M.MAV_FRAME_LOCAL_NED, pos_only, (0, 0, -3e38), (0, 0, 0)),
            (M.MAV_FRAME_LOCAL_OFFSET_NED, pos_only, (5e6, 5e6, 0), (0, 0, 0)),
            (M.MAV_FRAME_BODY_NED, vel_only, (0, 0, 0), (nan, 0, 0)),
            (M.MAV_FRAME_LOCAL_NED, vel_only, (0, 0, 0), (1e4, 0, 0)),
            (M.MAV_FRAME_LOCAL_NED, vel_only, (0, 0, 0), (0, -inf, 0)),
            (M.MAV_FRAME_LOCAL_NED, 0, (nan, nan, nan), (nan, nan, nan)),
        ]
        globals_ = [
            (int(95e7), int(8.5e7), 500.0),
            (int(47.39e7), int(-181e7), 500.0),
            (int(47.39e7), int(8.54e7), nan),
            (int(47.39e7), int(8.54e7), -inf),
            (int(47.39e7), int(8.54e7), 3e38),
        ]
        deadline = time.monotonic() + 0.8  # PX4 COM_OF_LOSS_T is 1 s wall
        while time.monotonic() < deadline:
            for frame_, mask, p, v in local:
                sim.gcs.mav.set_position_target_local_ned_send(
                    0, SYSID, 1, frame_, mask, *p, *v, 0, 0, 0, 0, 0
                )
            for lat, lon, alt in globals_:
                sim.gcs.mav.set_position_target_global_int_send(
                    0,
                    SYSID,
                    1,
                    M.MAV_FRAME_GLOBAL_INT,
                    pos_only,
                    lat,
                    lon,
                    alt,
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                )
            time.sleep(0.05)
        after = position(sim)
        assert abs(after.lat - before.lat) < 100 and abs(after.lon - before.lon) < 150, (
            before,
            after,
        )
        assert abs(after.alt - before.alt) < 1000, (before.alt, after.alt)
        assert abs(after.vx) < 50 and abs(after.vy) < 50 and abs(after.vz) < 50
        land(sim)


def _upload_first(sim: Sim, count: int, mission_type: int = 0) -> int:
    """Start an upload of ``count`` items; the seq of the first item the vehicle asks for."""
    sim.gcs.mav.mission_count_send(SYSID, 1, count, mission_type)
    req_type = "MISSION_REQUEST_INT" if sim.autopilot == "px4" else "MISSION_REQUEST"
    return sim.gcs.wait(req_type, 3.0, lambda m: m.mission_type == mission_type).seq


def _upload_to(sim: Sim, good: int, count: int, mission_type: int = 0) -> None:
    """Upload valid items 0..good-1 of a ``count``-item plan (waypoints near home)."""
    assert _upload_first(sim, count, mission_type) == 0
    req_type = "MISSION_REQUEST_INT" if sim.autopilot == "px4" else "MISSION_REQUEST"
    for seq in range(good):
        sim.gcs.mav.mission_item_int_send(
            SYSID,
            1,
            seq,
            M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            M.MAV_CMD_NAV_WAYPOINT,
            0,
            1,
            0,
            0,
            0,
            math.nan,
            int(47.3978e7),
            int(8.5456e7),
            10.0,
            mission_type,
        )
        if seq + 1 < count:
            sim.gcs.wait(req_type, 3.0, lambda m, s=seq: m.seq == s + 1)


def _mission_ack(sim: Sim, timeout_s: float = 3.0) -> int:
    return sim.gcs.wait("MISSION_ACK", timeout_s, lambda m: m.get_srcSystem() == SYSID).type


def _stored_count(sim: Sim, mission_type: int = 0) -> int:
    time.sleep(0.05)
    sim.gcs.mav.mission_request_list_send(SYSID, 1, mission_type)
    return sim.gcs.wait("MISSION_COUNT", 3.0, lambda m: m.mission_type == mission_type).count


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_out_of_range_mission_items_are_refused(autopilot: str) -> None:
    """Each bad item gets its MISSION_ACK error and the stored mission is left unchanged."""
    wp, gri = M.MAV_CMD_NAV_WAYPOINT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    lat, lon = int(47.3978e7), int(8.5456e7)
    cases = [
        ("lat", dict(x=int(90.5e7)), M.MAV_MISSION_INVALID_PARAM5_X),
        ("-lat", dict(x=-(2**31)), M.MAV_MISSION_INVALID_PARAM5_X),
        ("lon", dict(y=int(181e7)), M.MAV_MISSION_INVALID_PARAM6_Y),
        ("-lon", dict(y=-(2**31)), M.MAV_MISSION_INVALID_PARAM6_Y),
        ("alt nan", dict(z=math.nan), M.MAV_MISSION_INVALID_PARAM7),
        ("alt", dict(z=3e38), M.MAV_MISSION_INVALID_PARAM7),
        ("param1 inf", dict(p1=math.inf), M.MAV_MISSION_INVALID_PARAM1),
        ("param4 -inf", dict(p4=-math.inf), M.MAV_MISSION_INVALID_PARAM4),
        ("command", dict(command=45678), M.MAV_MISSION_UNSUPPORTED),
        ("frame", dict(frame=77), M.MAV_MISSION_UNSUPPORTED_FRAME),
    ]
    with running(autopilot) as sim:
        position(sim, 5.0)
        baseline = _stored_count(sim)
        first = 1 if autopilot == "ardupilot" else 0  # ArduPilot's seq 0 is home (replaced)
        for name, override, expected in cases:
            time.sleep(0.05)
            _upload_to(sim, first, first + 2)
            item = dict(x=lat, y=lon, z=10.0, p1=0.0, p4=0.0, command=wp, frame=gri)
            item.update(override)
            sim.gcs.mav.mission_item_int_send(
                SYSID,
                1,
                first,
                item["frame"],
                item["command"],
                0,
                1,
                item["p1"],
                0,
                0,
                item["p4"],
                item["x"],
                item["y"],
                item["z"],
                0,
            )
            assert _mission_ack(sim) == expected, name
            if autopilot == "ardupilot":  # it keeps asking until the upload times out: end it
                sim.gcs.mav.mission_count_send(SYSID, 1, 0, 0)
                assert _mission_ack(sim) == M.MAV_MISSION_ACCEPTED
                baseline = _stored_count(sim)
            assert _stored_count(sim) == baseline, name
        # float MISSION_ITEM with NaN / absurd coordinates
        for x, y, expected in (
            (math.nan, 8.5, M.MAV_MISSION_INVALID_PARAM5_X),
            (47.3, math.inf, M.MAV_MISSION_INVALID_PARAM6_Y),
            (1e30, 8.5, M.MAV_MISSION_INVALID_PARAM5_X),
        ):
            time.sleep(0.05)
            _upload_to(sim, first, first + 1)
            sim.gcs.mav.mission_item_send(
                SYSID,
                1,
                first,
                M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                wp,
                0,
                1,
                0,
                0,
                0,
                0,
                x,
                y,
                10.0,
                0,
            )
            assert _mission_ack(sim) == expected, (x, y)
            if autopilot == "ardupilot":
                sim.gcs.mav.mission_count_send(SYSID, 1, 0, 0)
                assert _mission_ack(sim) == M.MAV_MISSION_ACCEPTED
        # a plan type that does not exist, and more items than the vehicle can store
        sim.gcs.mav.mission_count_send(SYSID, 1, 3, 77)
        assert _mission_ack(sim) == M.MAV_MISSION_UNSUPPORTED
        sim.gcs.mav.mission_count_send(SYSID, 1, 65535, 0)
        assert _mission_ack(sim) == M.MAV_MISSION_NO_SPACE
        # and a good upload still works afterwards
        time.sleep(0.05)
        _upload_to(sim, first + 2, first + 2)
        assert _mission_ack(sim) == M.MAV_MISSION_ACCEPTED
        assert _stored_count(sim) == first + 2


def test_ardupilot_out_of_sequence_item_is_invalid_sequence() -> None:
    """ArduPilot answers an item ahead of the one it asked for with INVALID_SEQUENCE."""
    with running("ardupilot") as sim:
        position(sim, 5.0)
        assert _upload_first(sim, 4) == 0
        sim.gcs.mav.mission_item_int_send(
            SYSID,
            1,
            2,
            M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            M.MAV_CMD_NAV_WAYPOINT,
            0,
            1,
            0,
            0,
            0,
            0,
            int(47.3978e7),
            int(8.5456e7),
            10.0,
            0,
        )
        assert _mission_ack(sim) == M.MAV_MISSION_INVALID_SEQUENCE
        # the vehicle still wants item 0 and the upload can be completed
        sim.gcs.wait("MISSION_REQUEST", 3.0, lambda m: m.seq == 0)
        sim.gcs.mav.mission_count_send(SYSID, 1, 0, 0)
        assert _mission_ack(sim) == M.MAV_MISSION_ACCEPTED


def test_px4_out_of_sequence_item_is_ignored() -> None:
    """PX4 ignores an item ahead of the one it asked for and asks again."""
    with running("px4") as sim:
        position(sim, 5.0)
        assert _upload_first(sim, 4) == 0
        sim.gcs.mav.mission_item_int_send(
            SYSID,
            1,
            3,
            M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            M.MAV_CMD_NAV_WAYPOINT,
            0,
            1,
            0,
            0,
            0,
            0,
            int(47.3978e7),
            int(8.5456e7),
            10.0,
            0,
        )
        sim.gcs.wait("MISSION_REQUEST_INT", 3.0, lambda m: m.seq == 0)
        acks = [m for m in sim.gcs.drain(0.3) if m.get_type() == "MISSION_ACK"]
        assert not acks


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_fence_polygon_with_missing_vertices_is_answered(autopilot: str) -> None:
    """A fence polygon announcing more vertices than uploaded gets a MISSION_ACK, not silence."""
    with running(autopilot) as sim:
        position(sim, 5.0)
        fence = M.MAV_MISSION_TYPE_FENCE
        assert _upload_first(sim, 1, fence) == 0
        sim.gcs.mav.mission_item_int_send(
            SYSID,
            1,
            0,
            M.MAV_FRAME_GLOBAL_INT,
            M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
            0,
            1,
            4,
            0,
            0,
            0,
            int(47.3978e7),
            int(8.5456e7),
            0.0,
            fence,
        )
        result = _mission_ack(sim)
        assert result != M.MAV_MISSION_ACCEPTED, "a 1-vertex polygon is not a fence"
        assert _stored_count(sim, fence) == 0


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_force_disarm_in_the_air_falls(autopilot: str) -> None:
    """A forced disarm in flight stops the motors: the vehicle falls to the ground."""
    with running(autopilot) as sim:
        position(sim, 5.0)
        height = takeoff_height(autopilot)
        takeoff(sim, height)
        magic = 21196 if autopilot == "px4" else 2989
        assert command(sim, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, magic) == M.MAV_RESULT_ACCEPTED
        wait_until(sim, "on the ground after a forced disarm", 3.0, on_ground_disarmed)


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_hostile_param_messages(autopilot: str) -> None:
    """Unknown or garbled names get no reply; NaN values keep the old value; reads still work."""
    with running(autopilot) as sim:
        name = "MIS_TAKEOFF_ALT" if autopilot == "px4" else "WPNAV_SPEED"
        defaults = param_defaults(autopilot)
        for pid in (b"NO_SUCH_PARAM", b"\xff\xfe\x80garbage", b"", b"\x00" * 16):
            sim.gcs.mav.param_set_send(SYSID, 1, pid, 1.0, REAL32)
            sim.gcs.mav.param_request_read_send(SYSID, 1, pid, -1)
        sim.gcs.mav.param_request_read_send(SYSID, 1, b"", 32767)
        sim.gcs.mav.param_request_read_send(SYSID, 1, b"", -32768)
        for value in (math.nan, math.inf, -math.inf):
            sim.gcs.mav.param_set_send(SYSID, 1, name.encode(), value, REAL32)
            echo = sim.gcs.wait("PARAM_VALUE", 3.0, lambda m: m.param_id == name)
            assert echo.param_value == defaults[name][0], value
        sim.gcs.mav.param_request_read_send(SYSID, 1, name.encode(), -1)
        echo = sim.gcs.wait("PARAM_VALUE", 3.0, lambda m: m.param_id == name)
        assert echo.param_value == defaults[name][0]
        others = [m for m in sim.gcs.drain(0.3) if m.get_type() == "PARAM_VALUE"]
        assert all(m.param_id == name for m in others), [m.param_id for m in others]


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_lands_after_home_set_below_the_ground(autopilot: str) -> None:
    """DO_SET_HOME with an altitude off the ground (here 0 m AMSL) must not stop the landing.

    The land detector must use the ground, not home: otherwise the vehicle sits on the ground
    armed forever (home below) or "lands" and disarms in mid-air (home above).
    """
    with running(autopilot) as sim:
        position(sim, 5.0)
        takeoff(sim, takeoff_height(autopilot))
        result = command(sim, M.MAV_CMD_DO_SET_HOME, 0, 0, 0, 0, 47.397742, 8.545594, 0.0)
        assert result == M.MAV_RESULT_ACCEPTED
        land(sim, timeout_s=6.0)


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_negative_speed_parameters_do_not_run_away(autopilot: str) -> None:
    """A negative descent-speed parameter must not make a hovering vehicle climb away."""
    with running(autopilot) as sim:
        position(sim, 5.0)
        height = takeoff_height(autopilot)
        takeoff(sim, height)
        name, value = (
            ("MPC_Z_VEL_MAX_DN", -5.0) if autopilot == "px4" else ("WPNAV_SPEED_DN", -500.0)
        )
        sim.gcs.mav.param_set_send(SYSID, 1, name.encode(), value, REAL32)
        sim.gcs.wait("PARAM_VALUE", 3.0, lambda m: m.param_id == name)
        assert command(sim, M.MAV_CMD_NAV_LAND) == M.MAV_RESULT_ACCEPTED
        time.sleep(1.0)
        gpi = position(sim)
        assert gpi.alt / 1000.0 - HOME_ALT_M < height + 1.0, gpi.alt / 1000.0 - HOME_ALT_M
