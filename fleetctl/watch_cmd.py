"""``fleetctl mission watch`` and ``fleetctl mission cmd``: follow and steer a mission over MQTT.

``mission watch --broker URL --mission ID`` subscribes to the mission's topics (``bus.py``) and
shows a live table of the vehicles (from telemetry), the coverage progress and event lines;
``--json`` prints one JSON object per received message instead (``topic``, ``kind``,
``vehicle``, ``retained``, ``payload``); once subscribed it says so in one line on stderr.
It ends (exit 0) when the mission publishes its report
or goes offline; if the mission is already offline when it starts, it shows the last retained
state and ends (``--wait`` keeps waiting for the mission to come online). Ctrl-C: exit 130.

``mission cmd --broker URL --mission ID TYPE [ARGS]`` sends one operator command and waits
(``--timeout``, default 30 s: a re-plan's reply comes once the new missions fly) for the
mission's reply: exit 0 accepted, 1 rejected, 2 bad input, no reply, mission offline or broker
unreachable (one line ``error: ...`` on stderr).
``mission cmd schema [FILE]`` prints or writes the commands' JSON Schema (no broker needed).

Start-up stays light: aiomqtt, rich and shapely are imported inside the commands.
"""

from __future__ import annotations

import asyncio
import json
import signal
import sys
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, NoReturn

import typer

if TYPE_CHECKING:
    from fleetctl.bus import BusConfig, Topics

__all__ = ["cmd_app", "mission_watch", "send_command", "watch_mission"]

EXIT_ERROR = 2
EXIT_REJECTED = 1
EXIT_INTERRUPTED = 130


class BusCliError(Exception):
    """An operator-fixable problem (bad input, broker unreachable, no reply): one line."""


def _fail(message: str) -> NoReturn:
    line = " ".join(str(message).split())
    typer.echo(f"error: {line}", err=True)
    raise typer.Exit(code=EXIT_ERROR)


def _config(broker: str | None, bus_config: Path | None) -> BusConfig:
    from fleetctl.bus import BusConfigError, load_bus_config

    try:
        return load_bus_config(bus_config, broker=broker)
    except BusConfigError as exc:
        _fail(str(exc))


def _check_mission(mission: str | None) -> str:
    from fleetctl.bus import check_name

    if mission is None:
        _fail("no mission id; give --mission ID (the id `mission fly` publishes under)")
    try:
        return check_name(mission, "--mission")
    except ValueError as exc:
        _fail(str(exc))


def _client(config: BusConfig, *, identifier: str | None = None) -> Any:
    import aiomqtt

    user, password = config.credentials()
    return aiomqtt.Client(
        config.host,
        config.port,
        username=user,
        password=password,
        identifier=identifier or config.client_id,
        timeout=config.timeout_s,
        keepalive=config.keepalive_s,
        tls_context=config.tls_context(),
        tls_insecure=True if config.insecure and config.tls else None,
    )


def _unreachable(config: BusConfig, exc: BaseException) -> BusCliError:
    reason = str(exc) or type(exc).__name__
    hint = (
        "check --broker, the username and FLEETCTL_MQTT_PASSWORD"
        if "authori" in reason.lower() or "password" in reason.lower()
        else "check --broker and that the broker runs"
    )
    return BusCliError(f"broker {config.display()}: cannot connect ({reason}); {hint}")


def _decode(payload: Any) -> Any:
    if isinstance(payload, bytes | bytearray):
        try:
            return json.loads(payload.decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError):
            return payload.decode("utf-8", errors="replace")
    return payload


async def _interruptible(coro: Any) -> Any:
    """Run ``coro``; SIGINT/SIGTERM cancel it and raise KeyboardInterrupt here."""
    loop = asyncio.get_running_loop()
    task = asyncio.ensure_future(coro)
    interrupted = False

    def interrupt() -> None:
        nonlocal interrupted
        interrupted = True
        task.cancel()

    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, interrupt)
    try:
        return await task
    except asyncio.CancelledError:
        if interrupted:
            raise KeyboardInterrupt from None
        raise
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)


# ------------------------------------------------------------------------------ mission cmd


