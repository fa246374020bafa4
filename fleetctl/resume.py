"""Resuming a mission after its orchestrator died: ``fleetctl mission fly --resume DIR``.

The vehicles fly on without us (their missions are on board; ``--sim`` simulators outlive a
killed orchestrator the same way), and the mission journal (``fleetctl.journal``) holds what
was done up to the crash. A resumed run:

1. reads the journal and makes the same plan again from its inputs (it checks the first
   missions against the journal's: the same plan, or no resume);
2. rebuilds each vehicle's ``VehicleFlight`` (``rebuild_records``): its missions (the plan's
   and every re-plan's, as uploaded), its flown track (so nothing covered is lost: coverage is
   measured over the whole track, the silent stretch bridged through the waypoints it passed),
   its events and flags; and the re-plans made so far (``rebuild_replans``);
3. attaches to every vehicle again and checks it against the journal (``reconcile``): a
   vehicle in the air whose mission on board is the journal's last flies on, one stopped in a
   hold or a chemistry correction is put back on its mission where it was, one on the ground
   that never took off is started, one that landed meanwhile is closed; one whose mission on
   board is not the journal's (a swap cut short by the crash) is sent home and its work
   handed over, as is the work of a vehicle orphaned just before the crash whose re-plan
   was never made;
4. flies on (``runner.fly_on``): the re-planner takes over the assignments as the journal
   left them (``resumed_state``) and knows whose work was handed over already.

Frames: the plan's local ENU metres; vehicle seconds on the vehicles' own clocks (they go on
across the crash).
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import json
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import shapely
from pymavlink.dialects.v20 import ardupilotmega as mav
from shapely.geometry import LineString, Polygon

from fleetctl.autopilots.base import GUIDED, HOLD, MISSION
from fleetctl.client.command import CommandError
from fleetctl.client.mission import MissionTransferError, download, verify
from fleetctl.journal import FLAG_FIELDS, JournalContents
from fleetctl.link import LinkTimeout
from fleetctl.mission_items import MissionItem
from fleetctl.replanning import ReplanLog, ReplanRecord, replanned_vehicle_plan
from fleetctl.runner import ResumedReplanning, VehicleFlight, assign_mission
from fleetctl.vehicle import Vehicle
from mission.model import Plan, Route
from mission.replan import MissionState, VehicleState, state_from_plan

__all__ = [
    "ResumeError",
    "Resumption",
    "check_resumable",
    "check_same_plan",
    "journaled_vehicles",
    "rebuild_records",
    "rebuild_replans",
    "reconcile",
    "resumed_state",
]

_TELEMETRY_WAIT_S = 10.0  # wall s for an attached vehicle's first position and mission item
_RESUME_CONFIRM_S = 5.0  # wall s for the HEARTBEAT to show the mission mode again

# the journal's flags a rebuilt record takes over (its mission number comes from its missions)
_RECORD_FIELDS = tuple(name for name in FLAG_FIELDS if name != "mission_no")


class ResumeError(Exception):
    """The journal cannot be resumed (one line: what, and what to do)."""


def check_resumable(contents: JournalContents, where: str) -> None:
    """ResumeError if the journal at ``where`` holds no mission to resume: it ended, or it has
    no inputs (it was not written by ``mission fly``)."""
    ended = contents.records_of("end")
    if ended:
        raise ResumeError(
            f"{where}: this mission ended already ({ended[-1].get('status', '?')}); "
            "its report is report.json, nothing is left to resume"
        )
    missing = [k for k in ("area_text", "fleet_text", "options") if k not in contents.inputs]
    if missing:
        raise ResumeError(f"{where}: the journal lacks {', '.join(missing)}: not resumable")


def check_same_plan(plan: Plan, contents: JournalContents, where: str) -> None:
    """ResumeError unless each vehicle's first journaled mission is ``plan``'s route (the
    plan made again from the journal's inputs is the one that was flown)."""
    for vp in plan.vehicles:
        missions = contents.missions.get(vp.vehicle.id)
        if not missions:
            continue
        route = missions[0].route
        same = route.points_en.shape == vp.route.points_en.shape and np.allclose(
            route.points_en, vp.route.points_en, atol=0.01
        )
        if not same:
            raise ResumeError(
                f"{where}: the plan made again from the journal's inputs differs from the one "
                f"flown ({vp.vehicle.id}'s route); was it written by another fleetctl version?"
            )


def rebuild_records(plan: Plan, contents: JournalContents) -> dict[str, VehicleFlight]:
    """Each planned vehicle's record as the journal has it: missions (``MissionLeg``s, the
    last one current), track, events and flags. Without a journal ``journal`` attached: set
    it afterwards, so that nothing rebuilt is written twice."""
    sysids = {v["id"]: int(v["sysid"]) for v in journaled_vehicles(contents)}
    records = {}
    for vp in plan.vehicles:
        vid = vp.vehicle.id
        record = VehicleFlight(vid, sysids.get(vid, -1))
        record.scan_width_m = vp.vehicle.scan_width_m
        record.altitude_m = vp.vehicle.altitude_or(plan.fleet.altitude_m)
        for mission in contents.missions.get(vid, []):
            mission_vp = (
                vp if mission.mission_no == 0 else replanned_vehicle_plan(vp.vehicle, mission.route)
            )
            assign_mission(record, mission_vp, list(mission.items), mission.first_item_seq)
        flags = contents.flags.get(vid, {})
        for name in _RECORD_FIELDS:
            if name in flags and flags[name] is not None:
                setattr(record, name, flags[name])
        record.track = list(contents.samples.get(vid, []))
        record.events = list(contents.events.get(vid, []))
        records[vid] = record
    return records


def rebuild_replans(contents: JournalContents) -> ReplanLog:
    """The re-plans made before the crash, for the report."""
    log = ReplanLog()
    for body in contents.records_of("replan"):
        log.replans.append(
            ReplanRecord(
                cause=str(body.get("cause", "")),
                at_s=_num(body.get("at_s")),
                scope=str(body.get("scope", "")),
                planning_s=_num(body.get("planning_s")),
                swap_s=_num(body.get("swap_s")),
                vehicles=list(body.get("vehicles") or []),
                failed=dict(body.get("failed") or {}),
                predicted_finish_s=_num(body.get("predicted_finish_s")),
                error=body.get("error"),
                notes=list(body.get("notes") or []),
            )
        )
    return log


def resumed_state(plan: Plan, records: dict[str, VehicleFlight]) -> MissionState | None:
    """The re-planner's state as the journal leaves it: None if no vehicle flies a re-planned
    mission (the plan's state, as in a flight never interrupted); else every vehicle with its
    assignment: the plan's strips for a first mission, the swath of its route's scanning legs
    (scan width, inside the area) for a re-planned one. Covered geometry, positions and clock
    are filled in by the re-planner when it next plans."""
    if all(r.mission_no == 0 for r in records.values()):
        return None
    vehicles = []
    for vp in plan.vehicles:
        record = records[vp.vehicle.id]
        current = record.vp or vp
        first = record.mission_no == 0
        assigned = (
            shapely.union_all(vp.strips) if first and vp.strips else _swath(current.route, vp)
        )
        vehicles.append(
            VehicleState(
                spec=vp.vehicle,
                position_en=_last_position(plan, record),
                assigned_en=assigned.intersection(plan.area.scan_en),
                scan_end_at_s=float(vp.scan_end_s) if first else None,
                route=current.route if first else None,
            )
        )
    as_planned = state_from_plan(plan, Polygon(), {}, 0.0)  # the area, fleet, lane angle
    return dataclasses.replace(as_planned, vehicles=tuple(vehicles))


@dataclass
class Resumption:
    """What ``reconcile`` found: the vehicles to watch in the air (``flying``), to arm and
    start (``starting``: on the ground, never started), and the re-planner's take-over."""

    flying: list[str] = field(default_factory=list)
    starting: list[str] = field(default_factory=list)
    replanning: ResumedReplanning | None = None


async def reconcile(
    plan: Plan,
    vehicles: dict[str, Vehicle],
    records: dict[str, VehicleFlight],
    contents: JournalContents,
) -> Resumption:
    """Check every vehicle against its journaled record and put it back on its mission (see
    the module docstring); the events go to the records."""
    out = Resumption()
    unhandled: list[tuple[str, str]] = []
    replanned = {body.get("cause", "").split(" ", 1)[0] for body in contents.records_of("replan")}

    async def one(vid: str) -> None:
        vehicle, record = vehicles[vid], records[vid]
        heard = vehicle.link.heartbeat is not None
        if heard:
            with contextlib.suppress(CommandError, LinkTimeout):
                await vehicle.prepare()
            await _first_telemetry(vehicle)
        state = vehicle.state
        # armed with its landed state still unknown: taken as in the air (watched, not closed)
        airborne = state.armed and (
            state.in_air or state.landed_state == mav.MAV_LANDED_STATE_UNDEFINED
        )
        if record.orphaned:
            if vid not in replanned:  # the crash came before its work was handed over
                unhandled.append((vid, record.orphan_kind or "failsafe"))
            if heard and airborne and not record.lost:
                out.flying.append(vid)  # on its way home: watched to its landing
            return
        if record.landed_at_s is not None or record.completed:
            return
        if not heard:
            record.event("not heard after the orchestrator's restart")
            out.flying.append(vid)  # its watch finds it lost (or heard again) in time
            return
        missions = contents.missions.get(vid, [])
        differs = await _mission_differs(vehicle, missions[-1].items if missions else None)
        if airborne:
            if differs:
                record.failsafe = True
                record.event(
                    f"after the orchestrator's restart its mission on board is not the "
                    f"journal's ({differs}): sent RTL, its work goes to the others"
                )
                with contextlib.suppress(CommandError, LinkTimeout):
                    await vehicle.return_to_launch()
                unhandled.append((vid, "failsafe"))
                out.flying.append(vid)
                return
            if state.mode_role in (HOLD, GUIDED):  # a swap's hold, a correction: fly on
                await _back_on_mission(vehicle, record)
            record.event(
                f"flying its mission at item {state.mission_seq} after the orchestrator's restart"
            )
            out.flying.append(vid)
            return
        started = any(e == "mission started" for e in record.events)
        if not started and not differs:
            record.event("on the ground, not started yet: started after the orchestrator's restart")
            out.starting.append(vid)
            return
        if not started:
            record.event(f"on the ground with another mission on board ({differs}): not flown")
            record.failsafe = True
            unhandled.append((vid, "failsafe"))
            return
        # it landed while nobody watched: close its record as the runner would have
        record.landed_at_s = state.vehicle_time_s
        record.battery_end_pct = state.battery_remaining_pct
        last = record.items - 1
        record.completed = last in state.reached or state.mission_seq >= last  # MISSION_CURRENT
        record.event(
            "landed while the orchestrator was down"
            + ("" if record.completed else " before the end: its work goes to the others")
        )
        if not record.completed:
            record.failsafe = True
            unhandled.append((vid, "failsafe"))

    await asyncio.gather(*(one(vp.vehicle.id) for vp in plan.vehicles))
    handled = frozenset(
        vid for vid, r in records.items() if r.orphaned and vid not in dict(unhandled)
    )
    out.replanning = ResumedReplanning(resumed_state(plan, records), handled, tuple(unhandled))
    return out


# ----------------------------------------------------------------------------- helpers
def journaled_vehicles(contents: JournalContents) -> list[dict[str, Any]]:
    """The fleet as the first run attached it: each vehicle's id, system id and stack
    (MAV_AUTOPILOT, None if unheard)."""
    text = contents.inputs.get("vehicles")
    return json.loads(text) if text else []


def _num(value: Any) -> float:
    return math.nan if value is None else float(value)


def _swath(route: Route, vp: Any) -> Any:
    """The ground its route's scanning legs sweep (ENU m): each leg widened to the scan width."""
    legs = [
        LineString(route.points_en[k : k + 2])
        for k in np.flatnonzero(np.asarray(route.scanning, bool))
    ]
    if not legs:
        return Polygon()
    return shapely.union_all(
        [leg.buffer(vp.vehicle.scan_width_m / 2.0, cap_style="flat") for leg in legs]
    )


def _last_position(plan: Plan, record: VehicleFlight) -> np.ndarray:
    if not record.track:
        home = plan.fleet.home_lonlat
        lon, lat = home
    else:
        _, lat, lon, *_ = record.track[-1]
    e, n = plan.area.frame.to_en(lon, lat)
    return np.array([float(np.ravel(e)[0]), float(np.ravel(n)[0])])


async def _first_telemetry(vehicle: Vehicle) -> None:
    """Wait (up to ``_TELEMETRY_WAIT_S``) for a HEARTBEAT (armed, mode), a position, the
    landed state (in the air or on the ground: EXTENDED_SYS_STATE) and the current item."""
    deadline = time.monotonic() + _TELEMETRY_WAIT_S
    state = vehicle.state
    while time.monotonic() < deadline:
        known = state.custom_mode is not None  # a HEARTBEAT: armed, mode
        known = known and state.landed_state != mav.MAV_LANDED_STATE_UNDEFINED
        if known and math.isfinite(state.lat_deg) and state.mission_seq >= 0:
            return
        await asyncio.sleep(0.1)


async def _mission_differs(vehicle: Vehicle, items: Sequence[MissionItem] | None) -> str | None:
    """None if the mission on board is ``items`` (the journal's last for this vehicle, as
    uploaded); else what differs (or why it could not be read)."""
    if items is None:
        return "the journal has no mission for it"
    try:
        on_board = await download(vehicle.link)
    except (MissionTransferError, LinkTimeout) as exc:
        return f"its mission could not be read: {exc}"
    differences = verify(list(items), on_board, vehicle.autopilot)
    return differences[0] if differences else None


async def _back_on_mission(vehicle: Vehicle, record: VehicleFlight) -> None:
    """A vehicle the crash left holding or in a correction: its mission again where it was."""
    seq = max(vehicle.state.mission_seq, record.first_item_seq)
    try:
        await vehicle.autopilot.resume_mission(vehicle.commands, seq)
        await vehicle.set_mode_seen(MISSION, _RESUME_CONFIRM_S, sent=True)
    except (CommandError, LinkTimeout) as exc:
        record.event(f"could not be put back on its mission: {exc}")
        return
    record.event(f"put back on its mission at item {seq} (it was holding or correcting)")
