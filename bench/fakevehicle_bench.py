"""fakevehicle benchmark: CPU per simulated vehicle, achieved telemetry rates, speedup (issue 3).

Run from the repository root (after ``pip install -e .``):

    .venv/bin/python bench/fakevehicle_bench.py            # all cases (about 2 minutes)
    .venv/bin/python bench/fakevehicle_bench.py --quick    # shorter windows, no 500-vehicle case

Every case starts a real ``python -m fakevehicle --count N --connect udp://127.0.0.1:BASE``
process (PX4 profile, default telemetry rates, vehicle i sends to BASE+i). The bench binds one
UDP socket per vehicle port and receives everything with one epoll loop; it reads only the
MAVLink 2 header of each datagram (byte 0 = 0xFD, byte 4 = sequence, bytes 7..9 = msgid,
24 bit little-endian) plus ``time_boot_ms`` of ATTITUDE and SYSTEM_TIME from the payload, and
decodes with pymavlink only the few message types its ground-station role needs (mission
protocol, COMMAND_ACK, MISSION_ITEM_REACHED). The bench sends a GCS HEARTBEAT to every
vehicle once per wall second, as a ground station would. On a machine with two or more CPUs
the fake is pinned to the first allowed CPU and the bench to the second, so the fake has one
core to itself and the bench's receiving cannot steal it; the fake also runs in a session of
its own whose scheduler group gets nice −10 (``--no-priority`` leaves it at 0), so other
users' processes on its CPU take little from it (with autogroup scheduling a process nice
value alone does not count across sessions), and it gets SIGTERM if the bench dies.

Cases:
- ``idle N`` (N = 1, 10, 100, 500): vehicles booted, GPS locked, disarmed on the ground,
  streaming their default telemetry at 1×;
- ``fly 100``: 100 vehicles each given a looping mission (4 waypoints of a 40 m square at 20 m
  plus DO_JUMP back to the first, repeat forever), armed and switched to AUTO/MISSION; the
  window starts 2 s after all of them are airborne, so they climb to 20 m and fly (and
  announce reached waypoints) throughout; the mean ground speed in GLOBAL_POSITION_INT over the
  window shows it;
- ``mission 5 @20×``: 5 vehicles at ``--speedup 20`` each get a 30-waypoint lawnmower (15 lanes
  of 80 m, 20 m apart, 20 m above home; MISSION_COUNT → MISSION_REQUEST_INT → MISSION_ITEM_INT
  frame 6 → MISSION_ACK), are armed (COMPONENT_ARM_DISARM) and started with DO_SET_MODE 1/4/4
  (AUTO/MISSION; PX4 takes off by itself); the bench collects MISSION_ITEM_REACHED until every
  vehicle reached its last item, and cross-checks with ``--truth-log``; its measurement
  window runs from the start command until the last vehicle's last item.

Definitions (per case, over a measurement window after warm-up; rates in messages per second):
- fake CPU = Δ(utime + stime) of the fake process (``/proc/PID/stat``) / window wall seconds,
  i.e. the fraction of one core (1.0 = a whole core); CPU per vehicle = fake CPU / N, in % of a
  core; bench CPU = the same for this process (``getrusage``); cpu0 other = busy fraction of the
  fake's CPU (``/proc/stat``, softirq included) minus fake CPU, i.e. other load and kernel
  packet work on its core (which the priority lets run only while the fake sleeps); wait =
  the fraction of the window the fake was runnable but waiting for its CPU
  (``/proc/PID/schedstat``), the direct measure of interference;
- configured rate of a message type = the PX4 profile's ``default_rates_hz`` (plus HEARTBEAT at
  1 Hz), in simulated Hz; at speedup s the expected wall rate is s times that;
- achieved rate of a stream of one vehicle = (datagrams − 1) / (last − first arrival) in the
  window when its arrivals span the window (this avoids the ±1-message quantisation of
  count / window for 0.5 and 1 Hz streams), else count / window seconds (a late or stalled
  stream); per type = mean over vehicles; rate ratio = achieved / expected wall rate;
  "worst stream" = the smallest ratio over the configured types; "min vehicle" = the smallest
  per-vehicle ratio of all configured messages together (catches a starved vehicle);
  messages of other types (STATUSTEXT, MISSION_ITEM_REACHED, acks, …) count in "other/s";
- sequence gaps = datagrams missing by the per-vehicle MAVLink sequence number (mod 256), and
  kernel drops = the ``drops`` column of ``/proc/net/udp`` for the bench's sockets (receive
  buffer overflow on the bench side);
- burst = the most datagrams that arrived in one 50 ms bin over the mean per 50 ms bin (1 for
  an even flow; large when many vehicles' streams fall due in the same loop tick);
- ATTITUDE gap p99 / max = percentiles of the difference of consecutive ATTITUDE
  ``time_boot_ms`` of a vehicle, in simulated ms (nominal 66.7 ms at 15 Hz; the fake's loop
  ticks every 20 ms wall, so 60/80 ms alternate when it keeps up; a loop that falls behind
  stretches them);
- sim clock rate = Δ SYSTEM_TIME.time_boot_ms / Δ wall time between a vehicle's first and last
  SYSTEM_TIME in the window (median over vehicles); the fake derives simulated time from the
  monotonic wall clock, so this is the speedup by construction — whether the simulation keeps
  up shows in the stream ratios and ATTITUDE gaps, not here;
- keeps real time = every configured stream at ≥ 95 % of its rate (mean over vehicles), the
  slowest vehicle at ≥ 90 %, no sequence gaps or kernel drops, ATTITUDE gap p99 < 2× nominal
  (fewer than 1 % of the samples late by a whole interval) and fake CPU ≤ 0.95 of a core; a
  case whose "wait" exceeds 0.05 is flagged as disturbed;
- mean ground speed = mean of √(vx² + vy²) over every GLOBAL_POSITION_INT in the window;
- marginal CPU per vehicle = Δ fake CPU / Δ N between two idle cases (the fixed cost of the
  process and its loop removed);
- mission: reached = the distinct MISSION_ITEM_REACHED seqs per vehicle, complete when they
  are exactly 0..N−1 in increasing order (repeats counted separately: PX4 re-sends the last
  reached seq at 1 Hz, up to 10 times); achieved speedup = Δ time_boot_ms (latest
  ATTITUDE/SYSTEM_TIME stamp of the vehicle) from the start command to its last reached item
  / wall seconds in between (median over vehicles); sim/nominal = that
  simulated duration over the nominal one (path length from the start through every waypoint
  at the 5 m/s cruise speed + climb at 3 m/s; below 1 because a waypoint counts as reached
  10 m before it, above 1 from acceleration and corner braking) — a plausibility check that
  the vehicles fly at simulated, not wall, speed; truth check = every waypoint lies within
  the acceptance radius (10 m) + 1 m of the vehicle's ground-truth track (``--truth-log``),
  and the truth rows' median spacing in simulated s.

Targets (issue 3): 100 vehicles in one process at default telemetry rates in real time on one
core (checked idle and flying); 5 vehicles at 20× speedup with no missed mission items (and an
achieved speedup ≥ 19). The bench prints the tables, PASS/FAIL per target and ends with ONE
JSON line holding every figure.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import ctypes
import itertools
import json
import math
import os
import random
import resource
import select
import signal
import socket
import statistics
import struct
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

os.environ.setdefault("MAVLINK20", "1")

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav
from rich import box
from rich.console import Console
from rich.table import Table

from fakevehicle.autopilots.px4 import Px4Profile
from fakevehicle.geodesy import LocalFrame
from fakevehicle.services.heartbeat import HEARTBEAT_INTERVAL_S
from fakevehicle.sim import SPACING_M, sysid_of

HOME = (47.397742, 8.545594, 488.0)  # the CLI default --home
CLK_TCK = os.sysconf("SC_CLK_TCK")
CONFIGURED_HZ: dict[int, float] = {
    mav.MAVLINK_MSG_ID_HEARTBEAT: 1.0 / HEARTBEAT_INTERVAL_S,
    **Px4Profile.default_rates_hz,
}
MSG_NAMES = {mid: mav.mavlink_map[mid].msgname for mid in CONFIGURED_HZ}
ID_ATTITUDE = mav.MAVLINK_MSG_ID_ATTITUDE
ID_SYSTEM_TIME = mav.MAVLINK_MSG_ID_SYSTEM_TIME
ID_HOME = mav.MAVLINK_MSG_ID_HOME_POSITION
ID_EXT_STATE = mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE
ID_GPI = mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
ID_REACHED = mav.MAVLINK_MSG_ID_MISSION_ITEM_REACHED
ATT_NOMINAL_MS = 1000.0 / Px4Profile.default_rates_hz[ID_ATTITUDE]
CRUISE_MPS = 5.0  # PX4 MPC_XY_CRUISE default
CLIMB_MPS = 3.0  # PX4 MPC_Z_VEL_MAX_UP default
ACCEPT_M = 10.0  # PX4 NAV_ACC_RAD default
PR_SET_PDEATHSIG = 1
BIN_S = 0.05  # arrival bins for the burstiness figure
FAKE_NICE = -10  # the fake's session nice value (see raise_priority)
DISTURBED_WAIT = 0.05  # runnable-but-waiting fraction of the fake above which a case is flagged
DECODE_IDS = {
    mav.MAVLINK_MSG_ID_MISSION_REQUEST_INT,
    mav.MAVLINK_MSG_ID_MISSION_REQUEST,
    mav.MAVLINK_MSG_ID_MISSION_ACK,
    mav.MAVLINK_MSG_ID_COMMAND_ACK,
    ID_REACHED,
}


# ------------------------------------------------------------------------------- CPUs


class Setup(NamedTuple):
    """Where and how the fake and the bench run."""

    fake_cpu: int | None  # None: not pinned (fewer than two CPUs)
    bench_cpu: int | None
    nice: int  # nice value for the fake's session (0: leave it)


def cpu_plan(nice: int) -> Setup:
    """The first allowed CPU for the fake, the second for the bench."""
    cpus = sorted(os.sched_getaffinity(0))
    if len(cpus) < 2:
        return Setup(None, None, nice)
    return Setup(cpus[0], cpus[1], nice)


def proc_cpu_s(pid: int) -> float:
    """utime + stime of process ``pid`` in seconds."""
    with open(f"/proc/{pid}/stat", encoding="ascii") as f:
        rest = f.read().rsplit(")", 1)[1].split()
    return (int(rest[11]) + int(rest[12])) / CLK_TCK


def self_cpu_s() -> float:
    ru = resource.getrusage(resource.RUSAGE_SELF)
    return ru.ru_utime + ru.ru_stime


def proc_wait_s(pid: int) -> float:
    """Seconds process ``pid`` was runnable but waiting for a CPU (/proc/PID/schedstat)."""
    try:
        with open(f"/proc/{pid}/schedstat", encoding="ascii") as f:
            return int(f.read().split()[1]) / 1e9
    except (OSError, IndexError, ValueError):
        return math.nan


class Snapshot(NamedTuple):
    fake_cpu_s: float
    fake_wait_s: float
    bench_cpu_s: float
    cpu_busy_s: float
    cpu_total_s: float


def snapshot(pid: int, setup: Setup) -> Snapshot:
    busy, total = cpu_busy_s(setup.fake_cpu)
    return Snapshot(proc_cpu_s(pid), proc_wait_s(pid), self_cpu_s(), busy, total)


def cpu_busy_s(cpu: int | None) -> tuple[float, float]:
    """(busy, total) jiffies-as-seconds of one CPU from /proc/stat (all CPUs if None)."""
    name = "cpu" if cpu is None else f"cpu{cpu}"
    with open("/proc/stat", encoding="ascii") as f:
        for line in f:
            parts = line.split()
            if parts[0] == name:
                vals = [int(x) for x in parts[1:]]
                idle = vals[3] + (vals[4] if len(vals) > 4 else 0)
                total = sum(vals[:8])
                return (total - idle) / CLK_TCK, total / CLK_TCK
    return 0.0, 0.0


def udp_drops(ports: set[int]) -> int:
    """Receive-buffer drops of the sockets bound to ``ports`` on 127.0.0.1 (/proc/net/udp)."""
    total = 0
    with open("/proc/net/udp", encoding="ascii") as f:
        next(f)
        for line in f:
            parts = line.split()
            port = int(parts[1].split(":")[1], 16)
            if port in ports:
                total += int(parts[-1])
    return total


# ------------------------------------------------------------------------------- fake process


def raise_priority(pid: int, nice: int) -> str:
    """Give the fake priority on its CPU over other users' processes (not over the bench).

    With autogroup scheduling (``/proc/sys/kernel/sched_autogroup_enabled``) the nice value of a
    process only counts within its session, so the fake runs in a session of its own and the
    nice value goes on that session's group; the process nice value is set as well. Needs the
    right to lower nice values (root or CAP_SYS_NICE); without it the fake runs at the default.
    """
    done = []
    with contextlib.suppress(OSError):
        Path(f"/proc/{pid}/autogroup").write_text(str(nice), encoding="ascii")
        done.append("autogroup")
    with contextlib.suppress(OSError):
        os.setpriority(os.PRIO_PROCESS, pid, nice)
        done.append("process")
    return f"nice {nice} ({' + '.join(done)})" if done else "default (not permitted)"


class FakeProcess:
    """A ``fakevehicle`` process (optionally pinned to one CPU) and its ready lines."""

    def __init__(
        self, args: list[str], count: int, cpu: int | None, timeout_s: float, nice: int = 0
    ) -> None:
        def pin() -> None:
            if cpu is not None:
                os.sched_setaffinity(0, {cpu})
            with contextlib.suppress(Exception):  # die with the bench (own session: no ^C)
                ctypes.CDLL(None).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)

        self.proc = subprocess.Popen(
            [sys.executable, "-m", "fakevehicle", "--count", str(count), *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            preexec_fn=pin,  # affinity + prctl only; the bench has no other threads yet
            start_new_session=True,  # its own scheduler autogroup, see raise_priority()
        )
        self.pid = self.proc.pid
        self.priority = raise_priority(self.pid, nice) if nice else "default"
        self.ready = 0
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        t0 = time.monotonic()
        while self.ready < count:
            if self.proc.poll() is not None or time.monotonic() - t0 > timeout_s:
                err = self.stop()[2]
                raise RuntimeError(f"fakevehicle did not become ready: {err.strip()[-500:]}")
            time.sleep(0.02)
        self.startup_s = time.monotonic() - t0

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line.rstrip())
            if " ready on " in line:
                self.ready += 1

    def stop(self) -> tuple[int, str, str]:
        if self.proc.poll() is None:
            self.proc.terminate()
        try:
            self.proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self._reader.join(timeout=2)
        err = self.proc.stderr.read() if self.proc.stderr else ""
        return self.proc.returncode, "\n".join(self.lines), err


# ------------------------------------------------------------------------------- receiver


@dataclass
class Window:
    """Counters of one measurement window."""

    n: int
    t0: float = 0.0
    t1: float = 0.0
    counts: list[dict[int, int]] = field(default_factory=list)
    first: list[dict[int, float]] = field(default_factory=list)
    last: list[dict[int, float]] = field(default_factory=list)
    att_gaps_ms: list[int] = field(default_factory=list)
    systime_first: list[tuple[float, int] | None] = field(default_factory=list)
    systime_last: list[tuple[float, int] | None] = field(default_factory=list)
    seq_lost: int = 0
    bad: int = 0
    bins: dict[int, int] = field(default_factory=dict)  # datagrams per BIN_S of arrival
    speed_sum: float = 0.0  # GLOBAL_POSITION_INT ground speeds, m/s
    speed_n: int = 0

    def __post_init__(self) -> None:
        self.counts = [{} for _ in range(self.n)]
        self.first = [{} for _ in range(self.n)]
        self.last = [{} for _ in range(self.n)]
        self.systime_first = [None] * self.n
        self.systime_last = [None] * self.n


class FleetLink:
    """One UDP socket per vehicle port, an epoll receive loop and a tiny ground station."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.socks: list[socket.socket] = []
        self.base = self._bind_all(n)
        self.ports = {self.base + i for i in range(n)}
        self.ep = select.epoll()
        self.fd_index: dict[int, int] = {}
        for i, s in enumerate(self.socks):
            self.fd_index[s.fileno()] = i
            self.ep.register(s.fileno(), select.EPOLLIN)
        self.peer: list[tuple[str, int] | None] = [None] * n
        self.last_seq = [-1] * n
        self.last_att_ms = [-1] * n
        self.boot_ms = [0] * n  # latest ATTITUDE / SYSTEM_TIME stamp per vehicle
        self.landed = [0] * n  # EXTENDED_SYS_STATE.landed_state
        self.seen_home = [False] * n
        self.total = 0
        self.window: Window | None = None
        self.handlers: dict[int, Callable[[int, Any], None]] = {}
        self.gcs = mav.MAVLink(None, srcSystem=255, srcComponent=mav.MAV_COMP_ID_MISSIONPLANNER)
        self.decoder = mav.MAVLink(None)
        self._next_hb = 0.0

    @staticmethod
    def _bind(base: int, n: int) -> list[socket.socket]:
        socks: list[socket.socket] = []
        try:
            for i in range(n):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
                s.bind(("127.0.0.1", base + i))
                s.setblocking(False)
        except OSError:
            for s in socks:
                s.close()
            raise
        return socks

    def _bind_all(self, n: int) -> int:
        rng = random.Random()
        for _ in range(100):
            base = rng.randrange(20000, 60000 - n)
            try:
                self.socks = self._bind(base, n)
            except OSError:
                continue
            return base
        raise RuntimeError("no free UDP port range")

    def close(self) -> None:
        self.ep.close()
        for s in self.socks:
            s.close()

    # ---------------------------------------------------------------------------- traffic
    def start_window(self) -> None:
        self.window = Window(self.n, t0=time.monotonic())
        self.last_att_ms = [-1] * self.n

    def end_window(self) -> Window:
        w = self.window
        assert w is not None
        w.t1 = time.monotonic()
        self.window = None
        return w

    def send(self, i: int, msg: Any) -> None:
        peer = self.peer[i]
        if peer is not None:
            self.socks[i].sendto(msg.pack(self.gcs), peer)

    def _heartbeats(self, now: float) -> None:
        if now < self._next_hb:
            return
        self._next_hb = now + 1.0
        hb = self.gcs.heartbeat_encode(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        data = hb.pack(self.gcs)
        for i, peer in enumerate(self.peer):
            if peer is not None:
                self.socks[i].sendto(data, peer)

    def pump(self, seconds: float, until: Callable[[], bool] | None = None) -> bool:
        """Receive for ``seconds`` or until ``until()`` is true (then returns True)."""
        deadline = time.monotonic() + seconds
        socks, fd_index, on = self.socks, self.fd_index, self._on_datagram
        while True:
            now = time.monotonic()
            if until is not None and until():
                return True
            if now >= deadline:
                return False
            self._heartbeats(now)
            events = self.ep.poll(min(0.05, deadline - now))
            now = time.monotonic()
            for fd, _ in events:
                i = fd_index[fd]
                s = socks[i]
                while True:
                    try:
                        data, addr = s.recvfrom(4096)
                    except BlockingIOError:
                        break
                    on(i, data, addr, now)

    def _on_datagram(self, i: int, data: bytes, addr: tuple[str, int], now: float) -> None:
        self.total += 1
        w = self.window
        if len(data) < 12 or data[0] != 0xFD:
            if w is not None:
                w.bad += 1
            return
        if self.peer[i] is None:
            self.peer[i] = addr
        msgid = data[7] | data[8] << 8 | data[9] << 16
        seq = data[4]
        last = self.last_seq[i]
        self.last_seq[i] = seq
        if msgid == ID_ATTITUDE:
            boot = int.from_bytes(data[10:14], "little")
            self.boot_ms[i] = boot
            if w is not None:
                prev = self.last_att_ms[i]
                if prev >= 0:
                    w.att_gaps_ms.append(boot - prev)
                self.last_att_ms[i] = boot
        elif msgid == ID_SYSTEM_TIME:
            payload = data[10 : 10 + data[1]].ljust(12, b"\0")
            boot = struct.unpack_from("<I", payload, 8)[0]
            self.boot_ms[i] = boot
            if w is not None:
                stamp = (now, boot)
                if w.systime_first[i] is None:
                    w.systime_first[i] = stamp
                w.systime_last[i] = stamp
        elif msgid == ID_GPI and w is not None:
            vx, vy = struct.unpack_from("<hh", data[10 : 10 + data[1]].ljust(28, b"\0"), 20)
            w.speed_sum += math.hypot(vx, vy) / 100.0
            w.speed_n += 1
        elif msgid == ID_EXT_STATE:
            self.landed[i] = data[11] if data[1] >= 2 else 0
        elif msgid == ID_HOME:
            self.seen_home[i] = True
        if w is not None:
            b = int(now / BIN_S)
            w.bins[b] = w.bins.get(b, 0) + 1
            if last >= 0:
                w.seq_lost += (seq - last - 1) & 0xFF
            c = w.counts[i]
            if msgid in c:
                c[msgid] += 1
            else:
                c[msgid] = 1
                w.first[i][msgid] = now
            w.last[i][msgid] = now
        if msgid in DECODE_IDS:
            handler = self.handlers.get(msgid)
            if handler is not None:
                try:
                    msg = self.decoder.decode(bytearray(data))
                except Exception:  # a frame we cannot decode: count it, keep going
                    if w is not None:
                        w.bad += 1
                    return
                handler(i, msg)


# ------------------------------------------------------------------------------- ground station


def sysid(i: int) -> int:
    return sysid_of(1, i)


def start_ned(i: int) -> tuple[float, float]:
    """Where ``fakevehicle`` puts vehicle i (rows of 10, SPACING_M apart), north/east metres."""
    return SPACING_M * (i // 10), SPACING_M * (i % 10)


def waypoints_to_items(frame: LocalFrame, ned: list[tuple[float, float, float]]) -> list[Any]:
    """(north, east, height above home) → MISSION_ITEM_INT field tuples (frame 6)."""
    north = [p[0] for p in ned]
    east = [p[1] for p in ned]
    lat, lon, _ = frame.to_geodetic(
        np.array([[n, e, 0.0] for n, e in zip(north, east, strict=True)])
    )
    return [
        (round(float(la) * 1e7), round(float(lo) * 1e7), float(p[2]))
        for la, lo, p in zip(lat, lon, ned, strict=True)
    ]


class Uploader:
    """Runs the mission upload to many vehicles in parallel inside the receive loop."""

    def __init__(self, link: FleetLink, plans: dict[int, list[Any]]) -> None:
        self.link = link
        self.plans = plans  # vehicle index -> list of (command, lat, lon, z, p1, p2)
        self.result: dict[int, int] = {}
        link.handlers[mav.MAVLINK_MSG_ID_MISSION_REQUEST_INT] = self._on_request
        link.handlers[mav.MAVLINK_MSG_ID_MISSION_REQUEST] = self._on_request
        link.handlers[mav.MAVLINK_MSG_ID_MISSION_ACK] = self._on_ack

    def start(self) -> None:
        g = self.link.gcs
        for i, plan in self.plans.items():
            self.link.send(i, g.mission_count_encode(sysid(i), 1, len(plan), 0))

    def _on_request(self, i: int, msg: Any) -> None:
        plan = self.plans.get(i)
        if plan is None or i in self.result or not 0 <= msg.seq < len(plan):
            return
        command, x, y, z, p1, p2 = plan[msg.seq]
        frame = (
            mav.MAV_FRAME_MISSION
            if command == mav.MAV_CMD_DO_JUMP
            else mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
        )
        item = self.link.gcs.mission_item_int_encode(
            sysid(i), 1, msg.seq, frame, command, 0, 1, p1, p2, 0, math.nan, x, y, z, 0
        )
        self.link.send(i, item)

    def _on_ack(self, i: int, msg: Any) -> None:
        if i in self.plans and i not in self.result:
            self.result[i] = msg.type

    def done(self) -> bool:
        return len(self.result) == len(self.plans)


class Commander:
    """COMMAND_LONG to many vehicles, collecting their COMMAND_ACKs."""

    def __init__(self, link: FleetLink) -> None:
        self.link = link
        self.acks: dict[tuple[int, int], int] = {}
        link.handlers[mav.MAVLINK_MSG_ID_COMMAND_ACK] = self._on_ack

    def _on_ack(self, i: int, msg: Any) -> None:
        self.acks[(i, msg.command)] = msg.result

    def command_all(
        self, vehicles: list[int], command: int, params: list[float], timeout_s: float = 5.0
    ) -> dict[int, int | None]:
        for i in vehicles:
            self.acks.pop((i, command), None)
            p = [*params, *[0.0] * (7 - len(params))]
            self.link.send(i, self.link.gcs.command_long_encode(sysid(i), 1, command, 0, *p))
        self.link.pump(timeout_s, lambda: all((i, command) in self.acks for i in vehicles))
        return {i: self.acks.get((i, command)) for i in vehicles}


# ------------------------------------------------------------------------------- measuring


def wait_ready(link: FleetLink, timeout_s: float) -> bool:
    """Until every vehicle has been heard and has sent HOME_POSITION (GPS locked)."""
    return link.pump(timeout_s, lambda: all(link.seen_home))


def measure_window(
    link: FleetLink, proc: FakeProcess, seconds: float, speedup: float, setup: Setup
) -> dict[str, Any]:
    before = snapshot(proc.pid, setup)
    link.start_window()
    link.pump(seconds)
    w = link.end_window()
    return summarise(link, w, speedup, before, snapshot(proc.pid, setup))


def _pctl(values: list[int], q: float) -> float | None:
    if not values:
        return None
    s = sorted(values)
    return float(s[min(len(s) - 1, int(q * len(s)))])


def _burst(w: Window) -> float | None:
    """Peak datagrams in one BIN_S bin over the mean per bin across the window."""
    if not w.bins:
        return None
    nbins = max(int((w.t1 - w.t0) / BIN_S), 1)
    return round(max(w.bins.values()) / (sum(w.bins.values()) / nbins), 2)


def _rate(w: Window, i: int, mid: int, expected_per_s: float, dt: float) -> float:
    """Messages/s of one stream of one vehicle: (count − 1) / (last − first arrival) when the
    arrivals span the window (free of the ±1 message quantisation of count / window), else
    count / window (a stream that started late or stalled)."""
    count = w.counts[i].get(mid, 0)
    if count >= 2:
        span = w.last[i][mid] - w.first[i][mid]
        if span > 0 and span >= dt - 2.0 / expected_per_s - 0.2:
            return (count - 1) / span
    return count / dt


def summarise(
    link: FleetLink, w: Window, speedup: float, before: Snapshot, after: Snapshot
) -> dict[str, Any]:
    n = w.n
    dt = w.t1 - w.t0
    per_type: dict[str, Any] = {}
    vehicle_rates = [0.0] * n
    for mid, hz in CONFIGURED_HZ.items():
        rates = [_rate(w, i, mid, hz * speedup, dt) for i in range(n)]
        for i, rate in enumerate(rates):
            vehicle_rates[i] += rate
        achieved = sum(rates) / n
        per_type[MSG_NAMES[mid]] = {
            "configured_hz": hz,
            "expected_per_s": round(hz * speedup, 3),
            "achieved_per_s": round(achieved, 3),
            "ratio": round(achieved / (hz * speedup), 4),
        }
    expected_total = sum(CONFIGURED_HZ.values()) * speedup
    vehicle_ratios = [rate / expected_total for rate in vehicle_rates]
    other = sum(v for c in w.counts for mid, v in c.items() if mid not in CONFIGURED_HZ)
    total = sum(sum(c.values()) for c in w.counts)
    sim_rates = []
    for first, last in zip(w.systime_first, w.systime_last, strict=True):
        if first is not None and last is not None and last[0] - first[0] > 0.5:
            sim_rates.append((last[1] - first[1]) / 1000.0 / (last[0] - first[0]))
    worst_name, worst = min(((k, v["ratio"]) for k, v in per_type.items()), key=lambda kv: kv[1])
    fake_cpu = (after.fake_cpu_s - before.fake_cpu_s) / dt
    busy = (after.cpu_busy_s - before.cpu_busy_s) / max(
        after.cpu_total_s - before.cpu_total_s, 1e-9
    )
    wait = (after.fake_wait_s - before.fake_wait_s) / dt
    return {
        "vehicles": n,
        "speedup": speedup,
        "window_s": round(dt, 2),
        "fake_cpu_core": round(fake_cpu, 4),
        "cpu_per_vehicle_pct": round(100 * fake_cpu / n, 4),
        "bench_cpu_core": round((after.bench_cpu_s - before.bench_cpu_s) / dt, 4),
        "cpu0_other_core": round(max(busy - fake_cpu, 0.0), 4),
        "fake_runq_wait": round(wait, 4) if math.isfinite(wait) else None,
        "msgs_per_s_total": round(total / dt, 1),
        "msgs_per_s_per_vehicle": round(total / dt / n, 3),
        "configured_per_s_per_vehicle": round(expected_total, 3),
        "other_per_s_per_vehicle": round(other / dt / n, 3),
        "items_reached_per_vehicle": round(sum(c.get(ID_REACHED, 0) for c in w.counts) / n, 2),
        "mean_ground_speed_mps": round(w.speed_sum / w.speed_n, 2) if w.speed_n else None,
        "telemetry_ratio": round(sum(vehicle_ratios) / n, 4),
        "worst_stream": worst_name,
        "worst_stream_ratio": worst,
        "min_vehicle_ratio": round(min(vehicle_ratios), 4),
        "vehicles_silent": sum(1 for c in w.counts if not c),
        "seq_gaps": w.seq_lost,
        "burst_peak_over_mean": _burst(w),
        "bad_datagrams": w.bad,
        "att_gap_p50_ms": _pctl(w.att_gaps_ms, 0.5),
        "att_gap_p99_ms": _pctl(w.att_gaps_ms, 0.99),
        "att_gap_max_ms": float(max(w.att_gaps_ms)) if w.att_gaps_ms else None,
        "att_nominal_ms": round(ATT_NOMINAL_MS, 1),
        "sim_clock_rate": round(statistics.median(sim_rates), 4) if sim_rates else None,
        "per_type": per_type,
    }


def keeps_real_time(r: dict[str, Any]) -> bool:
    p99 = r["att_gap_p99_ms"]
    return (
        r["worst_stream_ratio"] >= 0.95
        and r["min_vehicle_ratio"] >= 0.90
        and r["seq_gaps"] == 0
        and r["kernel_drops"] == 0
        and p99 is not None
        and p99 < 2 * ATT_NOMINAL_MS
        and r["fake_cpu_core"] <= 0.95
    )


# ------------------------------------------------------------------------------- cases


def run_telemetry_case(
    n: int, window_s: float, setup: Setup, console: Console, fly: bool = False
) -> dict[str, Any]:
    name = f"{'fly' if fly else 'idle'} {n}"
    console.print(f"[dim]{name}: starting {n} vehicle(s) ...[/dim]")
    link = FleetLink(n)
    proc: FakeProcess | None = None
    try:
        proc = FakeProcess(
            ["--connect", f"udp://127.0.0.1:{link.base}"],
            n,
            setup.fake_cpu,
            timeout_s=60 + n / 5,
            nice=setup.nice,
        )
        ready = wait_ready(link, 30.0)
        extra: dict[str, Any] = {}
        if fly:
            extra = start_flying(link, n)
        link.pump(2.0)  # settle (streams steady, one GCS heartbeat round done)
        r = measure_window(link, proc, window_s, 1.0, setup)
        r["kernel_drops"] = udp_drops(link.ports)
        if fly:
            r["airborne_at_end"] = sum(1 for s in link.landed if s == mav.MAV_LANDED_STATE_IN_AIR)
        rc, _, err = proc.stop()
        r.update(
            case=name,
            state="flying" if fly else "idle",
            ready=ready,
            startup_s=round(proc.startup_s, 2),
            fake_priority=proc.priority,
            exit_code=rc,
            stderr_tail=err.strip()[-300:],
            **extra,
        )
        r["keeps_real_time"] = keeps_real_time(r)
        return r
    finally:
        if proc is not None and proc.proc.poll() is None:
            proc.stop()
        link.close()


def start_flying(link: FleetLink, n: int) -> dict[str, Any]:
    """Looping square mission for every vehicle, arm, AUTO/MISSION; wait until airborne."""
    frame = LocalFrame(*HOME)
    side, height = 40.0, 20.0
    plans: dict[int, list[Any]] = {}
    for i in range(n):
        n0, e0 = start_ned(i)
        corners = [(n0, e0 + side), (n0 + side, e0 + side), (n0 + side, e0), (n0, e0)]
        items = waypoints_to_items(frame, [(a, b, height) for a, b in corners])
        plan = [(mav.MAV_CMD_NAV_WAYPOINT, x, y, z, 0.0, 0.0) for x, y, z in items]
        plan.append((mav.MAV_CMD_DO_JUMP, 0, 0, 0.0, 0.0, -1.0))  # back to seq 0, forever
        plans[i] = plan
    t0 = time.monotonic()
    up = Uploader(link, plans)
    up.start()
    link.pump(30.0, up.done)
    upload_s = time.monotonic() - t0
    accepted = [i for i, res in up.result.items() if res == mav.MAV_MISSION_ACCEPTED]
    cmd = Commander(link)
    arm = cmd.command_all(accepted, mav.MAV_CMD_COMPONENT_ARM_DISARM, [1.0])
    armed = [i for i, res in arm.items() if res == mav.MAV_RESULT_ACCEPTED]
    mode = cmd.command_all(armed, mav.MAV_CMD_DO_SET_MODE, [1.0, 4.0, 4.0])
    started = [i for i, res in mode.items() if res == mav.MAV_RESULT_ACCEPTED]
    t1 = time.monotonic()
    link.pump(30.0, lambda: all(link.landed[i] == mav.MAV_LANDED_STATE_IN_AIR for i in started))
    return {
        "upload_s": round(upload_s, 2),
        "uploads_accepted": len(accepted),
        "armed": len(armed),
        "mission_started": len(started),
        "airborne_s": round(time.monotonic() - t1, 2),
        "airborne": sum(1 for s in link.landed if s == mav.MAV_LANDED_STATE_IN_AIR),
    }


def lawnmower(i: int, lanes: int = 15, length: float = 80.0, spacing: float = 20.0) -> list[Any]:
    """30 waypoints (north, east, height) for vehicle i: lanes east-west, stepping north."""
    n0, e0 = start_ned(i)
    n0 += 200.0 * (i % 10)  # keep the vehicles' areas apart
    pts = []
    for k in range(lanes):
        a, b = (e0, e0 + length) if k % 2 == 0 else (e0 + length, e0)
        pts += [(n0 + k * spacing, a, 20.0), (n0 + k * spacing, b, 20.0)]
    return pts


def nominal_s(i: int, pts: list[tuple[float, float, float]]) -> float:
    n0, e0 = start_ned(i)
    length = math.hypot(pts[0][0] - n0, pts[0][1] - e0)
    for a, b in itertools.pairwise(pts):
        length += math.hypot(b[0] - a[0], b[1] - a[1])
    return length / CRUISE_MPS + pts[0][2] / CLIMB_MPS


def run_mission_case(
    n: int, speedup: float, setup: Setup, console: Console, timeout_s: float
) -> dict[str, Any]:
    name = f"mission {n} @{speedup:g}x"
    console.print(f"[dim]{name}: starting ...[/dim]")
    link = FleetLink(n)
    proc: FakeProcess | None = None
    tmp = tempfile.TemporaryDirectory(prefix="fvbench-")
    truth_path = Path(tmp.name) / "truth.csv"
    try:
        proc = FakeProcess(
            [
                "--connect", f"udp://127.0.0.1:{link.base}", "--speedup", f"{speedup:g}",
                "--truth-log", str(truth_path),
            ],
            n, setup.fake_cpu, timeout_s=30, nice=setup.nice,
        )  # fmt: skip
        ready = wait_ready(link, 20.0)
        frame = LocalFrame(*HOME)
        wps = {i: lawnmower(i) for i in range(n)}
        plans = {
            i: [(mav.MAV_CMD_NAV_WAYPOINT, x, y, z, 0.0, 0.0) for x, y, z in
                waypoints_to_items(frame, wps[i])]
            for i in range(n)
        }  # fmt: skip
        up = Uploader(link, plans)
        t_up = time.monotonic()
        up.start()
        link.pump(20.0, up.done)
        upload_s = time.monotonic() - t_up
        reached: dict[int, list[int]] = {i: [] for i in range(n)}
        done_at: dict[int, tuple[float, int]] = {}
        count = {i: len(p) for i, p in plans.items()}

        def on_reached(i: int, msg: Any) -> None:
            reached[i].append(msg.seq)
            if msg.seq == count[i] - 1 and i not in done_at:
                done_at[i] = (time.monotonic(), link.boot_ms[i])

        link.handlers[ID_REACHED] = on_reached
        cmd = Commander(link)
        vehicles = list(range(n))
        arm = cmd.command_all(vehicles, mav.MAV_CMD_COMPONENT_ARM_DISARM, [1.0])
        mode = cmd.command_all(vehicles, mav.MAV_CMD_DO_SET_MODE, [1.0, 4.0, 4.0])
        t_start = time.monotonic()
        boot_start = list(link.boot_ms)
        before = snapshot(proc.pid, setup)
        link.start_window()
        link.pump(timeout_s, lambda: len(done_at) == n)
        w = link.end_window()
        after = snapshot(proc.pid, setup)
        link.pump(0.5)
        r = summarise(link, w, speedup, before, after)
        r["kernel_drops"] = udp_drops(link.ports)
        rc, _, err = proc.stop()
        per_vehicle = []
        truth = read_truth(truth_path)
        for i in range(n):
            seqs = reached[i]
            distinct = sorted(set(seqs))
            missing = sorted(set(range(count[i])) - set(seqs))
            in_order = (
                all(b > a for a, b in itertools.pairwise(distinct))
                and [s for k, s in enumerate(seqs) if s not in seqs[:k]] == distinct
            )
            row: dict[str, Any] = {
                "sysid": sysid(i),
                "items": count[i],
                "reached": len(distinct),
                "missing": missing,
                "repeats": len(seqs) - len(distinct),
                "complete": not missing and in_order,
                "arm_result": arm.get(i),
                "mode_result": mode.get(i),
                "upload_result": up.result.get(i),
            }
            if i in done_at:
                wall = done_at[i][0] - t_start
                sim = (done_at[i][1] - boot_start[i]) / 1000.0
                row.update(
                    wall_s=round(wall, 2),
                    sim_s=round(sim, 1),
                    speedup=round(sim / wall, 3) if wall > 0 else None,
                    sim_over_nominal=round(sim / nominal_s(i, wps[i]), 3),
                )
            row.update(truth_check(truth.get(sysid(i), []), frame, wps[i]))
            per_vehicle.append(row)
        speedups = [v["speedup"] for v in per_vehicle if v.get("speedup") is not None]
        r.update(
            case=name,
            state="mission",
            ready=ready,
            startup_s=round(proc.startup_s, 2),
            fake_priority=proc.priority,
            exit_code=rc,
            stderr_tail=err.strip()[-300:],
            upload_s=round(upload_s, 2),
            mission_wall_s=round(time.monotonic() - t_start, 2),
            all_complete=all(v["complete"] for v in per_vehicle),
            missed_items=sum(len(v["missing"]) for v in per_vehicle),
            achieved_speedup=round(statistics.median(speedups), 3) if speedups else None,
            vehicles_detail=per_vehicle,
        )
        return r
    finally:
        if proc is not None and proc.proc.poll() is None:
            proc.stop()
        link.close()
        tmp.cleanup()


def read_truth(path: Path) -> dict[int, list[tuple[float, float, float]]]:
    """sysid -> [(t, lat, lon)] from the truth CSV."""
    out: dict[int, list[tuple[float, float, float]]] = {}
    if not path.exists():
        return out
    with path.open(encoding="utf-8") as f:
        for row in csv.DictReader(f):
            out.setdefault(int(row["sysid"]), []).append(
                (float(row["t"]), float(row["lat"]), float(row["lon"]))
            )
    return out


def truth_check(
    rows: list[tuple[float, float, float]], frame: LocalFrame, wps: list[tuple[float, float, float]]
) -> dict[str, Any]:
    if len(rows) < 2:
        return {"truth_rows": len(rows), "truth_ok": False}
    ned = frame.to_ned(
        np.array([r[1] for r in rows]), np.array([r[2] for r in rows]), np.zeros(len(rows))
    )[:, :2]
    worst = 0.0
    for p in wps:
        d = float(np.min(np.hypot(ned[:, 0] - p[0], ned[:, 1] - p[1])))
        worst = max(worst, d)
    ts = [r[0] for r in rows]
    spacing = statistics.median(b - a for a, b in itertools.pairwise(ts))
    return {
        "truth_rows": len(rows),
        "truth_worst_wp_distance_m": round(worst, 2),
        "truth_row_spacing_sim_s": round(spacing, 3),
        "truth_ok": worst <= ACCEPT_M + 1.0,
    }


# ------------------------------------------------------------------------------- output


def _f(x: Any, fmt: str = ".3f") -> str:
    return "-" if x is None else format(x, fmt)


def print_cases(console: Console, rows: list[dict[str, Any]]) -> None:
    table = Table(
        title="fakevehicle bench (PX4 profile, default telemetry; msg/s/veh = achieved/configured)",
        box=box.SIMPLE_HEAD,
    )
    heads = [
        "case", "state", "cpu core", "cpu/veh %", "msg/s/veh", "ratio",
        "worst stream", "min veh", "other/s", "seq gaps", "k.drops", "burst", "att p99 ms",
        "att max", "sim rate", "bench cpu", "cpu0 other", "wait", "real time",
    ]  # fmt: skip
    for h in heads:
        table.add_column(h, justify="left" if h in ("case", "state", "worst stream") else "right")
    for r in rows:
        rt = r.get("keeps_real_time")
        table.add_row(
            r["case"],
            r["state"],
            _f(r["fake_cpu_core"]),
            _f(r["cpu_per_vehicle_pct"], ".3f"),
            f"{r['msgs_per_s_per_vehicle']:.1f}/{r['configured_per_s_per_vehicle']:g}",
            _f(r["telemetry_ratio"]),
            f"{r['worst_stream']} {r['worst_stream_ratio']:.3f}",
            _f(r["min_vehicle_ratio"]),
            _f(r["other_per_s_per_vehicle"], ".2f"),
            str(r["seq_gaps"]),
            str(r["kernel_drops"]),
            _f(r["burst_peak_over_mean"], ".1f"),
            _f(r["att_gap_p99_ms"], ".0f"),
            _f(r["att_gap_max_ms"], ".0f"),
            _f(r["sim_clock_rate"], ".3f"),
            _f(r["bench_cpu_core"]),
            _f(r["cpu0_other_core"]),
            _f(r["fake_runq_wait"]),
            "-" if rt is None else ("yes" if rt else "NO"),
        )
    console.print(table)


def print_types(console: Console, rows: list[dict[str, Any]]) -> None:
    table = Table(
        title="achieved / expected rate per message type (expected = default Hz × speedup)",
        box=box.SIMPLE_HEAD,
    )
    table.add_column("message", justify="left")
    table.add_column("Hz", justify="right")
    for r in rows:
        table.add_column(r["case"], justify="right")
    for mid, hz in CONFIGURED_HZ.items():
        name = MSG_NAMES[mid]
        cells = []
        for r in rows:
            t = r["per_type"][name]
            cells.append(f"{t['achieved_per_s']:.2f}/{t['expected_per_s']:g}")
        table.add_row(name, f"{hz:g}", *cells)
    console.print(table)


def print_mission(console: Console, r: dict[str, Any]) -> None:
    table = Table(title=f"{r['case']}: mission items reached", box=box.SIMPLE_HEAD)
    heads = [
        "sysid", "reached", "missing", "repeats", "complete", "wall s", "sim s", "speedup",
        "sim/nominal", "truth wp dist m", "truth dt s",
    ]  # fmt: skip
    for h in heads:
        table.add_column(h, justify="right")
    for v in r["vehicles_detail"]:
        table.add_row(
            str(v["sysid"]),
            f"{v['reached']}/{v['items']}",
            ",".join(map(str, v["missing"])) or "-",
            str(v["repeats"]),
            "yes" if v["complete"] else "NO",
            _f(v.get("wall_s"), ".2f"),
            _f(v.get("sim_s"), ".1f"),
            _f(v.get("speedup"), ".2f"),
            _f(v.get("sim_over_nominal"), ".3f"),
            _f(v.get("truth_worst_wp_distance_m"), ".2f"),
            _f(v.get("truth_row_spacing_sim_s"), ".3f"),
        )
    console.print(table)


def checks(cases: list[dict[str, Any]], mission: dict[str, Any] | None) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []

    def check(name: str, value: Any, ok: bool) -> None:
        out.append({"target": name, "value": value, "pass": bool(ok)})

    for r in cases:
        if r["vehicles"] == 100:
            check(
                f"{r['case']}: 100 vehicles at default rates in real time on one core "
                "(streams ≥ 95 %, no gaps, att p99 < 2× nominal, cpu ≤ 0.95)",
                r["fake_cpu_core"],
                r["keeps_real_time"],
            )
    if mission is not None:
        check(
            f"{mission['case']}: no missed mission items (every vehicle 0..N-1 in order)",
            mission["missed_items"],
            mission["all_complete"],
        )
        sp = mission["achieved_speedup"]
        check(
            f"{mission['case']}: achieved speedup ≥ {0.95 * mission['speedup']:g}",
            sp,
            sp is not None and sp >= 0.95 * mission["speedup"],
        )
        check(
            f"{mission['case']}: truth track passes every waypoint (≤ {ACCEPT_M + 1:g} m)",
            max((v.get("truth_worst_wp_distance_m") or math.inf) for v in
                mission["vehicles_detail"]),
            all(v.get("truth_ok") for v in mission["vehicles_detail"]),
        )  # fmt: skip
    return out


def print_checks(console: Console, results: list[dict[str, Any]]) -> None:
    for c in results:
        mark = "[green]PASS[/green]" if c["pass"] else "[red]FAIL[/red]"
        value = c["value"]
        shown = f"{value:.4g}" if isinstance(value, float) else str(value)
        console.print(f"{mark}  {c['target']}  ({shown})")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument(
        "--quick", action="store_true", help="short windows, 1/10/100 vehicles only"
    )
    parser.add_argument(
        "--no-priority",
        action="store_true",
        help=f"leave the fake at the default priority (else nice {FAKE_NICE} for its session)",
    )
    parser.add_argument(
        "--window", type=float, help="measurement window per case, wall s (default 15, quick 6)"
    )
    args = parser.parse_args(argv)
    window = args.window or (6.0 if args.quick else 15.0)
    console = Console(highlight=False, width=None if sys.stdout.isatty() else 200)

    setup = cpu_plan(0 if args.no_priority else FAKE_NICE)
    if setup.bench_cpu is not None:
        os.sched_setaffinity(0, {setup.bench_cpu})
    loadavg = Path("/proc/loadavg").read_text(encoding="ascii").split()[:3]
    console.print(
        f"[dim]fake pinned to CPU {setup.fake_cpu}, bench to CPU {setup.bench_cpu}; "
        f"loadavg {loadavg}[/dim]"
    )
    t0 = time.perf_counter()
    sizes = (1, 10, 100) if args.quick else (1, 10, 100, 500)
    cases = []
    for n in sizes:
        cases.append(run_telemetry_case(n, window if n > 1 else min(window, 10.0), setup, console))
    cases.append(run_telemetry_case(100, window, setup, console, fly=True))
    mission = run_mission_case(5, 20.0, setup, console, timeout_s=60.0 if args.quick else 90.0)

    rows = [*cases, mission]
    print_cases(console, rows)
    print_types(console, rows)
    print_mission(console, mission)
    fly = next((r for r in cases if r["case"].startswith("fly")), None)
    if fly is not None:
        console.print(
            f"fly 100: uploads accepted {fly['uploads_accepted']}/100 in {fly['upload_s']} s, "
            f"armed {fly['armed']}, started {fly['mission_started']}, airborne "
            f"{fly['airborne']} after {fly['airborne_s']} s, still airborne at the end "
            f"{fly['airborne_at_end']}, MISSION_ITEM_REACHED per vehicle in the window "
            f"{fly['items_reached_per_vehicle']} (with PX4's re-sends), mean ground speed "
            f"{fly['mean_ground_speed_mps']} m/s"
        )
    st = mission["per_type"]
    console.print(
        f"{mission['case']} telemetry (not an issue target): ATTITUDE "
        f"{st['ATTITUDE']['achieved_per_s']:.1f}/s of {st['ATTITUDE']['expected_per_s']:g}/s "
        f"= {st['ATTITUDE']['achieved_per_s'] / mission['speedup']:.2f} simulated Hz of 15, "
        f"GLOBAL_POSITION_INT {st['GLOBAL_POSITION_INT']['ratio']:.3f}, "
        f"VFR_HUD {st['VFR_HUD']['ratio']:.3f} of their rates"
    )
    disturbed = [r["case"] for r in rows if (r["fake_runq_wait"] or 0.0) > DISTURBED_WAIT]
    if disturbed:
        console.print(
            f"[yellow]note: the fake waited for its CPU > {DISTURBED_WAIT:g} of the time during "
            f"{', '.join(disturbed)} (other load); those figures may be disturbed[/yellow]"
        )
    target_checks = checks(cases, mission)
    print_checks(console, target_checks)
    total = time.perf_counter() - t0
    console.print(f"bench wall time {total:.1f} s")

    by_case = {r["case"]: r for r in rows}
    idle = {r["vehicles"]: r for r in cases if r["case"].startswith("idle")}

    def ratio(a: float | None, b: float | None) -> float | None:
        return round(a / b, 3) if a is not None and b else None

    line = {
        "bench": "fakevehicle",
        "quick": bool(args.quick),
        "window_s": window,
        "cpus": {"fake": setup.fake_cpu, "bench": setup.bench_cpu},
        "fake_priority": mission.get("fake_priority"),
        "cases": by_case,
        "cpu_per_vehicle_pct": {n: r["cpu_per_vehicle_pct"] for n, r in idle.items()},
        "fake_cpu_core": {r["case"]: r["fake_cpu_core"] for r in rows},
        "telemetry_ratio": {r["case"]: r["telemetry_ratio"] for r in rows},
        "cpu_100_fly_over_idle": ratio(
            fly["fake_cpu_core"] if fly else None, idle.get(100, {}).get("fake_cpu_core")
        ),
        "marginal_cpu_per_vehicle_pct": {
            f"{a}-{b}": round(
                100 * (idle[b]["fake_cpu_core"] - idle[a]["fake_cpu_core"]) / (b - a), 4
            )
            for a, b in itertools.pairwise(sorted(idle))
        },
        "cpu_per_vehicle_500_over_100": ratio(
            idle.get(500, {}).get("cpu_per_vehicle_pct"),
            idle.get(100, {}).get("cpu_per_vehicle_pct"),
        ),
        "achieved_speedup": mission["achieved_speedup"],
        "achieved_speedup_over_requested": ratio(mission["achieved_speedup"], mission["speedup"]),
        "missed_mission_items": mission["missed_items"],
        "disturbed_cases": disturbed,
        "checks": target_checks,
        "all_targets_met": all(c["pass"] for c in target_checks),
        "wall_s": round(total, 2),
    }
    sys.stdout.write(json.dumps(line, ensure_ascii=False, allow_nan=False) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
