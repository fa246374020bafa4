"""The mission's MQTT bus against a real mosquitto (password file and ACL, 127.0.0.1)."""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from collections.abc import AsyncIterator
from pathlib import Path
from typing import IO, Any, cast

import aiomqtt
import pytest

from fleetctl.bus import BusConfig, BusConfigError, MissionBus, load_bus_config
from tests.fleetctl.mqtt_broker import Broker, password

ROOT = Path(__file__).resolve().parents[2]
SQUARE = [[30.52, 50.45], [30.53, 50.45], [30.53, 50.46], [30.52, 50.46], [30.52, 50.45]]


def _pipe(stream: IO[str] | None) -> IO[str]:
    """A subprocess's pipe (opened with PIPE, so never None; this tells the type checker)."""
    return cast(IO[str], stream)


def _config(broker: Broker, user: str = "mission", pw: str | None = None) -> BusConfig:
    return BusConfig(broker=broker.url, username=user, password=pw or password(user))


def _bus(broker: Broker, mission: str, **kwargs: Any) -> MissionBus:
    return MissionBus(_config(broker), mission, backoff_s=(0.1, 0.5), **kwargs)


class Listener:
    """A subscriber collecting (receive time, topic, payload, retained)."""

    def __init__(self) -> None:
        self.messages: list[tuple[float, str, Any, bool]] = []

    def of(self, suffix: str) -> list[Any]:
        return [m[2] for m in self.messages if m[1].endswith(suffix)]

    async def until(self, predicate: Any, timeout_s: float = 5.0) -> None:
        deadline = time.monotonic() + timeout_s
        while not predicate(self):
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out; got {[m[1:] for m in self.messages]}")
            await asyncio.sleep(0.02)


@contextlib.asynccontextmanager
async def listening(
    broker: Broker, topic: str, user: str = "viewer"
) -> AsyncIterator[tuple[Listener, aiomqtt.Client]]:
    listener = Listener()
    async with aiomqtt.Client(
        "127.0.0.1", broker.port, username=user, password=password(user), timeout=5
    ) as client:
        await client.subscribe(topic, qos=1)

        async def pump() -> None:
            async for m in client.messages:
                if not m.payload:  # a retained message cleared
                    continue
                listener.messages.append(
                    (time.monotonic(), str(m.topic), json.loads(m.payload), bool(m.retain))
                )

        task = asyncio.create_task(pump())
        try:
            yield listener, client
        finally:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task


# ------------------------------------------------------------------------------ config


def test_bus_config_from_file_flags_and_environment(tmp_path: Path) -> None:
    path = tmp_path / "bus.yaml"
    path.write_text("broker: mqtt://broker.example:1884\nusername: ops\npassword: infile\n")
    config = load_bus_config(path, env={})
    assert (config.host, config.port, config.tls, config.password) == (
        "broker.example",
        1884,
        False,
        "infile",
    )
    config = load_bus_config(path, broker="mqtts://other", env={"FLEETCTL_MQTT_PASSWORD": "env"})
    assert (config.host, config.port, config.tls, config.password) == ("other", 8883, True, "env")
    assert "env" not in repr(config)
    path.write_text("broker: mqtt://h\nbrokr: x\n")
    with pytest.raises(BusConfigError, match=r"bus.yaml: brokr: not a bus setting"):
        load_bus_config(path, env={})
    with pytest.raises(BusConfigError, match=r"--broker: broker: 'http://h' is not an mqtt://"):
        load_bus_config(broker="http://h", env={})
    with pytest.raises(BusConfigError, match=r"no such bus config file"):
        load_bus_config(tmp_path / "missing.yaml", env={})


# ------------------------------------------------------------------------- publishing


