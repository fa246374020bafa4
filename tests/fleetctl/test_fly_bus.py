"""``mission fly --broker``: an operator follows and steers a flying mission over a real mosquitto.

One flight of the five heterogeneous vehicles over the small area at 3x (its scan lasts half a
minute of wall time), steered while it flies: a malformed command, an unauthenticated client
and a read-only user change nothing; a no-fly zone added over MQTT is kept clear by every
vehicle after its acceptance (ground truth); a strip added to the area is scanned (ground
truth), a strip removed from it is not scanned by the new missions; a vehicle paused and
resumed still completes; a vehicle sent home hands its work to the others; the mission covers
the area as changed.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import os
import signal
import sys
import time
from pathlib import Path
from typing import Any

import aiomqtt
import pytest
from shapely.geometry import LineString, Point, box, shape
from shapely.ops import unary_union

from mission.area import build_area, parse_geojson_polygons
from mission.recipes import parse_fleet
from mission.replan import NO_FLY_MARGIN_M
from tests.fleetctl.mqtt_broker import Broker, password
from tests.fleetctl.test_fly_cli import FLEET, HOME, _small_area, _truth_rows

MISSION = "bus-flight"
SPEEDUP = 3.0
D_LAT = 1 / 111_132
D_LON = 1 / (111_132 * math.cos(math.radians(HOME[0])))


def _ring(e0: float, n0: float, e1: float, n1: float) -> list[list[float]]:
    """A closed lon/lat ring of the rectangle [e0, e1] × [n0, n1], metres from the fleet's home."""
    x0, x1 = HOME[1] + e0 * D_LON, HOME[1] + e1 * D_LON
    y0, y1 = HOME[0] + n0 * D_LAT, HOME[0] + n1 * D_LAT
    return [[x0, y0], [x1, y0], [x1, y1], [x0, y1], [x0, y0]]


def _polygon(e0: float, n0: float, e1: float, n1: float) -> dict[str, Any]:
    return {"type": "Polygon", "coordinates": [_ring(e0, n0, e1, n1)]}