async def send_command(
    config: BusConfig, mission: str, command: dict[str, Any], timeout_s: float
) -> dict[str, Any]:
    """Publish ``command`` to the mission's command topic and return its reply (the one with
    the command's id). Raises BusCliError: broker unreachable, mission offline, no reply."""
    import aiomqtt

    from fleetctl.bus import Topics, encode_payload

    topics = Topics(config.topic_prefix, mission)
    deadline = time.monotonic() + timeout_s
    try:
        async with asyncio.timeout(timeout_s):
            async with _client(config) as client:
                await client.subscribe(topics.reply, qos=1)
                await client.subscribe(topics.status, qos=1)
                await client.publish(topics.cmd, encode_payload(command), qos=1)
                async for message in client.messages:
                    data = _decode(message.payload)
                    if not isinstance(data, dict):
                        continue
                    if str(message.topic) == topics.status and data.get("status") == "offline":
                        raise BusCliError(
                            f"mission {mission} is offline on {config.display()} "
                            f"({data.get('reason') or 'no reason given'}); nobody took the "
                            "command"
                        )
                    if str(message.topic) == topics.reply and data.get("id") == command["id"]:
                        return data
    except TimeoutError:
        waited = timeout_s - max(deadline - time.monotonic(), 0.0)
        raise BusCliError(
            f"no reply from mission {mission} on {config.display()} within {waited:.1f} s; "
            "check --mission, that the mission flies with this broker, or raise --timeout"
        ) from None
    except aiomqtt.MqttError as exc:
        raise _unreachable(config, exc) from None
    raise BusCliError(f"broker {config.display()} closed the connection before the reply")


