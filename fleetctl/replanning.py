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

Operator changes (a no-fly zone added or lifted, the area grown or shrunk: ``submit``) are
*global* re-plans taken in the same queue, one at a time: the event is made from the area as
it is then (after the changes before it), every vehicle flying its mission is re-planned, and
the returned future resolves once the new missions fly. With a geofence, a fence that allows
both the old and the new missions goes up first when the change widens what is allowed (a
grown area, a lifted zone), and the new fence (new area and routes, new no-fly zones) after
the swaps, on every vehicle that is already inside it (one still leaving a new zone keeps
the wider fence: an autopilot would take a breach as a failsafe).
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import math
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from shapely.geometry import LineString, Point, Polygon

from fleetctl.autopilots.base import GUIDED, HOLD, LAND, MISSION, RTL
from fleetctl.client.command import CommandError
from fleetctl.client.mission import MissionTransferError
from fleetctl.client.params import ParamError
from fleetctl.link import LinkTimeout
from fleetctl.live_coverage import covered_geometry
from fleetctl.mission_items import build_mission_items
from fleetctl.mission_swap import SwapError, swap_mission
from fleetctl.runner import (
    VehicleFlight,
    assign_mission,
    fence_items,
    mission_budget_s,
    remaining_scan_s,
    upload_fence,
)
from fleetctl.vehicle import Vehicle
from mission.area import Area, check_home_clear
from mission.errors import PlanError
from mission.geofence import Geofence, area_geofence, fence_allows, widened_geofence
from mission.model import Plan, Route, VehiclePlan
from mission.recipes import VehicleSpec
from mission.replan import (
    Event,
    LowBattery,
    MissionState,
    ReplanResult,
    VehicleJoined,
    VehicleLost,
    replan,
    route_home,
    state_from_plan,
)

__all__ = ["InFlightReplanner", "ReplanLog", "ReplanRecord", "replanned_vehicle_plan"]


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
    notes: list[str] = field(default_factory=list)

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
            "notes": self.notes,
        }


@dataclass
class ReplanLog:
    replans: list[ReplanRecord] = field(default_factory=list)

    def as_dict(self) -> list[dict[str, Any]]:
        return [r.as_dict() for r in self.replans]


_CAUSES = {
    "lost": "lost",
    "low_battery": "low battery",
    "recalled": "recalled by the operator",
    "failsafe": "left its mission (autopilot failsafe)",
    "overran": "overran its time budget",
}


@dataclass
class _Job:
    """One item of the re-planner's queue: an orphaned vehicle's work, or an operator change
    (``make_event`` builds the event from the area as it is when the job's turn comes)."""

    kind: str  # "lost" | "low_battery" | "recalled" | "failsafe" | "overran" | "rejoin" | ...
    vehicle_id: str = ""
    cause: str = ""
    make_event: Callable[[Area], Event] | None = None
    done: asyncio.Future[ReplanRecord] | None = None


