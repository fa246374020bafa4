"""The orchestrator's MAVLink input fuzzed during a flight (issue 7): 100 000 hostile datagrams.

``mission fly --sim`` flies the heavy vehicle over 360 m x 260 m at 10x (about 30 wall s in the
air); from the preflight on, a socket on the same host sends fleetctl's vehicle port a seeded
stream of vehicle-side traffic, 5 000 datagrams a second: frames claiming the vehicle's own
system id (HEARTBEATs saying disarmed or in another mode, positions elsewhere,
mission progress, ACKs, low batteries) and strangers' ids, each sent as it is, with bits
flipped, truncated, as MAVLink 1, several to a datagram, and plain garbage. The links must take
none of it for the vehicle's (a fleet vehicle's id from another address while it is heard at
its own is dropped, ``link.other_source_dropped``), nor crash: the mission completes, covered
by ground truth, and the vehicle lands at home. (Beside two vehicles' traffic at 8x, 6 000 a
second was a flood on this 2-core machine: fleetctl fell behind its sockets and the vehicles' own
frames were lost with the rest, as on a jammed radio; arming timed out.)
"""

from __future__ import annotations

import json
import random
import socket
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from tests.fleetctl.test_fly_cli import (
    _fleet_of,
    _fly,
    _metres,
    _small_area,
    _truth_coverage,
    _truth_rows,
)

FUZZ_DATAGRAMS = 100_000
BURST = 500  # datagrams per burst, a burst every 0.1 s: 5 000 a second
BURST_EVERY_S = 0.1
FLEET_SYSIDS = (1,)  # --sim numbers the fleet's vehicles 1..N
HOME = (50.4501, 30.5234)


class GroundStationFuzzer:
    """Seeded hostile datagrams as vehicles send them: a pool of frames, sent as they are or
    mutated (each datagram drawn afresh: the pool keeps generation cheap)."""

    def __init__(self, seed: int, strangers: int = 20, frames_per_id: int = 120) -> None:
        self.rng = random.Random(seed)
        r = self.rng
        self.strangers = sorted(r.sample(range(3, 250), strangers))
        self.pool: list[bytes] = []
        for sysid in (*FLEET_SYSIDS, *self.strangers):
            enc = mav.MAVLink(None, srcSystem=sysid, srcComponent=1)
            for _ in range(frames_per_id):
                msg = self._message(enc)
                self.pool.append(bytes(msg.pack(enc)))
                if r.random() < 0.2:
                    self.pool.append(bytes(msg.pack(enc, force_mavlink1=True)))
        self.stats: dict[str, int] = {}

    def _message(self, enc: Any) -> Any:
        r = self.rng
        lat = int((HOME[0] + r.uniform(-0.05, 0.05)) * 1e7)
        lon = int((HOME[1] + r.uniform(-0.05, 0.05)) * 1e7)
        builders = (
            lambda: enc.heartbeat_encode(
                r.choice((2, 13, 6, r.randrange(40))), r.choice((12, 3, 8)),
                r.choice((0, 128, 129, 217, r.randrange(256))), r.randrange(2**32),
                r.randrange(9),
            ),
            lambda: enc.global_position_int_encode(
                r.randrange(2**32), lat, lon, r.randrange(-(2**31), 2**31),
                r.randrange(-(2**31), 2**31), *(r.randrange(-32768, 32768) for _ in range(3)),
                r.randrange(65536),
            ),
            lambda: enc.mission_current_encode(r.randrange(65536)),
            lambda: enc.mission_item_reached_encode(r.randrange(65536)),
            lambda: enc.command_ack_encode(
                r.choice((176, 400, 300, 511, 512, 20, 21, 224, r.randrange(65536))),
                r.randrange(10), r.randrange(256), r.randrange(2**31), 255, 0,
            ),
            lambda: enc.mission_ack_encode(255, 0, r.randrange(16), r.choice((0, 1, 2))),
            lambda: enc.mission_request_int_encode(255, 0, r.randrange(70), r.choice((0, 1))),
            lambda: enc.mission_count_encode(255, 0, r.randrange(70), r.choice((0, 1))),
            lambda: enc.statustext_encode(r.randrange(8), r.randbytes(40)),
            lambda: enc.sys_status_encode(
                *(r.randrange(2**32) for _ in range(3)), r.randrange(1000), r.randrange(20000),
                r.randrange(-1, 32767), r.randrange(-1, 101),
                *(r.randrange(65536) for _ in range(6)),
            ),
            lambda: enc.extended_sys_state_encode(r.randrange(5), r.randrange(5)),
            lambda: enc.home_position_encode(
                lat, lon, r.randrange(2**31), 0, 0, 0, [1, 0, 0, 0], 0, 0, 0
            ),
            lambda: enc.timesync_encode(r.randrange(2**62), r.randrange(2**62)),
            lambda: enc.param_value_encode(
                b"RTL_ALT", r.uniform(-1e6, 1e6), 9, 900, r.randrange(900)
            ),
        )  # fmt: skip
        return r.choice(builders)()

    def datagram(self) -> bytes:
        r = self.rng
        frame = r.choice(self.pool)
        roll = r.random()
        if roll < 0.35:
            kind, data = "as is", frame
        elif roll < 0.65:
            buf = bytearray(frame)
            for _ in range(r.randint(1, 3)):
                buf[r.randrange(len(buf))] ^= 1 << r.randrange(8)
            kind, data = "bit flips", bytes(buf)
        elif roll < 0.8:
            kind, data = "truncated", frame[: r.randrange(1, len(frame))]
        elif roll < 0.9:
            kind, data = "garbage", r.randbytes(r.randint(1, 280))
        else:
            kind, data = "several", b"".join(r.choice(self.pool) for _ in range(r.randint(2, 4)))
        self.stats[kind] = self.stats.get(kind, 0) + 1
        return data