def _read_polygon(path: Path) -> dict[str, Any]:
    """The one Polygon geometry of a GeoJSON file (a Polygon, a Feature, a FeatureCollection of
    one feature, or a MultiPolygon of one polygon); BusCliError otherwise."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise BusCliError(f"{path}: no such GeoJSON file; check the path") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise BusCliError(f"{path}: cannot read the GeoJSON file: {exc}") from None
    except json.JSONDecodeError as exc:
        raise BusCliError(f"{path}: not JSON (line {exc.lineno}): {exc.msg}") from None
    geometries: list[Any] = []

    def walk(obj: Any) -> None:
        if not isinstance(obj, dict):
            raise BusCliError(f"{path}: not a GeoJSON object; give a Polygon or a Feature")
        kind = obj.get("type")
        if kind == "FeatureCollection":
            for feature in obj.get("features") or []:
                walk(feature)
        elif kind == "Feature":
            walk(obj.get("geometry"))
        elif kind == "MultiPolygon":
            for coords in obj.get("coordinates") or []:
                geometries.append({"type": "Polygon", "coordinates": coords})
        elif kind == "Polygon":
            geometries.append({"type": "Polygon", "coordinates": obj.get("coordinates")})
        else:
            raise BusCliError(f"{path}: a GeoJSON {kind!r}; give a Polygon (lon/lat, WGS84)")

    walk(data)
    if len(geometries) != 1:
        raise BusCliError(
            f"{path}: holds {len(geometries)} polygons; a command takes exactly one "
            "(send one command per polygon)"
        )
    return geometries[0]


@dataclass
class _CmdOptions:
    broker: str | None
    mission: str | None
    bus_config: Path | None
    timeout: float
    command_id: str | None
    as_json: bool


cmd_app = typer.Typer(
    help="Send one operator command to a flying mission and wait for its reply.",
    no_args_is_help=True,
)


@cmd_app.callback()
def _cmd_options(
    ctx: typer.Context,
    broker: Annotated[
        str | None, typer.Option("--broker", help="mqtt://HOST[:PORT] or mqtts://...")
    ] = None,
    mission: Annotated[str | None, typer.Option("--mission", help="The mission id.")] = None,
    bus_config: Annotated[
        Path | None,
        typer.Option("--bus-config", help="YAML: broker, username, password, ca_file, ..."),
    ] = None,
    timeout: Annotated[
        float,
        typer.Option(
            "--timeout",
            metavar="S",
            help="Seconds to wait for the reply (a re-plan's comes once the new missions fly).",
        ),
    ] = 30.0,
    command_id: Annotated[
        str | None,
        typer.Option("--command-id", help="The command's id (default: a new random one)."),
    ] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print the reply as JSON.")] = False,
) -> None:
    """Exit 0 if the mission accepted the command, 1 if it rejected it, 2 on bad input, no
    reply, the mission offline or the broker unreachable."""
    ctx.obj = _CmdOptions(broker, mission, bus_config, timeout, command_id, as_json)


def _send(ctx: typer.Context, command: dict[str, Any]) -> NoReturn:
    import math
    import uuid

    from fleetctl.operator_commands import parse_command

    opts: _CmdOptions = ctx.obj
    if not (math.isfinite(opts.timeout) and 0.0 < opts.timeout <= 600.0):
        _fail(f"--timeout {opts.timeout}: must be in (0, 600] seconds")
    mission = _check_mission(opts.mission)
    if opts.broker is None and opts.bus_config is None:
        _fail("no broker; give --broker mqtt://HOST:PORT or --bus-config FILE")
    config = _config(opts.broker, opts.bus_config)
    command = {"id": opts.command_id or uuid.uuid4().hex[:12], **command}
    verdict = parse_command(json.dumps(command))
    if not verdict.ok:
        _fail(f"{command['type']}: {verdict.reason}")
    try:
        reply = asyncio.run(_interruptible(send_command(config, mission, command, opts.timeout)))
    except BusCliError as exc:
        _fail(str(exc))
    except KeyboardInterrupt:
        typer.echo("interrupted: the command may or may not have been sent", err=True)
        raise typer.Exit(EXIT_INTERRUPTED) from None
    accepted = bool(reply.get("accepted"))
    if opts.as_json:
        typer.echo(json.dumps(reply, ensure_ascii=False))
    else:
        verdict_word = "accepted" if accepted else "rejected"
        reason = reply.get("reason") or ""
        typer.echo(
            f"{verdict_word}: {command['type']} (id {command['id']})"
            + (f": {reason}" if reason else "")
        )
    raise typer.Exit(0 if accepted else EXIT_REJECTED)


def _polygon_arg(path: Path) -> dict[str, Any]:
    try:
        return _read_polygon(path)
    except BusCliError as exc:
        _fail(str(exc))


GeoFile = Annotated[Path, typer.Argument(help="GeoJSON polygon, WGS84 lon/lat.")]
VehicleArg = Annotated[str, typer.Argument(help="Vehicle id (as in the fleet YAML).")]
OptionalVehicle = Annotated[str | None, typer.Argument(help="Vehicle id (default: every vehicle).")]


@cmd_app.command("nofly-add")
def _nofly_add(
    ctx: typer.Context,
    file: GeoFile,
    zone_id: Annotated[str, typer.Option("--id", help="The zone's id (to remove it later).")],
) -> None:
    """Add a no-fly zone: no vehicle enters it once accepted."""
    _send(ctx, {"type": "add_no_fly_zone", "zone_id": zone_id, "polygon": _polygon_arg(file)})


@cmd_app.command("nofly-remove")
def _nofly_remove(
    ctx: typer.Context, zone_id: Annotated[str, typer.Argument(help="The zone's id.")]
) -> None:
    """Remove a no-fly zone."""
    _send(ctx, {"type": "remove_no_fly_zone", "zone_id": zone_id})


@cmd_app.command("area-expand")
def _area_expand(ctx: typer.Context, file: GeoFile) -> None:
    """Add a polygon to the scan area."""
    _send(ctx, {"type": "expand_area", "polygon": _polygon_arg(file)})


@cmd_app.command("area-shrink")
def _area_shrink(ctx: typer.Context, file: GeoFile) -> None:
    """Remove a polygon from the scan area."""
    _send(ctx, {"type": "shrink_area", "polygon": _polygon_arg(file)})


@cmd_app.command("abort")
def _abort(ctx: typer.Context) -> None:
    """Every vehicle returns to launch."""
    _send(ctx, {"type": "abort"})


@cmd_app.command("rtl")
def _rtl(ctx: typer.Context, vehicle: VehicleArg) -> None:
    """One vehicle returns to launch."""
    _send(ctx, {"type": "rtl", "vehicle": vehicle})


@cmd_app.command("pause")
def _pause(ctx: typer.Context, vehicle: OptionalVehicle = None) -> None:
    """Hold position (one vehicle or all)."""
    _send(ctx, {"type": "pause", "vehicle": vehicle})


@cmd_app.command("resume")
def _resume(ctx: typer.Context, vehicle: OptionalVehicle = None) -> None:
    """Continue after a pause (one vehicle or all)."""
    _send(ctx, {"type": "resume", "vehicle": vehicle})


@cmd_app.command("schema")
def _schema(
    out: Annotated[
        Path | None, typer.Argument(help="Write the schema here (default: stdout).")
    ] = None,
) -> None:
    """The operator commands' JSON Schema (needs no broker)."""
    from fleetctl.operator_commands import command_schema

    text = json.dumps(command_schema(), indent=2, ensure_ascii=False)
    if out is None:
        typer.echo(text)
        return
    try:
        out.write_text(text + "\n", encoding="utf-8")
    except OSError as exc:
        _fail(f"{out}: cannot write the schema: {exc.strerror or exc}")


