"""Replay a real ArduCopter SITL capture against ``fakevehicle --autopilot ardupilot``.

The capture (``arducopter_sitl_flight.tlog``, both directions, ArduCopter 4.7.0-dev SITL driven by
pymavlink; facts in ``ardupilot_sitl_facts.md``) is parsed into the ground station's *actions*
(REQUEST_DATA_STREAM, commands, mission upload and download, setpoints), each with the vehicle
state it was sent in (armed, mode, system status, pre-arm health, last waypoint reached, moving
or not) and the vehicle's answer. The ``flight`` fixture starts one fake vehicle at the capture's
home, waits before each action until the fake is in the same state, sends the same messages
and records everything the fake sends. The tests then compare the two transcripts: message
types, ACK results, mission exchanges, heartbeat semantics, stream rates, waypoint events.

Expectations come from the capture wherever it has them. Behaviour the capture does not exercise
(REQUEST_MESSAGE, parameters by name, error replies) is checked against the facts file, with the
section named. Checks where the fake is known to disagree with the capture are marked
``xfail(strict=True)`` with the discrepancy in the reason.
"""

from __future__ import annotations

import contextlib
import functools
import math
import os
import re
import socket
import time
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from tests.fakevehicle.conftest import FakeVehicleProcess, Gcs, free_udp_ports, vehicle_and_gcs

# copies of shared/research/captures/arducopter_sitl_flight.tlog and ardupilot_sitl_facts.md
DATA = Path(os.environ.get("FAKEVEHICLE_CAPTURE_DIR", Path(__file__).parent / "data"))
CAPTURE_PATH = DATA / "arducopter_sitl_flight.tlog"
FACTS_PATH = DATA / "ardupilot_sitl_facts.md"

VEHICLE_SYSID = 1
GCS_SYSIDS = (255, 245)
# The flight replay: ~330 simulated s in ~17 wall s. Faster floods this process with the
# requested streams (over 2,000 messages per wall second at 50x): on a busy machine it falls
# behind its socket, sees stale states and misses COMMAND_ACKs.
SPEEDUP = 20.0
BOOT_S = 3.0 * SPEEDUP  # simulated s of BOOT (3 wall s): room to replay the boot-time requests
GPS_LOCK_S = BOOT_S + 5.0 * SPEEDUP  # until armable (5 wall s more): room for the pre-arm phase
ARMED = mav.MAV_MODE_FLAG_SAFETY_ARMED
PREARM = mav.MAV_SYS_STATUS_PREARM_CHECK
MOVING_MPS = 1.0  # ground speed above which the vehicle counts as moving
CLIMBING_MPS = 0.5


# =============================================================================== the capture
@dataclass
class Pkt:
    t: float  # seconds since the first packet
    msg: Any

    @property
    def type(self) -> str:
        return self.msg.get_type()

    @property
    def from_vehicle(self) -> bool:
        return self.msg.get_srcSystem() == VEHICLE_SYSID


@dataclass
class State:
    """The vehicle state a ground-station action was sent in (None: not known yet)."""

    armed: bool | None = None
    custom_mode: int | None = None
    system_status: int | None = None
    prearm_ok: bool | None = None
    reached: int | None = None
    moving: bool | None = None

    def differences(self, other: State) -> list[str]:
        out = []
        for name in ("armed", "custom_mode", "system_status", "prearm_ok", "reached"):
            want = getattr(self, name)
            if want is not None and getattr(other, name) != want:
                out.append(f"{name}: want {want}, have {getattr(other, name)}")
        if self.moving is False and other.moving:  # unknown (no position yet) counts as still
            out.append(f"moving: want False, have {other.moving}")
        return out


class StateTracker:
    """Follows the vehicle's state through its own messages (the same for capture and fake)."""

    def __init__(self) -> None:
        self.state = State()
        self.mission_current: tuple[int, int, int, int] | None = None

    def feed(self, msg: Any) -> None:
        if msg.get_srcSystem() != VEHICLE_SYSID:
            return
        kind = msg.get_type()
        s = self.state
        if kind == "HEARTBEAT":
            s.armed = bool(msg.base_mode & ARMED)
            s.custom_mode = msg.custom_mode
            s.system_status = msg.system_status
        elif kind == "SYS_STATUS":
            s.prearm_ok = bool(msg.onboard_control_sensors_health & PREARM)
        elif kind == "MISSION_ITEM_REACHED":
            s.reached = msg.seq
        elif kind == "GLOBAL_POSITION_INT":
            ground = math.hypot(msg.vx, msg.vy) / 100.0
            s.moving = ground > MOVING_MPS or abs(msg.vz) / 100.0 > CLIMBING_MPS
        elif kind == "MISSION_CURRENT":
            self.mission_current = (msg.seq, msg.total, msg.mission_state, msg.mission_mode)

    def snapshot(self) -> State:
        return State(**self.state.__dict__)


@dataclass
class Action:
    """One thing the ground station did in the capture, with the vehicle's answer."""

    kind: str  # rds | command | upload | download | setpoints | end
    t: float
    state: State
    msgs: list[Any] = field(default_factory=list)  # what the GCS sent (first one decides)
    result: int | None = None  # COMMAND_ACK result / MISSION_ACK type
    replies: list[Pkt] = field(default_factory=list)  # vehicle packets that answered
    mission_current: tuple[int, int, int, int] | None = None
    repeats: int = 1

    @property
    def label(self) -> str:
        m = self.msgs[0] if self.msgs else None
        if self.kind == "command":
            name = (
                mav.enums["MAV_CMD"][m.command].name
                if m.command in mav.enums["MAV_CMD"]
                else m.command
            )
            return f"{m.get_type()} {name} p1={m.param1:g} p2={m.param2:g} @t={self.t:.1f}s"
        return f"{self.kind} @t={self.t:.1f}s"


