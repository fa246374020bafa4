"""The mission's MQTT bus: telemetry, events, coverage, plan and status out; operator commands in.

Topic layout (``P`` is the topic prefix, default ``fleetctl``; ``M`` the mission id; every
payload is one UTF-8 JSON object; "retained" topics keep their last message on the broker for
clients that subscribe later):

============================ ====== ======== ================================================
topic                        QoS    retained what
============================ ====== ======== ================================================
``P/M/status``               1      yes      ``{"status": "online"|"offline", ...}``; the
                                             MQTT last will says ``offline`` (reason
                                             ``connection lost``) if the mission vanishes
``P/M/telemetry/<vehicle>``  0      no       one vehicle's state, at most 2 Hz per vehicle
                                             (newer states replace unsent older ones)
``P/M/events``               1      no       mission events (``{"event": ..., ...}``)
``P/M/coverage``             0      yes      coverage progress
``P/M/plan``                 1      yes      the current plan (re-published on change)
``P/M/report``               1      yes      the final report
``P/M/cmd``                  1      no       operator commands, in (``operator_commands``)
``P/M/cmd/reply``            1      no       ``{"id", "type", "accepted", "reason", ...}``
``P/M/cmd/schema``           1      yes      the JSON Schema of the commands
============================ ====== ======== ================================================

On connecting, the bus clears (empty retained payload) the plan, coverage and report a previous
run under the same mission id left, until this run publishes its own.

Every outgoing payload gets ``"mission"`` and ``"time"`` (UNIX seconds, wall clock) unless it
has them; NaN and infinities become null.

``MissionBus`` never blocks or slows its caller: the ``publish_*`` methods and
``IncomingCommand.reply`` are plain functions that only queue (a bounded queue: when full the
oldest message is dropped and counted; telemetry is coalesced to the latest state per vehicle).
One background task connects, sends and receives; if the broker is unreachable or goes away it
reconnects with exponential backoff (0.25 s doubling to 5 s) and re-publishes the status, the
schema and the retained state (plan, coverage, report). Every wait has a timeout.

Configuration (``BusConfig``): the broker URL (``mqtt://host[:1883]`` or
``mqtts://host[:8883]`` for TLS), username and password, the CA file or ``insecure`` (TLS
without verification), client id, topic prefix, keepalive. ``load_bus_config`` reads a YAML
file with those keys (``--bus-config FILE``) under CLI overrides; the password may come from
the environment variable ``FLEETCTL_MQTT_PASSWORD`` (which wins over the file, so shared
config files need not hold it); a user and password in the URL win over both.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import json
import logging
import math
import os
import re
import ssl
import time
from collections.abc import AsyncIterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import unquote, urlsplit

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from fleetctl.operator_commands import command_schema, parse_command

__all__ = [
    "PASSWORD_ENV",
    "BusConfig",
    "BusConfigError",
    "IncomingCommand",
    "MissionBus",
    "Topics",
    "encode_payload",
    "load_bus_config",
]

PASSWORD_ENV = "FLEETCTL_MQTT_PASSWORD"
TELEMETRY_HZ = 2.0
"""Most telemetry messages per second per vehicle."""

_BATCH = 50  # queued messages sent between two looks at the telemetry
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
_PREFIX = re.compile(r"^[A-Za-z0-9_.-]+(/[A-Za-z0-9_.-]+)*$")
_LOG = logging.getLogger("fleetctl.bus")


class BusConfigError(ValueError):
    """The bus configuration is unusable; ``str()`` is one line (what, where, how to fix)."""


# --------------------------------------------------------------------------- configuration


class BusConfig(BaseModel):
    """Where and how to reach the MQTT broker (times in seconds)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    broker: str = Field(description="mqtt://host[:port] or mqtts://host[:port] (TLS)")
    username: str | None = None
    password: str | None = Field(default=None, repr=False)
    ca_file: Path | None = Field(default=None, description="TLS: CA certificates (PEM)")
    insecure: bool = Field(default=False, description="TLS without certificate checks")
    client_id: str | None = None
    topic_prefix: str = "fleetctl"
    keepalive_s: int = Field(default=10, ge=2, le=600)
    timeout_s: float = Field(default=5.0, gt=0.0, le=120.0)

    @field_validator("broker")
    @classmethod
    def _check_broker(cls, v: str) -> str:
        parts = urlsplit(v)
        if parts.scheme not in ("mqtt", "mqtts"):
            raise ValueError(
                f"{v!r} is not an mqtt:// or mqtts:// URL; give e.g. mqtt://127.0.0.1:1883"
            )
        if not parts.hostname:
            raise ValueError(f"{v!r} has no host; give e.g. mqtt://127.0.0.1:1883")
        try:
            port = parts.port
        except ValueError:
            raise ValueError(f"{v!r} has a bad port; give a number in 1..65535") from None
        if port == 0:
            raise ValueError(f"{v!r} has port 0; give a number in 1..65535")
        if parts.path not in ("", "/") or parts.query or parts.fragment:
            raise ValueError(f"{v!r} has a path or query; give only mqtt[s]://host[:port]")
        return v

    @field_validator("topic_prefix")
    @classmethod
    def _check_prefix(cls, v: str) -> str:
        if not _PREFIX.match(v):
            raise ValueError(
                f"{v!r} is not a topic prefix; use letters, digits, '_', '.', '-' "
                "in '/'-separated levels (no wildcards, no leading or trailing '/')"
            )
        return v

    @property
    def tls(self) -> bool:
        return urlsplit(self.broker).scheme == "mqtts"

    @property
    def host(self) -> str:
        return urlsplit(self.broker).hostname or ""

    @property
    def port(self) -> int:
        return urlsplit(self.broker).port or (8883 if self.tls else 1883)

    def credentials(self) -> tuple[str | None, str | None]:
        """(username, password): those in the URL if it has them, else the config's."""
        parts = urlsplit(self.broker)
        user = unquote(parts.username) if parts.username else self.username
        password = unquote(parts.password) if parts.password else self.password
        return user, password

    def tls_context(self) -> ssl.SSLContext | None:
        """The TLS context for mqtts:// (None for mqtt://)."""
        if not self.tls:
            return None
        context = ssl.create_default_context(
            cafile=str(self.ca_file) if self.ca_file is not None else None
        )
        if self.insecure:
            context.check_hostname = False
            context.verify_mode = ssl.CERT_NONE
        return context

    def display(self) -> str:
        """The broker URL without credentials, for messages."""
        return f"{'mqtts' if self.tls else 'mqtt'}://{self.host}:{self.port}"