# ---------------------------------------------------------------------------- mission watch


@dataclass
class WatchState:
    """What ``mission watch`` knows of the mission (payloads as published)."""

    mission: str
    vehicles: dict[str, dict[str, Any]] = field(default_factory=dict)
    received: dict[str, float] = field(default_factory=dict)  # vehicle -> monotonic time
    coverage: dict[str, Any] | None = None
    status: dict[str, Any] | None = None
    report: dict[str, Any] | None = None
    plan_vehicles: int | None = None
    events: deque[str] = field(default_factory=lambda: deque(maxlen=8))
    messages: int = 0


def _event_line(kind: str, data: Any) -> str | None:
    if not isinstance(data, dict):
        return None
    stamp = time.strftime("%H:%M:%S", time.localtime(data.get("time") or time.time()))
    rest = {k: v for k, v in data.items() if k not in ("mission", "time")}
    if kind == "events":
        name = rest.pop("event", "event")
        return f"{stamp} {name} " + json.dumps(rest, ensure_ascii=False, default=str)[:160]
    if kind == "cmd":
        return f"{stamp} command {rest.get('type')} (id {rest.get('id')})"
    if kind == "reply":
        word = "accepted" if rest.get("accepted") else "rejected"
        reason = f": {rest['reason']}" if rest.get("reason") else ""
        return f"{stamp} {word} {rest.get('type')} (id {rest.get('id')}){reason}"
    if kind == "status":
        reason = f" ({rest['reason']})" if rest.get("reason") else ""
        return f"{stamp} mission {rest.get('status')}{reason}"
    if kind == "report":
        cov = rest.get("coverage")
        figure = f", coverage {cov:.1%}" if isinstance(cov, int | float) else ""
        return f"{stamp} report: {rest.get('status', 'received')}{figure}"
    return None


def _update(state: WatchState, kind: str, vehicle: str | None, data: Any) -> None:
    state.messages += 1
    if kind == "telemetry" and vehicle is not None and isinstance(data, dict):
        state.vehicles[vehicle] = data
        state.received[vehicle] = time.monotonic()
    elif kind == "coverage" and isinstance(data, dict):
        state.coverage = data
    elif kind == "status" and isinstance(data, dict):
        state.status = data
    elif kind == "report" and isinstance(data, dict):
        state.report = data
        if isinstance(data.get("coverage"), int | float):
            state.coverage = {**(state.coverage or {}), "coverage": data["coverage"]}
    elif kind == "plan" and isinstance(data, dict):
        feats = data.get("features")
        vehicles = data.get("vehicles")
        if isinstance(vehicles, list):
            state.plan_vehicles = len(vehicles)
        elif isinstance(feats, list):
            ids = {
                f.get("properties", {}).get("vehicle")
                for f in feats
                if isinstance(f, dict) and isinstance(f.get("properties"), dict)
            }
            ids.discard(None)
            state.plan_vehicles = len(ids) or None