class Operator:
    """An MQTT client as the ``operator`` user: follows the mission, sends commands."""

    def __init__(self, client: aiomqtt.Client) -> None:
        self.client = client
        self.replies: dict[str, dict] = {}
        self.telemetry: dict[str, dict] = {}
        self.coverage = 0.0
        self.plans: list[dict] = []
        self.events: list[dict] = []
        self.status = ""
        self._n = 0

    async def pump(self) -> None:
        async for m in self.client.messages:
            if not m.payload:
                continue
            topic, data = str(m.topic), json.loads(m.payload)
            if topic.endswith("/cmd/reply"):
                self.replies[data["id"]] = data
            elif "/telemetry/" in topic:
                self.telemetry[topic.rsplit("/", 1)[1]] = data
            elif topic.endswith("/coverage"):
                self.coverage = data["coverage"]
            elif topic.endswith("/plan"):
                self.plans.append(data)
            elif topic.endswith("/events"):
                self.events.append(data)
            elif topic.endswith("/status"):
                self.status = data["status"]

    async def until(self, what: str, predicate: Any, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while not predicate():
            assert time.monotonic() < deadline, f"timed out waiting for {what}"
            await asyncio.sleep(0.05)

    async def command(self, timeout_s: float = 60.0, **command: Any) -> dict:
        self._n += 1
        cid = command.setdefault("id", f"c{self._n}")
        await self.client.publish(f"fleetctl/{MISSION}/cmd", json.dumps(command), qos=1)
        await self.until(f"the reply to {command}", lambda: cid in self.replies, timeout_s)
        return self.replies[cid]


def _truth_en(out: Path, frame: Any) -> dict[int, list[tuple[float, float, float, float]]]:
    """Ground truth per sysid: (t vehicle s, east m, north m, height above home m)."""
    tracks: dict[int, list[tuple[float, float, float, float]]] = {}
    for sysid, rows in _truth_rows(out).items():
        home_alt = float(rows[0]["alt"])
        for r in rows:
            e, n = frame.to_en(float(r["lon"]), float(r["lat"]))
            tracks.setdefault(sysid, []).append(
                (float(r["t"]), float(e), float(n), float(r["alt"]) - home_alt)
            )
    return tracks


def _truth_swept(tracks: dict, fleet: Any) -> Any:
    """The ground under the cameras (vehicles at their mission altitude), ENU metres."""
    swept = []
    for sysid, rows in tracks.items():
        spec = fleet.vehicles[sysid - 1]
        alt = spec.altitude_or(fleet.altitude_m)
        run: list[tuple[float, float]] = []
        for row in [*rows, None]:
            if row is not None and abs(row[3] - alt) < 3:
                run.append((row[1], row[2]))
                continue
            if len(run) > 1:
                swept.append(LineString(run).buffer(spec.scan_width_m / 2, cap_style="flat"))
            run = []
    return unary_union(swept)


@pytest.mark.slow
@pytest.mark.asyncio
async def test_operator_steers_a_flying_mission_over_mqtt(tmp_path: Path, broker: Broker) -> None:
    area_path = _small_area(tmp_path / "area.geojson")  # [150, 450] × [150, 370] m from home
    bus_config = tmp_path / "bus.yaml"
    bus_config.write_text(f"broker: {broker.url}\nusername: mission\n")
    env = {**os.environ, "FLEETCTL_MQTT_PASSWORD": password("mission")}
    out = tmp_path / "out"
    fly = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "fleetctl", "mission", "fly", "--sim", "--speedup", f"{SPEEDUP:g}",
        "--area", str(area_path), "--fleet", str(FLEET), "--out", str(out), "--json",
        "--bus-config", str(bus_config), "--mission", MISSION,
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE, env=env,
        start_new_session=True,  # its own process group: a failure kills the simulators too
    )  # fmt: skip
    zone = (330.0, 290.0, 400.0, 360.0)  # placeholder; chosen below away from every vehicle
    grown = (450.0, 150.0, 520.0, 370.0)  # a strip east of the area
    cut = (150.0, 150.0, 200.0, 370.0)  # a strip off its west side
    try:
        async with aiomqtt.Client(
            "127.0.0.1", broker.port, username="operator", password=password("operator")
        ) as client:
            await client.subscribe(f"fleetctl/{MISSION}/#", qos=1)
            op = Operator(client)
            pump = asyncio.create_task(op.pump())
            await op.until("the mission online", lambda: op.status == "online", 60)
            # before the missions fly (preflight, uploads), changes are refused
            early = await op.command(type="expand_area", polygon=_polygon(*grown))
            assert not early["accepted"] and "not flying" in early["reason"], early
            await op.until("10 % coverage", lambda: op.coverage >= 0.10, 120)

            # malformed: a self-intersecting polygon, an unknown vehicle, an unknown zone
            x, y, d = HOME[1], HOME[0], 0.002
            bow_ring = [[x, y], [x + d, y + d], [x + d, y], [x, y + d], [x, y]]
            bow = {"type": "Polygon", "coordinates": [bow_ring]}
            bad = await op.command(type="add_no_fly_zone", zone_id="z0", polygon=bow)
            assert not bad["accepted"] and "self-intersection" in bad["reason"].lower(), bad
            bad = await op.command(type="rtl", vehicle="uav9")
            assert not bad["accepted"] and "no vehicle 'uav9'" in bad["reason"], bad
            bad = await op.command(type="remove_no_fly_zone", zone_id="nowhere")
            assert not bad["accepted"] and "no no-fly zone 'nowhere'" in bad["reason"], bad
            # not authenticated: the broker refuses the client; read-only: its command is dropped
            with pytest.raises(aiomqtt.MqttError):
                async with aiomqtt.Client(
                    "127.0.0.1", broker.port, username="operator", password="wrong"
                ) as intruder:
                    await intruder.publish(f"fleetctl/{MISSION}/cmd", b"{}")
            async with aiomqtt.Client(
                "127.0.0.1", broker.port, username="viewer", password=password("viewer")
            ) as viewer:
                abort = {"id": "viewer-abort", "type": "abort"}
                await viewer.publish(f"fleetctl/{MISSION}/cmd", json.dumps(abort), qos=1)
            await asyncio.sleep(2.0)
            assert "viewer-abort" not in op.replies

            # a no-fly zone where no vehicle is now: the corner square farthest from them all
            positions = [
                _en(t["lon"], t["lat"]) for t in op.telemetry.values() if t.get("lat") is not None
            ]
            assert len(positions) == 5
            corners = [(e, n) for e in range(210, 381, 10) for n in range(150, 301, 10)]
            e0, n0 = max(corners, key=lambda c: min(math.dist(_centre(c), p) for p in positions))
            assert min(math.dist(_centre((e0, n0)), p) for p in positions) > 60.0, positions
            zone = (e0, n0, e0 + 70.0, n0 + 70.0)
            added = await op.command(type="add_no_fly_zone", zone_id="z1", polygon=_polygon(*zone))
            assert added["accepted"], added
            assert added["replan"]["vehicles"], added
            zone_ack_vt = added["vehicle_time_s"]

            grow = await op.command(type="expand_area", polygon=_polygon(*grown))
            assert grow["accepted"] and grow["replan"]["vehicles"], grow
            shrink = await op.command(type="shrink_area", polygon=_polygon(*cut))
            assert shrink["accepted"] and shrink["replan"]["vehicles"], shrink
            replanned_after_cut = set(shrink["replan"]["vehicles"])
            await asyncio.sleep(1.0)  # the plan goes out with the reply
            plan_after_cut = op.plans[-1]

            flying = sorted(replanned_after_cut)
            paused = await op.command(type="pause", vehicle=flying[0])
            assert paused["accepted"], paused
            await asyncio.sleep(2.0)
            again = await op.command(type="pause", vehicle=flying[0])
            assert not again["accepted"] and "already paused" in again["reason"], again
            blocked = await op.command(type="shrink_area", polygon=_polygon(*grown))
            assert not blocked["accepted"] and "paused; resume first" in blocked["reason"], blocked
            resumed = await op.command(type="resume", vehicle=flying[0])
            assert resumed["accepted"], resumed
            # send home one whose straight way home crosses the zone, if one does (its RTL
            # must become a mission around the zone)
            zone_box = box(*zone)  # metres from home, as _en gives
            home_en = (0.0, 0.0)

            def blocked(vid: str) -> bool:
                t = op.telemetry[vid]
                way = LineString([_en(t["lon"], t["lat"]), home_en])
                return way.intersects(zone_box)

            recalled = next((v for v in flying[1:] if blocked(v)), flying[-1])
            detour = blocked(recalled)
            sent_home = await op.command(type="rtl", vehicle=recalled)
            assert sent_home["accepted"], sent_home

            stdout, stderr = await asyncio.wait_for(fly.communicate(), 300)
            pump.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await pump
    finally:
        if fly.returncode is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(fly.pid, signal.SIGKILL)
            await fly.wait()
    err = stderr.decode()
    assert "Traceback" not in err
    report = json.loads((out / "report.json").read_text())
    # Every mission is flown to its end, and the telemetry measures the target reached over
    # the changed area (97.4-99.8 % in 18 runs, up to four at once; ground truth is asserted
    # below as well). Each re-plan's way (each vehicle's own work kept, or all of it
    # re-partitioned) depends on where the vehicles stopped; a re-partition once dropped a
    # band of work (92.8 %: test_a_lane_dropped_as_thin_keeps_the_work_below_that_only_it_covered).
    ways = [(r["cause"], r["notes"][:1]) for r in report["replans"]]
    assert report["status"] == "completed", (report["status"], report["coverage"], ways)
    assert fly.returncode == 0, err[-3000:]
    assert report["coverage"] >= 0.95, report["coverage"]

    fleet = parse_fleet(FLEET.read_text(), "fleet")
    original = build_area(
        parse_geojson_polygons(area_path.read_text(), "area"), reference_lonlat=fleet.home_lonlat
    )
    frame = original.frame
    # the rejected commands changed nothing: one re-plan per accepted change, one for the RTL
    # (besides any way home around the zone for a vehicle its fence stopped: scope "home")
    causes = [r["cause"] for r in report["replans"] if r["scope"] != "home"]
    assert causes == [
        "no-fly zone z1 added",
        "area expanded",
        "area shrunk",
        f"{recalled} recalled by the operator",
    ], causes
    # (the malformed one never reached the mission: the bus answered it)
    history = [(h["type"], h["accepted"]) for h in report["operator_commands"]]
    assert history == [
        ("expand_area", False),
        ("rtl", False),
        ("remove_no_fly_zone", False),
        ("add_no_fly_zone", True),
        ("expand_area", True),
        ("shrink_area", True),
        ("pause", True),
        ("pause", False),
        ("shrink_area", False),
        ("resume", True),
        ("rtl", True),
    ], history

    zone_en, grown_en, cut_en = (
        frame.geometry_to_en(shape(_polygon(*r))) for r in (zone, grown, cut)
    )
    # re-planned routes keep NO_FLY_MARGIN_M from a no-fly zone: that band is not scanned
    keep_out = zone_en.buffer(NO_FLY_MARGIN_M, join_style="mitre")
    final_area = original.scan_en.union(grown_en).difference(cut_en).difference(keep_out)
    assert abs(report["area_m2"] - final_area.area) < 0.01 * final_area.area, report["area_m2"]
    # no vehicle inside the zone after the acceptance (ground truth; the reply's vehicle
    # clock lags the simulators' by the telemetry's delay: 3 vehicle s, 3 m of slack)
    tracks = _truth_en(out, frame)
    inner = zone_en.buffer(-3.0)
    intruders = [
        (sysid, row[0])
        for sysid, rows in tracks.items()
        for row in rows
        if row[0] > zone_ack_vt + 3.0 and inner.contains(Point(row[1], row[2]))
    ]
    assert not intruders, intruders[:5]
    swept = _truth_swept(tracks, fleet)
    assert swept.intersection(final_area).area / final_area.area >= 0.95
    new_part = grown_en.difference(original.scan_en.buffer(1e-6)).difference(keep_out)
    # (95-100 % on an idle machine; 92 % measured once beside a CPU-bound benchmark)
    assert swept.intersection(new_part).area / new_part.area >= 0.9
    # measured from telemetry, only the scanning legs count (the truth above counts every
    # stretch at mission altitude): four re-plans leave holes narrower than a quarter of the
    # narrowest scan width, which the re-planner does not fly back for (93.8 % measured)
    assert report["coverage"] >= 0.93
    # the missions made after the cut scan nothing of the strip removed
    cut_inner = cut_en.buffer(-1.0)
    for feature in plan_after_cut["features"]:
        props = feature["properties"]
        if props.get("kind") == "scan" and props.get("vehicle") in replanned_after_cut:
            scanned = shape(feature["geometry"])
            local = frame.geometry_to_en(scanned)
            assert local.intersection(cut_inner).length < 1.0, props
    by_id = {v["id"]: v for v in report["vehicles"]}
    assert by_id[recalled]["recalled"] and not by_id[recalled]["completed"]
    if detour:
        home_mission = f"new mission after {recalled} recalled"
        events = by_id[recalled]["events"]
        assert any(e.startswith(home_mission) for e in events), events
    assert by_id[flying[0]]["completed"], by_id[flying[0]]["events"]
    assert any("paused by the operator" in e for e in by_id[flying[0]]["events"])
    # the bus carried the mission: plans (one per change), events, the report
    assert len(op.plans) >= 4
    assert any(e.get("event") == "replan" for e in op.events)
    assert json.loads(stdout.decode().splitlines()[-1])["event"] == "report"


def _en(lon: float, lat: float) -> tuple[float, float]:
    return ((lon - HOME[1]) / D_LON, (lat - HOME[0]) / D_LAT)


def _centre(corner: tuple[float, float]) -> tuple[float, float]:
    return (corner[0] + 35.0, corner[1] + 35.0)