class InFlightReplanner:
    """Hands orphaned work to the vehicles still flying, and re-plans everyone for operator
    changes of the area (see the module docstring)."""

    def __init__(
        self,
        plan: Plan,
        vehicles: dict[str, Vehicle],
        records: dict[str, VehicleFlight],
        speedup: float,
        log: ReplanLog,
        on_swapped: Callable[[str, VehiclePlan], None] | None = None,
        hold: Callable[[str], None] | None = None,
        fence: Geofence | None = None,
    ) -> None:
        self.plan = plan
        self.vehicles = vehicles
        self.records = records
        self.speedup = max(float(speedup), 1e-3)
        self.log = log
        self.on_swapped = on_swapped  # e.g. the chemistry pilot takes the new route
        self.hold = hold  # e.g. the chemistry pilot lets go of a vehicle before its swap
        self.fence = fence  # the fence on board (None: no geofence is flown)
        self.state: MissionState | None = None
        self.queue: asyncio.Queue[_Job] = asyncio.Queue()
        self.handled: set[str] = set()
        self.on_replanned: Callable[[ReplanRecord], None] | None = None  # e.g. the bus
        self._homing: set[str] = set()  # vehicles being given a way home
        self._stopping = False
        self._back_watches: dict[str, asyncio.Task] = {}  # lost vehicles: until heard again
        self._homing_back: set[str] = set()  # heard again and sent home: watched until landed
        # the runner's watch for a vehicle that rejoined (False: the flights are over)
        self.watch_rejoined: Callable[[str], bool] | None = None

    @property
    def area(self) -> Area:
        """The area as it is now (ENU metres): the plan's, changed by operator commands."""
        return self.state.area if self.state is not None else self.plan.area

    def current_plan(self) -> Plan:
        """The plan with the current area and each vehicle's current route (after re-plans)."""
        vehicles = tuple(
            (self.records[vp.vehicle.id].vp or vp) if vp.vehicle.id in self.records else vp
            for vp in self.plan.vehicles
        )
        changed = self.state is not None  # the plan's subregions are history then
        return dataclasses.replace(
            self.plan,
            area=self.area,
            vehicles=vehicles,
            subregions=() if changed else self.plan.subregions,
        )

    # ---------------------------------------------------------------------- interface
    def take_over(self, state: MissionState | None, handled: Iterable[str]) -> None:
        """A resumed flight (``fleetctl.resume``): the mission state an earlier orchestrator
        left (None: as planned), and the vehicles whose work it handed over already. Those of
        them lost are watched for as after ``notify``: heard again, sent home or rejoining."""
        self.state = state
        for vid in handled:
            self.handled.add(vid)
            record = self.records.get(vid)
            if record is not None and record.lost and vid in self.vehicles:
                self._back_watches[vid] = asyncio.get_running_loop().create_task(
                    self._send_home_when_back(vid), name=f"back-{vid}"
                )

    def notify(self, vehicle_id: str, kind: str) -> None:
        """A watch (or the operator) reports an orphaned mission: ``kind`` "lost",
        "low_battery", "failsafe", "overran" (past its time budget, sent home) or "recalled"
        (sent home by the operator); or "holding": one
        on its way home holds (its fence stopped it): it gets a mission home around the
        no-fly zones. Never blocks."""
        if kind == "holding":
            if vehicle_id not in self._homing:
                self._homing.add(vehicle_id)
                self.queue.put_nowait(_Job("home", vehicle_id, f"{vehicle_id} holding"))
            return
        if vehicle_id not in self.handled:
            self.handled.add(vehicle_id)
            self.queue.put_nowait(_Job(kind, vehicle_id, f"{vehicle_id} {_CAUSES[kind]}"))
            if kind == "lost" and vehicle_id in self.vehicles:
                self._back_watches[vehicle_id] = asyncio.get_running_loop().create_task(
                    self._send_home_when_back(vehicle_id), name=f"back-{vehicle_id}"
                )

    def submit(self, cause: str, make_event: Callable[[Area], Event]) -> asyncio.Future:
        """Queue an operator change; ``make_event(current area)`` builds its event (it may
        raise ValueError or PlanError: the change is refused). The future gives the
        ``ReplanRecord`` once the new missions fly (``error`` set if it was not made)."""
        done: asyncio.Future[ReplanRecord] = asyncio.get_running_loop().create_future()
        if self._stopping:
            done.set_result(ReplanRecord(cause, self._clock(), error="the missions are over"))
        else:
            self.queue.put_nowait(_Job("change", cause=cause, make_event=make_event, done=done))
        return done

    def stop(self) -> None:
        self._stopping = True
        self.queue.put_nowait(_Job("stop"))

    async def run(self) -> None:
        """Take the reports until ``stop()``; changes still queued then are refused."""
        try:
            while True:
                job = await self.queue.get()
                if job.kind == "stop" or self._stopping:
                    return
                if job.kind == "change":
                    record = await self._change(job)
                    if job.done is not None and not job.done.done():
                        job.done.set_result(record)
                elif job.kind == "home":
                    record = await self._send_home(job.vehicle_id, job.cause)
                    self._homing.discard(job.vehicle_id)
                elif job.kind == "rejoin":
                    record = await self._rejoin(job.vehicle_id, job.cause)
                else:
                    record = await self._handle(job.vehicle_id, job.kind, job.cause)
                if self.on_replanned is not None and record is not None:
                    self.on_replanned(record)
        finally:
            # the others' missions are over: one sent home after it was heard again is still
            # watched until it lands (bounded), so that the report and the simulators end
            # with it on the ground; the rest of the watches end now
            homing = [
                w
                for vid, w in self._back_watches.items()
                if vid in self._homing_back and not w.done()
            ]
            for watch in self._back_watches.values():
                if watch not in homing:
                    watch.cancel()
            if homing:
                await asyncio.wait(homing, timeout=_HOME_BACK_WAIT_VEHICLE_S / self.speedup)
                for watch in homing:
                    watch.cancel()
            while not self.queue.empty():
                job = self.queue.get_nowait()
                if job.done is not None and not job.done.done():
                    job.done.set_result(
                        ReplanRecord(job.cause, self._clock(), error="the missions are over")
                    )

    # ---------------------------------------------------------------------- one event
    def _active(self, orphaned: str) -> list[str]:
        """Vehicles that can take more work: in the air, heard from, in their mission and not
        yet past its last scanning leg (one returning home may land before a swap is done);
        and ``orphaned``, whose work is handed over (its position says where it stopped), even
        if it has landed since it was reported."""
        out = []
        for vp in self.plan.vehicles:
            vid = vp.vehicle.id
            record = self.records.get(vid)
            vehicle = self.vehicles[vid]
            state = vehicle.state
            if vid == orphaned and record is not None and not record.completed:
                out.append(vid)  # landed meanwhile, perhaps (its RTL was quicker than the queue)
                continue
            if record is None or record.completed or record.landed_at_s is not None:
                continue
            if vid in self.handled or record.paused_at_wall is not None:
                continue
            working = (
                state.armed
                and state.in_air
                and _fresh(vehicle)
                and state.mode_role in (MISSION, GUIDED)  # GUIDED: a chemistry correction
                and (
                    remaining_scan_s(vp, record, state.mission_seq) > 0.0
                    or state.mission_seq in record.scan_seqs  # on its last scanning leg
                )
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

    async def _mission_state(self, active: list[str], at_s: float) -> MissionState:
        """The state now: covered geometry, the positions of ``active`` (ENU m), clock."""
        flights = [self.records[vp.vehicle.id] for vp in self.plan.vehicles]
        covered = await asyncio.to_thread(covered_geometry, self.plan, flights)
        positions = self._positions(active)
        if self.state is None:
            return state_from_plan(self.plan, covered, positions, at_s)
        # the vehicles that landed meanwhile (their work done) are not active
        state = self.state.advanced(covered, positions, at_s)
        known = {v.spec.id for v in state.vehicles}
        # one left out of an earlier re-plan (silent then) still holds its plan's work
        missing = {vid: p for vid, p in positions.items() if vid not in known}
        extra = state_from_plan(self.plan, covered, missing, at_s).vehicles
        return dataclasses.replace(
            state,
            vehicles=tuple(v for v in state.vehicles if v.spec.id in positions) + extra,
        )

    async def _handle(self, vehicle_id: str, kind: str, cause: str) -> ReplanRecord:
        record = ReplanRecord(cause=cause, at_s=self._clock())
        self.log.replans.append(record)
        active = self._active(vehicle_id)
        try:
            state = await self._mission_state(active, record.at_s)
            event = VehicleLost(vehicle_id) if kind == "lost" else LowBattery(vehicle_id)
            result = await self._replan(state, event, record)
        except Exception as exc:  # a re-plan that cannot be made must not stop the flights
            record.error = f"{type(exc).__name__}: {exc}"
            self._note(vehicle_id, f"re-plan after {cause} failed: {record.error}")
            if kind == "recalled" and self.vehicles[vehicle_id].state.mode_role != RTL:
                with contextlib.suppress(CommandError, LinkTimeout):  # it was to fly home
                    await self.vehicles[vehicle_id].return_to_launch()
            return record
        self._adopt(result, record)
        jobs = {
            vid: route
            for vid, route in result.routes.items()
            if vid != vehicle_id and vid in active and vid not in self.handled
        }
        homing = result.routes.get(vehicle_id)
        state_after = result.state
        if (
            homing is not None
            and kind != "lost"
            and self._home_blocked(vehicle_id, state_after.area, state_after.home_en)
        ):
            # its RTL would fly straight home through a no-fly zone: a mission around it
            jobs[vehicle_id] = homing
        await self._swap_all(jobs, cause, record)
        takers = [vid for vid in record.vehicles if vid != vehicle_id]
        self._note(
            vehicle_id,
            f"its work re-planned ({result.scope}, {record.planning_s:.2f} s) to "
            f"{', '.join(takers) or 'nobody'}"
            + ("; it flies home around the no-fly zones" if vehicle_id in jobs else ""),
        )
        return record

    async def _swap_all(self, jobs: dict[str, Route], cause: str, record: ReplanRecord) -> None:
        record.vehicles = sorted(jobs)
        started = time.monotonic()
        outcomes = await asyncio.gather(*(self._swap(vid, r, cause) for vid, r in jobs.items()))
        record.swap_s = time.monotonic() - started
        for vid, error in zip(jobs, outcomes, strict=True):
            if error is not None:
                record.failed[vid] = error

    async def _change(self, job: _Job) -> ReplanRecord:
        """An operator change: a global re-plan of every vehicle flying its mission."""
        assert job.make_event is not None
        record = ReplanRecord(cause=job.cause, at_s=self._clock())
        paused = sorted(
            vid
            for vid, r in self.records.items()
            if r.paused_at_wall is not None and not r.orphaned
        )
        if paused:  # it would fly its old mission on after the resume, through the change
            record.error = f"{', '.join(paused)} paused; resume first, then send the change"
            return record
        active = self._active("")
        if not active:
            record.error = "no vehicle is flying its mission (all returning, landed or paused)"
            return record
        # Everyone flying a mission holds first: planned from where they stop, the new routes
        # start where the vehicles are (at 10 m/s a second of planning and upload is 10 m,
        # more than the margin kept from a new no-fly zone), and nobody flies on into it.
        held = await self._hold_still(active + self._on_missions_home(active))
        try:
            state = await self._mission_state(active, record.at_s)
            event = job.make_event(state.area)
            result = await self._replan(state, event, record)
        except Exception as exc:  # the change is refused; nothing changed
            record.error = str(exc) or type(exc).__name__
            await self._release(held)
            return record
        self.log.replans.append(record)
        self._adopt(result, record)
        record.notes.extend(result.notes)
        jobs = {vid: r for vid, r in result.routes.items() if vid in active}
        jobs.update(self._detours(result.state, set(active)))
        await self._release([vid for vid in held if vid not in jobs])  # their missions go on
        new_fence = None
        if self.fence is not None:
            routes = [r.points_en for r in jobs.values()] + [
                rec.vp.route.points_en
                for vid, rec in self.records.items()
                if vid not in jobs and rec.vp is not None and self._airborne(vid)
            ]
            new_fence = area_geofence(result.state.area, routes)
            wide = widened_geofence(self.fence, new_fence)
            widens = not self.fence.inclusion_en.contains(new_fence.inclusion_en) or len(
                wide.exclusions_en
            ) < len(self.fence.exclusions_en)
            if widens:  # before the new missions fly where the old fence forbids
                await self._put_fence(wide, _anywhere, record)
                self.fence = wide
        await self._swap_all(jobs, job.cause, record)
        if new_fence is not None:
            await self._put_fence(new_fence, self._allowed_by(new_fence), record)
            self.fence = new_fence
        for vid in record.vehicles:
            if vid not in record.failed:
                self.records[vid].event(f"re-planned: {job.cause}")
        return record

    def _on_missions_home(self, active: list[str]) -> list[str]:
        """Vehicles in the air flying their missions home (not re-planned: past their last
        scanning leg, or given a mission home)."""
        return [
            vid
            for vid in self.vehicles
            if vid not in active
            and self._airborne(vid)
            and self.vehicles[vid].state.mode_role == MISSION
            and self.records[vid].paused_at_wall is None
        ]

    async def _hold_still(self, vids: list[str]) -> list[str]:
        """Hold ``vids`` (the chemistry lets go of them) and wait until they have stopped
        (under ``_STILL_MPS``, at most ``_SETTLE_VEHICLE_S`` vehicle s and at least
        ``_SETTLE_MIN_WALL_S`` of wall time); the ones holding."""

        async def hold(vid: str) -> bool:
            record = self.records[vid]
            if self.hold is not None:
                self.hold(vid)
            record.swapping = True  # its watch must not take this hold for a failsafe
            try:
                await self.vehicles[vid].set_mode(HOLD)
            except (CommandError, LinkTimeout) as exc:
                record.swapping = False
                record.event(f"did not hold for a re-plan: {exc}")
                if self.on_swapped is not None and record.vp is not None:
                    self.on_swapped(vid, record.vp)
                return False
            return True

        done = await asyncio.gather(*(hold(vid) for vid in vids))
        held = [vid for vid, ok in zip(vids, done, strict=True) if ok]
        deadline = time.monotonic() + max(_SETTLE_MIN_WALL_S, _SETTLE_VEHICLE_S / self.speedup)
        while held and time.monotonic() < deadline:
            if all(_ground_speed(self.vehicles[vid]) < _STILL_MPS for vid in held):
                break
            await asyncio.sleep(0.05)
        return held

    async def _release(self, vids: list[str]) -> None:
        """Back to their missions (where they were) after ``_hold_still``."""

        async def release(vid: str) -> None:
            record = self.records[vid]
            try:
                await self.vehicles[vid].set_mode(MISSION)
            except (CommandError, LinkTimeout) as exc:
                record.event(f"did not resume its mission after a re-plan's hold: {exc}")
            finally:
                record.swapping = False
            if self.on_swapped is not None and record.vp is not None:
                self.on_swapped(vid, record.vp)

        await asyncio.gather(*(release(vid) for vid in vids))

    async def _send_home(self, vid: str, cause: str) -> ReplanRecord | None:
        """A mission home around the no-fly zones for ``vid`` (from where it holds)."""
        pos = self._positions([vid]).get(vid)
        if pos is None or not self._airborne(vid):
            return None
        record = ReplanRecord(cause=cause, at_s=self._clock(), scope="home")
        self.log.replans.append(record)
        state = self.state
        if state is None:
            state = state_from_plan(self.plan, Polygon(), {}, record.at_s)
        spec = next(vp.vehicle for vp in self.plan.vehicles if vp.vehicle.id == vid)
        started = time.monotonic()
        route = await asyncio.to_thread(route_home, state, spec, pos)
        record.planning_s = time.monotonic() - started
        await self._swap_all({vid: route}, cause, record)
        return record

    def _detours(self, state: MissionState, active: set[str]) -> dict[str, Route]:
        """Routes home around the no-fly zones for the vehicles on their way home (past their
        last scanning leg, or sent home: not re-planned) whose way crosses one now: the rest
        of their mission, or the straight line of an RTL."""
        zones = state.area.no_fly_en
        if zones.is_empty:
            return {}
        inner = zones.buffer(-1e-3)
        home = state.home_en
        out = {}
        for vp in self.plan.vehicles:
            vid = vp.vehicle.id
            record = self.records.get(vid)
            if (
                vid in active
                or record is None
                or record.paused_at_wall is not None
                or not self._airborne(vid)
                or vid not in (pos := self._positions([vid]))
            ):
                continue
            vehicle_state = self.vehicles[vid].state
            if vehicle_state.mode_role == LAND:
                continue  # coming down where it is
            ahead = np.empty((0, 2))
            # (one held for this re-plan flies its mission on once released)
            on_mission = vehicle_state.mode_role == MISSION or (
                record.swapping and vehicle_state.mode_role == HOLD
            )
            if on_mission and record.vp is not None:
                k = record.seq_points.get(vehicle_state.mission_seq)
                if k is not None:
                    ahead = record.vp.route.points_en[k:]
            way = LineString(np.vstack([pos[vid][None], ahead, home[None]]))
            if way.intersects(inner):
                out[vid] = route_home(state, vp.vehicle, pos[vid])
        return out

    def home_blocked(self, vid: str) -> bool:
        """Whether an RTL of ``vid`` now could take it into a no-fly zone (then it should fly
        a mission home around them instead: ``notify(vid, "recalled")`` without the RTL)."""
        home = check_home_clear(self.area, self.plan.fleet)
        return self._home_blocked(vid, self.area, np.array([home.x, home.y]))

    def _home_blocked(self, vid: str, area: Area, home_en: np.ndarray) -> bool:
        """In the air, and its straight way home crosses a no-fly zone, or one is within
        ``_OVERSHOOT_M`` (a vehicle turning for home overshoots in the way it was going)."""
        zones = area.no_fly_en
        pos = self._positions([vid]).get(vid)
        if zones.is_empty or pos is None or not self._airborne(vid):
            return False
        inner = zones.buffer(-1e-3)
        near = Point(pos).buffer(_OVERSHOOT_M)
        return LineString([pos, home_en]).intersects(inner) or near.intersects(inner)

    def _airborne(self, vid: str) -> bool:
        record, state = self.records.get(vid), self.vehicles[vid].state
        return record is not None and not record.lost and state.armed and state.in_air

    def _allowed_by(self, fence: Geofence) -> Callable[[str], bool]:
        frame = self.plan.area.frame

        def inside(vid: str) -> bool:
            s = self.vehicles[vid].state
            if not (math.isfinite(s.lat_deg) and math.isfinite(s.lon_deg)):
                return False
            e, n = frame.to_en(s.lon_deg, s.lat_deg)
            return fence_allows(fence, float(np.ravel(e)[0]), float(np.ravel(n)[0]))

        return inside

    async def _put_fence(
        self, fence: Geofence, ok_now: Callable[[str], bool], record: ReplanRecord
    ) -> None:
        """Upload ``fence`` to every vehicle in the air for which ``ok_now``; notes the rest."""
        items = fence_items(fence, self.plan)
        targets = [vid for vid in self.vehicles if self._airborne(vid)]

        async def put(vid: str) -> bool:
            if not ok_now(vid):
                record.notes.append(f"{vid}: kept the wider fence (outside the new one now)")
                return False
            try:
                self.records[vid].retransmissions += await upload_fence(self.vehicles[vid], items)
            except (MissionTransferError, ParamError, CommandError, LinkTimeout) as exc:
                record.notes.append(f"{vid}: fence upload failed: {exc}")
                return False
            return True

        done = await asyncio.gather(*(put(vid) for vid in targets))
        fenced = [vid for vid, ok in zip(targets, done, strict=True) if ok]
        what = "the new fence" if ok_now is not _anywhere else "a fence allowing old and new"
        record.notes.append(f"{what} ({len(items)} vertices) on {', '.join(fenced) or 'none'}")

    async def _swap(self, vid: str, route: Route, cause: str) -> str | None:
        vehicle, record = self.vehicles[vid], self.records[vid]
        old = record.vp
        assert old is not None
        vp = replanned_vehicle_plan(old.vehicle, route)
        items = build_mission_items(self.plan, vp)
        if self.hold is not None:
            self.hold(vid)
        record.swapping = True
        try:
            result = await swap_mission(vehicle, items)
        except (SwapError, ValueError) as exc:
            record.event(f"new mission after {cause} not flown: {exc}")
            await self._give_up(vid)  # at once: the others are swapped meanwhile
            return str(exc)
        finally:
            record.swapping = False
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

    async def _send_home_when_back(self, vehicle_id: str) -> None:
        """A lost vehicle (its work handed over) heard from again while in the air is sent
        home: its old mission would fly the work the others now have. It counts as back once
        two HEARTBEATs came since it was lost, ``_BACK_HEARD_S`` apart (one frame alone may
        be a late one from before its silence). RTL is sent, every ``_BACK_RETRY_S`` while
        it is heard, until its autopilot reports RTL or LAND or it is on the ground; watched
        until the missions are over (``stop``). A vehicle whose fleet entry says
        ``on_reappear: rejoin`` takes a share of the remaining work instead (``_rejoin``),
        if it has the battery for it."""
        vehicle = self.vehicles[vehicle_id]
        record = self.records[vehicle_id]
        link = vehicle.link
        lost_wall = time.monotonic()
        first: float | None = None
        while True:
            await asyncio.sleep(_BACK_POLL_S)
            heard = link.last_heartbeat_wall
            if heard is None or heard <= lost_wall:
                continue
            first = heard if first is None else first
            if heard - first >= _BACK_HEARD_S:
                break
        state = vehicle.state
        away = first - lost_wall
        if not (state.armed and state.in_air):
            record.event(f"heard again {away:.1f} wall s after it was lost: on the ground")
            return
        record.reappeared_at_s = state.vehicle_time_s
        if self._spec(vehicle_id).on_reappear == "rejoin" and not self._stopping:
            pct = state.battery_remaining_pct
            if math.isfinite(pct) and pct >= REJOIN_MIN_BATTERY_PCT:
                record.event(f"heard again {away:.1f} wall s after it was lost: it rejoins")
                self.queue.put_nowait(_Job("rejoin", vehicle_id, f"{vehicle_id} back"))
                return
            record.event(f"battery {pct:.0f} %: too low to rejoin")
        record.event(
            f"heard again {away:.1f} wall s after it was lost, its work with the others: sent home"
        )
        self._homing_back.add(vehicle_id)
        await self._home_when_back(vehicle_id)
        await self._until_landed(vehicle_id)

    async def _until_landed(self, vehicle_id: str) -> None:
        """Watch a vehicle sent home until it is on the ground and disarmed (an event); the
        end of the missions waits for it (``_HOME_BACK_WAIT_VEHICLE_S``)."""
        vehicle = self.vehicles[vehicle_id]
        while vehicle.state.armed or vehicle.state.in_air:
            await asyncio.sleep(_BACK_POLL_S)
        self.records[vehicle_id].event("landed and disarmed after it was sent home")

    async def _home_when_back(self, vehicle_id: str) -> None:
        """RTL to ``vehicle_id`` (heard again) until its autopilot shows RTL or LAND."""
        vehicle = self.vehicles[vehicle_id]
        link = vehicle.link
        while vehicle.state.in_air and vehicle.state.mode_role not in (RTL, LAND):
            if link.connected():
                with contextlib.suppress(CommandError, LinkTimeout):
                    await vehicle.return_to_launch()
            await asyncio.sleep(_BACK_RETRY_S)

    async def _rejoin(self, vid: str, cause: str) -> ReplanRecord | None:
        """``vid``, lost and heard again, takes a share of the remaining work: a re-plan with
        it as a newcomer where it is (``VehicleJoined``), its new mission swapped in with its
        neighbours', then the runner watches it again. Sent home if any of that fails."""
        vehicle, flight = self.vehicles[vid], self.records[vid]
        state = vehicle.state
        if not (state.armed and state.in_air and _fresh(vehicle)) or self._stopping:
            self._go_home(vid, "did not rejoin: the flights are over or it went silent again")
            return None
        record = ReplanRecord(cause=cause, at_s=self._clock())
        self.log.replans.append(record)
        active = self._active("")
        try:
            mission_state = await self._mission_state(active, record.at_s)
            pos = self._positions([vid]).get(vid)
            if pos is None:
                raise PlanError("its position is unknown")
            event = VehicleJoined(self._spec(vid), (float(pos[0]), float(pos[1])))
            result = await self._replan(mission_state, event, record)
        except Exception as exc:  # it cannot rejoin: home, as a vehicle that does not
            record.error = f"{type(exc).__name__}: {exc}"
            self._go_home(vid, f"rejoin failed: {record.error}; sent home")
            return record
        self._adopt(result, record)
        jobs = {
            v: route
            for v, route in result.routes.items()
            if v == vid or (v in active and v not in self.handled)
        }
        # flying its own work again: not lost, its orphaned work no longer handed over
        self.handled.discard(vid)
        flight.lost = False
        flight.rejoined_at_s = state.vehicle_time_s
        await self._swap_all(jobs, cause, record)
        if vid in record.failed:  # ``_give_up`` sent it home, its new share to the others
            flight.lost = True
            return record
        if self.watch_rejoined is None or not self.watch_rejoined(vid):
            flight.lost = True
            self._go_home(vid, "rejoined too late: the flights are over; sent home")
            return record
        takers = [v for v in record.vehicles if v != vid]
        flight.event(
            f"rejoined ({result.scope} re-plan, {record.planning_s:.2f} s), sharing with "
            f"{', '.join(takers) or 'nobody'}"
        )
        return record

    def _go_home(self, vid: str, why: str) -> None:
        """Note ``why`` and send ``vid`` home (a task of its own: RTL until it is seen)."""
        self.records[vid].event(why)
        if self.vehicles[vid].state.in_air:
            self._back_watches[vid] = asyncio.get_running_loop().create_task(
                self._home_when_back(vid), name=f"home-{vid}"
            )

    async def _replan(
        self, state: MissionState, event: Event, record: ReplanRecord
    ) -> ReplanResult:
        """``replan`` in a thread (it takes up to seconds of CPU), timed in ``record``."""
        started = time.monotonic()
        result = await asyncio.to_thread(replan, state, event)
        record.planning_s = time.monotonic() - started
        return result

    def _adopt(self, result: ReplanResult, record: ReplanRecord) -> None:
        """The re-plan's state is the mission's now; its scope and finish in ``record``."""
        self.state = result.state
        record.scope = result.scope
        record.predicted_finish_s = result.predicted_finish_s

    def _spec(self, vid: str) -> VehicleSpec:
        return next(vp.vehicle for vp in self.plan.vehicles if vp.vehicle.id == vid)

    def _note(self, vehicle_id: str, text: str) -> None:
        if vehicle_id in self.records:
            self.records[vehicle_id].event(text)


_BACK_POLL_S = 0.1  # wall s between looks at a lost vehicle's link
_BACK_HEARD_S = 0.5  # wall s between the first and a later HEARTBEAT: it is back
_BACK_RETRY_S = 1.0  # wall s between RTL attempts to a vehicle back from being lost
_HOME_BACK_WAIT_VEHICLE_S = 300.0  # vehicle s the end waits for one sent home to land
REJOIN_MIN_BATTERY_PCT = 40.0  # a lost vehicle heard again rejoins with at least this left
_STILL_MPS = 1.0  # horizontal m/s under which a holding vehicle counts as stopped
_SETTLE_VEHICLE_S = 8.0  # vehicle s a vehicle may take to stop after the hold mode
_SETTLE_MIN_WALL_S = 1.0  # wall s waited at least (or until stopped)
_OVERSHOOT_M = 30.0  # how far a vehicle turning for home may go on the way it was going, m
_FRESH_S = 1.0  # wall s: a vehicle silent longer may be gone (it is given no work)


def _fresh(vehicle: Vehicle) -> bool:
    """Heard from within ``_FRESH_S``: at any speedup its telemetry comes several times a
    wall second, so a longer silence is a vehicle that may have just crashed."""
    heard = vehicle.link.last_heard_wall
    return heard is not None and time.monotonic() - heard < _FRESH_S


def _ground_speed(vehicle: Vehicle) -> float:
    """Horizontal speed (m/s) from the latest telemetry (inf if unknown)."""
    vn, ve, _ = vehicle.state.vel_ned_mps
    speed = math.hypot(vn, ve)
    return speed if math.isfinite(speed) else math.inf


def _anywhere(_vehicle_id: str) -> bool:
    return True


def replanned_vehicle_plan(spec: VehicleSpec, route: Route) -> VehiclePlan:
    """The ``VehiclePlan`` of a re-planned route (its times from the route's own start: the
    scan's end and the way home after it; no strips, area or energy)."""
    scan_end = route.scan_end_s
    return VehiclePlan(
        vehicle=spec,
        route=route,
        strips=(),
        area_m2=0.0,
        scan_end_s=scan_end,
        return_s=float(route.t_end_s[-1] - scan_end) if route.segment_count else 0.0,
        energy_j=math.nan,
    )