def _fmt(value: Any, fmt: str, suffix: str = "") -> str:
    if isinstance(value, bool) or not isinstance(value, int | float):
        return "-" if value is None else str(value)
    return f"{value:{fmt}}{suffix}"


def watch_view(state: WatchState) -> Any:
    """The rich renderable: status and coverage line, vehicle table, recent events."""
    from rich.console import Group
    from rich.progress_bar import ProgressBar
    from rich.table import Table

    cov = state.coverage or {}
    fraction = cov.get("coverage") if isinstance(cov.get("coverage"), int | float) else None
    target = cov.get("target_coverage")
    target = target if isinstance(target, int | float) and target > 0 else 1.0
    status = (state.status or {}).get("status", "unknown")
    header = Table.grid(padding=(0, 1))
    header.add_row(
        f"mission {state.mission} · {status} · coverage",
        ProgressBar(total=1.0, completed=min((fraction or 0.0) / target, 1.0), width=30),
        ("-" if fraction is None else f"{fraction:.1%}") + f" of {target:.0%}",
        f"· {state.messages} messages",
    )
    table = Table()
    for col in (
        "vehicle",
        "mode",
        "armed",
        "battery",
        "reached",
        "alt m",
        "lat",
        "lon",
        "link loss",
        "age s",
    ):
        table.add_column(col)
    now = time.monotonic()
    for vid in sorted(state.vehicles):
        v = state.vehicles[vid]
        armed = v.get("armed")
        table.add_row(
            vid,
            str(v.get("mode", "-")),
            "-" if armed is None else ("yes" if armed else "no"),
            _fmt(v.get("battery_pct"), ".0f", " %"),
            _fmt(v.get("reached"), "d") if isinstance(v.get("reached"), int) else "-",
            _fmt(v.get("rel_alt_m"), ".0f"),
            _fmt(v.get("lat"), ".6f"),
            _fmt(v.get("lon"), ".6f"),
            _fmt(v.get("loss"), ".0%"),
            f"{now - state.received[vid]:.1f}",
        )
    parts: list[Any] = [header, table]
    parts.extend(state.events)
    return Group(*parts)


async def watch_mission(
    config: BusConfig,
    mission: str,
    *,
    emit: Any | None,
    console: Any,
    wait: bool = False,
) -> WatchState:
    """Follow the mission until its report or a live ``offline`` status (or, unless
    ``wait``, an already offline mission's retained state). ``emit(dict)``: JSON mode.
    Reconnects (with backoff) if the broker goes away after the first connection; raises
    BusCliError if the first connection fails."""
    import aiomqtt
    from rich.live import Live

    from fleetctl.bus import Topics

    topics = Topics(config.topic_prefix, mission)
    state = WatchState(mission)
    live = (
        None
        if emit is not None
        else Live(watch_view(state), console=console, refresh_per_second=2, transient=False)
    )
    connected_once = False
    delay = 0.25
    offline_since: float | None = None
    try:
        while True:
            try:
                async with _client(config) as client:
                    delay = 0.25
                    await client.subscribe(topics.all, qos=1)
                    if not connected_once:
                        print(
                            f"watching mission {mission} on {config.display()} (Ctrl-C to stop)",
                            file=sys.stderr,
                            flush=True,
                        )
                        if live is not None:
                            live.start()
                    connected_once = True
                    done = await _follow(client, topics, state, emit, live, wait, offline_since)
                    if done:
                        return state
            except aiomqtt.MqttError as exc:
                task = asyncio.current_task()
                if task is not None and task.cancelling():  # Ctrl-C while disconnecting
                    raise asyncio.CancelledError from None
                if not connected_once:
                    raise _unreachable(config, exc) from None
                line = f"broker connection lost ({exc}); reconnecting in {delay:.1f} s"
                if live is not None:
                    live.console.print(line)
                else:
                    print(line, file=sys.stderr, flush=True)
            await asyncio.sleep(delay)
            delay = min(delay * 2.0, 5.0)
    finally:
        if live is not None and connected_once:
            live.update(watch_view(state))
            live.stop()


