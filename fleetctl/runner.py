"""The mission runner: prepare → arm → start → watch → landed, one task per vehicle and phase.

``fly(plan, vehicles)`` flies a plan with vehicles that passed preflight (``vehicles`` maps
the plan's vehicle ids to attached ``Vehicle`` objects), in three phases so that no vehicle
takes off before every vehicle is known to be able to:

1. prepare, all at once: the RTL altitude set to the vehicle's own altitude layer, its mission
   uploaded (with ArduPilot's home item at seq 0), downloaded and verified, and the plan's
   geofence uploaded and enabled;
2. arm, all at once, in the hold mode. If any vehicle refuses, the armed ones are disarmed
   (nobody has left the ground) and ``ArmRefused`` names each refusal with the autopilot's
   reason: the caller lets the operator abort or re-plan without those vehicles;
3. start, all at once: each mission takes off, scans and ends with RTL; each task waits until
   the last item is reached and its vehicle has landed and disarmed. With a ``chemistry``
   config one more task runs the in-flight chemistry over the whole fleet meanwhile
   (``fleetctl.flight_chemistry``: separation and communication-range corrections).

The flown track is recorded from GLOBAL_POSITION_INT with the vehicle's own clock
(time_boot_ms: simulated seconds under a fakevehicle ``--speedup``). If the flight is cancelled
(Ctrl-C, SIGTERM, an error elsewhere), every vehicle still armed is sent the ``FlightControl``'s
``abort_action`` (RTL unless the operator chose to land all) before the runner returns.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import AsyncIterator, Awaitable, Callable, Iterable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav
from pyproj import Geod

from fleetctl.autopilots.base import HOLD, LAND, RTL
from fleetctl.client.command import (
    CommandDenied,
    CommandError,
    CommandSuperseded,
    CommandTimeout,
)
from fleetctl.client.mission import (
    FENCE,
    MissionTransferError,
    download,
    fence_polygon_items,
    upload,
    verify,
    with_home_seq0,
)
from fleetctl.client.params import ParamError
from fleetctl.client.telemetry import VehicleState
from fleetctl.corrections import ChemistryConfig
from fleetctl.flight_chemistry import ChemistryLog, ChemistryPilot
from fleetctl.journal import Journal, flags_of
from fleetctl.link import HEARTBEAT_TIMEOUT_S, LinkTimeout
from fleetctl.mission_items import MissionItem, build_mission_items
from fleetctl.vehicle import Vehicle
from mission.geofence import Geofence
from mission.model import Plan, Route, VehiclePlan

if TYPE_CHECKING:
    from fleetctl.replanning import InFlightReplanner, ReplanLog, ReplanRecord
    from mission.replan import MissionState

__all__ = [
    "ArmRefused",
    "FlightControl",
    "FlightError",
    "ResumedReplanning",
    "VehicleFlight",
    "fence_items",
    "fly",
    "fly_on",
    "items_done",
    "remaining_scan_s",
    "scanning_seqs",
    "upload_fence",
    "waypoint_points",
]

_GEOD = Geod(ellps="WGS84")
_WALL_MARGIN_S = 60.0  # wall seconds allowed beyond the plan's prediction
_START_ATTEMPTS = 3  # arm + start tries when a vehicle disarms itself before taking off
LOST_AFTER_S = 30.0  # vehicle seconds of silence in flight after which a vehicle is lost
LOST_AFTER_MIN_WALL_S = 5.0  # ... but never fewer wall seconds (a busy machine, a slow radio)
LOW_BATTERY_PCT = 15.0  # in flight below this the vehicle returns (preflight wants 20 % spare)


class FlightError(Exception):
    """A vehicle's mission could not be flown (upload refused, link lost, ...)."""


class ArmRefused(FlightError):
    """Vehicles refused to arm; ``reasons`` maps vehicle id -> the autopilot's reason.
    Every vehicle was disarmed again: nothing left the ground."""

    def __init__(self, reasons: dict[str, str]) -> None:
        self.reasons = dict(reasons)
        super().__init__(
            "; ".join(f"{vid} refused to arm: {why}" for vid, why in self.reasons.items())
        )


@dataclass
class FlightControl:
    """What the runner does when its flight is cancelled: RTL (default) or LAND every vehicle
    still armed (the CLI sets it from the operator's answer to Ctrl-C); and, while the
    missions fly, the runner's in-flight helpers, for operator commands to reach: the
    re-planner and the chemistry pilot (None when off or not flying yet; they stay after
    the flight, stopped, so that the area as it ended can be read)."""

    abort_action: str = RTL
    replanner: InFlightReplanner | None = None
    pilot: ChemistryPilot | None = None
    on_replanned: Callable[[ReplanRecord], None] | None = None  # told of each re-plan's end