@pytest.mark.asyncio
async def test_round_trip_retained_plan_status_and_clean_offline(broker: Broker) -> None:
    async with listening(broker, "fleetctl/m-round/#") as (live, _):
        async with _bus(broker, "m-round") as bus:
            assert await bus.wait_connected(5.0)
            bus.publish_plan({"vehicles": ["uav1", "uav2"]})
            bus.publish_event({"event": "takeoff", "vehicle": "uav1"})
            bus.publish_coverage({"coverage": 0.25, "target_coverage": 0.95})
            bus.publish_telemetry("uav1", {"mode": "MISSION", "lat": float("nan")})
            await live.until(lambda s: len(s.of("/telemetry/uav1")) == 1 and s.of("/events"))
            # a late subscriber gets the retained state
            async with listening(broker, "fleetctl/m-round/#") as (late, _):
                await late.until(
                    lambda s: (
                        s.of("/plan")
                        and s.of("/coverage")
                        and s.of("/status")
                        and s.of("/cmd/schema")
                    )
                )
                assert all(m[3] for m in late.messages)  # every one retained
                assert not late.of("/events") and not late.of("/telemetry/uav1")
        await live.until(lambda s: s.of("/status")[-1]["status"] == "offline")
    event = live.of("/events")[0]
    assert event["event"] == "takeoff" and event["mission"] == "m-round" and event["time"] > 0
    assert live.of("/telemetry/uav1")[0] == {
        "mission": "m-round",
        "time": pytest.approx(time.time(), abs=30),
        "vehicle": "uav1",
        "mode": "MISSION",
        "lat": None,
    }
    assert late.of("/plan")[0]["vehicles"] == ["uav1", "uav2"]
    assert "oneOf" in json.dumps(late.of("/cmd/schema")[0])
    assert [s["status"] for s in live.of("/status")] == ["online", "offline"]
    assert live.of("/status")[-1]["reason"] == "mission ended"


@pytest.mark.asyncio
async def test_closing_flushes_in_order_then_goes_offline(broker: Broker) -> None:
    async with listening(broker, "fleetctl/m-flush/#") as (live, _):
        async with _bus(broker, "m-flush") as bus:
            assert await bus.wait_connected(5.0)
            for i in range(300):
                bus.publish_event({"event": "tick", "i": i})
            bus.publish_report({"status": "completed"})
        await live.until(lambda s: s.of("/status")[-1]["status"] == "offline")
    kinds = [m[1].rsplit("/", 1)[-1] for m in live.messages if not m[3]]
    assert kinds[-2:] == ["report", "status"] and kinds.count("events") == 300
    assert [e["i"] for e in live.of("/events")] == list(range(300))


@pytest.mark.asyncio
async def test_telemetry_is_at_most_two_hz_per_vehicle_and_the_latest_wins(
    broker: Broker,
) -> None:
    async with (
        listening(broker, "fleetctl/m-rate/telemetry/+") as (live, _),
        _bus(broker, "m-rate") as bus,
    ):
        assert await bus.wait_connected(5.0)
        started = time.monotonic()
        seq = 0
        while time.monotonic() - started < 2.0:  # 50 Hz for each of 2 vehicles
            seq += 1
            for vid in ("uav1", "uav2"):
                bus.publish_telemetry(vid, {"seq": seq})
            await asyncio.sleep(0.02)
        await live.until(
            lambda s: all(
                s.of(f"/{v}") and s.of(f"/{v}")[-1]["seq"] == seq for v in ("uav1", "uav2")
            ),
            timeout_s=2.0,
        )
    for vid in ("uav1", "uav2"):
        times = [m[0] for m in live.messages if m[1].endswith(vid)]
        assert 3 <= len(times) <= 2 * 2.6 + 1, times
        assert len(times) - 1 <= 2.0 * (times[-1] - times[0]) + 0.5, times
        gaps = [b - a for a, b in itertools.pairwise(times)]
        assert min(gaps) > 0.4, gaps  # 0.5 s, less the subscriber's jitter