def _fleetctl_ports(fleetctl_pid: int) -> list[int]:
    """The UDP ports fleetctl listens on for its simulated vehicles: those its fakevehicle
    processes (``--exit-with`` its pid) send to."""
    ports: list[int] = []
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            args = [a.decode() for a in (proc / "cmdline").read_bytes().split(b"\0") if a]
        except OSError:
            continue
        if "fakevehicle" not in args or "--exit-with" not in args:
            continue
        if args[args.index("--exit-with") + 1] != str(fleetctl_pid):
            continue
        base = int(args[args.index("--connect") + 1].rsplit(":", 1)[1])
        ports += range(base, base + int(args[args.index("--count") + 1]))
    return sorted(ports)


@pytest.mark.slow
def test_mission_completes_while_its_mavlink_input_is_fuzzed(tmp_path: Path) -> None:
    area = _small_area(tmp_path / "area.geojson", east_m=360.0, north_m=260.0)
    fleet = _fleet_of(tmp_path / "fleet.yaml", "uav5")
    fuzzer = GroundStationFuzzer(20261217)
    proc = _fly(tmp_path, "--json", area=area, fleet=fleet, speedup=10)
    assert proc.stdout is not None
    lines: list[str] = []
    preflight, report_seen = threading.Event(), threading.Event()

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.append(line)
            if line.startswith('{"event": "preflight"'):
                preflight.set()
            elif line.startswith('{"event": "report"'):
                report_seen.set()

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    sent = 0
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        assert preflight.wait(120), "no preflight"
        ports = _fleetctl_ports(proc.pid)
        assert len(ports) == 1, ports
        while sent < FUZZ_DATAGRAMS and not report_seen.is_set():
            started = time.monotonic()
            for _ in range(BURST):
                sock.sendto(fuzzer.datagram(), ("127.0.0.1", ports[0]))
                sent += 1
            time.sleep(max(0.0, BURST_EVERY_S - (time.monotonic() - started)))
        fuzzed_in_flight = not report_seen.is_set()
        proc.wait(timeout=300)
        reader.join(timeout=10)
    finally:
        sock.close()
        if proc.poll() is None:
            proc.kill()
    err = proc.stderr.read() if proc.stderr is not None else ""
    assert "Traceback" not in err
    assert sent >= FUZZ_DATAGRAMS and fuzzed_in_flight, (sent, "sent before the report")
    out = tmp_path / "out"
    report = json.loads((out / "report.json").read_text())
    assert report["status"] == "completed", err[-2000:]
    assert proc.returncode == 0
    assert [v["completed"] for v in report["vehicles"]] == [True]
    # fleetctl read the storm: the garbage and broken frames counted, the spoofed ones dropped
    link = report["link"]
    assert link["bad_datagrams"] > 20_000, link
    assert sorted(link["other_source_dropped"]) == ["uav5"], link
    assert all(n > 1_000 for n in link["other_source_dropped"].values()), link
    assert set(fuzzer.strangers) & set(link["unknown_systems"]), link
    assert not set(FLEET_SYSIDS) & set(link["unknown_systems"]), link
    assert report["coverage"] >= 0.95
    assert _truth_coverage(out, area, fleet) >= 0.95
    for sysid, rows in _truth_rows(out).items():
        first, last = rows[0], rows[-1]
        assert last["armed"] == "0" and float(last["alt"]) < 0.5, sysid
        start = _metres(float(first["lat"]), float(first["lon"]))
        assert abs(_metres(float(last["lat"]), float(last["lon"])) - start) < 10, sysid