@dataclass(frozen=True)
class MissionLeg:
    """One mission a vehicle flew (the plan's, then each re-plan's): its route and the seqs
    that the flown track's samples refer to while it was current."""

    route: Route
    scan_seqs: frozenset[int]
    seq_points: dict[int, int]
    first_item_seq: int
    items: int


@dataclass
class VehicleFlight:
    """What happened to one vehicle: events, track, items reached, times and energy."""

    vehicle_id: str
    sysid: int
    items: int = 0
    first_item_seq: int = 0
    retransmissions: int = 0
    events: list[str] = field(default_factory=list)
    track: list[tuple[float, float, float, float, int, int]] = field(default_factory=list)
    # (vehicle time s, lat deg, lon deg, alt above home m, current mission seq, mission_no)
    armed_at_s: float | None = None
    landed_at_s: float | None = None
    battery_start_pct: float = math.nan
    battery_end_pct: float = math.nan
    completed: bool = False
    scan_seqs: frozenset[int] = frozenset()  # mission seqs whose incoming leg scans
    scan_width_m: float = 0.0
    altitude_m: float = math.nan  # mission altitude above home (its layer), m
    seq_points: dict[int, int] = field(default_factory=dict)  # waypoint seq -> route point
    reached: int = 0  # mission items the vehicle reported reached
    vp: VehiclePlan | None = None  # the route it flies now (replaced by a re-plan)
    mission_no: int = 0  # which of ``missions`` it flies (0: the plan's)
    missions: list[MissionLeg] = field(default_factory=list)
    deadline_wall: float = math.inf  # when its current mission must be done (monotonic s)
    lost: bool = False  # silent for good in flight (crashed or out of reach)
    low_battery: bool = False  # went under LOW_BATTERY_PCT in flight (sent home)
    recalled: bool = False  # the operator sent it home in flight (its work went to others)
    failsafe: bool = False  # its autopilot left the mission by itself (RTL, LAND, a fence hold)
    overran: bool = False  # its mission took longer than its time budget (sent home)
    swapping: bool = False  # its mission is being replaced (it holds meanwhile)
    paused_at_wall: float | None = None  # monotonic s when the operator paused it, if paused
    lost_at_s: float = math.nan  # its vehicle time when last heard of, s
    reappeared_at_s: float = math.nan  # its vehicle time when heard again after it was lost
    rejoined_at_s: float = math.nan  # its vehicle time when it took work again after that
    journal: Journal | None = field(default=None, repr=False, compare=False)  # written as it flies

    def event(self, text: str) -> None:
        self.events.append(text)
        if self.journal is not None:
            self.journal.event(self.vehicle_id, text, flags_of(self))

    @property
    def orphaned(self) -> bool:
        """Lost, or sent home before the end (low battery, the operator): its remaining work
        belongs to the others now."""
        return self.orphan_kind is not None

    @property
    def orphan_kind(self) -> str | None:
        """Why its work was orphaned: "lost", "low_battery", "recalled", "failsafe" or
        "overran" (the first that holds, as the re-planner's ``notify`` names it), or None."""
        for kind in ("lost", "low_battery", "recalled", "failsafe", "overran"):
            if getattr(self, kind):
                return kind
        return None

    @property
    def distance_m(self) -> float:
        if len(self.track) < 2:
            return 0.0
        lons = [p[2] for p in self.track]
        lats = [p[1] for p in self.track]
        return float(_GEOD.line_length(lons, lats))

    @property
    def flight_time_s(self) -> float:
        if self.armed_at_s is None or self.landed_at_s is None:
            return math.nan
        return self.landed_at_s - self.armed_at_s


def waypoint_points(items: list, first_seq: int) -> dict[int, int]:
    """Mission seq -> route point index for each NAV_WAYPOINT: ``build_mission_items`` emits
    one per route point after the first, in order, so the k-th waypoint (k = 1, 2, ...) is
    route point k and ends route segment k - 1."""
    points = {}
    k = 0
    for seq, item in enumerate(items):
        if seq < first_seq or item.command != mav.MAV_CMD_NAV_WAYPOINT:
            continue
        k += 1
        points[seq] = k
    return points


def scanning_seqs(items: list, vp: VehiclePlan, first_seq: int) -> frozenset[int]:
    """Mission seqs of the waypoints whose incoming leg is a scanning leg of the route."""
    scanning = vp.route.scanning
    return frozenset(
        seq
        for seq, k in waypoint_points(items, first_seq).items()
        if k - 1 < len(scanning) and scanning[k - 1]
    )