@pytest.mark.asyncio
async def test_last_will_says_offline_when_the_mission_dies(broker: Broker, tmp_path: Path) -> None:
    script = tmp_path / "mission.py"
    script.write_text(
        textwrap.dedent(f"""
        import asyncio
        from fleetctl.bus import BusConfig, MissionBus
        async def main():
            config = BusConfig(broker="{broker.url}", username="mission",
                               password="{password("mission")}")
            async with MissionBus(config, "m-will") as bus:
                await bus.wait_connected(5)
                print("online", flush=True)
                await asyncio.sleep(60)
        asyncio.run(main())
    """)
    )
    async with listening(broker, "fleetctl/m-will/status") as (live, _):
        proc = subprocess.Popen(
            [sys.executable, str(script)], stdout=subprocess.PIPE, text=True, cwd=ROOT
        )
        try:
            line = await asyncio.wait_for(asyncio.to_thread(_pipe(proc.stdout).readline), 15)
            assert line.strip() == "online"
            await live.until(lambda s: s.of("status") and s.of("status")[-1]["status"] == "online")
            proc.send_signal(signal.SIGKILL)  # no DISCONNECT: the broker sends the will
            await live.until(lambda s: s.of("status")[-1]["status"] == "offline")
        finally:
            proc.kill()
            proc.wait()
    assert live.of("status")[-1]["reason"] == "connection lost"
    # it is retained: a later subscriber sees the mission offline
    async with listening(broker, "fleetctl/m-will/status") as (late, _):
        await late.until(lambda s: s.of("status"))
    assert late.of("status")[0]["status"] == "offline"


@pytest.mark.asyncio
async def test_tls_with_the_ca_file_or_insecure_and_not_without(tmp_path: Path) -> None:
    own = Broker(tmp_path / "tls", tls=True)
    own.start()
    try:
        base = {"broker": own.tls_url, "username": "mission", "password": password("mission")}
        untrusted = MissionBus(BusConfig(**base), "m-tls", backoff_s=(0.1, 0.2))
        async with untrusted:
            assert not await untrusted.wait_connected(1.0)
            assert "certificate" in (untrusted.last_error or "").lower()
        for extra in ({"ca_file": own.ca_file}, {"insecure": True}):
            async with MissionBus(BusConfig(**base, **extra), "m-tls") as bus:
                assert await bus.wait_connected(5.0), (extra, bus.last_error)
                async with listening(own, "fleetctl/m-tls/events") as (live, _):
                    bus.publish_event({"event": "over tls"})
                    await live.until(lambda s: s.of("events"))
    finally:
        own.stop()


# --------------------------------------------------------------------------- commands


async def _next_command(bus: MissionBus, timeout_s: float = 5.0) -> Any:
    iterator = bus.commands().__aiter__()
    return await asyncio.wait_for(iterator.__anext__(), timeout_s)


@pytest.mark.asyncio
async def test_commands_are_validated_and_answered(broker: Broker) -> None:
    async with (
        _bus(broker, "m-cmd") as bus,
        listening(broker, "fleetctl/m-cmd/cmd/reply", user="operator") as (replies, operator),
    ):
        assert await bus.wait_connected(5.0)
        polygon = {"type": "Polygon", "coordinates": [SQUARE]}
        good = {"id": "c1", "type": "add_no_fly_zone", "zone_id": "z1", "polygon": polygon}
        await operator.publish("fleetctl/m-cmd/cmd", json.dumps(good), qos=1)
        incoming = await _next_command(bus)
        assert (incoming.id, incoming.type, incoming.command.zone_id) == (
            "c1",
            "add_no_fly_zone",
            "z1",
        )
        assert incoming.command.polygon.exterior_lonlat()[1] == (30.53, 50.45)
        assert incoming.reply(True, "zone added", replanned=3)
        assert not incoming.reply(False, "twice")  # one reply per command
        await replies.until(lambda s: s.of("reply"))
        assert replies.of("reply")[0] | {"time": 0} == {
            "mission": "m-cmd",
            "time": 0,
            "id": "c1",
            "type": "add_no_fly_zone",
            "accepted": True,
            "reason": "zone added",
            "replanned": 3,
        }
        bad = [
            (b"{not json", None, "not JSON"),
            (json.dumps({"id": "c2", "type": "rtl"}), "c2", "vehicle: missing"),
            (json.dumps({"id": "c3", "type": "launch_missiles"}), "c3", "unknown command type"),
            (
                json.dumps(
                    {
                        **good,
                        "id": "c4",
                        "polygon": {"type": "Polygon", "coordinates": [SQUARE[:-1]]},
                    }
                ),
                "c4",
                "not closed",
            ),
            (
                json.dumps(
                    {
                        "id": "c5",
                        "type": "expand_area",
                        "polygon": {
                            "type": "Polygon",
                            "coordinates": [[[0, 0], [1, 1], [1, 0], [0, 1], [0, 0]]],
                        },
                    }
                ),
                "c5",
                "Self-intersection",
            ),
            (json.dumps(good), "c1", "duplicate command id"),
        ]
        for payload, _, _ in bad:
            await operator.publish("fleetctl/m-cmd/cmd", payload, qos=1)
        await replies.until(lambda s: len(s.of("reply")) == 1 + len(bad))
        for reply, (_, cid, reason) in zip(replies.of("reply")[1:], bad, strict=True):
            assert reply["accepted"] is False and reply["id"] == cid
            assert reason in reply["reason"], reply
        # none of them came out of commands(); a valid one still does
        await operator.publish("fleetctl/m-cmd/cmd", json.dumps({"id": "c6", "type": "abort"}))
        assert (await _next_command(bus)).id == "c6"
        assert bus.stats.commands_rejected == len(bad)


