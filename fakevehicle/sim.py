"""The simulation: N vehicles, their UDP endpoints, the clock and the main loop.

The loop wakes every ``tick_s`` wall seconds and advances simulated time in whole physics steps
of ``PHYSICS_DT_S`` (longer ones, up to ``IDLE_DT_S``, while every vehicle is on the ground,
disarmed): at ``--speedup 20`` one wall tick runs several steps, at 1x one tick in five runs
one. Before each step every vehicle's flight logic writes its controls; after it, the services'
periodic work runs (telemetry due, protocol timers) and the truth log is written. A wake-up
runs physics for at most ``MAX_BURST_WALL_S``: overloaded, simulated time slips behind (see
``fakevehicle.clock``) rather than bursting while received commands wait.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fakevehicle.autopilots import make_profile
from fakevehicle.clock import SimClock
from fakevehicle.config import VehiclePhysics
from fakevehicle.faults import ControlProtocol, ScheduledFault, fire_due
from fakevehicle.geodesy import LocalFrame
from fakevehicle.impair import Impairments
from fakevehicle.link import UdpEndpoint, UdpUrl
from fakevehicle.node import VehicleNode
from fakevehicle.services import build_services
from fakevehicle.services.signing import KeyStore
from fakevehicle.signing import SignatureCheck, sign_outgoing
from fakevehicle.truth import TruthLog
from fakevehicle.vehicle import Vehicle
from fakevehicle.world import World

PHYSICS_DT_S = 0.1  # simulated seconds per physics step (10 Hz: at 0.05 the steps took a third
# of the fake's CPU at 20x, and point-mass motion at 12 m/s moves 1.2 m a step, within every
# acceptance radius)
IDLE_DT_S = 0.5  # simulated seconds per step while no vehicle is armed or in the air, at most
IDLE_STEP_WALL_S = 0.025  # wall seconds an idle step may last (so: 0.5 s from 20x up)
MAX_BURST_WALL_S = 0.05  # wall seconds of physics one wake-up may run (then the clock slips)
SPACING_M = 5.0  # vehicles start this far apart, in rows of 10 going east then north


@dataclass
class SimOptions:
    """Everything the command line decides."""

    count: int = 1
    autopilot: str = "px4"
    connect: UdpUrl | None = None
    listen: UdpUrl | None = None
    same_port: bool = False
    home: tuple[float, float, float] = (47.397742, 8.545594, 488.0)
    speedup: float = 1.0
    seed: int = 0
    physics: Sequence[VehiclePhysics] = ()
    first_sysid: int = 1
    truth_log: str | None = None
    truth_rate_hz: float = 10.0
    control: UdpUrl | None = None
    link: dict[str, float] = field(default_factory=dict)
    scheduled: list[ScheduledFault] = field(default_factory=list)
    wind_ned: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_mps: float = 0.0
    gps_noise_m: float = 0.0
    boot_s: float = 1.0
    gps_lock_s: float = 3.0
    stream_rate_hz: float = 0.0
    quiet_until_gcs: bool = False  # streams (not HEARTBEAT) only once a ground station is heard
    duration_s: float | None = None
    exit_with_pid: int | None = None  # stop once this process is gone (e.g. the orchestrator)
    # ... but only once every vehicle is disarmed on the ground and no ground station was
    # heard for this many wall seconds (None: at once)
    idle_exit_s: float | None = None
    signing_key: bytes | None = None  # MAVLink 2 signing: sign all, take in only signed
    signing_store: str | None = None  # file of keys installed by SETUP_SIGNING (per sysid)
    tick_s: float = 0.02


def sysid_of(first_sysid: int, index: int) -> int:
    """System id of vehicle ``index``: first + index, wrapping within 1..250 for big swarms.

    MAVLink system ids are 8 bit (251..255 belong to ground stations), so beyond 250 vehicles
    ids repeat; each vehicle still has its own UDP port, which keeps the links apart.
    """
    return (first_sysid - 1 + index) % 250 + 1


class Simulation:
    """Owns the world, the vehicles, their nodes and endpoints."""

    def __init__(self, options: SimOptions) -> None:
        self.options = o = options
        self.clock = SimClock(o.speedup)
        self.frame = LocalFrame(*o.home)
        n = o.count
        physics = list(o.physics) or [VehiclePhysics() for _ in range(n)]
        self.physics = physics
        start = np.zeros((n, 3))
        start[:, 0] = SPACING_M * (np.arange(n) // 10)
        start[:, 1] = SPACING_M * (np.arange(n) % 10)
        self.world = World(
            start,
            physics,
            wind_ned=o.wind_ned,
            gust_mps=o.gust_mps,
            gps_noise_m=o.gps_noise_m,
            seed=o.seed,
        )
        self.vehicles: list[Vehicle] = []
        self.nodes: list[VehicleNode] = []
        self._missions: list[Any] = []  # each node's mission service (wall-time timers)
        self.endpoints: list[UdpEndpoint] = []
        self.scheduled = list(o.scheduled)
        self.truth = TruthLog(o.truth_log, o.truth_rate_hz) if o.truth_log else None
        self.t = 0.0
        self.steps = 0
        # idle steps last at most IDLE_STEP_WALL_S of wall time: longer, the telemetry sent
        # at each step's end would come in bursts (at 1x, fifteen ATTITUDEs every 0.5 s)
        self.idle_dt_s = min(IDLE_DT_S, max(PHYSICS_DT_S, IDLE_STEP_WALL_S * o.speedup))
        self.ticks = 0
        self._control_transport: Any = None

    # ------------------------------------------------------------------------------ setup
    async def start(self) -> list[str]:
        """Bind every socket and build the vehicles; one ready line per vehicle."""
        o = self.options
        loop = asyncio.get_running_loop()
        lines = []
        store = KeyStore(o.signing_store) if o.signing_store else None
        stored = store.load() if store is not None else {}
        shared: UdpEndpoint | None = None
        for i in range(o.count):
            sysid = sysid_of(o.first_sysid, i)
            key = stored.get(sysid, o.signing_key)
            endpoint = shared
            if endpoint is None:
                endpoint = await self._open_endpoint(loop, 0 if o.same_port else i)
                if key is not None:
                    endpoint.signing = SignatureCheck(key)
                self.endpoints.append(endpoint)
                if o.same_port:
                    shared = endpoint
            profile = make_profile(o.autopilot)
            vehicle = Vehicle(
                i,
                sysid,
                self.world,
                self.frame,
                profile,
                boot_s=o.boot_s,
                gps_lock_s=self._gps_lock_s(i),
            )
            vehicle.safety_engaged = self.physics[i].safety_on
            impair = Impairments(o.seed * 1000 + i)
            for key, value in o.link.items():
                setattr(impair, key, value)
            # streams of different vehicles start out of step, so no tick sends everything
            phase = (i + 0.5) / o.count
            node = VehicleNode(vehicle, self.clock, endpoint, impair, phase=phase)
            if endpoint.signing is not None:
                sign_outgoing(node.mav, endpoint.signing.key)
            for service in build_services(node, store):
                node.add_service(service)
            if o.stream_rate_hz > 0:
                node.service("telemetry").start_all_groups(o.stream_rate_hz)
            node.service("telemetry").quiet_until_gcs = o.quiet_until_gcs
            endpoint.attach(node)
            self.vehicles.append(vehicle)
            self.nodes.append(node)
            self._missions.append(node.service("mission"))
            lat, lon, alt = self.frame.to_geodetic(self.world.pos_ned[i])
            host, port = endpoint.local_address
            local = f"{host}:{port}"
            remote = f"{endpoint.peer[0]}:{endpoint.peer[1]}" if endpoint.peer else "(first sender)"
            lines.append(
                f"fakevehicle: vehicle {i} sysid {sysid} {o.autopilot} ready on udp {local} -> "
                f"{remote}, home {float(lat):.7f},{float(lon):.7f},{float(alt):.1f}"
            )
        if o.control is not None:
            self._control_transport, _ = await loop.create_datagram_endpoint(
                lambda: ControlProtocol(self), local_addr=(o.control.host, o.control.port)
            )
            lines.append(f"fakevehicle: control channel on udp {o.control.host}:{o.control.port}")
        return lines

    def _gps_lock_s(self, i: int) -> float:
        own = self.physics[i].gps_lock_s
        return self.options.gps_lock_s if own is None else own

    async def _open_endpoint(self, loop: asyncio.AbstractEventLoop, offset: int) -> UdpEndpoint:
        o = self.options
        if o.listen is not None:
            addr = (o.listen.host, o.listen.port + offset)
            _, endpoint = await loop.create_datagram_endpoint(
                lambda: UdpEndpoint(None, learn_peer=True), local_addr=addr
            )
        else:
            assert o.connect is not None
            peer = (o.connect.host, o.connect.port + offset)
            _, endpoint = await loop.create_datagram_endpoint(
                lambda: UdpEndpoint(peer, learn_peer=False), local_addr=("0.0.0.0", 0)
            )
        return endpoint

    # ------------------------------------------------------------------------------- loop
    async def run(self, stop: asyncio.Event) -> None:
        """Run until ``stop`` is set (or ``duration_s`` simulated seconds have passed)."""
        o = self.options
        next_wall = time.monotonic()
        next_parent_check = next_wall
        while not stop.is_set():
            target = self.clock.now_s()
            if not self.step_to(target, time.monotonic() + MAX_BURST_WALL_S):
                self.clock.slip(target - self.t)  # overloaded: the rest is given up
            if o.duration_s is not None and self.t >= o.duration_s:
                break
            if o.exit_with_pid is not None and time.monotonic() >= next_parent_check:
                next_parent_check = time.monotonic() + 1.0
                if not _alive(o.exit_with_pid) and self._may_exit_orphaned():
                    break
            next_wall += o.tick_s
            delay = next_wall - time.monotonic()
            if delay < -1.0:  # far behind (overloaded): don't try to catch up in a burst
                next_wall = time.monotonic()
                delay = 0.0
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), timeout=max(delay, 0.0))

    def _may_exit_orphaned(self) -> bool:
        """The orchestrator is gone: stop now, or (``idle_exit_s``) once nothing flies and no
        ground station has talked to any vehicle for that long (a resumed one may)."""
        idle_s = self.options.idle_exit_s
        if idle_s is None:
            return True
        if any(v.armed or v.airborne for v in self.vehicles):
            return False
        heard = max((n.last_received_wall for n in self.nodes), default=-math.inf)
        return time.monotonic() - heard >= idle_s

    def step_to(self, target_t: float, wall_deadline: float = math.inf) -> bool:
        """Advance simulated time towards ``target_t`` in whole physics steps (what is left,
        under one step, waits for the next wake-up), or as far as it gets by the monotonic
        wall time ``wall_deadline`` (then False: overloaded)."""
        wall = self.clock.wall_s()
        first = self.steps
        while True:
            dt = self._step_s()
            if self.t + dt > target_t + 1e-9:
                break
            if self.steps > first and time.monotonic() > wall_deadline:
                return False
            t_next = self.t + dt
            if self.scheduled:
                fire_due(self, t_next)
            for vehicle in self.vehicles:
                vehicle.update(t_next, dt, wall)
            self.world.step(dt)
            self.t = t_next
            self.clock.sim_s = t_next
            self.steps += 1
            if self.truth is not None:
                self.truth.maybe_write(self.t, self.vehicles)
            for node in self.nodes:  # telemetry at simulated rates, even at high speedups
                node.tick(self.t, wall)
        if self.steps == first:  # no step due yet (at low speedups): the wall-time timers
            for mission in self._missions:  # (mission re-requests) still run every wake-up
                mission.tick(self.t, wall)
        self.ticks += 1
        return True

    def _step_s(self) -> float:
        """The next physics step: ``PHYSICS_DT_S``, or ``idle_dt_s`` while every vehicle is
        disarmed on the ground (nothing moves; boot, GPS lock and telemetry only)."""
        for v in self.vehicles:
            if v.armed or v.airborne:
                return PHYSICS_DT_S
        return self.idle_dt_s

    def status(self) -> list[dict[str, Any]]:
        lat, lon, alt = self.frame.to_geodetic(self.world.pos_ned)
        out = []
        for node, v in zip(self.nodes, self.vehicles, strict=True):
            out.append(
                {
                    "sysid": v.sysid,
                    "mode": v.mode,
                    "armed": v.armed,
                    "crashed": v.crashed,
                    "lat": float(lat[v.i]),
                    "lon": float(lon[v.i]),
                    "alt": float(alt[v.i]),
                    "battery": v.battery_fraction(),
                    "landed_state": int(v.landed_state),
                    "sent": node.sent,
                    "received": node.received,
                    "handler_errors": node.handler_errors,
                    "last_handler_error": node.last_handler_error,
                    "link": node.impair.settings(),
                    "signing": _signing_counters(node),
                }
            )
        return out

    def close(self) -> None:
        for endpoint in self.endpoints:
            endpoint.close()
        if self._control_transport is not None:
            self._control_transport.close()
        if self.truth is not None:
            self.truth.close()


def _alive(pid: int) -> bool:
    """Whether process ``pid`` exists (signal 0 checks without sending anything)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    return True


def _signing_counters(node: VehicleNode) -> dict[str, int] | None:
    """What the vehicle's endpoint took in and dropped under signing (None: not signing)."""
    check = getattr(node.port, "signing", None)
    return None if check is None else check.counters()