def remaining_scan_s(vp: VehiclePlan, record: VehicleFlight, mission_seq: int) -> float:
    """Planned vehicle seconds from the waypoint the vehicle is flying to (``mission_seq``)
    until its last scanning leg ends (0 once past it; the whole scan before the first)."""
    vp = record.vp or vp  # the route it flies now (a re-plan's), once assigned
    k = record.seq_points.get(mission_seq)
    if k is None:
        if record.seq_points and mission_seq > max(record.seq_points):
            return 0.0  # past the last waypoint: returning
        return vp.scan_end_s
    t_at = float(vp.route.t_end_s[k - 1]) if k - 1 < vp.route.segment_count else vp.scan_end_s
    return max(vp.scan_end_s - t_at, 0.0)


def assign_mission(
    record: VehicleFlight, vp: VehiclePlan, items: list[MissionItem], first_item_seq: int
) -> None:
    """Make ``vp`` (flown as ``items``, ArduPilot's home at seq 0 included) the vehicle's
    current mission in ``record``: what its watch, the live coverage and the chemistry read."""
    record.first_item_seq = first_item_seq
    record.items = len(items)
    record.scan_seqs = scanning_seqs(items, vp, first_item_seq)
    record.seq_points = waypoint_points(items, first_item_seq)
    record.vp = vp
    record.missions.append(
        MissionLeg(vp.route, record.scan_seqs, record.seq_points, first_item_seq, len(items))
    )
    record.mission_no = len(record.missions) - 1
    if record.journal is not None:
        record.journal.mission(
            record.vehicle_id, record.mission_no, items, vp.route, first_item_seq
        )


def fence_items(fence: Geofence, plan: Plan) -> list[MissionItem]:
    """FENCE plan items: the inclusion polygon, then each exclusion (lat/lon vertices; the
    fence's ENU metres are in the frame of ``plan``'s area)."""
    frame = plan.area.frame
    items: list[MissionItem] = []
    for polygon, inclusion in [(fence.inclusion_en, True)] + [
        (z, False) for z in fence.exclusions_en
    ]:
        east, north = np.asarray(polygon.exterior.coords)[:-1].T
        lon, lat = frame.to_lonlat(east, north)
        vertices = list(zip(np.ravel(lat), np.ravel(lon), strict=True))
        items.extend(fence_polygon_items(vertices, inclusion=inclusion))
    return items


def _record_track(vehicle: Vehicle, record: VehicleFlight) -> Callable[[], None]:
    """Append every GLOBAL_POSITION_INT to ``record.track``; returns the unsubscribe."""
    state = vehicle.state

    def on_position(msg: Any) -> None:
        sample = (
            msg.time_boot_ms / 1000.0,
            msg.lat / 1e7,
            msg.lon / 1e7,
            msg.relative_alt / 1000.0,
            state.mission_seq,
            record.mission_no,
        )
        record.track.append(sample)
        if record.journal is not None:
            record.journal.sample(record.vehicle_id, sample)

    return vehicle.link.subscribe("GLOBAL_POSITION_INT", on_position)


async def _prepare(
    plan: Plan,
    vp: VehiclePlan,
    vehicle: Vehicle,
    record: VehicleFlight,
    fence_items: list[MissionItem],
) -> list[MissionItem]:
    """Phase 1 for one vehicle: RTL altitude, mission and fence on board; its mission items."""
    state = vehicle.state
    items = build_mission_items(plan, vp)
    if vehicle.autopilot.home_is_seq0:
        if state.home is None:
            raise FlightError(f"{record.vehicle_id}: home unknown, cannot build its mission")
        items = with_home_seq0(items, *state.home)
        record.first_item_seq = 1
    assign_mission(record, vp, items, record.first_item_seq)
    record.scan_width_m = vp.vehicle.scan_width_m
    altitude_m = vp.vehicle.altitude_or(plan.fleet.altitude_m)
    record.altitude_m = altitude_m
    try:
        await vehicle.autopilot.set_return_altitude(vehicle.params, altitude_m)
        result = await upload(vehicle.link, items)
        record.retransmissions += result.retransmissions
        differences = verify(items, await download(vehicle.link), vehicle.autopilot)
        if differences:
            raise FlightError(
                f"{record.vehicle_id}: the vehicle holds a different mission: {differences[0]}"
            )
        record.event(
            f"mission of {len(items)} items uploaded and verified; RTL at {altitude_m:g} m"
        )
        if fence_items:
            record.retransmissions += await upload_fence(vehicle, fence_items)
            record.event(f"geofence of {len(fence_items)} vertices uploaded and enabled")
    except (MissionTransferError, ParamError, CommandError, LinkTimeout) as exc:
        raise FlightError(f"{record.vehicle_id}: {exc}") from exc
    return items