@pytest.mark.asyncio
async def test_wrong_password_and_read_only_users_cannot_command(broker: Broker) -> None:
    with pytest.raises(aiomqtt.MqttCodeError, match=r"(?i)not authori|bad user"):
        async with aiomqtt.Client(
            "127.0.0.1", broker.port, username="operator", password="guess", timeout=5
        ):
            pass
    intruder = MissionBus(_config(broker, "mission", "guess"), "m-auth", backoff_s=(0.1, 0.2))
    async with intruder:
        assert not await intruder.wait_connected(1.0)
        assert intruder.last_error and "authori" in intruder.last_error.lower()
    async with (
        _bus(broker, "m-auth") as bus,
        listening(broker, "fleetctl/m-auth/cmd/#", user="viewer") as (seen, viewer),
    ):
        assert await bus.wait_connected(5.0)
        await viewer.publish(
            "fleetctl/m-auth/cmd", json.dumps({"id": "x", "type": "abort"}), qos=1
        )  # the ACL drops it at the broker
        await asyncio.sleep(0.5)
        assert bus.stats.commands_received == 0
        assert [m for m in seen.messages if m[1].endswith(("/cmd", "/cmd/reply"))] == []


@pytest.mark.asyncio
async def test_broker_down_at_start_and_mid_mission(tmp_path: Path) -> None:
    own = Broker(tmp_path / "broker")  # not started: the mission starts without it
    try:
        async with _bus(own, "m-down") as bus:
            started = time.perf_counter()
            for i in range(2000):  # more than the queue holds
                bus.publish_event({"event": "tick", "i": i})
                bus.publish_telemetry("uav1", {"i": i})
            assert time.perf_counter() - started < 0.5  # returns at once
            assert not bus.connected and bus.stats.dropped == 1000
            own.start()
            assert await bus.wait_connected(5.0)
            async with listening(own, "fleetctl/m-down/#") as (live, _):
                bus.publish_event({"event": "after"})
                await live.until(lambda s: any(e.get("event") == "after" for e in s.of("events")))
            own.stop()
            deadline = time.monotonic() + 5.0
            while bus.connected and time.monotonic() < deadline:
                await asyncio.sleep(0.02)
            assert not bus.connected
            started = time.perf_counter()
            bus.publish_event({"event": "while down"})
            bus.publish_plan({"v": 2})
            assert time.perf_counter() - started < 0.05
            own.start()
            assert await bus.wait_connected(5.0)
            async with listening(own, "fleetctl/m-down/#") as (live, _):
                await live.until(lambda s: s.of("/plan") and s.of("/status"))
                bus.publish_event({"event": "back"})
                await live.until(lambda s: any(e.get("event") == "back" for e in s.of("events")))
            assert live.of("/plan")[-1]["v"] == 2  # re-published after the broker restarted
            assert live.of("/status")[-1]["status"] == "online"
            assert bus.stats.connects == 2
        # closing with the broker up is quick; closing with it down is bounded
        own.stop()
        started = time.perf_counter()
        async with _bus(own, "m-down2") as bus:
            bus.publish_event({"event": "lost"})
        assert time.perf_counter() - started < 1.0
    finally:
        own.stop()