async def _follow(
    client: Any,
    topics: Topics,
    state: WatchState,
    emit: Any | None,
    live: Any | None,
    wait: bool,
    offline_since: float | None,
) -> bool:
    """Messages of one connection; True when the watch is over. One task reads the client's
    messages into a queue (a timeout on aiomqtt's iterator itself can lose a message)."""
    queue: asyncio.Queue[Any] = asyncio.Queue()

    async def pump() -> None:
        try:
            async for message in client.messages:
                queue.put_nowait(message)
        except Exception as exc:  # the connection broke: hand it to the loop below
            queue.put_nowait(exc)

    reader = asyncio.create_task(pump())
    try:
        return await _consume(queue, topics, state, emit, live, wait, offline_since)
    finally:
        reader.cancel()


async def _consume(
    queue: asyncio.Queue[Any],
    topics: Topics,
    state: WatchState,
    emit: Any | None,
    live: Any | None,
    wait: bool,
    offline_since: float | None,
) -> bool:
    last_draw = 0.0
    while True:
        timeout = 0.5
        if offline_since is not None:  # retained "offline": let the other retained arrive
            timeout = max(0.0, offline_since + 0.5 - time.monotonic())
            if timeout == 0.0:
                return True
        try:
            async with asyncio.timeout(timeout):  # (3.11's wait_for can swallow a cancel)
                message = await queue.get()
        except TimeoutError:
            if live is not None:
                live.update(watch_view(state))
            continue
        if isinstance(message, Exception):
            raise message
        if not message.payload:  # a retained message being cleared
            continue
        topic = str(message.topic)
        kind, vehicle = topics.kind(topic)
        data = _decode(message.payload)
        retained = bool(message.retain)
        _update(state, kind, vehicle, data)
        if emit is not None:
            emit(
                {
                    "topic": topic,
                    "kind": kind,
                    "vehicle": vehicle,
                    "retained": retained,
                    "payload": data,
                }
            )
        else:
            line = _event_line(kind, data)
            if line is not None and live is not None:
                state.events.append(line)
            now = time.monotonic()
            if live is not None and now - last_draw > 0.25:
                live.update(watch_view(state))
                last_draw = now
        if kind == "report" and not retained:
            return True
        if kind == "status" and isinstance(data, dict) and data.get("status") == "offline":
            if not retained:
                return True
            if not wait:
                offline_since = time.monotonic()


def mission_watch(
    broker: Annotated[
        str | None, typer.Option("--broker", help="mqtt://HOST[:PORT] or mqtts://...")
    ] = None,
    mission: Annotated[str | None, typer.Option("--mission", help="The mission id.")] = None,
    bus_config: Annotated[
        Path | None,
        typer.Option("--bus-config", help="YAML: broker, username, password, ca_file, ..."),
    ] = None,
    as_json: Annotated[
        bool, typer.Option("--json", help="One JSON object per received message.")
    ] = False,
    wait: Annotated[
        bool,
        typer.Option("--wait", help="If the mission is offline, wait for it to come online."),
    ] = False,
) -> None:
    """Follow a flying mission over MQTT: vehicles, coverage, events (Ctrl-C to stop)."""
    mission_id = _check_mission(mission)
    if broker is None and bus_config is None:
        _fail("no broker; give --broker mqtt://HOST:PORT or --bus-config FILE")
    config = _config(broker, bus_config)
    from rich.console import Console

    def emit(obj: dict[str, Any]) -> None:
        sys.stdout.write(json.dumps(obj, ensure_ascii=False, default=str) + "\n")
        sys.stdout.flush()

    console = Console(highlight=False)
    try:
        state = asyncio.run(
            _interruptible(
                watch_mission(
                    config,
                    mission_id,
                    emit=emit if as_json else None,
                    console=console,
                    wait=wait,
                )
            )
        )
    except BusCliError as exc:
        _fail(str(exc))
    except KeyboardInterrupt:
        typer.echo("interrupted", err=True)
        raise typer.Exit(EXIT_INTERRUPTED) from None
    if not as_json:
        status = (state.status or {}).get("status", "unknown")
        ended = "report received" if state.report is not None else f"mission {status}"
        if not console.is_terminal:
            console.line()  # the last view ends without a newline off a terminal
        console.print(f"watch ended: {ended}")
    raise typer.Exit(0)