async def upload_fence(vehicle: Vehicle, items: list[MissionItem]) -> int:
    """Put the FENCE items (``fence_items``) on board and enable the fence; the upload's
    retransmissions. Raises MissionTransferError, ParamError, CommandError or LinkTimeout."""
    result = await upload(vehicle.link, items, mission_type=FENCE)
    await vehicle.autopilot.enable_fence(vehicle.params)
    return result.retransmissions


async def _arm(vehicle: Vehicle, record: VehicleFlight, hold_first: bool = True) -> str | None:
    """Phase 2 for one vehicle: hold mode (unless not ``hold_first``) and armed; None, or
    the reason it refused."""
    try:
        if hold_first:
            await vehicle.set_mode(HOLD)
        await vehicle.arm()
        await vehicle.wait_until(lambda s: s.armed, 10.0, "armed")
    except CommandDenied as exc:
        return exc.reason or str(exc)
    except (CommandError, LinkTimeout) as exc:
        return str(exc)
    # when it armed: armed in its mission mode a PX4 may be flying it before the ACK arrives
    since = vehicle.state.armed_since_s
    record.armed_at_s = since if since is not None else vehicle.state.vehicle_time_s
    record.battery_start_pct = vehicle.state.battery_remaining_pct
    record.event("armed")
    return None


async def _start(vehicle: Vehicle, record: VehicleFlight) -> None:
    """Start the vehicle's mission. A start whose every ACK was lost (CommandTimeout), or that
    a newer command overtook while its ACK was awaited (CommandSuperseded: the chemistry
    steering the vehicle that already took off), is no error here: the caller waits for the
    takeoff, which the telemetry shows or not (seen under 10 % loss: an ArduCopter flying its
    mission, the whole fleet sent home because MISSION_START's ACK never came)."""
    try:
        await vehicle.start_mission()
    except (CommandSuperseded, CommandTimeout) as exc:
        record.event(f"{exc}; its telemetry shows whether it started")


async def _fly_armed(
    vp: VehiclePlan,
    vehicle: Vehicle,
    record: VehicleFlight,
    speedup: float,
    notify: Notify | None = None,
) -> None:
    """Phase 3 for one vehicle: start the mission, wait for its end and the landing."""
    state = vehicle.state
    for _ in range(_START_ATTEMPTS):
        if not state.armed:
            # both stacks disarm a vehicle that does not take off within seconds of arming
            # (PX4 COM_DISARM_PRFLT, ArduPilot DISARM_DELAY: 10 s of vehicle time, 0.5 s of
            # wall time at 20x), e.g. while the others were still arming: arm it again. PX4
            # is put in its mission mode first: armed there it takes off at once, leaving no
            # time to disarm in (a slow, lossy link took longer than that to start it)
            started = vehicle.autopilot.takes_off_when_armed_in_mission
            if started:
                await _start(vehicle, record)
            reason = await _arm(vehicle, record, hold_first=not started)
            if reason is not None:
                raise FlightError(f"{record.vehicle_id}: refused to arm again: {reason}")
        else:
            started = False
        if not started:
            await _start(vehicle, record)
        await vehicle.wait_until(lambda s: s.in_air or not s.armed, 30.0, "the takeoff")
        if state.in_air:
            break
        record.event("disarmed itself before taking off")
    else:
        raise FlightError(
            f"{record.vehicle_id}: disarmed itself {_START_ATTEMPTS} times before taking off"
        )
    record.event("mission started")
    record.deadline_wall = time.monotonic() + mission_budget_s(vp, speedup)
    await fly_to_the_end(vehicle, record, speedup, notify)