# ---------------------------------------------------------------------- the commands


def _cli(*args: str, timeout_s: float = 30.0) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "FLEETCTL_MQTT_PASSWORD": password("operator")}
    return subprocess.run(
        [sys.executable, "-m", "fleetctl", "mission", *args],
        capture_output=True,
        text=True,
        timeout=timeout_s,
        env=env,
        cwd=ROOT,
    )


async def _answer(bus: MissionBus) -> None:
    """The mission's side: rtl of a known vehicle accepted, everything else rejected."""
    async for incoming in bus.commands():
        cmd = incoming.command
        if cmd.type == "rtl" and cmd.vehicle == "uav1":
            incoming.reply(True, "uav1 returns to launch")
        elif cmd.type == "add_no_fly_zone":
            incoming.reply(True, f"zone {cmd.zone_id} added", area_m2=1234.5)
        else:
            incoming.reply(False, f"no such vehicle {getattr(cmd, 'vehicle', None)!r}")


@pytest.mark.asyncio
async def test_mission_cmd_sends_and_reports_the_reply(broker: Broker, tmp_path: Path) -> None:
    zone = tmp_path / "zone.geojson"
    zone.write_text(
        json.dumps(
            {
                "type": "FeatureCollection",
                "features": [
                    {
                        "type": "Feature",
                        "properties": {},
                        "geometry": {"type": "Polygon", "coordinates": [SQUARE]},
                    }
                ],
            }
        )
    )
    user = f"mqtt://operator@127.0.0.1:{broker.port}"  # the password from the environment
    base = ("cmd", "--broker", user, "--mission", "m-cli", "--timeout", "5")
    async with _bus(broker, "m-cli") as bus:
        assert await bus.wait_connected(5.0)
        answering = asyncio.create_task(_answer(bus))
        try:
            results = await asyncio.gather(
                asyncio.to_thread(
                    _cli, "cmd", "--broker", user, "--mission", "m-cli", "rtl", "uav1"
                ),
                asyncio.to_thread(
                    _cli,
                    "cmd",
                    "--broker",
                    user,
                    "--mission",
                    "m-cli",
                    "--json",
                    "nofly-add",
                    str(zone),
                    "--id",
                    "z1",
                ),
                asyncio.to_thread(
                    _cli, "cmd", "--broker", user, "--mission", "m-cli", "rtl", "uav9"
                ),
            )
        finally:
            answering.cancel()
    rtl, nofly, rejected = results
    assert rtl.returncode == 0, rtl.stderr
    assert rtl.stdout.startswith("accepted: rtl (id ") and "uav1 returns" in rtl.stdout
    assert nofly.returncode == 0, nofly.stderr
    reply = json.loads(nofly.stdout)
    assert reply["accepted"] and reply["area_m2"] == 1234.5 and reply["type"] == "add_no_fly_zone"
    assert rejected.returncode == 1 and "no such vehicle 'uav9'" in rejected.stdout
    # bad input: exit 2, one line, nothing sent
    bad_file = tmp_path / "bad.geojson"
    bad_file.write_text(json.dumps({"type": "Polygon", "coordinates": [SQUARE[:3]]}))
    unreachable = f"mqtt://127.0.0.1:{broker.port + 1}" if broker.port < 65535 else "mqtt://x:1"
    no_reply, bad_geo, down = await asyncio.gather(
        asyncio.to_thread(_cli, *base[:4], "m-nobody", "--timeout", "1", "abort"),
        asyncio.to_thread(_cli, *base, "area-expand", str(bad_file)),
        asyncio.to_thread(_cli, "cmd", "--broker", unreachable, "--mission", "m", "abort"),
    )
    for result, text in (
        (no_reply, "no reply from mission m-nobody"),
        (bad_geo, "expand_area: polygon: the outer ring has 3 positions"),
        (down, "cannot connect"),
    ):
        assert result.returncode == 2, (result.stdout, result.stderr)
        assert result.stderr.startswith("error: ") and text in result.stderr, result.stderr
        assert result.stderr.count("\n") == 1 and "Traceback" not in result.stderr


