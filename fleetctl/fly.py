"""``fleetctl mission fly``: connect (or start ``--sim`` vehicles), preflight, fly, report.

The flow is plan → connect → preflight → fly → report. With ``--sim`` the bundled fakevehicle
processes stand in for the fleet (``fleetctl/sim.py``). SIGINT or SIGTERM during the flight
sends RTL to every vehicle at once, waits for them to land (under ``--sim`` the simulators are
stopped only afterwards), writes the partial report and exits 130. Outputs in ``DIR``:
``report.json`` (measured coverage, overlap and mission time in vehicle seconds, the plan's
prediction, per vehicle distance, time, energy, items reached, retransmissions and events),
``heatmap.png`` (measured pass counts) and ``tlogs/<vehicle>.tlog`` (every message both ways).

With a ``MissionBus`` (``fleetctl.bus``) the mission also goes out over MQTT: the plan (again
after every re-plan, with the area as it is then), each vehicle's telemetry, the events (the
JSON lines of ``--json``, each vehicle's event lines, the re-plans), the coverage progress and
the report; operator commands from the bus are carried out (``fleetctl.mission_commands``).
Coverage is measured against the area as it is (operator changes included).
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import json
import math
import signal
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from rich.console import Console, Group
from rich.live import Live
from rich.progress_bar import ProgressBar
from rich.table import Table

from fleetctl.autopilots import autopilot_for
from fleetctl.autopilots.base import LAND, RTL
from fleetctl.bus import MissionBus
from fleetctl.client.telemetry import VehicleState
from fleetctl.connect import attach_links
from fleetctl.corrections import ChemistryConfig
from fleetctl.export import plan_geojson, vehicle_file_stem
from fleetctl.flight_chemistry import ChemistryLog
from fleetctl.heatmap import render_heatmap
from fleetctl.journal import Journal, JournalContents
from fleetctl.link import ConnectionUrl, LinkError, MavNetwork
from fleetctl.live_coverage import LiveCoverage, measured_coverage
from fleetctl.mission_commands import MissionCommands
from fleetctl.preflight import FleetMember, PreflightRow, run_preflight
from fleetctl.prompt import ask
from fleetctl.replanning import ReplanLog, ReplanRecord
from fleetctl.resume import (
    Resumption,
    journaled_vehicles,
    rebuild_records,
    rebuild_replans,
    reconcile,
)
from fleetctl.runner import (
    ArmRefused,
    FlightControl,
    VehicleFlight,
    fly,
    fly_on,
    items_done,
    remaining_scan_s,
)
from fleetctl.signing import sim_signing
from fleetctl.sim import SimError, SimFleet
from fleetctl.sim_faults import FaultInjector, FaultTarget, SimFault
from fleetctl.vehicle import Vehicle
from mission.geofence import plan_geofence
from mission.model import Plan
from mission.recipes import Fleet

__all__ = ["EXIT_INTERRUPTED", "EXIT_PREFLIGHT", "fly_mission"]

EXIT_PREFLIGHT = 3
EXIT_FAILED = 4
EXIT_INTERRUPTED = 130
_COVERAGE_EVERY_S = 3.0  # wall seconds between live coverage measurements
_FAULT_CHECK_EVERY_S = 0.25  # ... while a scripted simulation fault waits for its coverage


def _preflight_table(rows: list[PreflightRow]) -> Table:
    table = Table(title="preflight")
    for col in ("vehicle", "sysid", "autopilot", "gps", "battery", "needed", "status"):
        table.add_column(col)
    for r in rows:
        table.add_row(
            r.vehicle_id,
            str(r.sysid),
            r.autopilot,
            r.gps,
            "-" if math.isnan(r.battery_pct) else f"{r.battery_pct:.0f} %",
            f"{r.battery_needed_pct:.0f} %",
            "ok" if r.ok else "; ".join(r.problems),
        )
    return table


def _fmt_eta(seconds: float) -> str:
    minutes, secs = divmod(max(round(seconds), 0), 60)
    return f"{minutes} min {secs:02d} s" if minutes else f"{secs} s"


def _live_view(
    plan: Plan,
    vehicles: dict[str, Vehicle],
    records: dict[str, VehicleFlight],
    started: float,
    speedup: float,
    coverage: float | None,
    target: float,
) -> Group:
    """The live view: measured coverage against the target with the ETA of the scan (from
    each vehicle's progress along its planned route), then one row per vehicle."""
    remaining = {
        vp.vehicle.id: (
            remaining_scan_s(vp, records[vp.vehicle.id], vehicles[vp.vehicle.id].state.mission_seq)
            if vp.vehicle.id in records
            else vp.scan_end_s
        )
        for vp in plan.vehicles
    }
    eta_s = max(remaining.values(), default=0.0)
    eta = f"scan done in {_fmt_eta(eta_s)} (vehicle time)"
    if speedup != 1.0:
        eta += f", {_fmt_eta(eta_s / speedup)} wall"
    cov = 0.0 if coverage is None else coverage
    header = Table.grid(padding=(0, 1))
    header.add_row(
        f"mission fly · {time.monotonic() - started:.0f} s · coverage",
        ProgressBar(total=1.0, completed=min(cov / max(target, 1e-9), 1.0), width=30),
        f"{cov:.1%} of {target:.0%}" + ("" if coverage is not None else " (measuring)"),
        f"· {eta}",
    )
    table = Table()
    for col in (
        "vehicle",
        "mode",
        "armed",
        "battery",
        "progress",
        "scan left",
        "alt m",
        "link loss",
        "rtt ms",
        "last warning",
    ):
        table.add_column(col)
    for vp in plan.vehicles:
        v = vehicles[vp.vehicle.id]
        s = v.state
        rtt = v.link.rtt_s
        table.add_row(
            vp.vehicle.id,
            s.mode,
            "yes" if s.armed else "no",
            "-" if math.isnan(s.battery_remaining_pct) else f"{s.battery_remaining_pct:.0f} %",
            f"{_progress(s, records.get(vp.vehicle.id))}/{max(s.mission_total, 0)}",
            _fmt_eta(remaining[vp.vehicle.id]),
            "-" if math.isnan(s.rel_alt_m) else f"{s.rel_alt_m:.0f}",
            f"{v.link.loss_fraction():.0%}",
            "-" if rtt is None else f"{rtt * 1000:.0f}",
            s.warnings[-1] if s.warnings else "",
        )
    return Group(header, table)


def _progress(state: VehicleState, record: VehicleFlight | None) -> int:
    """Mission items done, for the live view: reported reached or passed (a resumed run has
    not seen the MISSION_ITEM_REACHED of the items flown before it started)."""
    return len(state.reached) if record is None else items_done(state, record)


def _vehicle_report(flight: VehicleFlight, vp: Any) -> dict[str, Any]:
    spec = vp.vehicle
    battery_wh = spec.cruise_power_w * spec.endurance_s / 3600.0
    used = flight.battery_start_pct - flight.battery_end_pct
    return {
        "id": flight.vehicle_id,
        "sysid": flight.sysid,
        "completed": flight.completed,
        "lost": flight.lost,
        "low_battery": flight.low_battery,
        "recalled": flight.recalled,
        "failsafe": flight.failsafe,
        "overran": flight.overran,
        "lost_at_s": None if math.isnan(flight.lost_at_s) else round(flight.lost_at_s, 1),
        "reappeared_at_s": (
            None if math.isnan(flight.reappeared_at_s) else round(flight.reappeared_at_s, 1)
        ),
        "rejoined_at_s": (
            None if math.isnan(flight.rejoined_at_s) else round(flight.rejoined_at_s, 1)
        ),
        "items": flight.items,
        "items_reached": flight.reached,
        "distance_m": round(flight.distance_m, 1),
        "flight_time_s": None
        if math.isnan(flight.flight_time_s)
        else round(flight.flight_time_s, 1),
        "energy_used_wh": None if math.isnan(used) else round(used / 100.0 * battery_wh, 1),
        "battery_used_pct": None if math.isnan(used) else round(used, 1),
        "retransmissions": flight.retransmissions,
        "predicted_time_s": round(vp.scan_end_s + vp.return_s, 1),
        "events": flight.events,
    }


def _write_report(
    out: Path,
    plan: Plan,
    flights: list[VehicleFlight],
    target: float,
    status: str,
    excluded: dict[str, str] | None = None,
    chemistry: ChemistryLog | None = None,
    replans: ReplanLog | None = None,
    commands: MissionCommands | None = None,
    network: MavNetwork | None = None,
) -> dict[str, Any]:
    """``plan`` with the area as it is now (operator changes); its vehicles as planned;
    ``network``: what its links took in that was not the fleet's (under ``link``)."""
    measured = measured_coverage(plan, flights, target)
    short = None
    if status == "completed" and measured.coverage < target:
        # every mission was flown, yet the area is not covered: the operator must know
        status = "incomplete"
        lost = [f.vehicle_id for f in flights if f.lost]
        short = f"coverage {measured.coverage:.1%} is short of the {target * 100:g} % target" + (
            f" ({', '.join(lost)} lost)" if lost else ""
        )
    report = {
        "status": status,
        "incomplete_reason": short,
        "coverage": round(measured.coverage, 4),
        "overlap": round(measured.overlap, 4),
        "target_coverage": target,
        "mission_time_s": None
        if math.isinf(measured.time_to_target_s)
        else round(measured.time_to_target_s, 1),
        "predicted_mission_time_s": round(plan.predicted_mission_time_s, 1),
        "retransmissions": sum(f.retransmissions for f in flights),
        "excluded_vehicles": dict(excluded or {}),
        "chemistry": chemistry.as_dict() if chemistry is not None else {"enabled": False},
        "replans": replans.as_dict() if replans is not None else None,
        "operator_commands": commands.history if commands is not None else None,
        "area_m2": round(plan.area.scan_en.area, 1),
        "link": _link_report(network, flights) if network is not None else None,
        "vehicles": [_vehicle_report(f, vp) for f, vp in zip(flights, plan.vehicles, strict=True)],
    }
    if chemistry is not None:
        for vehicle in report["vehicles"]:
            vehicle["corrections"] = [
                c.as_dict() for c in chemistry.corrections if c.vehicle_id == vehicle["id"]
            ]
    out.mkdir(parents=True, exist_ok=True)
    (out / "report.json").write_text(json.dumps(report, indent=2), encoding="utf-8")
    render_heatmap(
        dataclasses.replace(plan, coverage=measured),
        out / "heatmap.png",
        measured_time_s=measured.time_to_target_s,
    )
    return report


def _link_report(network: MavNetwork, flights: list[VehicleFlight]) -> dict[str, Any]:
    """Traffic the links dropped: datagrams that were no MAVLink (bad CRC, truncated,
    garbage), frames refused by signing, frames claiming a fleet vehicle's system id from
    another address while it was heard at its own (a spoofer, or a second vehicle with its
    id), and the system ids heard that are not the fleet's."""
    fleet = {f.sysid: f.vehicle_id for f in flights if f.sysid > 0}
    return {
        "bad_datagrams": sum(e.bad_datagrams for e in network.endpoints.values()),
        "unsigned_dropped": sum(network.unsigned_dropped.values()),
        "other_source_dropped": {
            fleet[sysid]: link.other_source_dropped
            for sysid, link in network.vehicles.items()
            if sysid in fleet
        },
        "unknown_systems": sorted(sysid for sysid in network.vehicles if sysid not in fleet),
    }


class _Operator:
    """Signals and the operator's decisions during one ``fly_mission``.

    SIGTERM, SIGINT without a terminal, or a second Ctrl-C: every vehicle returns to launch
    now. The first Ctrl-C at a terminal during the flight only asks (``prompt_wanted``)."""

    def __init__(self, interactive: bool, control: FlightControl) -> None:
        self.interactive = interactive
        self.control = control
        self.interrupted = False
        self.prompting = False
        self.prompt_wanted = asyncio.Event()
        self.flight_task: asyncio.Task | None = None
        self.main_task = asyncio.current_task()
        self.decisions: list[str] = []

    def _flying(self) -> bool:
        return self.flight_task is not None and not self.flight_task.done()

    def stop_all(self, action: str = RTL) -> None:
        """Cancel the flight (the runner sends ``action`` to every vehicle) or, before
        takeoff, the whole command (nothing is flown)."""
        self.interrupted = True
        self.control.abort_action = action
        if self._flying():
            assert self.flight_task is not None
            self.flight_task.cancel()
        elif self.main_task is not None:
            self.main_task.cancel()

    def on_sigint(self) -> None:
        if self.interactive and self._flying() and not self.prompting:
            self.prompt_wanted.set()
        else:
            self.stop_all(RTL)

    def on_sigterm(self) -> None:
        self.stop_all(RTL)


_CTRL_C_CHOICES = {
    "keep": "keep flying",
    "return": "return all to launch",
    "land": "land all where they are",
}
_ARM_CHOICES = {"abort": "fly nothing", "fly": "fly without them, re-planned"}


async def _ask_after_ctrl_c(console: Console, operator: _Operator) -> None:
    operator.prompting = True
    try:
        answer = await ask(console, "Ctrl-C: the vehicles are still flying.", _CTRL_C_CHOICES)
    finally:
        operator.prompting = False
        operator.prompt_wanted.clear()
    operator.decisions.append(f"operator after Ctrl-C: {_CTRL_C_CHOICES[answer]}")
    if answer == "return":
        operator.stop_all(RTL)
    elif answer == "land":
        operator.stop_all(LAND)


async def _monitor(
    flight_task: asyncio.Task,
    plan: Plan,
    vehicles: dict[str, Vehicle],
    records: dict[str, VehicleFlight],
    speedup: float,
    target: float,
    console: Console,
    operator: _Operator,
    emit: Callable[[dict[str, Any]], None] | None,
    faults: FaultInjector | None = None,
    feed: _BusFeed | None = None,
    current_plan: Callable[[], Plan] | None = None,
) -> None:
    """The live view until the flight task ends; asks the operator after a first Ctrl-C.
    Coverage is measured from the tracks so far every few seconds, in a worker thread,
    against the area as it is (``current_plan()``); the scripted simulation ``faults`` fire as
    it grows; ``feed`` takes the vehicles' states and event lines to the bus."""
    started = time.monotonic()
    coverage: float | None = None
    area_plan = current_plan or (lambda: plan)

    def flown() -> list[VehicleFlight]:
        return [records[vp.vehicle.id] for vp in plan.vehicles if vp.vehicle.id in records]

    async def fire_faults(fraction: float) -> None:
        assert faults is not None
        for fault, error in await faults.progress(fraction):
            text = f"sim fault {fault.label} at {fraction:.0%} coverage" + (
                f" failed: {error}" if error else ""
            )
            if fault.vehicle_id in records:
                records[fault.vehicle_id].event(text)
            console.print(text)
            if emit:
                emit({"event": "sim_fault", "fault": fault.label, "coverage": round(fraction, 4),
                      "error": error})  # fmt: skip

    live_coverage = LiveCoverage()
    stop_measuring = asyncio.Event()

    async def measure() -> None:
        nonlocal coverage
        while not stop_measuring.is_set():
            coverage = await asyncio.to_thread(live_coverage.update, area_plan(), flown())
            if feed is not None:
                feed.coverage(coverage, target)
            if faults is not None and faults.pending:
                await fire_faults(coverage)
            pending = faults is not None and faults.pending
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(
                    stop_measuring.wait(), _FAULT_CHECK_EVERY_S if pending else _COVERAGE_EVERY_S
                )

    def view() -> Group:
        return _live_view(plan, vehicles, records, started, speedup, coverage, target)

    def show() -> None:
        live.update(view())
        if feed is not None:
            feed.vehicles(vehicles, records)
        if emit:
            emit(
                {
                    "event": "state",
                    "coverage": None if coverage is None else round(coverage, 4),
                    "vehicles": {k: _state_event(v, records.get(k)) for k, v in vehicles.items()},
                }
            )

    measuring = asyncio.create_task(measure())
    live = Live(view(), console=console, refresh_per_second=2)
    live.start()
    try:
        while not flight_task.done():
            waiter = asyncio.ensure_future(operator.prompt_wanted.wait())
            await asyncio.wait({flight_task, waiter}, timeout=0.5, return_when="FIRST_COMPLETED")
            waiter.cancel()
            if operator.prompt_wanted.is_set() and not flight_task.done():
                live.stop()
                prompt = asyncio.ensure_future(_ask_after_ctrl_c(console, operator))
                await asyncio.wait({flight_task, prompt}, return_when="FIRST_COMPLETED")
                if not prompt.done():  # the flight ended (or a 2nd Ctrl-C) while asking
                    prompt.cancel()
                    console.print()
                live.start()
            show()
        # the last state: the whole flown tracks (a measurement in flight lags the end by up to
        # _COVERAGE_EVERY_S plus its own time, longer on a busy machine)
        # (the measuring loop ends first: one update at a time)
        stop_measuring.set()
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(measuring, _COVERAGE_EVERY_S * 10)
        coverage = await asyncio.to_thread(live_coverage.update, area_plan(), flown())
        if feed is not None:
            feed.coverage(coverage, target)
        show()
    finally:
        measuring.cancel()
        live.stop()


class _BusFeed:
    """What ``fly_mission`` puts on the bus besides the JSON events: the vehicles' telemetry,
    their event lines, the coverage, the plan and the re-plans (each call returns at once)."""

    def __init__(self, bus: MissionBus) -> None:
        self.bus = bus
        self._events_sent: dict[str, int] = {}

    def event(self, data: dict[str, Any]) -> None:
        if data.get("event") != "state":  # the state goes out as telemetry and coverage
            self.bus.publish_event(data)

    def vehicles(self, vehicles: dict[str, Vehicle], records: dict[str, VehicleFlight]) -> None:
        for vid, v in vehicles.items():
            event = _state_event(v, records.get(vid))
            self.bus.publish_telemetry(vid, {"vehicle": vid, **event})
        for vid, record in records.items():
            sent = self._events_sent.get(vid, 0)
            for text in record.events[sent:]:
                self.bus.publish_event({"event": "vehicle", "vehicle": vid, "text": text})
            self._events_sent[vid] = len(record.events)

    def coverage(self, coverage: float, target: float) -> None:
        self.bus.publish_coverage({"coverage": round(coverage, 4), "target_coverage": target})

    def plan(self, plan: Plan) -> None:
        self.bus.publish_plan(plan_geojson(plan))

    def replanned(self, record: ReplanRecord, plan: Plan) -> None:
        self.bus.publish_event({"event": "replan", **record.as_dict()})
        if record.error is None:
            self.plan(plan)


async def fly_mission(
    plan: Plan,
    out: Path,
    *,
    sim: bool,
    speedup: float,
    target_coverage: float,
    console: Console,
    emit: Callable[[dict[str, Any]], None] | None = None,
    interactive: bool = False,
    if_arm_refused: str = "ask",
    replan: Callable[[frozenset[str]], Plan] | None = None,
    geofence: bool = True,
    sim_flags: Sequence[str] = (),
    sim_per_vehicle: dict[str, dict[str, Any]] | None = None,
    chemistry: ChemistryConfig | None = None,
    sim_faults: Sequence[SimFault] = (),
    replanning: bool = True,
    bus: MissionBus | None = None,
    signing_key: bytes | None = None,
    booting: asyncio.Task[SimFleet] | None = None,
    journal: Journal | None = None,
    resume: JournalContents | None = None,
) -> int:
    """Fly ``plan``; the exit code: 0 done, 3 preflight refused or arming refused and aborted,
    4 a vehicle failed (or was lost before the target coverage), 130 interrupted (SIGINT/SIGTERM).

    ``interactive``: an operator at the terminal answers questions (Ctrl-C, arming refused).
    ``if_arm_refused``: "ask" (the operator; "abort" without a terminal), "abort", or "fly"
    (without the vehicles that refused, re-planned with ``replan(excluded ids)``).
    ``geofence``: upload the plan's fence and enable it. ``sim_flags`` and ``sim_per_vehicle``
    pass fakevehicle flags (e.g. ``--loss 0.1``) and per-vehicle config keys under ``sim``.
    ``chemistry``: run the in-flight chemistry with these settings (None: off); its
    corrections are in ``report.json`` under ``chemistry``. ``sim_faults``: faults of the
    simulated vehicles, fired as the measured coverage grows (``fleetctl.sim_faults``).
    ``replanning``: a lost or low-battery vehicle's remaining work goes to the others in
    flight (``fleetctl.replanning``); the re-plans are in ``report.json`` under ``replans``.
    ``bus``: publish the mission on it and take operator commands from it (module doc).
    ``signing_key``: MAVLink 2 signing with the fleet's key (``fleetctl.signing``): every frame
    sent is signed, unsigned or stale vehicle traffic dropped; simulated vehicles sign too.
    ``booting``: with ``sim``, the simulators the caller started already (``boot_sim_fleet``
    with the same fleet, flags and key), while it planned; None: they are started here.
    ``journal``: the flight is written to it as it happens (``fleetctl.journal``): the
    vehicles' events, tracks and missions, the re-plans and the end. ``resume``: that journal
    as a killed orchestrator left it (``plan`` made again from its inputs): the mission is
    flown on from there (``fleetctl.resume``), with the simulators it started under ``sim``."""
    fleet = plan.fleet
    sim_fleet: SimFleet | None = None
    network = MavNetwork(signing_key=signing_key)
    loop = asyncio.get_running_loop()
    control = FlightControl()
    operator = _Operator(interactive, control)
    loop.add_signal_handler(signal.SIGINT, operator.on_sigint)
    loop.add_signal_handler(signal.SIGTERM, operator.on_sigterm)
    excluded: dict[str, str] = {}
    chem_log = ChemistryLog(chemistry) if chemistry is not None else None
    replan_log = ReplanLog() if replanning else None
    resumed = None  # the records a resumed flight takes over (None: a flight from the start)
    if resume is not None:
        resumed = rebuild_records(plan, resume)
        if not any(r.armed_at_s is not None for r in resumed.values()):
            resumed = None  # nobody had armed: it is flown from the start (uploads again)
        elif replan_log is not None:
            replan_log = rebuild_replans(resume)
    feed = _BusFeed(bus) if bus is not None else None
    json_lines = emit
    commands: MissionCommands | None = None
    commands_task: asyncio.Task | None = None

    def publish(event: dict[str, Any]) -> None:
        if json_lines is not None:
            json_lines(event)
        if feed is not None:
            feed.event(event)

    if feed is not None:
        emit = publish
        feed.plan(plan)

    def current_plan() -> Plan:
        """The plan with the area as it is now (operator changes made by the re-planner)."""
        r = control.replanner
        return plan if r is None or r.plan is not plan else dataclasses.replace(plan, area=r.area)

    def replanned(record: ReplanRecord) -> None:
        if journal is not None:
            journal.record("replan", record.as_dict())
        if feed is not None and control.replanner is not None:
            feed.replanned(record, control.replanner.current_plan())

    control.on_replanned = replanned
    try:
        if sim and resume is not None:
            sim_fleet = SimFleet.adopt(json.loads(resume.inputs.get("sim_fleet", "[]")))
        elif sim:
            if booting is None:
                booting = asyncio.create_task(
                    boot_sim_fleet(fleet, out, speedup, sim_flags, signing_key, sim_per_vehicle)
                )
            sim_fleet = await booting
            if journal is not None:  # for a resumed run to find them again
                journal.inputs({"sim_fleet": json.dumps(sim_fleet.describe())})
        injector = None
        if sim_fleet is not None:
            connections = [(v.vehicle_id, v.connection, v.sysid) for v in sim_fleet.vehicles]
            if sim_faults:
                targets = {
                    v.vehicle_id: FaultTarget(v.control_port, v.sysid) for v in sim_fleet.vehicles
                }
                injector = FaultInjector(list(sim_faults), targets, speedup)
        else:
            connections = [(v.id, v.connection, v.sysid) for v in fleet.vehicles]
        # resumed: those lost or landed before the crash may be silent for good (not waited for)
        needed = None if resumed is None else [v for v, r in resumed.items() if _may_fly(r)]
        sysids = await attach_links(network, connections, needed=needed)
        for vehicle_id, sysid in sysids.items():
            network.vehicles[sysid].open_tlog(
                out / "tlogs" / f"{vehicle_file_stem(vehicle_id)}.tlog", append=resume is not None
            )
        if journal is not None and resumed is None:  # who is who, for a resumed run
            journal.inputs({"vehicles": json.dumps(_fleet_ids(plan, network, sysids))})
        resumption: Resumption | None = None
        if resumed is not None:
            assert resume is not None
            vehicles = await _reattach(plan, network, connections, sysids, resume)
            for record in resumed.values():
                record.journal = journal
            resumption = await reconcile(plan, vehicles, resumed, resume)
            records = resumed
            if journal is not None:
                journal.record("resumed", {"flying": resumption.flying,
                                           "starting": resumption.starting})  # fmt: skip
            console.print(
                f"resumed from {out}: {len(resumption.flying)} vehicle(s) flown on, "
                f"{len(resumption.starting)} started now"
            )
            if emit:
                emit({"event": "resumed", "flying": resumption.flying,
                      "starting": resumption.starting})  # fmt: skip
        else:
            if resume is not None:  # killed before anyone took off: flown from the start
                console.print(f"resumed from {out}: nobody had taken off; flown from the start")
                if journal is not None:
                    journal.record("resumed", {"from_start": True})
            vehicles_or_code = await _preflight(plan, network, sysids, console, emit)
            if isinstance(vehicles_or_code, int):
                return vehicles_or_code
            vehicles = vehicles_or_code
            records = {}
        if bus is not None:
            commands = MissionCommands(plan, vehicles, records, control, operator.stop_all)
            commands_task = asyncio.create_task(commands.run(bus), name="operator-commands")
        flights: list[VehicleFlight] | None = None
        failure = None
        while True:
            fence = plan_geofence(plan) if geofence else None
            flying = {vp.vehicle.id: vehicles[vp.vehicle.id] for vp in plan.vehicles}
            if resumption is None:
                flight = fly(
                    plan,
                    flying,
                    speedup=speedup,
                    records=records,
                    control=control,
                    fence=fence,
                    chemistry=chemistry,
                    chemistry_log=chem_log,
                    replan_log=replan_log,
                    journal=journal,
                )
            else:
                flight = fly_on(
                    plan,
                    flying,
                    records,
                    resumption.flying,
                    resumption.starting,
                    speedup=speedup,
                    control=control,
                    fence=fence,
                    chemistry=chemistry,
                    chemistry_log=chem_log,
                    replan_log=replan_log,
                    resumed=resumption.replanning,
                )
            operator.flight_task = asyncio.create_task(flight)
            await _monitor(
                operator.flight_task,
                plan,
                flying,
                records,
                speedup,
                target_coverage,
                console,
                operator,
                emit,
                injector,
                feed,
                current_plan,
            )
            if operator.flight_task.cancelled():
                break
            try:
                flights = operator.flight_task.result()
            except ArmRefused as refusal:
                for vid, reason in refusal.reasons.items():
                    console.print(f"{vid} refused to arm: {reason}")
                if emit:
                    emit({"event": "arm_refused", "vehicles": refusal.reasons})
                decision = await _arm_decision(console, operator, if_arm_refused)
                left = [vp for vp in plan.vehicles if vp.vehicle.id not in refusal.reasons]
                if decision == "fly" and (replan is None or not left):
                    console.print("no vehicle is left to fly: aborting")
                    decision = "abort"
                if decision == "abort":
                    console.print("aborted: every vehicle is disarmed, nothing was flown")
                    _write_report(
                        out, plan, _flights(plan, records), target_coverage, "aborted", excluded
                    )
                    return EXIT_PREFLIGHT
                excluded.update(refusal.reasons)
                if journal is not None:  # a resumed run plans without them too
                    journal.record("excluded", {"vehicles": sorted(excluded)})
                console.print(f"re-planning without {', '.join(refusal.reasons)}")
                assert replan is not None
                try:
                    plan = await asyncio.to_thread(replan, frozenset(excluded))
                except Exception as exc:  # e.g. the rest cannot cover the area in endurance
                    console.print(f"re-planning failed: {exc}; nothing was flown")
                    return EXIT_PREFLIGHT
                if emit:
                    emit(
                        {
                            "event": "replanned",
                            "excluded": sorted(excluded),
                            "predicted_mission_time_s": round(plan.predicted_mission_time_s, 1),
                        }
                    )
                continue
            except Exception as exc:  # a vehicle failed: the runner sent everyone RTL
                failure = "; ".join(_leaf_messages(exc))
                console.print(f"error: {failure}")
            break
        if flights is None:  # interrupted or failed: wait for the vehicles to land
            action = "land" if control.abort_action == LAND else "RTL"
            console.print(f"every vehicle was sent {action}; waiting for them to land")
            await _wait_landed(vehicles, timeout_s=600.0 / max(speedup, 1.0) + 60.0)
            flights = _flights(plan, records)
        for decision_text in operator.decisions:
            for record in flights:
                record.event(decision_text)
        if commands_task is not None:  # commands still waiting are answered: mission over
            commands_task.cancel()
            await asyncio.wait({commands_task}, timeout=5.0)
        interrupted = operator.interrupted
        status = "interrupted" if interrupted else "failed" if failure else "completed"
        report = _write_report(
            out,
            current_plan(),
            flights,
            target_coverage,
            status,
            excluded,
            chemistry=chem_log,
            replans=replan_log,
            commands=commands,
            network=network,
        )
        if journal is not None:
            journal.record("end", {k: v for k, v in report.items() if k != "vehicles"})
        if emit:
            emit({"event": "report", **{k: v for k, v in report.items() if k != "vehicles"}})
        if bus is not None:
            bus.publish_report(report)
        console.print(
            f"{report['status']}: coverage {report['coverage']:.1%} (target "
            f"{target_coverage:.0%}), mission time {report['mission_time_s']} s (predicted "
            f"{report['predicted_mission_time_s']} s); report in {out / 'report.json'}"
        )
        if interrupted:
            return EXIT_INTERRUPTED
        return EXIT_FAILED if failure or report["status"] == "incomplete" else 0
    except asyncio.CancelledError:
        if not operator.interrupted:
            raise
        console.print("interrupted before takeoff: nothing was flown")
        return EXIT_INTERRUPTED
    except (LinkError, SimError) as exc:
        print(f"error: {exc}", file=sys.stderr)  # one line, never wrapped
        return 2
    finally:
        if commands_task is not None and not commands_task.done():
            commands_task.cancel()
            await asyncio.wait({commands_task}, timeout=5.0)
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)
        for link in network.vehicles.values():
            link.close_tlog()
        await network.close()
        if sim_fleet is not None:
            await sim_fleet.stop()


