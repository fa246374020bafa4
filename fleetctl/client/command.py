"""Command microservice, client side: COMMAND_LONG / COMMAND_INT with retries and reasons.

Each command is sent, then retransmitted after ``ack_timeout_s`` (at least three measured round
trips: ``VehicleLink.answer_timeout``) without a COMMAND_ACK, up to
``retries`` times, more on a link measured lossy (``VehicleLink.retries``; COMMAND_LONG's
``confirmation`` counts the resends). IN_PROGRESS stops the
resends and waits up to ``in_progress_timeout_s`` for the final result. ACCEPTED returns; any
other result raises ``CommandDenied`` carrying the MAV_RESULT and the STATUSTEXT the autopilot
sent around it ("Arm: Need Position Estimate", "Arming denied: ..."), which is what the
operator needs to see. Silence raises ``CommandTimeout``. "Accepted" means the vehicle will
try; callers verify the effect from telemetry.

A COMMAND_ACK names only the command id, so one vehicle never has two commands of one id in
flight: a command waits until the vehicle's earlier command of its id is done. Commands that
set what the vehicle does (mode changes, take-off, mission start, return, land: ``NEWEST_WINS``)
do not wait: the newest wins, and an earlier one still being retried stops at once with
``CommandSuperseded``. Otherwise a retry of a mode change whose ACK was lost could go out after
a newer one and undo it (seen: a guided-mode retry after the resume of the mission).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections import deque
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav

from fleetctl.link import LinkTimeout, VehicleLink

__all__ = [
    "NEWEST_WINS",
    "CommandClient",
    "CommandDenied",
    "CommandError",
    "CommandPolicy",
    "CommandSuperseded",
    "CommandTimeout",
]

_REASON_WINDOW_S = 0.3  # STATUSTEXT this close before the command or after its ACK is its reason


class CommandError(Exception):
    """A command that did not succeed."""

    def __init__(self, sysid: int, command: int, message: str) -> None:
        super().__init__(message)
        self.sysid = sysid
        self.command = command


class CommandDenied(CommandError):
    """The vehicle answered with a result other than ACCEPTED."""

    def __init__(self, sysid: int, command: int, result: int, reason: str) -> None:
        self.result = result
        self.reason = reason
        name = command_name(command)
        text = f"vehicle {sysid}: {name} {result_name(result)}"
        super().__init__(sysid, command, f"{text}: {reason}" if reason else text)


class CommandTimeout(CommandError):
    """No COMMAND_ACK after every retry."""


class CommandSuperseded(CommandError):
    """A newer command of ``NEWEST_WINS`` was sent to the vehicle before this one was
    acknowledged: this one is no longer sent (the newer one decides what the vehicle does)."""


NEWEST_WINS = frozenset(
    {
        mav.MAV_CMD_DO_SET_MODE,
        mav.MAV_CMD_NAV_TAKEOFF,
        mav.MAV_CMD_MISSION_START,
        mav.MAV_CMD_NAV_RETURN_TO_LAUNCH,
        mav.MAV_CMD_NAV_LAND,
        mav.MAV_CMD_DO_PAUSE_CONTINUE,
        mav.MAV_CMD_DO_REPOSITION,
    }
)
"""Commands that set what the vehicle is doing: of these, only the newest is sent."""


def command_name(command: int) -> str:
    entry = mav.enums["MAV_CMD"].get(command)
    return entry.name.removeprefix("MAV_CMD_") if entry is not None else f"command {command}"


def result_name(result: int) -> str:
    entry = mav.enums["MAV_RESULT"].get(result)
    return entry.name.removeprefix("MAV_RESULT_") if entry is not None else f"result {result}"


@dataclass(frozen=True)
class CommandPolicy:
    """Timeouts (wall seconds) and retries (research: about 1 s × 3, longer after IN_PROGRESS)."""

    ack_timeout_s: float = 1.0
    retries: int = 3
    in_progress_timeout_s: float = 30.0


class CommandClient:
    """Sends commands to one vehicle's autopilot (component 1)."""

    def __init__(self, link: VehicleLink, policy: CommandPolicy | None = None) -> None:
        self.link = link
        self.policy = policy or CommandPolicy()
        self.sent = 0
        self.retransmissions = 0
        self._texts: deque[tuple[float, int, str]] = deque(maxlen=32)
        self._queues: dict[int, asyncio.Lock] = {}
        self._newest: asyncio.Event | None = None  # set: the NEWEST_WINS command in flight lost
        link.subscribe("STATUSTEXT", self._on_text)

    @property
    def deciding(self) -> bool:
        """A ``NEWEST_WINS`` command (a mode change, take-off, start, return, ...) awaits its
        ACK: another concern should not start steering the vehicle meanwhile."""
        return self._newest is not None

    def _on_text(self, msg: Any) -> None:
        self._texts.append((time.monotonic(), msg.severity, msg.text))

    def recent_texts(
        self, since_wall: float, max_severity: int = mav.MAV_SEVERITY_DEBUG
    ) -> list[str]:
        """STATUSTEXT lines received since ``since_wall`` (monotonic seconds), of severity
        ``max_severity`` or more urgent (MAV_SEVERITY: 0 emergency .. 7 debug)."""
        return [text for t, sev, text in self._texts if t >= since_wall and sev <= max_severity]

    async def long(self, command: int, *params: float, policy: CommandPolicy | None = None) -> int:
        """Send COMMAND_LONG (params 1..7, missing ones 0); returns MAV_RESULT_ACCEPTED."""
        p = [float(x) for x in params] + [0.0] * (7 - len(params))

        def build(attempt: int) -> Any:
            return self.link.mav.command_long_encode(
                self.link.sysid, self.link.compid, command, min(attempt, 255), *p
            )

        return await self._run(command, build, policy or self.policy)

    async def int_(
        self,
        command: int,
        frame: int,
        params: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0),
        lat_deg: float = 0.0,
        lon_deg: float = 0.0,
        alt_m: float = 0.0,
        policy: CommandPolicy | None = None,
    ) -> int:
        """Send COMMAND_INT (positions in degrees / metres in ``frame``); MAV_RESULT_ACCEPTED."""
        x = round(lat_deg * 1e7) if math.isfinite(lat_deg) else 0
        y = round(lon_deg * 1e7) if math.isfinite(lon_deg) else 0

        def build(attempt: int) -> Any:
            return self.link.mav.command_int_encode(
                self.link.sysid, self.link.compid, frame, command, 0, 0, *params, x, y, alt_m
            )

        return await self._run(command, build, policy or self.policy)

    async def _run(self, command: int, build: Any, policy: CommandPolicy) -> int:
        if command in NEWEST_WINS:
            if self._newest is not None:
                self._newest.set()
            mine = self._newest = asyncio.Event()
            try:
                return await self._attempts(command, build, policy, mine)
            finally:
                if self._newest is mine:
                    self._newest = None
        queue = self._queues.setdefault(command, asyncio.Lock())
        async with queue:
            return await self._attempts(command, build, policy, None)

    async def _ack(self, timeout_s: float, predicate: Any, superseded: asyncio.Event | None) -> Any:
        """The COMMAND_ACK matching ``predicate`` (LinkTimeout); None once ``superseded``."""
        if superseded is None:
            return await self.link.wait_for("COMMAND_ACK", timeout_s, predicate)
        ack = asyncio.ensure_future(self.link.wait_for("COMMAND_ACK", timeout_s, predicate))
        lost = asyncio.ensure_future(superseded.wait())
        try:
            await asyncio.wait((ack, lost), return_when=asyncio.FIRST_COMPLETED)
        finally:
            for task in (ack, lost):
                task.cancel()
        if superseded.is_set():
            with contextlib.suppress(asyncio.CancelledError, LinkTimeout):
                await ack
            return None
        return ack.result()

    async def _attempts(
        self, command: int, build: Any, policy: CommandPolicy, superseded: asyncio.Event | None
    ) -> int:
        link = self.link
        started = time.monotonic() - _REASON_WINDOW_S

        def given_up() -> CommandSuperseded:
            return CommandSuperseded(
                link.sysid,
                command,
                f"vehicle {link.sysid}: {command_name(command)} superseded by a newer command",
            )

        def is_ack(msg: Any) -> bool:
            return msg.command == command

        retries = link.retries(policy.retries)
        for attempt in range(retries + 1):
            if attempt:
                self.retransmissions += 1
            link.send(build(attempt))
            self.sent += 1
            try:
                ack = await self._ack(link.answer_timeout(policy.ack_timeout_s), is_ack, superseded)
            except LinkTimeout:
                continue
            if ack is None:
                raise given_up()
            if ack.result == mav.MAV_RESULT_IN_PROGRESS:
                try:
                    ack = await self._ack(
                        policy.in_progress_timeout_s,
                        lambda m: is_ack(m) and m.result != mav.MAV_RESULT_IN_PROGRESS,
                        superseded,
                    )
                except LinkTimeout:
                    break
                if ack is None:
                    raise given_up()
            if ack.result == mav.MAV_RESULT_ACCEPTED:
                return ack.result
            if not self.recent_texts(started + _REASON_WINDOW_S - 0.05):
                await asyncio.sleep(_REASON_WINDOW_S)  # PX4 may send the reason after the ACK
            # refusals are warnings or worse; "Flight plan received" (info) is not a reason
            texts = self.recent_texts(started, mav.MAV_SEVERITY_WARNING) or self.recent_texts(
                started
            )
            reason = "; ".join(dict.fromkeys(texts))
            raise CommandDenied(link.sysid, command, ack.result, reason)
        raise CommandTimeout(
            link.sysid,
            command,
            f"vehicle {link.sysid}: {command_name(command)} not acknowledged "
            f"({retries + 1} tries, {policy.ack_timeout_s:g} s each)",
        )
