"""Fixtures: real ``fakevehicle`` processes on 127.0.0.1 and a small pymavlink ground station.

``FakeVehicleProcess`` starts ``python -m fakevehicle`` with the given flags, connected toward a
fresh UDP port (``--connect udp://127.0.0.1:PORT``, vehicle i sends to PORT+i), waits for its
"ready" lines and stops it with SIGTERM. ``Gcs`` is a pymavlink ``udpin`` link on such a port,
with helpers that wait for a message type under a timeout.
"""

from __future__ import annotations

import contextlib
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest
from pymavlink import mavutil


def free_udp_ports(count: int) -> int:
    """A base port such that base..base+count-1 are free UDP ports on 127.0.0.1."""
    for _ in range(200):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            probe.bind(("127.0.0.1", 0))
            base = probe.getsockname()[1]
        if base + count >= 65535:
            continue
        socks = []
        try:
            for k in range(count):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind(("127.0.0.1", base + k))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError("no free UDP port range")


class FakeVehicleProcess:
    """A running ``fakevehicle`` process."""

    def __init__(self, args: list[str], count: int = 1, timeout_s: float = 15.0) -> None:
        self.args = args
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "fakevehicle", "--count", str(count), *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        self.ready_lines: list[str] = []
        deadline = time.monotonic() + timeout_s
        assert self.proc.stdout is not None
        while len(self.ready_lines) < count:
            if time.monotonic() > deadline or self.proc.poll() is not None:
                err = self.proc.stderr.read() if self.proc.poll() is not None else ""
                self.stop()
                raise RuntimeError(f"fakevehicle did not become ready: {err.strip()}")
            line = self.proc.stdout.readline()
            if " ready on " in line:
                self.ready_lines.append(line.strip())

    def stop(self) -> tuple[int, str, str]:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            out, err = self.proc.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            out, err = self.proc.communicate()
        return self.proc.returncode, out, err


def _big_receive_buffer(sock: socket.socket, size: int = 8 << 20) -> None:
    for option in (getattr(socket, "SO_RCVBUFFORCE", None), socket.SO_RCVBUF):
        if option is None:
            continue
        try:
            sock.setsockopt(socket.SOL_SOCKET, option, size)
            return
        except OSError:
            continue


class Gcs:
    """A pymavlink ground station listening on ``port`` (the vehicle connects to it)."""

    def __init__(self, port: int, source_system: int = 255) -> None:
        self.link = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{port}",
            source_system=source_system,
            source_component=190,
            dialect="ardupilotmega",
        )
        self.mav = self.link.mav
        # at high speedups telemetry arrives at hundreds of datagrams per second: with the
        # default receive buffer (~200 small datagrams) a test that pauses for half a second
        # would lose the very reply it then waits for
        _big_receive_buffer(self.link.port)
        self.backlog: list[Any] = []  # messages skipped by wait(), newest last

    def heartbeat(self) -> None:
        self.mav.heartbeat_send(
            mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0
        )

    def wait(
        self,
        msg_type: str | list[str],
        timeout_s: float = 5.0,
        cond: Callable[[Any], bool] | None = None,
        backlog: bool = False,
    ) -> Any:
        """The next message of ``msg_type`` matching ``cond``; fails the test on timeout.

        With ``backlog``, messages that earlier waits skipped are searched first (oldest
        first), e.g. a STATUSTEXT that arrived just before the COMMAND_ACK waited for.
        """
        types = [msg_type] if isinstance(msg_type, str) else msg_type

        def matches(msg: Any) -> bool:
            return msg.get_type() in types and (cond is None or cond(msg))

        if backlog:
            for k, msg in enumerate(self.backlog):
                if matches(msg):
                    del self.backlog[: k + 1]
                    return msg
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            msg = self.link.recv_match(blocking=True, timeout=0.1)
            if msg is None:
                continue
            if matches(msg):
                return msg
            self.backlog.append(msg)
            if len(self.backlog) > 5000:
                del self.backlog[:1000]
        pytest.fail(f"no {msg_type} within {timeout_s} s")

    def drain(self, seconds: float = 0.2) -> list[Any]:
        """Everything received for ``seconds`` (also empties the backlog and socket queue)."""
        out = self.backlog
        self.backlog = []
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            msg = self.link.recv_match(blocking=True, timeout=0.05)
            if msg is not None:
                out.append(msg)
        return out

    def catch_up(self, max_s: float = 20.0) -> None:
        """Discard what is queued until the socket is momentarily empty (we read live traffic).

        After a long stretch without reading (a fuzz storm), the kernel queue can hold minutes of
        simulated telemetry, more than a fixed-length ``drain`` empties on a loaded machine.
        """
        self.backlog = []
        deadline = time.monotonic() + max_s
        while self.link.recv_match(blocking=False) is not None:
            assert time.monotonic() < deadline, "the socket never emptied"

    def command_long(
        self, target: int, command: int, *params: float, confirmation: int = 0
    ) -> None:
        p = [*params, *[0.0] * (7 - len(params))]
        self.mav.command_long_send(target, 1, command, confirmation, *p)

    def command(self, target: int, command: int, *params: float, timeout_s: float = 3.0) -> int:
        """Send COMMAND_LONG and return the COMMAND_ACK result."""
        self.command_long(target, command, *params)
        ack = self.wait(
            "COMMAND_ACK",
            timeout_s,
            lambda m: m.command == command and m.get_srcSystem() == target,
        )
        return ack.result

    def close(self) -> None:
        self.link.close()


@contextlib.contextmanager
def vehicle_and_gcs(*flags: str, count: int = 1) -> Iterator[tuple[FakeVehicleProcess, Gcs, int]]:
    """A fakevehicle process connected to a pymavlink GCS; yields (process, gcs, port)."""
    port = free_udp_ports(1)
    gcs = Gcs(port)
    proc = FakeVehicleProcess(
        ["--connect", f"udp://127.0.0.1:{port}", "--same-port", *flags], count
    )
    try:
        # booted: system_status leaves MAV_STATE_BOOT
        gcs.wait("HEARTBEAT", 10.0, lambda m: m.system_status != mavutil.mavlink.MAV_STATE_BOOT)
        yield proc, gcs, port
    finally:
        proc.stop()
        gcs.close()


@pytest.fixture
def px4_vehicle() -> Iterator[tuple[FakeVehicleProcess, Gcs, int]]:
    with vehicle_and_gcs("--autopilot", "px4", "--speedup", "5") as handles:
        yield handles


@pytest.fixture
def ardupilot_vehicle() -> Iterator[tuple[FakeVehicleProcess, Gcs, int]]:
    with vehicle_and_gcs("--autopilot", "ardupilot", "--speedup", "5") as handles:
        yield handles