async def fly_to_the_end(
    vehicle: Vehicle, record: VehicleFlight, speedup: float, notify: Notify | None = None
) -> None:
    """Watch one vehicle in the air until its mission's end and its landing (or until it is
    lost): the end of ``_fly_armed``, and all of a lost vehicle's flight once it rejoined
    (``record`` holds its new mission and deadline)."""
    state = vehicle.state
    lost_after_s = max(LOST_AFTER_S / max(speedup, 1e-3), LOST_AFTER_MIN_WALL_S)
    # the last item of the mission it flies now: a re-plan may swap it (``assign_mission``)
    try:
        await _watch(
            vehicle,
            record,
            lambda s: (
                _at_last_item(s, record.items - 1) or (not s.armed and items_done(s, record) > 0)
            ),
            lambda: record.deadline_wall,
            "the mission's last item",
            lost_after_s,
            notify,
        )
    except LinkTimeout as exc:
        if notify is None or record.orphaned:
            raise  # nobody to hand its work to, or it was already on its way home
        # one vehicle behind its time (held up by corrections, a slow swap) is sent home and
        # its work handed over: the others fly on (it aborted the whole mission)
        record.overran = True
        record.event(f"overran its time budget ({exc}): sent RTL, its work goes to the others")
        with contextlib.suppress(CommandError, LinkTimeout):
            await vehicle.return_to_launch()
        notify(record.vehicle_id, "overran")
        home_s = record.vp.return_s if record.vp is not None else 0.0  # its way home, about
        record.deadline_wall = time.monotonic() + _wall_budget_s(home_s, speedup)
    if not record.lost:
        landed_by = time.monotonic() + 120.0
        await _watch(
            vehicle,
            record,
            lambda s: not s.armed and not s.in_air,
            lambda: max(landed_by, record.deadline_wall),
            "landed",
            lost_after_s,
            notify,
        )
    if record.lost:
        record.reached = items_done(state, record)
        return
    record.landed_at_s = state.vehicle_time_s
    record.battery_end_pct = state.battery_remaining_pct
    record.reached = items_done(state, record)
    # the end of a mission home (sent home, its work handed over) is not its work done
    record.completed = _at_last_item(state, record.items - 1) and not record.orphaned
    record.event("landed and disarmed" + ("" if record.completed else " before the end"))


@dataclass(frozen=True)
class ResumedReplanning:
    """What a resumed flight's re-planner takes over from the journal: the mission state (the
    assignments as they were; None: as planned), the vehicles whose work was handed over
    already, and those orphaned whose work was not handed over yet, with their cause kind."""

    state: MissionState | None
    handled: frozenset[str]
    unhandled: tuple[tuple[str, str], ...] = ()


Start = Callable[[str, "Notify | None"], Awaitable[None]]
"""Flies one vehicle (by id) to its landing, given the re-planner's ``notify`` (or None)."""


async def _flights(
    plan: Plan,
    mine: dict[str, Vehicle],
    records: dict[str, VehicleFlight],
    speedup: float,
    control: FlightControl,
    fence: Geofence | None,
    chemistry: ChemistryConfig | None,
    chemistry_log: ChemistryLog | None,
    replan_log: ReplanLog | None,
    start: Start,
    flying: Iterable[str] | None = None,
    resumed: ResumedReplanning | None = None,
) -> None:
    """Phase 3, from the start (``fly``) or from a resumed journal (``fly_on``): one task per
    vehicle in ``flying`` (default: all; ``start(vehicle id, notify)``), the chemistry pilot
    and the re-planner beside them (``resumed``: the re-planner's state taken over)."""
    pilot = None
    if chemistry is not None:
        pilot = ChemistryPilot(
            plan,
            mine,
            records,
            chemistry,
            chemistry_log if chemistry_log is not None else ChemistryLog(chemistry),
            speedup=speedup,
            fence=fence,
        )
        control.pilot = pilot
    replanner = None
    if replan_log is not None:
        from fleetctl.replanning import InFlightReplanner

        replanner = InFlightReplanner(
            plan,
            mine,
            records,
            speedup,
            replan_log,
            on_swapped=pilot.take_over if pilot is not None else None,
            hold=pilot.hand_over if pilot is not None else None,
            fence=fence,
        )
        replanner.on_replanned = control.on_replanned
        control.replanner = replanner
        if resumed is not None:
            replanner.take_over(resumed.state, resumed.handled)
    notify = replanner.notify if replanner is not None else None
    flights: list[asyncio.TaskGroup] = []  # while the flights go on

    def watch_rejoined(vid: str) -> bool:
        """A vehicle lost earlier flies a new mission now (it rejoined): watch it to its
        end like the others. False once the flights are over."""
        if not flights:
            return False
        try:
            flights[0].create_task(
                fly_to_the_end(mine[vid], records[vid], speedup, notify),
                name=f"rejoined-{vid}",
            )
        except RuntimeError:  # the group has finished
            return False
        return True

    if replanner is not None:
        replanner.watch_rejoined = watch_rejoined

    async def fly_all() -> None:
        try:
            async with asyncio.TaskGroup() as group:
                flights.append(group)
                for vid in mine if flying is None else flying:
                    group.create_task(start(vid, notify), name=f"fly-{vid}")
                if resumed is not None and notify is not None:
                    for vid, kind in resumed.unhandled:  # orphaned just before the crash
                        notify(vid, kind)
        finally:
            flights.clear()
            if pilot is not None:
                pilot.stop()
            if replanner is not None:
                replanner.stop()

    # one task for the chemistry loop and one for the re-planner beside the flights; a
    # failure of any cancels the others (and the abort below returns everyone)
    async with asyncio.TaskGroup() as group:
        if pilot is not None:
            group.create_task(pilot.run(), name="chemistry")
        if replanner is not None:
            group.create_task(replanner.run(), name="replanner")
        group.create_task(fly_all(), name="flights")