class Capture:
    """The parsed tlog."""

    def __init__(self, path: Path) -> None:
        link = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
        self.pkts: list[Pkt] = []
        t0 = None
        while True:
            msg = link.recv_match()
            if msg is None:
                break
            if msg.get_type() == "BAD_DATA":
                continue
            t0 = msg._timestamp if t0 is None else t0
            self.pkts.append(Pkt(msg._timestamp - t0, msg))
        link.close()
        self.v1_packets = sum(1 for p in self.pkts if p.msg.get_msgbuf()[0] != 0xFD)
        self.actions = self._actions()

    # ------------------------------------------------------------------------------ queries
    def vehicle(self, kind: str | None = None) -> list[Pkt]:
        return [p for p in self.pkts if p.from_vehicle and (kind is None or p.type == kind)]

    def gcs(self, kind: str | None = None) -> list[Pkt]:
        return [
            p
            for p in self.pkts
            if p.msg.get_srcSystem() in GCS_SYSIDS and (kind is None or p.type == kind)
        ]

    def first_request_t(self) -> float:
        return min(p.t for p in self.gcs() if p.type != "HEARTBEAT")

    def stream_types(self, min_hz: float = 0.5) -> dict[str, float]:
        """Message types the vehicle streamed, with their rate per vehicle heartbeat."""
        return rates_per_heartbeat([p.msg for p in self.pkts if p.from_vehicle], min_hz)

    def heartbeat_transitions(self) -> list[tuple[int, int, int]]:
        return transitions(p.msg for p in self.vehicle("HEARTBEAT"))

    def landed_states(self) -> list[int]:
        return dedupe(p.msg.landed_state for p in self.vehicle("EXTENDED_SYS_STATE"))

    def actions_of(self, kind: str) -> list[Action]:
        return [a for a in self.actions if a.kind == kind]

    def command_actions(self, command: int) -> list[Action]:
        return [a for a in self.actions_of("command") if a.msgs[0].command == command]

    # ---------------------------------------------------------------------------- parsing
    def _actions(self) -> list[Action]:
        tracker = StateTracker()
        actions: list[Action] = []
        pkts = self.pkts
        i = 0
        while i < len(pkts):
            p = pkts[i]
            tracker.feed(p.msg)
            kind = p.type
            if p.from_vehicle or p.msg.get_srcSystem() not in GCS_SYSIDS or kind == "HEARTBEAT":
                i += 1
                continue
            state, current = tracker.snapshot(), tracker.mission_current
            if kind == "REQUEST_DATA_STREAM":
                actions.append(Action("rds", p.t, state, [p.msg], None, self._replies(i, 0.5)))
            elif kind in ("COMMAND_LONG", "COMMAND_INT"):
                j = self._next(
                    i, lambda q, c=p.msg.command: q.type == "COMMAND_ACK" and q.msg.command == c
                )
                result = pkts[j].msg.result if j is not None else None
                replies = [q for q in pkts[i + 1 : (j or i) + 1] if q.from_vehicle]
                replies += (
                    [q for q in self._replies(j, 0.02) if q.type == "STATUSTEXT"] if j else []
                )
                act = Action("command", p.t, state, [p.msg], result, replies, current)
                prev = actions[-1] if actions else None
                if (
                    prev is not None
                    and prev.kind == "command"
                    and prev.msgs[0].get_type() == kind
                    and _cmd_key(prev.msgs[0]) == _cmd_key(p.msg)
                    and prev.result == result
                ):
                    prev.repeats += 1
                    prev.replies += replies
                else:
                    actions.append(act)
            elif kind == "MISSION_COUNT":
                j = self._next(i, lambda q: q.type == "MISSION_ACK")
                end = j if j is not None else len(pkts) - 1
                window = pkts[i + 1 : end + 1] + self._replies(end, 0.05)
                items = [
                    q.msg
                    for q in window
                    if not q.from_vehicle and q.type.startswith("MISSION_ITEM")
                ]
                replies = [q for q in window if q.from_vehicle]
                result = pkts[j].msg.type if j is not None else None
                actions.append(
                    Action("upload", p.t, state, [p.msg, *items], result, replies, current)
                )
            elif kind == "MISSION_REQUEST_LIST":
                j = self._next(i, lambda q: q.type == "MISSION_ACK" and not q.from_vehicle)
                end = j if j is not None else len(pkts) - 1
                window = pkts[i + 1 : end + 1]
                sent = [q.msg for q in window if not q.from_vehicle]
                replies = [
                    q
                    for q in window
                    if q.from_vehicle
                    and q.type in ("MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM")
                ]
                actions.append(
                    Action("download", p.t, state, [p.msg, *sent], None, replies, current)
                )
            elif kind.startswith("SET_POSITION_TARGET"):
                prev = actions[-1] if actions else None
                if (
                    prev is not None
                    and prev.kind == "setpoints"
                    and prev.msgs[0].get_type() == kind
                ):
                    prev.msgs.append(p.msg)
                    prev.replies.append(Pkt(p.t, p.msg))  # keep the send times
                else:
                    actions.append(
                        Action("setpoints", p.t, state, [p.msg], None, [Pkt(p.t, p.msg)], current)
                    )
            i += 1
        actions.append(
            Action("end", pkts[-1].t, tracker.snapshot(), mission_current=tracker.mission_current)
        )
        return actions

    def _next(self, i: int, pred: Callable[[Pkt], bool]) -> int | None:
        for j in range(i + 1, len(self.pkts)):
            if pred(self.pkts[j]):
                return j
        return None

    def _replies(self, i: int, window_s: float) -> list[Pkt]:
        t = self.pkts[i].t
        out = []
        for q in self.pkts[i + 1 :]:
            if q.t - t > window_s:
                break
            if q.from_vehicle:
                out.append(q)
        return out


def _cmd_key(msg: Any) -> tuple:
    if msg.get_type() == "COMMAND_INT":
        return (msg.command, msg.frame, msg.param1, msg.param2, msg.x, msg.y, msg.z)
    return (msg.command, msg.param1, msg.param2, msg.param3, msg.param7)


def dedupe(values: Any) -> list:
    out: list = []
    for v in values:
        if not out or out[-1] != v:
            out.append(v)
    return out


def transitions(heartbeats: Any) -> list[tuple[int, int, int]]:
    return dedupe((m.base_mode, m.custom_mode, m.system_status) for m in heartbeats)


def rates_per_heartbeat(msgs: list[Any], min_rate: float = 0.0) -> dict[str, float]:
    """Messages per vehicle heartbeat (= per simulated second) between the first and last HB."""
    hb = [k for k, m in enumerate(msgs) if m.get_type() == "HEARTBEAT"]
    if len(hb) < 3:
        return {}
    counts = Counter(m.get_type() for m in msgs[hb[0] : hb[-1]])
    n = len(hb) - 1
    return {k: c / n for k, c in counts.items() if c / n >= min_rate}


@functools.lru_cache(maxsize=1)
def capture() -> Capture:
    return Capture(CAPTURE_PATH)


def capture_home() -> tuple[float, float, float]:
    home = capture().vehicle("HOME_POSITION")[0].msg
    return home.latitude / 1e7, home.longitude / 1e7, home.altitude / 1000.0