async def _preflight(
    plan: Plan,
    network: MavNetwork,
    sysids: dict[str, int],
    console: Console,
    emit: Callable[[dict[str, Any]], None] | None,
) -> dict[str, Vehicle] | int:
    """Preflight every planned vehicle: its ``Vehicle`` by id, or ``EXIT_PREFLIGHT``."""
    members = [
        FleetMember(
            vp.vehicle.id,
            sysids.get(vp.vehicle.id, -1),
            vp.scan_end_s + vp.return_s,
            vp.vehicle.endurance_s,
            vp.vehicle.autopilot,
        )
        for vp in plan.vehicles
    ]
    by_sysid: dict[int, Vehicle] = {}
    rows = await run_preflight(network, members, by_sysid, timeout_s=30.0)
    console.print(_preflight_table(rows))
    if emit:
        emit({"event": "preflight", "rows": [dataclasses.asdict(r) for r in rows]})
    if not all(r.ok for r in rows):
        console.print("preflight failed: nothing was flown")
        return EXIT_PREFLIGHT
    return {vp.vehicle.id: by_sysid[sysids[vp.vehicle.id]] for vp in plan.vehicles}


def _fleet_ids(plan: Plan, network: MavNetwork, sysids: dict[str, int]) -> list[dict[str, Any]]:
    """Each planned vehicle's id, system id and stack (MAV_AUTOPILOT), as the journal keeps them."""
    return [
        {
            "id": vp.vehicle.id,
            "sysid": sysids.get(vp.vehicle.id, -1),
            "autopilot": network.vehicles[sysids[vp.vehicle.id]].autopilot
            if vp.vehicle.id in sysids
            else None,
        }
        for vp in plan.vehicles
    ]