def mission_budget_s(vp: VehiclePlan, speedup: float) -> float:
    """Wall seconds a vehicle may take to fly ``vp`` to its end: 1.5 × the plan, plus a margin."""
    return _wall_budget_s(vp.scan_end_s + vp.return_s, speedup)


def _wall_budget_s(vehicle_s: float, speedup: float) -> float:
    """Wall seconds allowed for ``vehicle_s`` planned vehicle seconds: 1.5 ×, plus a margin."""
    return vehicle_s / max(speedup, 1e-3) * 1.5 + _WALL_MARGIN_S


Notify = Callable[[str, str], None]
"""Called with (vehicle id, "lost" | "low_battery" | "failsafe" | "overran") when a watched
vehicle's work is orphaned, and with (vehicle id, "holding") when one on its way home holds
unasked (e.g. its fence stopped it at a no-fly zone): it needs a way home around the zones."""

LEFT_MISSION_AFTER_S = 3.0
"""Wall seconds in RTL, LAND or an unasked hold before the runner takes it that the autopilot
left the mission by itself (a failsafe: a fence breach, a lost RC link, ...)."""


async def _watch(
    vehicle: Vehicle,
    record: VehicleFlight,
    predicate: Callable[[VehicleState], bool],
    deadline: Callable[[], float],
    what: str,
    lost_after_s: float,
    notify: Notify | None = None,
) -> None:
    """Wait until ``predicate``, noting silences of the link in ``record``: silent for
    ``HEARTBEAT_TIMEOUT_S`` (or half of ``lost_after_s``) is "link lost" (the autopilot flies
    on: it may come back), silent for
    ``lost_after_s`` marks the vehicle lost (crashed, or out of reach for good) and returns, so
    that the others fly on. LinkTimeout if ``what`` is not seen by ``deadline()`` (monotonic
    wall s, read every poll: a re-plan can move it). ``notify`` hears of a lost vehicle and of
    a low battery, so that their work can be handed to the others."""
    link = vehicle.link
    silent_since: float | None = None
    left_since: float | None = None
    started = time.monotonic()
    while not predicate(vehicle.state):
        if await _check_battery(vehicle, record) and notify is not None:
            notify(record.vehicle_id, "low_battery")
        now = time.monotonic()
        if _left_mission(vehicle.state, record) or _holding_on_way_home(vehicle.state, record):
            left_since = left_since or now
            if now - left_since >= LEFT_MISSION_AFTER_S:
                left_since = None
                if record.orphaned:  # on its way home already
                    record.event("holding on its way home (stopped by its fence?)")
                    if notify is not None:
                        notify(record.vehicle_id, "holding")
                    else:
                        with contextlib.suppress(CommandError, LinkTimeout):
                            await vehicle.return_to_launch()
                else:
                    await _failsafe(vehicle, record)
                    if notify is not None:
                        notify(record.vehicle_id, "failsafe")
        else:
            left_since = None
        # never heard (a vehicle silent when a resumed mission attached): silent since the start
        heard = link.last_heard_wall if link.last_heard_wall is not None else started
        if now - heard >= min(HEARTBEAT_TIMEOUT_S, lost_after_s / 2.0):
            if silent_since is None:
                silent_since = heard
                record.event(f"link lost: nothing heard for {now - heard:.1f} wall s")
            if now - heard >= lost_after_s:
                record.lost = True
                record.lost_at_s = vehicle.state.vehicle_time_s
                record.event(f"lost: nothing heard for {now - heard:.1f} wall s")
                if notify is not None:
                    notify(record.vehicle_id, "lost")
                return
        elif silent_since is not None:
            record.event(f"link back after {heard - silent_since:.1f} wall s")
            silent_since = None
        if record.paused_at_wall is None and now >= deadline():  # paused: no deadline
            raise LinkTimeout(
                f"vehicle {vehicle.sysid}: {what} not seen within {now - started:.0f} s"
            )
        await asyncio.sleep(0.05)


def _left_mission(state: VehicleState, record: VehicleFlight) -> bool:
    """In the air in RTL, LAND or HOLD before its mission's end, though nobody asked."""
    return (
        state.armed
        and state.in_air
        and state.mode_role in (RTL, LAND, HOLD)
        and not record.orphaned
        and not record.swapping
        and record.paused_at_wall is None
        and record.items > 0
        and not _at_last_item(state, record.items - 1)
    )