@pytest.mark.asyncio
async def test_mission_watch_follows_until_the_report(broker: Broker) -> None:
    args = (
        "watch",
        "--broker",
        f"mqtt://viewer:{password('viewer')}@127.0.0.1:{broker.port}",
        "--mission",
        "m-watch",
    )
    async with _bus(broker, "m-watch") as bus:
        assert await bus.wait_connected(5.0)
        bus.publish_plan({"vehicles": ["uav1"]})
        env = {**os.environ, "COLUMNS": "200"}
        watches = [
            subprocess.Popen(
                [sys.executable, "-m", "fleetctl", "mission", *args, *flags],
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
                env=env,
                cwd=ROOT,
            )
            for flags in (["--json"], [])
        ]
        for watch in watches:  # wait until each has subscribed
            line = await asyncio.wait_for(asyncio.to_thread(_pipe(watch.stderr).readline), 20)
            assert line.startswith("watching mission m-watch on mqtt://127.0.0.1:"), line
        for i in range(3):
            bus.publish_telemetry(
                "uav1",
                {
                    "mode": "MISSION",
                    "armed": True,
                    "battery_pct": 90 - i,
                    "reached": i,
                    "lat": 50.45,
                    "lon": 30.52,
                },
            )
            bus.publish_coverage({"coverage": 0.3 * i, "target_coverage": 0.95})
            await asyncio.sleep(0.5)
        bus.publish_event({"event": "vehicle_lost", "vehicle": "uav2"})
        bus.publish_report({"status": "completed", "coverage": 0.96})
        (json_out, json_err), (table_out, table_err) = await asyncio.gather(
            *(asyncio.to_thread(w.communicate, timeout=20) for w in watches)
        )
    assert watches[0].returncode == 0, json_err
    lines = [json.loads(line) for line in json_out.splitlines()]
    kinds = [line["kind"] for line in lines]
    assert kinds[-1] == "report" and "telemetry" in kinds and "events" in kinds
    assert {"status", "plan", "schema"} <= {line["kind"] for line in lines if line["retained"]}
    telemetry = [line for line in lines if line["kind"] == "telemetry"]
    assert telemetry[-1]["vehicle"] == "uav1" and telemetry[-1]["payload"]["battery_pct"] == 88
    assert watches[1].returncode == 0, table_err
    assert "uav1" in table_out and "88 %" in table_out and "MISSION" in table_out
    assert "vehicle_lost" in table_out and "watch ended: report received" in table_out


@pytest.mark.asyncio
async def test_mission_watch_ends_on_offline_and_on_ctrl_c(broker: Broker) -> None:
    args = (
        "watch",
        "--broker",
        f"mqtt://operator@127.0.0.1:{broker.port}",
        "--mission",
        "m-end",
        "--json",
    )
    env = {**os.environ, "FLEETCTL_MQTT_PASSWORD": password("operator")}
    async with _bus(broker, "m-end") as bus:
        assert await bus.wait_connected(5.0)
        proc = subprocess.Popen(
            [sys.executable, "-m", "fleetctl", "mission", *args, "--bus-config", os.devnull],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
            cwd=ROOT,
        )
        first = await asyncio.wait_for(asyncio.to_thread(_pipe(proc.stdout).readline), 15)
        assert json.loads(first)["kind"] in ("status", "schema")
        proc.send_signal(signal.SIGINT)
        _, err = await asyncio.to_thread(proc.communicate, timeout=10)
        assert proc.returncode == 130 and "Traceback" not in err, err
    # the mission closed: a watch started now sees it offline and ends
    done = await asyncio.to_thread(_cli, *args)
    assert done.returncode == 0, done.stderr
    statuses = [
        json.loads(line)["payload"]["status"]
        for line in done.stdout.splitlines()
        if json.loads(line)["kind"] == "status"
    ]
    assert statuses == ["offline"]