async def _reattach(
    plan: Plan,
    network: MavNetwork,
    connections: list[tuple[str, str, int | None]],
    sysids: dict[str, int],
    resume: JournalContents,
) -> dict[str, Vehicle]:
    """Every planned vehicle of a resumed mission, heard again or not: one silent now gets a
    link on its connection, unheard, with the system id and stack the journal has for it
    (its watch finds it lost, or heard again)."""
    known = {v["id"]: v for v in journaled_vehicles(resume)}
    url_of = {vid: ConnectionUrl.parse(conn) for vid, conn, _ in connections}
    vehicles = {}
    for vp in plan.vehicles:
        vid = vp.vehicle.id
        if vid in sysids:
            link = network.vehicles[sysids[vid]]
            vehicles[vid] = Vehicle.attach(link, vp.vehicle.autopilot)
            continue
        entry = known.get(vid, {})
        sysid = int(entry.get("sysid", -1))
        if sysid <= 0:
            raise LinkError(f"vehicle {vid}: not heard, and the journal has no system id for it")
        link = network.vehicle(sysid, url_of.get(vid))
        vehicles[vid] = Vehicle(link, autopilot_for(entry.get("autopilot"), vp.vehicle.autopilot))
    return vehicles


async def boot_sim_fleet(
    fleet: Fleet,
    out: Path,
    speedup: float,
    sim_flags: Sequence[str] = (),
    signing_key: bytes | None = None,
    per_vehicle: dict[str, dict[str, Any]] | None = None,
) -> SimFleet:
    """Start the fleet's simulated vehicles for ``fly_mission(sim=True)`` (work files and
    truth logs in ``out``/sim), signing with ``signing_key`` if given."""
    signing_flags, env = sim_signing(signing_key)
    return await SimFleet.start(
        fleet,
        out / "sim",
        speedup=speedup,
        extra_flags=(*sim_flags, *signing_flags),
        per_vehicle=per_vehicle,
        env=env,
    )