def _holding_on_way_home(state: VehicleState, record: VehicleFlight) -> bool:
    """Sent home (or its work handed over) but holding in the air, though nobody asked."""
    return (
        state.armed
        and state.in_air
        and state.mode_role == HOLD
        and record.orphaned
        and not record.lost
        and not record.swapping
    )


async def _failsafe(vehicle: Vehicle, record: VehicleFlight) -> None:
    """The autopilot left the mission by itself: note it; one holding is sent home."""
    record.failsafe = True
    state = vehicle.state
    warning = f" (its last warning: {state.warnings[-1]})" if state.warnings else ""
    record.event(f"left its mission by itself: {state.mode}{warning}")
    if state.mode_role == HOLD:
        with contextlib.suppress(CommandError, LinkTimeout):
            await vehicle.return_to_launch()
        record.event("sent RTL: its work goes to the others")


async def _check_battery(vehicle: Vehicle, record: VehicleFlight) -> bool:
    """Under ``LOW_BATTERY_PCT`` in the air: note it once and make sure the vehicle returns
    (the autopilot's own failsafe may already be landing it or bringing it home). True the
    first time."""
    state = vehicle.state
    pct = state.battery_remaining_pct
    if record.low_battery or not (state.in_air and math.isfinite(pct) and pct < LOW_BATTERY_PCT):
        return False
    record.low_battery = True
    if state.mode_role in (RTL, LAND):
        record.event(f"low battery ({pct:.0f} %): the autopilot's failsafe chose {state.mode}")
        return True
    record.event(f"low battery ({pct:.0f} %): sent RTL")
    with contextlib.suppress(CommandError, LinkTimeout):
        await vehicle.return_to_launch()
    return True


def _at_last_item(state: VehicleState, last_seq: int) -> bool:
    """The vehicle reached, or is flying, the mission's last item (RTL)."""
    return last_seq in state.reached or state.max_mission_seq >= last_seq


def items_done(state: VehicleState, record: VehicleFlight) -> int:
    """Mission items done: reported reached, or passed (the current item moved beyond them;
    MISSION_ITEM_REACHED is sent once and a lossy link can drop it)."""
    passed = range(record.first_item_seq, state.max_mission_seq)
    return len(set(state.reached) | set(passed))


async def _return_all(vehicles: dict[str, Vehicle], action: str) -> None:
    """``action`` (RTL or LAND) to every armed vehicle in the air at once, and disarm the
    armed ones still on the ground (best effort)."""

    async def send(v: Vehicle) -> None:
        if v.state.armed:
            with contextlib.suppress(CommandError, LinkTimeout):
                if not v.state.in_air:
                    await v.disarm()
                else:
                    await (v.land() if action == LAND else v.return_to_launch())

    await asyncio.gather(*(send(v) for v in vehicles.values()))


async def _disarm_all(vehicles: dict[str, Vehicle]) -> None:
    """Disarm every armed vehicle (all on the ground: nothing was started)."""

    async def disarm(v: Vehicle) -> None:
        if v.state.armed:
            with contextlib.suppress(CommandError, LinkTimeout):
                await v.disarm()

    await asyncio.gather(*(disarm(v) for v in vehicles.values()))


async def fly(
    plan: Plan,
    vehicles: dict[str, Vehicle],
    speedup: float = 1.0,
    records: dict[str, VehicleFlight] | None = None,
    control: FlightControl | None = None,
    fence: Geofence | None = None,
    chemistry: ChemistryConfig | None = None,
    chemistry_log: ChemistryLog | None = None,
    replan_log: ReplanLog | None = None,
    journal: Journal | None = None,
) -> list[VehicleFlight]:
    """Fly ``plan``; one ``VehicleFlight`` per planned vehicle. Raises ``ArmRefused`` (all
    disarmed, nothing flown) or the first failure (after sending every vehicle in the air the
    abort action). Pass ``records`` to keep what was recorded when the flight is cancelled,
    ``fence`` to upload and enable a geofence on every vehicle, ``chemistry`` to run the
    in-flight chemistry (``fleetctl.flight_chemistry``) while the missions fly; its corrections
    go to ``chemistry_log``. With ``replan_log``, a lost or low-battery vehicle's remaining
    work is re-planned onto the others in flight (``fleetctl.replanning``), logged there.
    ``journal``: every record's events, track samples and missions are written to it as they
    happen (``fleetctl.journal``)."""
    if records is None:
        records = {}
    control = control or FlightControl()
    for vp in plan.vehicles:
        vid = vp.vehicle.id
        records.setdefault(vid, VehicleFlight(vid, vehicles[vid].sysid)).journal = journal
    items_of_fence = fence_items(fence, plan) if fence is not None else []
    mine = {vp.vehicle.id: vehicles[vp.vehicle.id] for vp in plan.vehicles}
    vp_of = {vp.vehicle.id: vp for vp in plan.vehicles}
    async with _supervised(mine, records, control):
        async with asyncio.TaskGroup() as group:  # every mission on board (assign_mission)
            for vp in plan.vehicles:
                group.create_task(
                    _prepare(plan, vp, mine[vp.vehicle.id], records[vp.vehicle.id], items_of_fence),
                    name=f"prepare-{vp.vehicle.id}",
                )
        reasons = await asyncio.gather(*(_arm(mine[vid], records[vid]) for vid in mine))
        refused = {vid: r for vid, r in zip(mine, reasons, strict=True) if r is not None}
        if refused:
            for vid, reason in refused.items():
                records[vid].event(f"refused to arm: {reason}")
            await asyncio.shield(_disarm_all(mine))
            raise ArmRefused(refused)

        await _flights(
            plan,
            mine,
            records,
            speedup,
            control,
            fence,
            chemistry,
            chemistry_log,
            replan_log,
            lambda vid, notify: _fly_armed(vp_of[vid], mine[vid], records[vid], speedup, notify),
        )
    return [records[vp.vehicle.id] for vp in plan.vehicles]