def _config_error(exc: ValidationError, source: str) -> BusConfigError:
    err = exc.errors(include_url=False)[0]
    key = ".".join(str(p) for p in err["loc"]) or "the bus config"
    if err["type"] == "extra_forbidden":
        known = ", ".join(BusConfig.model_fields)
        return BusConfigError(f"{source}: {key}: not a bus setting; known: {known}")
    if err["type"] == "missing":
        return BusConfigError(f"{source}: {key}: missing; give --broker URL or 'broker:'")
    message = str(err["msg"]).removeprefix("Value error, ")
    return BusConfigError(f"{source}: {key}: {message}")


def load_bus_config(
    path: Path | None = None,
    *,
    broker: str | None = None,
    username: str | None = None,
    client_id: str | None = None,
    env: Mapping[str, str] | None = None,
) -> BusConfig:
    """The bus config from the YAML file ``path`` (keys of ``BusConfig``) with the given
    values (CLI flags) on top and the password from ``FLEETCTL_MQTT_PASSWORD`` if set.
    Raises BusConfigError (one line) for an unreadable file or invalid values."""
    import yaml

    env = os.environ if env is None else env
    data: dict[str, Any] = {}
    source = "--broker" if path is None else str(path)
    if path is not None:
        try:
            text = path.read_text(encoding="utf-8")
        except FileNotFoundError:
            raise BusConfigError(f"{path}: no such bus config file; check the path") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise BusConfigError(f"{path}: cannot read the bus config file: {exc}") from None
        try:
            loaded = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            mark = getattr(exc, "problem_mark", None)
            where = f" (line {mark.line + 1})" if mark is not None else ""
            raise BusConfigError(f"{path}: not valid YAML{where}; fix the syntax") from None
        if loaded is None:
            loaded = {}
        if not isinstance(loaded, dict):
            raise BusConfigError(f"{path}: the bus config must be a mapping of settings")
        data.update(loaded)
    for key, value in (("broker", broker), ("username", username), ("client_id", client_id)):
        if value is not None:
            data[key] = value
    if env.get(PASSWORD_ENV):
        data["password"] = env[PASSWORD_ENV]
    if "broker" not in data:
        raise BusConfigError(f"{source}: no broker; give --broker mqtt://HOST:PORT")
    try:
        config = BusConfig.model_validate(data)
    except ValidationError as exc:
        raise _config_error(exc, source) from None
    if config.ca_file is not None and not config.ca_file.is_file():
        raise BusConfigError(f"{source}: ca_file {config.ca_file}: no such file")
    return config