async def discard_sim_fleet(booting: asyncio.Task[SimFleet]) -> None:
    """Stop simulators started with ``boot_sim_fleet`` that will not fly (the planning
    failed): cancelled while they boot, stopped if they are up."""
    if not booting.done():
        booting.cancel()
    try:
        sim_fleet = await booting
    except (asyncio.CancelledError, Exception):  # cancelled, or it had failed to start
        return
    await sim_fleet.stop()


def _flights(plan: Plan, records: dict[str, VehicleFlight]) -> list[VehicleFlight]:
    return [records.get(vp.vehicle.id) or VehicleFlight(vp.vehicle.id, -1) for vp in plan.vehicles]


async def _arm_decision(console: Console, operator: _Operator, policy: str) -> str:
    """ "abort" or "fly" after vehicles refused to arm."""
    if policy in ("abort", "fly"):
        return policy
    if not operator.interactive:
        console.print("no operator at a terminal to decide (see --if-arm-refused): aborting")
        return "abort"
    operator.prompting = True  # Ctrl-C now stops everything (nothing is flying)
    try:
        return await ask(console, "Some vehicles refused to arm.", _ARM_CHOICES)
    finally:
        operator.prompting = False


def _state_event(v: Vehicle, record: VehicleFlight | None = None) -> dict[str, Any]:
    """A vehicle's state for the JSON lines (unknown numbers, e.g. of one never heard, null);
    ``reached``: its mission items done (``_progress``)."""
    s = v.state
    return {
        "mode": s.mode,
        "armed": s.armed,
        "lat": _known(s.lat_deg),
        "lon": _known(s.lon_deg),
        "rel_alt_m": _known(s.rel_alt_m),
        "battery_pct": _known(s.battery_remaining_pct),
        "reached": _progress(s, record),
        "mission_seq": s.mission_seq,
        "vehicle_time_s": _known(s.vehicle_time_s),
        "loss": round(v.link.loss_fraction(), 3),
    }


def _may_fly(record: VehicleFlight) -> bool:
    """Whether the journal leaves this vehicle in the air or still to start."""
    return not (record.lost or record.completed or record.landed_at_s is not None)


def _known(value: float) -> float | None:
    return value if math.isfinite(value) else None


def _leaf_messages(exc: BaseException) -> list[str]:
    """The messages of an exception, or of every exception inside an ExceptionGroup."""
    if isinstance(exc, BaseExceptionGroup):
        return [m for sub in exc.exceptions for m in _leaf_messages(sub)]
    return [str(exc) or type(exc).__name__]


async def _wait_landed(vehicles: dict[str, Vehicle], timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if all(not v.state.armed for v in vehicles.values()):
            return
        await asyncio.sleep(0.2)