async def fly_on(
    plan: Plan,
    vehicles: dict[str, Vehicle],
    records: dict[str, VehicleFlight],
    flying: Iterable[str],
    starting: Iterable[str] = (),
    speedup: float = 1.0,
    control: FlightControl | None = None,
    fence: Geofence | None = None,
    chemistry: ChemistryConfig | None = None,
    chemistry_log: ChemistryLog | None = None,
    replan_log: ReplanLog | None = None,
    resumed: ResumedReplanning | None = None,
) -> list[VehicleFlight]:
    """Fly on a mission that an earlier orchestrator started (``fleetctl.resume``): the
    ``records`` rebuilt from its journal, the ``vehicles`` attached again. Every vehicle in
    ``flying`` (in the air, its journaled mission on board) is watched to its landing as in
    ``fly``'s phase 3, with the time its mission has left from where it is as its budget;
    those in ``starting`` (on the ground, their mission on board, never started) are armed
    and started first. The chemistry and the re-planner (which takes over ``resumed``) run
    beside them. Failures and cancellation as in ``fly``."""
    control = control or FlightControl()
    mine = {vp.vehicle.id: vehicles[vp.vehicle.id] for vp in plan.vehicles}
    flying = [vid for vid in flying if vid in mine]
    starting = [vid for vid in starting if vid in mine and vid not in flying]
    vp_of = {vp.vehicle.id: vp for vp in plan.vehicles}

    def start(vid: str, notify: Notify | None) -> Awaitable[None]:
        if vid in starting:
            vp = records[vid].vp or vp_of[vid]
            return _fly_armed(vp, mine[vid], records[vid], speedup, notify)
        return fly_to_the_end(mine[vid], records[vid], speedup, notify)

    for vid in flying:
        record, state = records[vid], mine[vid].state
        vp = record.vp
        left_s = (
            0.0 if vp is None else remaining_scan_s(vp, record, state.mission_seq) + vp.return_s
        )
        record.deadline_wall = time.monotonic() + _wall_budget_s(left_s, speedup)
    async with _supervised(mine, records, control):
        await _flights(
            plan,
            mine,
            records,
            speedup,
            control,
            fence,
            chemistry,
            chemistry_log,
            replan_log,
            start,
            flying=flying + starting,
            resumed=resumed,
        )
    return [records[vp.vehicle.id] for vp in plan.vehicles]


@contextlib.asynccontextmanager
async def _supervised(
    mine: dict[str, Vehicle], records: dict[str, VehicleFlight], control: FlightControl
) -> AsyncIterator[None]:
    """One run of the runner (``fly``, ``fly_on``): the tracks recorded meanwhile; on any
    failure or cancellation but ``ArmRefused`` (nothing left the ground) every vehicle still
    armed gets the abort action; at the end, items and retransmissions counted."""
    started = time.monotonic()
    unsubscribers = [_record_track(mine[vid], records[vid]) for vid in mine]
    resent_before = {vid: v.retransmissions for vid, v in mine.items()}
    try:
        yield
    except ArmRefused:
        raise
    except BaseException:
        await asyncio.shield(_return_all(mine, control.abort_action))
        raise
    finally:
        for unsubscribe in unsubscribers:
            unsubscribe()
        for vid, record in records.items():
            if vid in mine:
                record.reached = max(record.reached, items_done(mine[vid].state, record))
                record.retransmissions += mine[vid].retransmissions - resent_before[vid]
                record.event(f"runner ended after {time.monotonic() - started:.1f} wall s")