def check_name(value: str, what: str) -> str:
    """``value`` if it can be a topic level (mission or vehicle id), else ValueError."""
    if not isinstance(value, str) or not _NAME.match(value):
        raise ValueError(
            f"{what} {value!r}: use 1-64 letters, digits, '_', '.', '-' (starting with a "
            "letter or digit)"
        )
    return value


# ------------------------------------------------------------------------------ topics, JSON


@dataclass(frozen=True)
class Topics:
    """The topics of one mission (see the module docstring)."""

    prefix: str
    mission: str

    @property
    def base(self) -> str:
        return f"{self.prefix}/{self.mission}"

    def telemetry(self, vehicle_id: str) -> str:
        return f"{self.base}/telemetry/{vehicle_id}"

    @property
    def all(self) -> str:
        return f"{self.base}/#"

    @property
    def events(self) -> str:
        return f"{self.base}/events"

    @property
    def coverage(self) -> str:
        return f"{self.base}/coverage"

    @property
    def plan(self) -> str:
        return f"{self.base}/plan"

    @property
    def report(self) -> str:
        return f"{self.base}/report"

    @property
    def status(self) -> str:
        return f"{self.base}/status"

    @property
    def cmd(self) -> str:
        return f"{self.base}/cmd"

    @property
    def reply(self) -> str:
        return f"{self.base}/cmd/reply"

    @property
    def schema(self) -> str:
        return f"{self.base}/cmd/schema"

    def kind(self, topic: str) -> tuple[str, str | None]:
        """(kind, vehicle) of a topic of this mission: kind is telemetry, events, coverage,
        plan, report, status, cmd, reply, schema, or other."""
        rest = topic.removeprefix(self.base + "/") if topic.startswith(self.base + "/") else ""
        if rest.startswith("telemetry/"):
            return "telemetry", rest.removeprefix("telemetry/")
        names = {
            "events": "events",
            "coverage": "coverage",
            "plan": "plan",
            "report": "report",
            "status": "status",
            "cmd": "cmd",
            "cmd/reply": "reply",
            "cmd/schema": "schema",
        }
        return names.get(rest, "other"), None


def _clean(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple | set | frozenset):
        return [_clean(v) for v in value]
    return value


def encode_payload(data: Mapping[str, Any]) -> bytes:
    """``data`` as compact UTF-8 JSON; NaN and infinities become null, unknown objects str."""
    return json.dumps(
        _clean(data), separators=(",", ":"), allow_nan=False, default=str, ensure_ascii=False
    ).encode("utf-8")


# --------------------------------------------------------------------------------- the bus


@dataclass(frozen=True)
class _Out:
    topic: str
    payload: bytes
    qos: int
    retain: bool


@dataclass
class IncomingCommand:
    """A validated operator command (``command``: an ``operator_commands`` model) and the way
    to answer it: ``reply(accepted, reason, **extra)`` once (later calls are ignored)."""

    command: Any
    received_at: float
    _bus: MissionBus = field(repr=False)
    replied: bool = False

    @property
    def id(self) -> str:
        return str(self.command.id)

    @property
    def type(self) -> str:
        return str(self.command.type)

    def reply(self, accepted: bool, reason: str = "", **extra: Any) -> bool:
        """Publish the reply (queued; returns at once). False if already replied."""
        if self.replied:
            return False
        self.replied = True
        self._bus._reply(self.id, self.type, accepted, reason, **extra)
        return True


