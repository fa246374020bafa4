"""Re-planning in flight: a lost or low-battery vehicle's work goes to the others, in the air.

The runner's per-vehicle watches report an orphaned mission (``notify(vehicle id, kind)``);
``InFlightReplanner.run`` takes the reports one at a time: it measures what is covered so far
(the flown footprints, ``live_coverage.covered_geometry``), where every active vehicle is, and
the mission clock, asks ``mission.replan`` (in a worker thread) for new routes, and swaps them
in (``mission_swap``: hold, upload, verify, resume) on every vehicle whose work changed, all at
once, while the others fly on. Frames: the plan's local ENU metres; the mission clock is
vehicle seconds since the first vehicle armed.

A vehicle whose swap fails keeps holding where it is: it is sent RTL, and its work is orphaned
in turn (one more re-plan). Events and timings go to each vehicle's record and to ``log``.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fleetctl.autopilots.base import GUIDED, MISSION
from fleetctl.client.command import CommandError
from fleetctl.link import LinkTimeout
from fleetctl.live_coverage import covered_geometry
from fleetctl.mission_items import build_mission_items
from fleetctl.mission_swap import SwapError, swap_mission
from fleetctl.runner import VehicleFlight, assign_mission, mission_budget_s, remaining_scan_s
from fleetctl.vehicle import Vehicle
from mission.model import Plan, Route, VehiclePlan
from mission.replan import LowBattery, MissionState, VehicleLost, replan, state_from_plan

__all__ = ["InFlightReplanner", "ReplanLog"]


@dataclass
class ReplanRecord:
    """One re-plan: what caused it, how long it took, who got new missions."""

    cause: str  # "uav3 lost", "uav2 low battery"
    at_s: float  # mission clock (vehicle s)
    scope: str = ""
    planning_s: float = math.nan  # wall s in mission.replan
    swap_s: float = math.nan  # wall s until every new mission was flying
    vehicles: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)
    predicted_finish_s: float = math.nan
    error: str | None = None

    def as_dict(self) -> dict[str, Any]:
        def num(x: float) -> float | None:
            return None if not math.isfinite(x) else round(x, 3)

        return {
            "cause": self.cause,
            "at_s": num(self.at_s),
            "scope": self.scope,
            "planning_s": num(self.planning_s),
            "swap_s": num(self.swap_s),
            "vehicles": self.vehicles,
            "failed": self.failed,
            "predicted_finish_s": num(self.predicted_finish_s),
            "error": self.error,
        }


@dataclass
class ReplanLog:
    replans: list[ReplanRecord] = field(default_factory=list)

    def as_dict(self) -> list[dict[str, Any]]:
        return [r.as_dict() for r in self.replans]


class InFlightReplanner:
    """Hands orphaned work to the vehicles still flying (see the module docstring)."""

    def __init__(
        self,
        plan: Plan,
        vehicles: dict[str, Vehicle],
        records: dict[str, VehicleFlight],
        speedup: float,
        log: ReplanLog,
        on_swapped: Callable[[str, VehiclePlan], None] | None = None,
        hold: Callable[[str], None] | None = None,
    ) -> None:
        self.plan = plan
        self.vehicles = vehicles
        self.records = records
        self.speedup = max(float(speedup), 1e-3)
        self.log = log
        self.on_swapped = on_swapped  # e.g. the chemistry pilot takes the new route
        self.hold = hold  # e.g. the chemistry pilot lets go of a vehicle before its swap
        self.state: MissionState | None = None
        self.queue: asyncio.Queue[tuple[str, str]] = asyncio.Queue()
        self.handled: set[str] = set()
        self._stopping = False

    # ---------------------------------------------------------------------- interface
    def notify(self, vehicle_id: str, kind: str) -> None:
        """A watch reports an orphaned mission ("lost" or "low_battery"); never blocks."""
        if vehicle_id not in self.handled:
            self.handled.add(vehicle_id)
            self.queue.put_nowait((vehicle_id, kind))

    def stop(self) -> None:
        self._stopping = True
        self.queue.put_nowait(("", "stop"))

    async def run(self) -> None:
        """Take the reports until ``stop()``."""
        while True:
            vehicle_id, kind = await self.queue.get()
            if kind == "stop" or self._stopping:
                return
            await self._handle(vehicle_id, kind)

    # ---------------------------------------------------------------------- one event
    def _active(self, orphaned: str) -> list[str]:
        """Vehicles that can take more work: in the air, heard from, in their mission and not
        yet past its last scanning leg (one returning home may land before a swap is done);
        and ``orphaned``, whose work is handed over (its position says where it stopped)."""
        out = []
        for vp in self.plan.vehicles:
            vid = vp.vehicle.id
            record = self.records.get(vid)
            vehicle = self.vehicles[vid]
            state = vehicle.state
            if record is None or record.completed or record.landed_at_s is not None:
                continue
            if vid == orphaned:
                out.append(vid)
                continue
            if vid in self.handled:
                continue
            working = (
                state.armed
                and state.in_air
                and _fresh(vehicle)
                and state.mode_role in (MISSION, GUIDED)  # GUIDED: a chemistry correction
                and remaining_scan_s(vp, record, state.mission_seq) > 0.0
            )
            if working:
                out.append(vid)
        return out

    def _clock(self) -> float:
        """Mission clock: vehicle seconds since the earliest arming."""
        now = []
        for vid, record in self.records.items():
            if record.armed_at_s is not None and vid in self.vehicles:
                now.append(self.vehicles[vid].state.vehicle_time_s - record.armed_at_s)
        return max(now) if now else 0.0

    def _positions(self, ids: list[str]) -> dict[str, np.ndarray]:
        frame = self.plan.area.frame
        out = {}
        for vid in ids:
            s = self.vehicles[vid].state
            if math.isfinite(s.lat_deg) and math.isfinite(s.lon_deg):
                e, n = frame.to_en(s.lon_deg, s.lat_deg)
                out[vid] = np.array([float(np.ravel(e)[0]), float(np.ravel(n)[0])])
        return out

    async def _handle(self, vehicle_id: str, kind: str) -> None:
        cause = f"{vehicle_id} {'lost' if kind == 'lost' else 'low battery'}"
        record = ReplanRecord(cause=cause, at_s=self._clock())
        self.log.replans.append(record)
        flights = [self.records[vp.vehicle.id] for vp in self.plan.vehicles]
        active = self._active(vehicle_id)
        try:
            covered = await asyncio.to_thread(covered_geometry, self.plan, flights)
            positions = self._positions(active)
            if self.state is None:
                state = state_from_plan(self.plan, covered, positions, record.at_s)
            else:  # the vehicles that landed meanwhile (their work done) are not active
                state = self.state.advanced(covered, positions, record.at_s)
                known = {v.spec.id for v in state.vehicles}
                # one left out of an earlier re-plan (silent then) still holds its plan's work
                missing = {vid: p for vid, p in positions.items() if vid not in known}
                extra = state_from_plan(self.plan, covered, missing, record.at_s).vehicles
                state = dataclasses.replace(
                    state,
                    vehicles=tuple(v for v in state.vehicles if v.spec.id in positions) + extra,
                )
            event = VehicleLost(vehicle_id) if kind == "lost" else LowBattery(vehicle_id)
            started = time.monotonic()
            result = await asyncio.to_thread(replan, state, event)
            record.planning_s = time.monotonic() - started
        except Exception as exc:  # a re-plan that cannot be made must not stop the flights
            record.error = f"{type(exc).__name__}: {exc}"
            self._note(vehicle_id, f"re-plan after {cause} failed: {record.error}")
            return
        self.state = result.state
        record.scope = result.scope
        record.predicted_finish_s = result.predicted_finish_s
        jobs = {
            vid: route
            for vid, route in result.routes.items()
            if vid != vehicle_id and vid in active and vid not in self.handled
        }
        record.vehicles = sorted(jobs)
        started = time.monotonic()
        outcomes = await asyncio.gather(
            *(self._swap(vid, route, cause) for vid, route in jobs.items())
        )
        record.swap_s = time.monotonic() - started
        for vid, error in zip(jobs, outcomes, strict=True):
            if error is not None:
                record.failed[vid] = error
        self._note(
            vehicle_id,
            f"its work re-planned ({result.scope}, {record.planning_s:.2f} s) to "
            f"{', '.join(record.vehicles) or 'nobody'}",
        )

    async def _swap(self, vid: str, route: Route, cause: str) -> str | None:
        vehicle, record = self.vehicles[vid], self.records[vid]
        old = record.vp
        assert old is not None
        vp = VehiclePlan(
            vehicle=old.vehicle,
            route=route,
            strips=(),
            area_m2=0.0,
            scan_end_s=_scan_end(route),
            return_s=float(route.t_end_s[-1] - _scan_end(route)) if route.segment_count else 0.0,
            energy_j=math.nan,
        )
        items = build_mission_items(self.plan, vp)
        if self.hold is not None:
            self.hold(vid)
        try:
            result = await swap_mission(vehicle, items)
        except (SwapError, ValueError) as exc:
            record.event(f"new mission after {cause} not flown: {exc}")
            await self._give_up(vid)  # at once: the others are swapped meanwhile
            return str(exc)
        state = vehicle.state
        if not (state.armed and state.in_air):
            record.event(f"new mission after {cause} not flown: it landed meanwhile")
            return "landed during the swap"
        state.reached.clear()  # the new mission's progress, in its own seqs
        state.max_mission_seq = result.resumed_seq
        assign_mission(record, vp, result.items, 1 if vehicle.autopilot.home_is_seq0 else 0)
        record.retransmissions += result.retransmissions
        record.deadline_wall = time.monotonic() + mission_budget_s(vp, self.speedup)
        record.event(
            f"new mission after {cause}: {len(result.items)} items, resumed at item "
            f"{result.resumed_seq}"
        )
        if self.on_swapped is not None:
            self.on_swapped(vid, vp)
        return None

    async def _give_up(self, vid: str) -> None:
        """A vehicle that could not take its new mission: its work (the new share included)
        is handed over at once, as a lost vehicle's if it has gone silent, else as a
        low-battery one's (it is sent home)."""
        silent = not _fresh(self.vehicles[vid])
        self.notify(vid, "lost" if silent else "low_battery")
        if silent:
            return
        with contextlib.suppress(CommandError, LinkTimeout):
            await self.vehicles[vid].return_to_launch()
        self.records[vid].event("sent RTL: its new mission could not be put in place")

    def _note(self, vehicle_id: str, text: str) -> None:
        if vehicle_id in self.records:
            self.records[vehicle_id].event(text)


_FRESH_S = 1.0  # wall s: a vehicle silent longer may be gone (it is given no work)


def _fresh(vehicle: Vehicle) -> bool:
    """Heard from within ``_FRESH_S``: at any speedup its telemetry comes several times a
    wall second, so a longer silence is a vehicle that may have just crashed."""
    heard = vehicle.link.last_heard_wall
    return heard is not None and time.monotonic() - heard < _FRESH_S


def _scan_end(route: Route) -> float:
    """Seconds from the route's start until its last scanning segment ends."""
    scanning = np.flatnonzero(np.asarray(route.scanning, dtype=bool))
    return float(route.t_end_s[scanning[-1]]) if len(scanning) else 0.0