# ================================================================ a recording ground station
class Recorder:
    """Wraps the conftest ``Gcs``: records every vehicle message, tracks its state."""

    def __init__(self, gcs: Gcs) -> None:
        self.gcs = gcs
        self.mav = gcs.mav
        self.log: list[tuple[float, Any]] = []
        self.tracker = StateTracker()
        self._next_hb = 0.0
        # at --speedup 20 the requested streams are a thousand packets per wall second: a
        # big socket buffer keeps a busy machine from dropping them before we read them
        with contextlib.suppress(OSError, AttributeError):
            gcs.link.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        for msg in [*getattr(gcs, "backlog", []), gcs.link.messages.get("HEARTBEAT")]:
            if msg is not None:  # what the fixture's wait for the first heartbeat skipped
                self.log.append((time.monotonic(), msg))
                self.tracker.feed(msg)
        if hasattr(gcs, "backlog"):
            gcs.backlog = []

    def _poll(self, timeout: float = 0.02) -> Any:
        now = time.monotonic()
        if now >= self._next_hb:
            self.gcs.heartbeat()
            self._next_hb = now + 1.0
        msg = self.gcs.link.recv_match(blocking=True, timeout=timeout)
        if msg is None or msg.get_type() == "BAD_DATA":
            return None
        self.log.append((time.monotonic(), msg))
        self.tracker.feed(msg)
        return msg

    def mark(self) -> int:
        return len(self.log)

    def since(self, mark: int, kind: str | None = None) -> list[Any]:
        return [m for _, m in self.log[mark:] if kind is None or m.get_type() == kind]

    def pump(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self._poll()

    def until(self, pred: Callable[[Any], bool], timeout_s: float) -> Any | None:
        """The first new message with ``pred``; None on timeout."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            msg = self._poll()
            if msg is not None and pred(msg):
                return msg
        return None

    def until_type(
        self, kind: str | list[str], timeout_s: float, cond: Callable[[Any], bool] | None = None
    ) -> Any | None:
        kinds = [kind] if isinstance(kind, str) else kind
        return self.until(lambda m: m.get_type() in kinds and (cond is None or cond(m)), timeout_s)

    def latest(self, kind: str, timeout_s: float) -> Any | None:
        """The newest ``kind`` already received, else the next one."""
        for _, msg in reversed(self.log):
            if msg.get_type() == kind:
                return msg
        return self.until_type(kind, timeout_s)

    def wait_state(self, want: State, timeout_s: float) -> list[str]:
        """Wait until the vehicle is in ``want``; the remaining differences (empty: reached)."""
        deadline = time.monotonic() + timeout_s
        while True:
            diffs = want.differences(self.tracker.state)
            if not diffs or time.monotonic() > deadline:
                return diffs
            self._poll()

    def heartbeats(self, n: int, timeout_s: float) -> None:
        mark = self.mark()
        deadline = time.monotonic() + timeout_s
        while len(self.since(mark, "HEARTBEAT")) < n and time.monotonic() < deadline:
            self._poll()


def resend_as_ours(rec: Recorder, msg: Any) -> None:
    """Re-encode a captured GCS message with our own sequence numbers and ids."""
    clone = type(msg).__new__(type(msg))
    clone.__dict__.update(msg.__dict__)
    rec.mav.send(clone)


# ============================================================================= replaying
@dataclass
class Replayed:
    action: Action
    state_diffs: list[str]
    result: int | None = None
    ack: Any = None
    replies: list[Any] = field(default_factory=list)  # vehicle messages answering the action
    mission_current: tuple[int, int, int, int] | None = None
    mark: int = 0
    end_mark: int = 0


def _timeout(state: State, gap_s: float) -> float:
    if state.system_status == mav.MAV_STATE_BOOT:
        return 0.0  # BOOT cannot be waited for: it is now or never
    return gap_s / SPEEDUP * 3.0 + 10.0  # generous: a reached state ends the wait at once


def replay_command(rec: Recorder, msg: Any) -> tuple[Any, list[Any]]:
    mark = rec.mark()
    resend_as_ours(rec, msg)
    ack = rec.until_type("COMMAND_ACK", 3.0, lambda m: m.command == msg.command)
    rec.pump(0.05)  # STATUSTEXTs right after the ACK
    return ack, rec.since(mark)


def replay_upload(rec: Recorder, msgs: list[Any]) -> tuple[Any, list[Any]]:
    count, items = msgs[0], {m.seq: m for m in msgs[1:]}
    mark = rec.mark()
    resend_as_ours(rec, count)
    deadline = time.monotonic() + 5.0
    ack = None
    while time.monotonic() < deadline:
        m = rec.until_type(["MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK"], 1.5)
        if m is None:
            break
        if m.get_type() == "MISSION_ACK":
            ack = m
            break
        if m.seq not in items:
            break  # the capture's GCS never sent this item
        resend_as_ours(rec, items[m.seq])
    rec.pump(0.1)
    return ack, rec.since(mark)


def replay_download(rec: Recorder, msgs: list[Any]) -> list[Any]:
    mark = rec.mark()
    resend_as_ours(rec, msgs[0])
    count = rec.until_type("MISSION_COUNT", 2.0)
    if count is not None:
        request_type = next(
            (m.get_type() for m in msgs[1:] if m.get_type().startswith("MISSION_REQUEST")),
            "MISSION_REQUEST_INT",
        )
        for seq in range(count.count):
            if request_type == "MISSION_REQUEST_INT":
                rec.mav.mission_request_int_send(VEHICLE_SYSID, 1, seq, 0)
            else:
                rec.mav.mission_request_send(VEHICLE_SYSID, 1, seq, 0)
            rec.until_type(["MISSION_ITEM_INT", "MISSION_ITEM"], 2.0, lambda m, s=seq: m.seq == s)
        rec.mav.mission_ack_send(VEHICLE_SYSID, 1, mav.MAV_MISSION_ACCEPTED, 0)
    rec.pump(0.1)
    return [
        m
        for m in rec.since(mark)
        if m.get_type() in ("MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM")
    ]


def replay_setpoints(rec: Recorder, action: Action) -> None:
    t0 = time.monotonic()
    for pkt in action.replies:
        due = t0 + (pkt.t - action.t) / SPEEDUP
        while time.monotonic() < due:
            rec._poll(0.002)
        resend_as_ours(rec, pkt.msg)


@dataclass
class Flight:
    rec: Recorder
    steps: list[Replayed]
    capture: Capture

    def steps_of(self, kind: str) -> list[Replayed]:
        return [s for s in self.steps if s.action.kind == kind]

    def messages(self, kind: str | None = None) -> list[Any]:
        return self.rec.since(0, kind)


@contextlib.contextmanager
def booting_vehicle(*flags: str) -> Iterator[Gcs]:
    """Like conftest's ``vehicle_and_gcs``, but yields at the first heartbeat (still in BOOT)."""
    port = free_udp_ports(1)
    gcs = Gcs(port)
    proc = FakeVehicleProcess(["--connect", f"udp://127.0.0.1:{port}", "--same-port", *flags])
    try:
        gcs.wait("HEARTBEAT", 10.0)
        yield gcs
    finally:
        proc.stop()
        gcs.close()


@pytest.fixture(scope="module")
def flight() -> Iterator[Flight]:
    """The whole capture replayed against one fake vehicle, at ``SPEEDUP``."""
    cap = capture()
    lat, lon, alt = capture_home()
    flags = (
        "--autopilot",
        "ardupilot",
        "--speedup",
        str(SPEEDUP),
        f"--home={lat},{lon},{alt}",
        "--boot-s",
        str(BOOT_S),
        "--gps-lock-s",
        str(GPS_LOCK_S),
    )
    with booting_vehicle(*flags) as gcs:
        rec = Recorder(gcs)
        steps: list[Replayed] = []
        previous_t = 0.0
        for action in cap.actions:
            diffs = rec.wait_state(action.state, _timeout(action.state, action.t - previous_t))
            step = Replayed(
                action, diffs, mission_current=rec.tracker.mission_current, mark=rec.mark()
            )
            if action.kind == "rds":
                mark = rec.mark()
                resend_as_ours(rec, action.msgs[0])
                rec.pump(0.1)
                step.replies = rec.since(mark)
            elif action.kind == "command":
                step.ack, step.replies = replay_command(rec, action.msgs[0])
                step.result = None if step.ack is None else step.ack.result
            elif action.kind == "upload":
                step.ack, step.replies = replay_upload(rec, action.msgs)
                step.result = None if step.ack is None else step.ack.type
            elif action.kind == "download":
                step.replies = replay_download(rec, action.msgs)
            elif action.kind == "setpoints":
                mark = rec.mark()
                replay_setpoints(rec, action)
                rec.pump(0.05)
                step.replies = rec.since(mark)
            step.end_mark = rec.mark()
            steps.append(step)
            previous_t = action.t
        rec.heartbeats(3, 5.0)
        yield Flight(rec, steps, cap)


def _step_report(steps: list[Replayed]) -> str:
    return "\n".join(f"{s.action.label}: state {s.state_diffs}" for s in steps if s.state_diffs)


# ====================================================================== tests: the capture
def test_capture_is_the_expected_one() -> None:
    """Guards the parser: the capture has the exchanges the replay relies on."""
    cap = capture()
    kinds = Counter(a.kind for a in cap.actions)
    assert kinds["upload"] >= 2 and kinds["download"] >= 1 and kinds["command"] >= 5
    assert cap.v1_packets == 0
    assert {a.result for a in cap.command_actions(mav.MAV_CMD_COMPONENT_ARM_DISARM)} >= {
        mav.MAV_RESULT_FAILED,
        mav.MAV_RESULT_ACCEPTED,
    }


# ========================================================================= tests: identity
@pytest.mark.slow
def test_heartbeat_identity_and_mavlink2(flight: Flight) -> None:
    cap = capture()
    want = {
        (p.msg.type, p.msg.autopilot, p.msg.mavlink_version, p.msg.get_srcComponent())
        for p in cap.vehicle("HEARTBEAT")
    }
    have = {
        (m.type, m.autopilot, m.mavlink_version, m.get_srcComponent())
        for m in flight.messages("HEARTBEAT")
    }
    assert have == want
    v1 = [m.get_type() for m in flight.messages() if m.get_msgbuf()[0] != 0xFD]
    assert v1 == [], "the capture has only MAVLink 2 packets"
    rates = rates_per_heartbeat(flight.messages())
    assert rates  # at least the heartbeats


def _split_at_last_mode(hbs: list[tuple[int, int, int]]) -> tuple[list, list]:
    """Heartbeat transitions after BOOT, split where the last commanded mode (RTL) begins."""
    hbs = [t for t in hbs if t[2] != mav.MAV_STATE_BOOT]
    last_mode = capture().command_actions(mav.MAV_CMD_DO_SET_MODE)[-1].msgs[0].param2
    k = next(i for i, t in enumerate(hbs) if t[1] == last_mode and t[0] & ARMED)
    return hbs[: k + 1], hbs[k:]


@pytest.mark.slow
def test_heartbeat_transitions_in_flight(flight: Flight) -> None:
    """base_mode/custom_mode/system_status from boot to entering RTL in the air."""
    want, _ = _split_at_last_mode(capture().heartbeat_transitions())
    have, _ = _split_at_last_mode(transitions(flight.messages("HEARTBEAT")))
    assert have == want, _step_report(flight.steps)


@pytest.mark.slow
def test_heartbeat_transitions_landing_in_rtl(flight: Flight) -> None:
    _, want = _split_at_last_mode(capture().heartbeat_transitions())
    _, have = _split_at_last_mode(transitions(flight.messages("HEARTBEAT")))
    assert have == want


@pytest.mark.xfail(
    strict=True,
    reason="capture: the BOOT heartbeat in STABILIZE has base_mode 89 (pos control active); "
    "the fake sends 81",
)
@pytest.mark.slow
def test_boot_heartbeat(flight: Flight) -> None:
    want = [t for t in capture().heartbeat_transitions() if t[2] == mav.MAV_STATE_BOOT]
    have = [t for t in transitions(flight.messages("HEARTBEAT")) if t[2] == mav.MAV_STATE_BOOT]
    assert have == want


@pytest.mark.slow
def test_every_action_found_its_state(flight: Flight) -> None:
    """The fake reached, before every action, the state the capture's vehicle was in."""
    assert not _step_report(flight.steps), _step_report(flight.steps)


# ========================================================================== tests: commands
def _command_steps(flight: Flight) -> list[Replayed]:
    return flight.steps_of("command")


@pytest.mark.slow
def test_command_ack_results_match_capture(flight: Flight) -> None:
    """Every command of the capture, in the same state, gets the capture's COMMAND_ACK result."""
    got = [(s.action.label, s.result) for s in _command_steps(flight)]
    want = [(s.action.label, s.action.result) for s in _command_steps(flight)]
    assert got == want


@pytest.mark.slow
def test_command_ack_fields(flight: Flight) -> None:
    cap_acks = {
        (p.msg.target_system, p.msg.target_component, p.msg.progress, p.msg.result_param2)
        for p in capture().vehicle("COMMAND_ACK")
    }
    acks = [s.ack for s in _command_steps(flight)]
    assert all(a is not None for a in acks)
    assert {
        (a.target_system, a.target_component, a.progress, a.result_param2) for a in acks
    } == cap_acks
    in_progress = [
        m for m in flight.messages("COMMAND_ACK") if m.result == mav.MAV_RESULT_IN_PROGRESS
    ]
    assert not in_progress


@pytest.mark.slow
def test_failed_arm_texts(flight: Flight) -> None:
    """A refused arm: FAILED plus one 'Arm: <reason>' STATUSTEXT per reason, same severity."""
    cap_steps = [
        s
        for s in _command_steps(flight)
        if s.action.msgs[0].command == mav.MAV_CMD_COMPONENT_ARM_DISARM
        and s.action.result == mav.MAV_RESULT_FAILED
    ]
    assert cap_steps
    for step in cap_steps:
        texts = [p.msg for p in step.action.replies if p.type == "STATUSTEXT"]
        want = {(m.severity, m.text) for m in texts if m.text.startswith("Arm: ")}
        assert want
        have = {(m.severity, m.text) for m in step.replies if m.get_type() == "STATUSTEXT"}
        assert have, "no STATUSTEXT with the refused arm"
        assert {sev for sev, _ in have} == {sev for sev, _ in want}
        assert have <= want, f"texts the capture never sent: {have - want}"


@pytest.mark.slow
def test_accepted_command_texts(flight: Flight) -> None:
    """STATUSTEXTs that came with an accepted command (e.g. 'Arming motors', 'Mission: 1 WP')."""
    for step in _command_steps(flight):
        if step.action.result != mav.MAV_RESULT_ACCEPTED:
            continue
        want = {p.msg.text for p in step.action.replies if p.type == "STATUSTEXT"}
        have = {m.text for m in step.replies if m.get_type() == "STATUSTEXT"}
        assert want <= have, f"{step.action.label}: missing {want - have}"


@pytest.mark.slow
def test_setpoints_and_data_stream_requests_never_acked(flight: Flight) -> None:
    cap = capture()
    # in the capture every COMMAND_ACK answers a command: nothing else was acknowledged
    commands = len(cap.gcs("COMMAND_LONG")) + len(cap.gcs("COMMAND_INT"))
    assert len(cap.vehicle("COMMAND_ACK")) == commands
    steps = flight.steps_of("rds") + flight.steps_of("setpoints")
    assert steps
    for step in steps:
        assert [m for m in step.replies if m.get_type() == "COMMAND_ACK"] == [], step.action.label


def _mission_current_rows(flight: Flight) -> list[tuple[str, tuple, tuple]]:
    """(action, fake MISSION_CURRENT, capture MISSION_CURRENT) before each action after the
    accepted upload, where the capture's vehicle had had 1 s to report it."""
    steps = flight.steps
    first = next(
        k
        for k, s in enumerate(steps)
        if s.action.kind == "upload" and s.action.result == mav.MAV_MISSION_ACCEPTED
    )
    rows = []
    for k in range(first + 1, len(steps)):
        s = steps[k]
        if s.action.t - steps[k - 1].action.t >= 1.0 and s.action.mission_current is not None:
            rows.append((s.action.label, s.mission_current, s.action.mission_current))
    assert rows
    return rows


@pytest.mark.slow
def test_mission_current_total_state_mode(flight: Flight) -> None:
    """MISSION_CURRENT total (excl. home), mission_state and mission_mode before each action."""
    rows = _mission_current_rows(flight)
    assert [(a, h[1:] if h else None) for a, h, _ in rows] == [(a, w[1:]) for a, _, w in rows]


@pytest.mark.slow
def test_mission_current_seq(flight: Flight) -> None:
    rows = _mission_current_rows(flight)
    assert [(a, h[0] if h else None) for a, h, _ in rows] == [(a, w[0]) for a, _, w in rows]


# ============================================================================ tests: streams
def test_streams_off_until_asked() -> None:
    """Before any request the capture's vehicle sent only heartbeats, texts and param values."""
    cap = capture()
    first_request = cap.first_request_t()
    passive_types = {p.type for p in cap.vehicle() if p.t < first_request}
    # facts §3 "Passive, 60 s": also TIMESYNC and a one-shot HOME_POSITION / GPS_GLOBAL_ORIGIN
    allowed = passive_types | {"TIMESYNC", "HOME_POSITION", "GPS_GLOBAL_ORIGIN"}
    streamed = set(cap.stream_types(min_hz=2.0)) - {"HEARTBEAT"}
    with vehicle_and_gcs("--autopilot", "ardupilot", "--speedup", "10", "--gps-lock-s", "2") as (
        _,
        gcs,
        _p,
    ):
        rec = Recorder(gcs)
        rec.heartbeats(12, 5.0)
    kinds = Counter(m.get_type() for m in rec.since(0))
    assert kinds["HEARTBEAT"] >= 10
    assert set(kinds) <= allowed, f"unsolicited: {set(kinds) - allowed}"
    assert not set(kinds) & streamed
    assert kinds["HOME_POSITION"] <= 1


def _capture_rates() -> dict[str, float]:
    """Rates per s in the capture while flying the mission (everything requested is on)."""
    cap = capture()
    auto = next(
        a
        for a in cap.command_actions(mav.MAV_CMD_DO_SET_MODE)
        if a.state.system_status == mav.MAV_STATE_ACTIVE
    )
    nxt = cap.actions[cap.actions.index(auto) + 1]
    msgs = [p.msg for p in cap.pkts if p.from_vehicle and auto.t + 2 < p.t < nxt.t]
    return {k: v for k, v in rates_per_heartbeat(msgs).items() if v >= 0.5}


def _rate_mismatches(have: dict[str, float], want: dict[str, float]) -> dict[str, tuple]:
    common = sorted(set(want) & set(have))
    assert "GLOBAL_POSITION_INT" in common and "SYS_STATUS" in common
    return {
        k: (round(have[k], 2), round(want[k], 2))
        for k in common
        if abs(have[k] - want[k]) > 0.2 * want[k] + 0.3
    }


def _flight_rates(flight: Flight) -> dict[str, float]:
    """The fake's rates per simulated s while flying the capture's mission."""
    steps = flight.steps
    auto = next(
        s
        for s in _command_steps(flight)
        if s.action.msgs[0].command == mav.MAV_CMD_DO_SET_MODE
        and s.action.state.system_status == mav.MAV_STATE_ACTIVE
    )
    nxt = steps[steps.index(auto) + 1]
    return rates_per_heartbeat([m for _, m in flight.rec.log[auto.end_mark : nxt.mark]])


@pytest.mark.slow
def test_stream_rates_after_request_data_stream_and_intervals(flight: Flight) -> None:
    """REQUEST_DATA_STREAM(ALL, 4 Hz) then SET_MESSAGE_INTERVAL (the later one wins), in vehicle
    time, at --speedup 20."""
    bad = _rate_mismatches(_flight_rates(flight), _capture_rates())
    assert not bad, f"rate per s (fake, capture): {bad}"


@pytest.mark.xfail(
    strict=True,
    reason="the capture streams ~30 message types after REQUEST_DATA_STREAM(ALL); the fake "
    "simulates a subset (no AHRS, AHRS2, EKF_STATUS_REPORT, NAV_CONTROLLER_OUTPUT, RC_CHANNELS, "
    "SERVO_OUTPUT_RAW, POWER_STATUS, MEMINFO, RAW_IMU, SCALED_*, VIBRATION, WIND, TERRAIN_*, ...)",
)
@pytest.mark.slow
def test_stream_message_types_complete(flight: Flight) -> None:
    assert set(_capture_rates()) - set(_flight_rates(flight)) == set()


@pytest.mark.slow
def test_vehicle_initiated_timesync(flight: Flight) -> None:
    cap = capture()
    want = sum(1 for p in cap.vehicle("TIMESYNC") if p.msg.tc1 == 0) / len(cap.vehicle("HEARTBEAT"))
    msgs = flight.messages()
    have = sum(1 for m in msgs if m.get_type() == "TIMESYNC" and m.tc1 == 0) / len(
        flight.messages("HEARTBEAT")
    )
    assert have == pytest.approx(want, rel=0.3)


# =========================================================================== tests: mission
def _uploads(flight: Flight) -> list[Replayed]:
    return flight.steps_of("upload")


@pytest.mark.slow
def test_mission_upload_during_boot_is_refused(flight: Flight) -> None:
    boot = [s for s in _uploads(flight) if s.action.state.system_status == mav.MAV_STATE_BOOT]
    assert boot, "the capture starts an upload during BOOT"
    for step in boot:
        assert step.result == step.action.result
        want = {(p.msg.severity, p.msg.text) for p in step.action.replies if p.type == "STATUSTEXT"}
        have = {(m.severity, m.text) for m in step.replies if m.get_type() == "STATUSTEXT"}
        assert want <= have
        assert [m for m in step.replies if m.get_type().startswith("MISSION_REQUEST")] == []


@pytest.mark.slow
def test_mission_upload_exchange(flight: Flight) -> None:
    """The vehicle pulls with MISSION_REQUEST (never _INT), in order, and ACKs like the capture."""
    ok = [s for s in _uploads(flight) if s.action.state.system_status != mav.MAV_STATE_BOOT]
    assert ok
    for step in ok:
        want = [
            (p.type, p.msg.seq) for p in step.action.replies if p.type.startswith("MISSION_REQUEST")
        ]
        have = [
            (m.get_type(), m.seq)
            for m in step.replies
            if m.get_type().startswith("MISSION_REQUEST")
        ]
        assert have == want
        assert step.ack is not None
        cap_ack = next(p.msg for p in step.action.replies if p.type == "MISSION_ACK")
        assert (
            step.ack.type,
            step.ack.target_system,
            step.ack.target_component,
            step.ack.mission_type,
        ) == (
            cap_ack.type,
            cap_ack.target_system,
            cap_ack.target_component,
            cap_ack.mission_type,
        )
        want_texts = {
            (p.msg.severity, p.msg.text) for p in step.action.replies if p.type == "STATUSTEXT"
        }
        have_texts = {(m.severity, m.text) for m in step.replies if m.get_type() == "STATUSTEXT"}
        assert want_texts <= have_texts


@pytest.mark.xfail(
    strict=True,
    reason="capture: during an upload the vehicle sends unsolicited PARAM_VALUE MIS_TOTAL "
    "(param_index 65535) as items are stored; the fake sends none (vehicle.replace_plan only "
    "updates the dict)",
)
@pytest.mark.slow
def test_mission_upload_announces_mis_total(flight: Flight) -> None:
    step = next(s for s in _uploads(flight) if s.action.result == mav.MAV_MISSION_ACCEPTED)
    want = [
        p.msg
        for p in step.action.replies
        if p.type == "PARAM_VALUE" and p.msg.param_id == "MIS_TOTAL"
    ]
    have = [m for m in step.replies if m.get_type() == "PARAM_VALUE" and m.param_id == "MIS_TOTAL"]
    assert want and have
    assert (have[-1].param_value, have[-1].param_type, have[-1].param_index) == (
        want[-1].param_value,
        want[-1].param_type,
        want[-1].param_index,
    )


def _item_fields(m: Any) -> tuple:
    return (
        m.get_type(),
        m.seq,
        m.frame,
        m.command,
        m.current,
        m.autocontinue,
        m.param1,
        m.param2,
        m.param3,
        m.param4,
        m.x,
        m.y,
        round(m.z, 2),
        m.mission_type,
        m.target_system,
        m.target_component,
    )


@pytest.mark.slow
def test_mission_download_exchange(flight: Flight) -> None:
    """MISSION_COUNT includes home at seq 0; seq 0 is home (zeros before home is set); frames
    6 -> 3; every other field as uploaded."""
    steps = flight.steps_of("download")
    assert steps
    for step in steps:
        want = [p.msg for p in step.action.replies]
        have = step.replies
        assert [m.get_type() for m in have] == [m.get_type() for m in want]
        assert [_item_fields(m) for m in have if m.get_type() != "MISSION_COUNT"] == [
            _item_fields(m) for m in want if m.get_type() != "MISSION_COUNT"
        ]
        assert [(m.count, m.mission_type) for m in have if m.get_type() == "MISSION_COUNT"] == [
            (m.count, m.mission_type) for m in want if m.get_type() == "MISSION_COUNT"
        ]


def test_mission_download_seq0_is_current_home() -> None:
    """Facts §7: after home is set, seq 0 comes back as the home (frame 0, absolute altitude)."""
    cap = capture()
    upload = next(a for a in cap.actions_of("upload") if a.result == mav.MAV_MISSION_ACCEPTED)
    lat, lon, alt = capture_home()
    with vehicle_and_gcs(
        "--autopilot",
        "ardupilot",
        "--speedup",
        "10",
        f"--home={lat},{lon},{alt}",
        "--gps-lock-s",
        "1",
    ) as (_, gcs, _p):
        rec = Recorder(gcs)
        home = rec.latest("HOME_POSITION", 5.0)
        assert home is not None
        rec.heartbeats(2, 3.0)
        ack, _ = replay_upload(rec, upload.msgs)
        assert ack is not None and ack.type == mav.MAV_MISSION_ACCEPTED
        items = replay_download(
            rec,
            [
                mav.MAVLink_mission_request_list_message(VEHICLE_SYSID, 1, 0),
                mav.MAVLink_mission_request_int_message(VEHICLE_SYSID, 1, 0, 0),
            ],
        )
    seq0 = next(m for m in items if m.get_type() == "MISSION_ITEM_INT" and m.seq == 0)
    assert (seq0.frame, seq0.command) == (mav.MAV_FRAME_GLOBAL, mav.MAV_CMD_NAV_WAYPOINT)
    assert (seq0.x, seq0.y) == (home.latitude, home.longitude)
    assert seq0.z == pytest.approx(home.altitude / 1000.0, abs=0.05)
    assert seq0.z == pytest.approx(alt, abs=0.5)


@pytest.mark.slow
def test_mission_items_reached(flight: Flight) -> None:
    cap = capture()
    want = [p.msg.seq for p in cap.vehicle("MISSION_ITEM_REACHED")]
    have = [m.seq for m in flight.messages("MISSION_ITEM_REACHED")]
    assert have == want, f"packets the GCS lost: {flight.rec.gcs.link.mav_loss}"
    texts = {
        p.msg.text
        for p in cap.vehicle("STATUSTEXT")
        if re.match(r"(Reached command #|Mission: )\d+", p.msg.text)
    }
    have_texts = {m.text for m in flight.messages("STATUSTEXT")}
    assert texts <= have_texts, sorted(texts - have_texts)


def _landed(msgs: list[Any]) -> list[int]:
    return dedupe(m.landed_state for m in msgs if m.landed_state != mav.MAV_LANDED_STATE_TAKEOFF)


@pytest.mark.slow
def test_landed_state_sequence(flight: Flight) -> None:
    """EXTENDED_SYS_STATE landed_state (at the capture's 1 Hz); TAKEOFF is checked below."""
    want = _landed([p.msg for p in capture().vehicle("EXTENDED_SYS_STATE")])
    have = _landed(flight.messages("EXTENDED_SYS_STATE"))
    assert have == want
    vtol = {p.msg.vtol_state for p in capture().vehicle("EXTENDED_SYS_STATE")}
    assert {m.vtol_state for m in flight.messages("EXTENDED_SYS_STATE")} == vtol


def _takeoff_state_s(samples: list[tuple[float, int]]) -> float:
    """Seconds between the first and the last landed_state TAKEOFF sample."""
    ts = [t for t, state in samples if state == mav.MAV_LANDED_STATE_TAKEOFF]
    return ts[-1] - ts[0] if ts else 0.0


@pytest.mark.xfail(
    strict=True,
    reason="capture: landed_state stays TAKEOFF (3) for ~10 s, until the takeoff climb is done; "
    "the fake reports TAKEOFF for ~3 s of vehicle time in this replay (vehicle._update_landed)",
)
@pytest.mark.slow
def test_takeoff_landed_state_duration(flight: Flight) -> None:
    want = _takeoff_state_s(
        [(p.t, p.msg.landed_state) for p in capture().vehicle("EXTENDED_SYS_STATE")]
    )
    assert want > 5.0
    # the fake's EXTENDED_SYS_STATE carries no time: use GLOBAL_POSITION_INT's time_boot_ms
    samples, now = [], None
    for m in flight.messages():
        if m.get_type() == "GLOBAL_POSITION_INT":
            now = m.time_boot_ms / 1000.0
        elif m.get_type() == "EXTENDED_SYS_STATE" and now is not None:
            samples.append((now, m.landed_state))
    assert _takeoff_state_s(samples) == pytest.approx(want, abs=3.0)


# ==================================================================== tests: GUIDED timeout
def _hold_after_last_setpoint(times_speeds: list[tuple[float, float]], last_sp_t: float) -> float:
    """Seconds from the last velocity setpoint until the vehicle had (nearly) stopped."""
    moving = False
    for t, speed in times_speeds:
        if t <= last_sp_t:
            continue
        moving = moving or speed > 1.0
        if moving and speed < 0.5:
            return t - last_sp_t
    return math.inf


@pytest.mark.xfail(
    strict=True,
    reason="capture: a GUIDED velocity target is held GUID_TIMEOUT (3 s) of vehicle time; the "
    "fake measures it in wall seconds (Profile.setpoint_timeout_s / vehicle._run_setpoint), so "
    "at --speedup 20 it flies on for ~60 simulated s",
)
@pytest.mark.slow
def test_guided_velocity_hold_in_vehicle_time(flight: Flight) -> None:
    cap = capture()
    sp = next(
        a
        for a in cap.actions_of("setpoints")
        if a.msgs[0].get_type() == "SET_POSITION_TARGET_LOCAL_NED"
    )
    last_t = sp.replies[-1].t
    cap_speeds = [
        (p.t, math.hypot(p.msg.vx, p.msg.vy) / 100) for p in cap.vehicle("GLOBAL_POSITION_INT")
    ]
    want = _hold_after_last_setpoint(cap_speeds, last_t)
    step = next(s for s in flight.steps_of("setpoints") if s.action is sp)
    log = flight.rec.log[step.mark :]
    gpi = [m for _, m in log if m.get_type() == "GLOBAL_POSITION_INT"]
    sent_boot_ms = gpi[0].time_boot_ms / 1000.0 if gpi else 0.0
    speeds = [(m.time_boot_ms / 1000.0, math.hypot(m.vx, m.vy) / 100) for m in gpi]
    have = _hold_after_last_setpoint(speeds, sent_boot_ms + (last_t - sp.t))
    assert 2.0 < want < 10.0
    assert have == pytest.approx(want, abs=2.0)


# ============================================================== tests: facts the capture lacks
@pytest.fixture(scope="module")
def ground_vehicle() -> Iterator[Recorder]:
    """A booted, disarmed fake with home set and no streams requested."""
    lat, lon, alt = capture_home()
    with vehicle_and_gcs(
        "--autopilot",
        "ardupilot",
        "--speedup",
        "10",
        f"--home={lat},{lon},{alt}",
        "--gps-lock-s",
        "1",
    ) as (_, gcs, _p):
        rec = Recorder(gcs)
        assert rec.latest("HOME_POSITION", 5.0) is not None
        yield rec


def _command(
    rec: Recorder, command: int, *params: float, target: int = VEHICLE_SYSID, timeout_s: float = 1.5
) -> tuple[Any, list[Any]]:
    p = [*params, *[0.0] * (7 - len(params))]
    mark = rec.mark()
    rec.mav.command_long_send(target, 1, command, 0, *p)
    ack = rec.until_type("COMMAND_ACK", timeout_s, lambda m: m.command == command)
    rec.pump(0.05)
    return ack, rec.since(mark)


# facts §3 "REQUEST_MESSAGE (512)"
REQUEST_MESSAGE_ACCEPTED = [
    "AUTOPILOT_VERSION", "HOME_POSITION", "EXTENDED_SYS_STATE", "GPS_GLOBAL_ORIGIN",
    "BATTERY_STATUS", "MISSION_CURRENT", "SYS_STATUS",
]  # fmt: skip
REQUEST_MESSAGE_FAILED = [300, 436, 395, 397, 12345]


@pytest.mark.parametrize("name", REQUEST_MESSAGE_ACCEPTED)
def test_request_message_sent_before_ack(ground_vehicle: Recorder, name: str) -> None:
    msg_id = getattr(mav, f"MAVLINK_MSG_ID_{name}")
    ack, msgs = _command(ground_vehicle, mav.MAV_CMD_REQUEST_MESSAGE, msg_id)
    assert ack is not None and ack.result == mav.MAV_RESULT_ACCEPTED
    kinds = [m.get_type() for m in msgs]
    assert name in kinds
    assert kinds.index(name) < kinds.index("COMMAND_ACK")


def test_request_message_flight_information(ground_vehicle: Recorder) -> None:
    ack, msgs = _command(
        ground_vehicle, mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_FLIGHT_INFORMATION
    )
    assert ack is not None and ack.result == mav.MAV_RESULT_ACCEPTED
    assert "FLIGHT_INFORMATION" in [m.get_type() for m in msgs]


def test_request_message_camera_information(ground_vehicle: Recorder) -> None:
    ack, _ = _command(
        ground_vehicle, mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_CAMERA_INFORMATION
    )
    assert ack is not None and ack.result == mav.MAV_RESULT_ACCEPTED


@pytest.mark.parametrize("msg_id", REQUEST_MESSAGE_FAILED)
def test_request_message_failed(ground_vehicle: Recorder, msg_id: int) -> None:
    ack, _ = _command(ground_vehicle, mav.MAV_CMD_REQUEST_MESSAGE, msg_id)
    assert ack is not None and ack.result == mav.MAV_RESULT_FAILED


# facts §2, §3 and §5: (command, params, result, message that must come before the ACK)
COMMAND_FACTS = [
    ("legacy REQUEST_AUTOPILOT_CAPABILITIES", 520, (1,), mav.MAV_RESULT_ACCEPTED,
     "AUTOPILOT_VERSION"),
    ("legacy REQUEST_PROTOCOL_VERSION", 519, (1,), mav.MAV_RESULT_UNSUPPORTED, None),
    ("legacy GET_HOME_POSITION", 410, (), mav.MAV_RESULT_ACCEPTED, "HOME_POSITION"),
    ("GET_MESSAGE_INTERVAL", 510, (30,), mav.MAV_RESULT_ACCEPTED, "MESSAGE_INTERVAL"),
    ("SET_MESSAGE_INTERVAL 1 kHz", 511, (30, 1000), mav.MAV_RESULT_DENIED, None),
    ("SET_MESSAGE_INTERVAL unknown id", 511, (12345, 100000), mav.MAV_RESULT_DENIED, None),
    ("unknown command", 31999, (), mav.MAV_RESULT_UNSUPPORTED, None),
    ("DO_SET_MODE without CUSTOM_MODE_ENABLED", 176, (0, 4), mav.MAV_RESULT_DENIED, None),
    ("DO_SET_MODE SPORT (not compiled)", 176, (1, 13), mav.MAV_RESULT_FAILED, None),
    ("DO_REPOSITION as COMMAND_LONG", 192, (-1, 1, 0, 0, -35.36, 149.16, 20),
     mav.MAV_RESULT_UNSUPPORTED, None),
    ("NAV_TAKEOFF disarmed in STABILIZE", 22, (0, 0, 0, 0, 0, 0, 20), mav.MAV_RESULT_FAILED, None),
    ("disarm while disarmed", 400, (0,), mav.MAV_RESULT_ACCEPTED, None),
    ("ARM_DISARM param1=2", 400, (2,), mav.MAV_RESULT_UNSUPPORTED, None),
    ("DO_SET_HOME current", 179, (1,), mav.MAV_RESULT_ACCEPTED, None),
]  # fmt: skip


@pytest.mark.parametrize(
    ("what", "command", "params", "result", "first"),
    COMMAND_FACTS,
    ids=[c[0] for c in COMMAND_FACTS],
)
def test_command_facts(
    ground_vehicle: Recorder, what: str, command: int, params: tuple, result: int, first: str | None
) -> None:
    ack, msgs = _command(ground_vehicle, command, *params)
    assert ack is not None, f"{what}: no COMMAND_ACK"
    assert ack.result == result
    if first is not None:
        kinds = [m.get_type() for m in msgs]
        assert first in kinds and kinds.index(first) < kinds.index("COMMAND_ACK")


def test_command_for_another_system_is_ignored(ground_vehicle: Recorder) -> None:
    ack, _ = _command(
        ground_vehicle, mav.MAV_CMD_DO_SET_MODE, 1, 4, target=VEHICLE_SYSID + 1, timeout_s=0.5
    )
    assert ack is None


def test_timesync_answered(ground_vehicle: Recorder) -> None:
    ground_vehicle.mav.timesync_send(0, 123456789)
    reply = ground_vehicle.until_type("TIMESYNC", 2.0, lambda m: m.ts1 == 123456789)
    assert reply is not None and reply.tc1 > 0


# ============================================================================ tests: params
def _param(
    rec: Recorder,
    name: str,
    timeout_s: float = 1.0,
    value: float | None = None,
    ptype: int = mav.MAV_PARAM_TYPE_REAL32,
) -> Any:
    if value is None:
        rec.mav.param_request_read_send(VEHICLE_SYSID, 1, name.encode(), -1)
    else:
        rec.mav.param_set_send(VEHICLE_SYSID, 1, name.encode(), value, ptype)
    return rec.until_type("PARAM_VALUE", timeout_s, lambda m: m.param_id == name)


def test_mis_total_after_capture_upload() -> None:
    """Read by name after the capture's upload: value and type of the capture's last MIS_TOTAL."""
    cap = capture()
    upload = next(a for a in cap.actions_of("upload") if a.result == mav.MAV_MISSION_ACCEPTED)
    want = [
        p.msg
        for p in cap.vehicle("PARAM_VALUE")
        if p.msg.param_id == "MIS_TOTAL" and p.t <= upload.t + 1
    ][-1]
    with vehicle_and_gcs("--autopilot", "ardupilot", "--speedup", "10") as (_, gcs, _p):
        rec = Recorder(gcs)
        ack, _ = replay_upload(rec, upload.msgs)
        assert ack is not None and ack.type == mav.MAV_MISSION_ACCEPTED
        got = _param(rec, "MIS_TOTAL")
    assert got is not None
    assert (got.param_value, got.param_type, got.param_index) == (
        want.param_value,
        want.param_type,
        want.param_index,
    )


def _facts_defaults() -> list[tuple[str, float, int | None]]:
    """facts §6 'Defaults read back' table: name, value, type (None when not given)."""
    text = FACTS_PATH.read_text()
    section = text.split("Defaults read back", 1)[1].split("\n\n", 1)[1].split("\n\n", 1)[0]
    rows = []
    for line in section.splitlines()[2:]:
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        number = re.match(r"-?\d+(\.\d+)?", cells[1])
        if number is None:
            continue
        ptype = (
            getattr(mav, f"MAV_PARAM_TYPE_{cells[2]}", None)
            if len(cells) > 2 and cells[2]
            else None
        )
        rows.append((cells[0], float(number.group(0)), ptype))
    return rows


def test_param_defaults_from_facts(ground_vehicle: Recorder) -> None:
    """Each facts-table param the fake has: same value (and type), param_index 65535."""
    rows = _facts_defaults()
    assert len(rows) >= 15
    mismatches, missing = [], []
    for name, value, ptype in rows:
        if name == "MIS_TOTAL":
            continue  # checked by test_mis_total_fresh_vehicle
        got = _param(ground_vehicle, name, 0.5)
        if got is None:
            missing.append(name)
            continue
        assert got.param_index == 65535, name
        if got.param_value != pytest.approx(value) or (
            ptype is not None and got.param_type != ptype
        ):
            mismatches.append((name, got.param_value, got.param_type, value, ptype))
    assert not mismatches, f"(name, fake value, fake type, facts value, facts type): {mismatches}"
    assert len(missing) < len(rows) // 2, f"not simulated: {missing}"


def test_mis_total_fresh_vehicle(ground_vehicle: Recorder) -> None:
    got = _param(ground_vehicle, "MIS_TOTAL")
    assert got is not None and got.param_value == 1


def test_param_set_echo_and_unknown_names(ground_vehicle: Recorder) -> None:
    rec = ground_vehicle
    echo = _param(rec, "WPNAV_SPEED", value=1200.0)
    assert echo is not None and echo.param_index == 65535 and echo.param_value == 1200.0
    # REAL32 sent for an INT32 param: accepted, echoed with the param's own type (facts §6)
    echo = _param(rec, "RTL_ALT", value=2000.0, ptype=mav.MAV_PARAM_TYPE_REAL32)
    assert (
        echo is not None
        and echo.param_type == mav.MAV_PARAM_TYPE_INT32
        and echo.param_value == 2000
    )
    _param(rec, "WPNAV_SPEED", value=1000.0)
    _param(rec, "RTL_ALT", value=1500.0, ptype=mav.MAV_PARAM_TYPE_INT32)
    for unknown in ("SYSID_THISMAV", "NO_SUCH_PARAM"):
        assert _param(rec, unknown, 0.3) is None
        assert _param(rec, unknown, 0.3, value=1.0) is None


def test_param_list_banner(ground_vehicle: Recorder) -> None:
    rec = ground_vehicle
    mark = rec.mark()
    rec.mav.param_request_list_send(VEHICLE_SYSID, 1)
    rec.pump(0.5)
    texts = [m.text for m in rec.since(mark, "STATUSTEXT")]
    assert (
        len(texts) == 3 and texts[0].startswith("ArduCopter V") and texts[2].startswith("Frame: ")
    )


def test_request_data_stream_sets_mav1_params() -> None:
    with vehicle_and_gcs("--autopilot", "ardupilot", "--speedup", "10") as (_, gcs, _p):
        rec = Recorder(gcs)
        rds = capture().actions_of("rds")[0].msgs[0]
        resend_as_ours(rec, rds)
        rec.pump(0.2)
        got = _param(rec, "MAV1_EXTRA1")
    assert got is not None and got.param_value == rds.req_message_rate