@dataclass
class BusStats:
    """Counters of one MissionBus."""

    sent: int = 0
    dropped: int = 0
    connects: int = 0
    commands_received: int = 0
    commands_rejected: int = 0


class MissionBus:
    """The MQTT bus of one mission: ``async with MissionBus(config, mission_id) as bus:``.

    Entering starts the background connection and returns at once (``wait_connected``
    waits for the broker); leaving publishes what is queued (within ``close_timeout_s``),
    the ``offline`` status, and disconnects. The ``publish_*`` methods return at once."""

    def __init__(
        self,
        config: BusConfig,
        mission_id: str,
        *,
        accept_commands: bool = True,
        queue_size: int = 1000,
        command_queue_size: int = 64,
        telemetry_hz: float = TELEMETRY_HZ,
        close_timeout_s: float = 3.0,
        backoff_s: tuple[float, float] = (0.25, 5.0),
    ) -> None:
        check_name(mission_id, "mission id")
        self.config = config
        self.mission_id = mission_id
        self.topics = Topics(config.topic_prefix, mission_id)
        self.accept_commands = accept_commands
        self.stats = BusStats()
        self.last_error: str | None = None
        self._interval_s = 1.0 / telemetry_hz
        self._close_timeout_s = close_timeout_s
        self._backoff_s = backoff_s
        self._outbox: collections.deque[_Out] = collections.deque()
        self._queue_size = queue_size
        self._telemetry: dict[str, bytes] = {}  # latest unsent state per vehicle
        self._telemetry_sent: dict[str, float] = {}  # loop time of the last send per vehicle
        self._retained: dict[str, _Out] = {}  # latest plan / coverage / report by topic
        self._retained_dirty: set[str] = set()
        self._commands: asyncio.Queue[IncomingCommand | None] = asyncio.Queue(command_queue_size)
        self._seen_ids: collections.OrderedDict[str, None] = collections.OrderedDict()
        self._wake = asyncio.Event()
        self._stopping = asyncio.Event()
        self._connected = asyncio.Event()
        self._task: asyncio.Task[None] | None = None
        self._stop_deadline = math.inf

    # ---------------------------------------------------------------- lifecycle

    async def __aenter__(self) -> MissionBus:
        self._task = asyncio.create_task(self._run(), name=f"bus-{self.mission_id}")
        return self

    async def __aexit__(self, *exc_info: object) -> None:
        await self.aclose()

    async def aclose(self) -> None:
        """Flush (bounded by ``close_timeout_s``), publish ``offline``, disconnect."""
        if self._task is None:
            return
        # the sender publishes what it can until the deadline, then the offline status
        self._stop_deadline = asyncio.get_running_loop().time() + 0.7 * self._close_timeout_s
        self._stopping.set()
        self._wake.set()
        task, self._task = self._task, None
        if not self._connected.is_set():
            task.cancel()
        try:
            # asyncio.wait, not wait_for: on 3.11 wait_for can swallow our caller's cancel
            await asyncio.wait({task}, timeout=self._close_timeout_s)
        finally:
            if not task.done():
                task.cancel()
                await asyncio.wait({task}, timeout=1.0)
            if task.done() and not task.cancelled() and task.exception() is not None:
                _LOG.debug("bus task ended with %r", task.exception())
            with contextlib.suppress(asyncio.QueueFull):
                self._commands.put_nowait(None)  # ends commands()

    @property
    def connected(self) -> bool:
        """Whether the broker connection is up now."""
        return self._connected.is_set()

    async def wait_connected(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` for the broker connection; whether it is up."""
        try:
            async with asyncio.timeout(timeout_s):
                await self._connected.wait()
        except TimeoutError:
            return False
        return True

    # ----------------------------------------------------------------- publishing

    def publish_telemetry(self, vehicle_id: str, data: Mapping[str, Any]) -> None:
        """One vehicle's state; sent at most ``telemetry_hz`` per vehicle (the latest wins)."""
        check_name(vehicle_id, "vehicle id")
        self._telemetry[vehicle_id] = self._encode({"vehicle": vehicle_id, **data})
        self._wake.set()

    def publish_event(self, data: Mapping[str, Any]) -> None:
        """A mission event (e.g. ``{"event": "vehicle_lost", "vehicle": "uav3"}``)."""
        self._enqueue(_Out(self.topics.events, self._encode(data), 1, False))

    def publish_coverage(self, data: Mapping[str, Any]) -> None:
        """Coverage progress (e.g. ``{"coverage": 0.42, "target_coverage": 0.95}``); retained."""
        self._set_retained(_Out(self.topics.coverage, self._encode(data), 0, True))

    def publish_plan(self, data: Mapping[str, Any]) -> None:
        """The current plan (e.g. plan.geojson's content); retained."""
        self._set_retained(_Out(self.topics.plan, self._encode(data), 1, True))

    def publish_report(self, data: Mapping[str, Any]) -> None:
        """The final report; retained. ``mission watch`` ends when it arrives."""
        self._set_retained(_Out(self.topics.report, self._encode(data), 1, True))

    async def commands(self) -> AsyncIterator[IncomingCommand]:
        """Validated operator commands, in arrival order, until the bus closes (one consumer).
        Invalid ones never come out: they are answered ``accepted: false`` with the reason."""
        while True:
            item = await self._commands.get()
            if item is None:
                return
            yield item

    # ------------------------------------------------------------------ internals

    def _encode(self, data: Mapping[str, Any]) -> bytes:
        return encode_payload({"mission": self.mission_id, "time": round(time.time(), 3), **data})

    def _enqueue(self, out: _Out) -> None:
        if len(self._outbox) >= self._queue_size:
            dropped = self._outbox.popleft()
            self.stats.dropped += 1
            if self._retained.get(dropped.topic) is dropped:  # the latest state: keep it
                self._retained_dirty.add(dropped.topic)
        self._outbox.append(out)
        self._wake.set()

    def _set_retained(self, out: _Out) -> None:
        """Queued in order with the rest (a report comes after the events before it) and kept
        to be re-published after a reconnect."""
        self._retained[out.topic] = out
        self._enqueue(out)

    def _reply(
        self, cid: str | None, ctype: str | None, accepted: bool, reason: str, **extra: Any
    ) -> None:
        data = {"id": cid, "type": ctype, "accepted": bool(accepted), "reason": reason, **extra}
        self._enqueue(_Out(self.topics.reply, self._encode(data), 1, False))

    def _status(self, status: str, reason: str) -> bytes:
        return self._encode({"status": status, "reason": reason})

    def _on_command(self, payload: bytes) -> None:
        self.stats.commands_received += 1
        verdict = parse_command(payload)
        reason = verdict.reason
        if verdict.ok and verdict.id in self._seen_ids:
            reason = f"duplicate command id {verdict.id!r}; give each command a new id"
        elif verdict.ok and not self.accept_commands:
            reason = f"mission {self.mission_id} does not take operator commands"
        if reason:
            self.stats.commands_rejected += 1
            self._reply(verdict.id, verdict.type, False, reason)
            return
        assert verdict.id is not None
        self._seen_ids[verdict.id] = None
        while len(self._seen_ids) > 10_000:
            self._seen_ids.popitem(last=False)
        item = IncomingCommand(verdict.command, time.time(), self)
        try:
            self._commands.put_nowait(item)
        except asyncio.QueueFull:
            self.stats.commands_rejected += 1
            item.reply(False, "the mission is busy: too many commands waiting; retry later")

    def _client(self) -> Any:
        import aiomqtt

        user, password = self.config.credentials()
        offline = self._status("offline", "connection lost")
        return aiomqtt.Client(
            self.config.host,
            self.config.port,
            username=user,
            password=password,
            identifier=self.config.client_id,
            will=aiomqtt.Will(self.topics.status, offline, qos=1, retain=True),
            timeout=self.config.timeout_s,
            keepalive=self.config.keepalive_s,
            tls_context=self.config.tls_context(),
            tls_insecure=True if self.config.insecure and self.config.tls else None,
            logger=_LOG,
        )

    async def _run(self) -> None:
        import aiomqtt

        delay = self._backoff_s[0]
        while not self._stopping.is_set():
            try:
                client = self._client()
                async with client:
                    delay = self._backoff_s[0]
                    await self._serve(client)
                    return
            except (aiomqtt.MqttError, OSError, ssl.SSLError) as exc:
                self.last_error = str(exc) or type(exc).__name__
                _LOG.debug("bus %s: %s", self.config.display(), self.last_error)
            except Exception as exc:  # never let the bus task die: log and reconnect
                self.last_error = f"{type(exc).__name__}: {exc}"
                _LOG.warning("bus %s: unexpected %s", self.config.display(), self.last_error)
            finally:
                self._connected.clear()
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(delay):
                    await self._stopping.wait()
            delay = min(delay * 2.0, self._backoff_s[1])

    async def _serve(self, client: Any) -> None:
        """One connection: status, schema and retained state, then send and receive until the
        bus stops (returns) or the connection fails (raises MqttError)."""
        timeout = self.config.timeout_s
        # subscribed before "online": an operator who sees it may send a command at once
        await client.subscribe(self.topics.cmd, qos=1, timeout=timeout)
        await client.publish(
            self.topics.status, self._status("online", ""), qos=1, retain=True, timeout=timeout
        )
        await client.publish(
            self.topics.schema,
            encode_payload(command_schema()),
            qos=1,
            retain=True,
            timeout=timeout,
        )
        for topic in (self.topics.plan, self.topics.coverage, self.topics.report):
            if topic not in self._retained:  # a previous run's, under the same mission id
                await client.publish(topic, b"", qos=1, retain=True, timeout=timeout)
        if self.stats.connects:  # a reconnect: the broker may have lost them
            self._retained_dirty.update(self._retained)
        self._connected.set()  # ready: commands sent from now on are received
        self.stats.connects += 1
        self.last_error = None
        receiver = asyncio.create_task(self._receive(client))
        try:
            await self._send(client, receiver)
        finally:
            receiver.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await receiver

    async def _receive(self, client: Any) -> None:
        async for message in client.messages:
            if str(message.topic) == self.topics.cmd and isinstance(
                message.payload, bytes | bytearray
            ):
                self._on_command(bytes(message.payload))

    async def _send(self, client: Any, receiver: asyncio.Task[None]) -> None:
        loop = asyncio.get_running_loop()
        timeout = self.config.timeout_s
        while True:
            if receiver.done():  # the connection broke under the receiver
                receiver.result()
                raise OSError("connection lost")
            self._wake.clear()
            while self._retained_dirty:
                out = self._retained[self._retained_dirty.pop()]
                try:
                    await client.publish(
                        out.topic, out.payload, out.qos, out.retain, timeout=timeout
                    )
                except BaseException:
                    self._retained_dirty.add(out.topic)
                    raise
                self.stats.sent += 1
            stopping = self._stopping.is_set()
            batch = len(self._outbox) if stopping else min(len(self._outbox), _BATCH)
            for _ in range(batch):  # in batches: a backlog does not hold telemetry back
                if stopping and loop.time() > self._stop_deadline:
                    break  # closing: what is left is dropped, the offline status is not
                out = self._outbox.popleft()
                try:
                    await client.publish(
                        out.topic, out.payload, out.qos, out.retain, timeout=timeout
                    )
                except BaseException:
                    self._outbox.appendleft(out)
                    raise
                self.stats.sent += 1
            now = loop.time()
            next_due = math.inf
            for vehicle_id in list(self._telemetry):
                due = self._telemetry_sent.get(vehicle_id, -math.inf) + self._interval_s
                if due > now:
                    next_due = min(next_due, due)
                    continue
                payload = self._telemetry.pop(vehicle_id)
                self._telemetry_sent[vehicle_id] = loop.time()
                await client.publish(
                    self.topics.telemetry(vehicle_id), payload, 0, False, timeout=timeout
                )
                self.stats.sent += 1
                next_due = min(next_due, loop.time() + self._interval_s)
            if stopping:
                await client.publish(
                    self.topics.status,
                    self._status("offline", "mission ended"),
                    qos=1,
                    retain=True,
                    timeout=timeout,
                )
                return
            wait = min(1.0, max(next_due - loop.time(), 0.0)) if self._telemetry else 1.0
            if self._outbox or self._retained_dirty:
                wait = 0.0
            waiter = asyncio.ensure_future(self._wake.wait())
            await asyncio.wait({waiter, receiver}, timeout=wait, return_when="FIRST_COMPLETED")
            waiter.cancel()
