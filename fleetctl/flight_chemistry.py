"""Chemistry in flight: one asyncio task that watches the whole fleet and corrects vehicles.

``ChemistryPilot.run()`` ticks at ``ChemistryConfig.rate_hz`` of vehicle time (``speedup``
times faster in wall time under ``--sim``). Each tick it reads every vehicle's telemetry state
(position and velocity in the plan's local ENU frame, height above home), asks
``fleetctl.corrections`` who needs a correction — a predicted loss of separation in the same
altitude layer, or a vehicle out of the swarm's communication range — and for every vehicle
being corrected sends one velocity setpoint (SET_POSITION_TARGET_LOCAL_NED, velocity only).
A correction starts only over a good link (under ``CORRECTION_MAX_LOSS`` lost, a round trip
under ``CORRECTION_MAX_RTT_S``): over a worse one the vehicle flies its mission by itself.

A correction, per vehicle:

1. *enter*: setpoints start streaming (PX4 needs them before OFFBOARD is accepted), then the
   guided mode is asked for in a short task of its own (the loop never awaits a command);
2. *active*: the setpoint is the planned leg's velocity (back to the point where the vehicle
   left a scan leg, then along it, so no part of a leg is left unflown) plus the swarm
   chemistry's velocity change (``mission.chemistry``), turned into the closest safe candidate
   (``corrections.choose_velocity``: separation over the horizon, the recipe's Vmax, the fence);
3. *resume*: once flying the mission is clear again (or ``resume_margin_s``, at least half a
   wall second, before the bound), the item the vehicle was flying to is made current again
   and the mission mode is set; the correction ends when the HEARTBEAT shows the mission mode.

The bound (``max_correction_s`` of vehicle time) runs from the first setpoint to the last: no
steering setpoint is sent after it, whether or not the mission mode is back (the resume goes
on). A correction that ends without the mission mode confirmed (the bound, or the guided mode
not confirmed in time) ends with a stop instead: zero-velocity setpoints, sent again every tick
while the vehicle is still guided and its resume is retried. A vehicle would otherwise fly on
at the last velocity until its autopilot's setpoint timeout (ArduPilot's GUID_TIMEOUT, 3 s:
30 m at 10 m/s, perhaps through the fence), or longer if the late mode change arrives first.
If the vehicle leaves the guided mode by itself (a failsafe, the operator) the correction ends
there and nothing is resumed. Every correction is logged (``Correction.as_dict``) with its
vehicle, reason, start (vehicle seconds since arming), duration, bound, the closest distance to
another vehicle during it, the items it left and resumed at, and the fastest setpoint sent.
"""

from __future__ import annotations

import asyncio
import math
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from fleetctl.autopilots.base import GUIDED, HOLD, MISSION
from fleetctl.corrections import (
    CLEAR,
    PRIORITY_KEEP,
    PRIORITY_TRIGGER,
    YIELD_KEEP,
    YIELD_TRIGGER,
    ChemistryConfig,
    FenceLimits,
    choose_velocity,
    closest_approach,
    fence_filter,
    limit_speed,
    path_velocity,
    planned_stray_time,
    priority_over,
    straying,
)
from fleetctl.vehicle import Vehicle
from mission.chemistry import Kinetics, swarm_acceleration
from mission.geofence import Geofence
from mission.model import Plan, VehiclePlan

if TYPE_CHECKING:
    from fleetctl.runner import VehicleFlight

__all__ = ["ChemistryLog", "ChemistryPilot", "Correction"]

SEPARATION = "separation"
STRAYING = "straying"
_MIN_ACTIVE_S = 1.0  # vehicle seconds a correction stays active before it may clear
_RESUME_TRIES = 3
_MAX_LEAD_S = 10.0  # vehicle s: the furthest ahead a vehicle is steered from (``_ahead``)
_MODE_CONFIRM_WALL_S = 1.5  # wall s an accepted resume has for the HEARTBEAT to show the mode
_VZ_GAIN = 0.5  # 1/s: vertical speed per metre off the vehicle's layer
_VZ_MAX = 1.5  # m/s
_ABANDONED_WATCH_S = 15.0  # wall seconds a given-up correction is watched for a late mode
_MAX_WALL_HZ = 200.0  # the loop's wall rate at most (a simulator's speedup multiplies it)
_BRAKE_COPIES = 2  # zero-velocity setpoints sent at once when a correction ends unresumed
_RESUME_WALL_S = 0.5  # wall seconds the resume is given at least before the bound
_IMMINENT_S = 3.0  # vehicle seconds to the closest approach that make it imminent
_CHEM_TAU_S = 1.0  # the chemistry's acceleration is applied over this response time
CORRECTION_MAX_LOSS = 0.2  # a link losing more than this share is not used for corrections
CORRECTION_MAX_RTT_S = 0.5  # nor one whose round trip (wall s) is longer


def _spawn(coro: Any, name: str) -> asyncio.Task:
    """A command task of a correction; its failure is read by the loop (or dropped)."""
    task = asyncio.create_task(coro, name=name)

    def retrieve(t: asyncio.Task) -> None:
        if not t.cancelled():
            t.exception()

    task.add_done_callback(retrieve)
    return task


def _brake(vehicle: Vehicle) -> None:
    """Zero-velocity setpoints, ``_BRAKE_COPIES`` of them (one lost on the way would leave
    the last steering velocity in force): the vehicle stops and holds where it is."""
    for _ in range(_BRAKE_COPIES):
        vehicle.autopilot.send_velocity(vehicle.link, (0.0, 0.0, 0.0), vehicle.state.time_boot_ms)


def _resume_failure(act: _Active, vehicle: Vehicle) -> str | None:
    """Why the resume of ``act`` must be tried again (None: pending, or the mission mode is
    back): it failed, or it was accepted and the vehicle still shows no mission mode
    ``_MODE_CONFIRM_WALL_S`` later (an ACK of an earlier command of the same id taken for its
    own, or the mode changed back by a late retry of that command)."""
    task = act.task
    if task is None or not task.done() or task.cancelled():
        return None
    exc = task.exception()
    if exc is not None:
        return str(exc) or type(exc).__name__
    if vehicle.state.mode_role == MISSION:
        return None
    now = time.monotonic()
    if math.isnan(act.resume_done_wall):
        act.resume_done_wall = now
    if now - act.resume_done_wall < _MODE_CONFIRM_WALL_S:
        return None
    return f"accepted, but the vehicle stayed in {vehicle.state.mode}"


def _reported_seq(act: _Active, vehicle: Vehicle) -> int:
    """The item the vehicle reported current when its mission was resumed."""
    task = act.task
    if task is not None and task.done() and not task.cancelled() and task.exception() is None:
        seq = task.result()
        if seq is not None:
            return int(seq)
    return vehicle.state.mission_seq


@dataclass
class Correction:
    """One correction of one vehicle (times in that vehicle's seconds)."""

    vehicle_id: str
    reason: str
    other: str | None
    start_s: float  # vehicle seconds since arming when the first setpoint went out
    bound_s: float
    seq: int  # the mission item the vehicle was flying to
    scanning_leg: bool
    min_distance_m: float = math.inf
    duration_s: float | None = None
    ended: str = ""
    resumed_seq: int | None = None
    max_setpoint_mps: float = 0.0
    setpoints: int = 0
    guided_after_s: float | None = None  # vehicle seconds until the guided mode showed
    resume_after_s: float | None = None  # vehicle seconds until the resume was asked

    def as_dict(self) -> dict[str, Any]:
        return {
            "vehicle": self.vehicle_id,
            "reason": self.reason,
            "other": self.other,
            "start_s": round(self.start_s, 2),
            "duration_s": None if self.duration_s is None else round(self.duration_s, 2),
            "bound_s": self.bound_s,
            "min_distance_m": None
            if not math.isfinite(self.min_distance_m)
            else round(self.min_distance_m, 2),
            "ended": self.ended,
            "seq": self.seq,
            "resumed_seq": self.resumed_seq,
            "scanning_leg": self.scanning_leg,
            "max_setpoint_mps": round(self.max_setpoint_mps, 2),
            "setpoints": self.setpoints,
            "guided_after_s": None
            if self.guided_after_s is None
            else round(self.guided_after_s, 2),
            "resume_after_s": None
            if self.resume_after_s is None
            else round(self.resume_after_s, 2),
            "setpoint_rate_hz": None
            if not self.duration_s
            else round(self.setpoints / self.duration_s, 1),
        }


@dataclass
class ChemistryLog:
    """What the chemistry did during one flight, for ``report.json``."""

    config: ChemistryConfig
    corrections: list[Correction] = field(default_factory=list)
    min_separation_m: float = math.inf  # horizontal, same layer, both airborne (telemetry)
    min_separation_pair: tuple[str, str] | None = None
    ticks: int = 0
    tick_cpu_s: float = 0.0
    straying_off: float | None = None  # the plan itself leaves the range at this time (s)

    def as_dict(self) -> dict[str, Any]:
        c = self.config
        return {
            "enabled": True,
            "safety_radius_m": c.safety_radius_m,
            "comm_range_m": c.comm_range_m,
            "vertical_clearance_m": c.vertical_clearance_m,
            "horizon_s": c.horizon_s,
            "max_correction_s": c.max_correction_s,
            "rate_hz": c.rate_hz,
            "min_separation_m": None
            if not math.isfinite(self.min_separation_m)
            else round(self.min_separation_m, 2),
            "min_separation_pair": self.min_separation_pair,
            "straying_corrections": self.straying_off is None,
            "plan_leaves_comm_range_at_s": None
            if self.straying_off is None
            else round(self.straying_off, 1),
            "ticks": self.ticks,
            "mean_tick_ms": round(1000.0 * self.tick_cpu_s / max(self.ticks, 1), 3),
            "corrections": [k.as_dict() for k in self.corrections],
        }


@dataclass
class _Active:
    """A correction in progress."""

    index: int
    log: Correction
    start_vt: float
    phase: str = "enter"  # enter → active → resume → (done)
    task: asyncio.Task | None = None
    sent: int = 0
    s_exit: float = 0.0
    active_since_vt: float = math.nan
    resume_tries: int = 0
    resume_done_wall: float = math.nan  # monotonic s when the resume command was accepted
    last_vt: float = math.nan  # vehicle time of the latest setpoint
    last_vel_ned: tuple[float, float, float] = (0.0, 0.0, 0.0)


class ChemistryPilot:
    """The chemistry loop over ``vehicles`` (plan vehicle id → attached ``Vehicle``), which
    reads ``records`` (the runner's per-vehicle flight records: mission seqs of the waypoints,
    altitude layer, arming time) and appends every correction to ``log``."""

    def __init__(
        self,
        plan: Plan,
        vehicles: dict[str, Vehicle],
        records: dict[str, VehicleFlight],
        config: ChemistryConfig,
        log: ChemistryLog,
        speedup: float = 1.0,
        fence: Geofence | None = None,
    ) -> None:
        self.plan = plan
        self.config = config
        self.log = log
        self.speedup = max(float(speedup), 1e-3)
        self.ids = [vp.vehicle.id for vp in plan.vehicles if vp.vehicle.id in vehicles]
        self.vplans = {vp.vehicle.id: vp for vp in plan.vehicles}
        self.vehicles = [vehicles[vid] for vid in self.ids]
        self.records = records
        n = len(self.ids)
        self.order = np.arange(n)
        specs = [self.vplans[vid].vehicle for vid in self.ids]
        self.vmax = np.array([s.max_speed_mps for s in specs], dtype=float)
        self.accel = np.array([s.accel_mps2 for s in specs], dtype=float)
        frame = plan.area.frame
        he, hn = frame.to_en(plan.fleet.home_lon_deg, plan.fleet.home_lat_deg)
        self.home_en = np.array([float(he), float(hn)])
        self.limits = (
            FenceLimits.from_polygons(
                fence.inclusion_en, list(fence.exclusions_en), config.fence_margin_m
            )
            if fence is not None
            else None
        )
        # the recipes' chemistry, for the vehicles being corrected: cohesion and random
        # steering off (a correction must not pull vehicles together or kick them at random;
        # the pull back into communication range is the straying correction's own target)
        kin = Kinetics.from_vehicles(specs, comm_range_m=config.comm_range_m)
        self.kin = kin.replace(cohesion=np.zeros(n), random_steering=np.zeros(n))
        self.rng = np.random.default_rng(config.seed)
        routes = [
            (vp.route.points_en, vp.route.t_start_s, vp.route.t_end_s)
            for vp in (self.vplans[vid] for vid in self.ids)
        ]
        altitudes = np.array([s.altitude_or(plan.fleet.altitude_m) for s in specs])
        self.plan_strays_at = planned_stray_time(
            routes, altitudes, self.home_en, config.comm_range_m
        )
        log.straying_off = self.plan_strays_at
        self.active: dict[int, _Active] = {}
        self._stopping = False
        self._stray: tuple[np.ndarray, np.ndarray] | None = None
        # the resume needs two command round trips of wall time: under a simulator's speedup
        # that is speedup times more vehicle time
        self.resume_margin_s = min(
            max(config.resume_margin_s, _RESUME_WALL_S * self.speedup),
            config.max_correction_s / 2,
        )
        self._late: list[_Active] = []  # bound reached before the mission mode was back
        # corrections given up before the guided mode was confirmed: a late mode change (a
        # slow link) would leave the vehicle in guided, or in PX4's Hold after the stream
        # stopped; it is sent back to its mission then. index -> (seq, wall time given up)
        self._abandoned: dict[int, tuple[int, float]] = {}
        # vehicles whose straying correction reached its bound still out of reach: their
        # mission leads there (a re-planned route, the relays landed), and another correction
        # would fight it again (soak: one vehicle held back until past its time budget)
        self._stray_spent: set[int] = set()
        self.held: set[int] = set()  # vehicles whose mission is being replaced: not corrected
        self._bad_link_noted: set[int] = set()

    # ------------------------------------------------------------------------- re-plans
    def hand_over(self, vid: str) -> None:
        """Let go of ``vid`` while its mission is replaced: a correction in progress ends
        without resuming the old mission (a resume still retrying after the correction's
        bound is cancelled too), and none starts until ``take_over``."""
        if vid not in self.ids:
            return
        i = self.ids.index(vid)
        self.held.add(i)
        act = self.active.pop(i, None)
        if act is not None:
            if act.task is not None and not act.task.done():
                act.task.cancel()
            act.log.ended = "re-planned"
            last = act.last_vt if math.isfinite(act.last_vt) else act.start_vt
            act.log.duration_s = last - act.start_vt
        for late in [a for a in self._late if a.index == i]:
            # a resume still retrying after the bound would put the old mission back over
            # what replaces it (an RTL: the vehicle would fly its mission again)
            if late.task is not None and not late.task.done():
                late.task.cancel()
            self._late.remove(late)
        self._abandoned.pop(i, None)

    def _release_orphans(self) -> None:
        """A vehicle the runner found lost, short of battery or recalled by the operator is
        never corrected again, and a correction in progress ends without resuming its
        mission: one sent home is sent home again (the correction's guided mode had replaced
        the RTL)."""
        for i, vid in enumerate(self.ids):
            record = self.records[vid]
            if i in self.held or not record.orphaned:
                continue
            interrupted = i in self.active or any(a.index == i for a in self._late)
            self.hand_over(vid)
            if interrupted and not record.lost:  # low battery or recalled
                vehicle = self.vehicles[i]
                _spawn(vehicle.return_to_launch(), f"rtl-{vid}")
                record.event("chemistry: correction ended (sent home); sent RTL again")

    def take_over(self, vid: str, vp: VehiclePlan) -> None:
        """``vid`` flies ``vp`` now (its new mission): correct it along that route again."""
        if vid not in self.ids or self.records[vid].orphaned:
            return
        self.vplans[vid] = vp
        self.held.discard(self.ids.index(vid))
        self._stray_spent.discard(self.ids.index(vid))

    # ------------------------------------------------------------------------- lifecycle
    def stop(self) -> None:
        """End the loop once no correction is in progress (the flights are over)."""
        self._stopping = True

    async def run(self) -> None:
        """The loop; returns after ``stop()`` once every correction has ended."""
        period = max(1.0 / (self.config.rate_hz * self.speedup), 1.0 / _MAX_WALL_HZ)
        next_wall = time.monotonic()
        try:
            while not (self._stopping and not self.active):
                started = time.process_time()
                self.tick()
                self.log.ticks += 1
                self.log.tick_cpu_s += time.process_time() - started
                next_wall += period
                delay = next_wall - time.monotonic()
                if delay < 0:
                    next_wall = time.monotonic()
                    delay = 0.0
                await asyncio.sleep(delay)
        finally:
            for act in self.active.values():
                if act.task is not None and not act.task.done():
                    act.task.cancel()
                act.log.ended = "cancelled (flight aborted)"
                last = act.last_vt if math.isfinite(act.last_vt) else act.start_vt
                act.log.duration_s = last - act.start_vt
            self.active.clear()

    # ------------------------------------------------------------------------------ tick
    def _snapshot(self) -> dict[str, np.ndarray]:
        states = [v.state for v in self.vehicles]
        n = len(states)
        lat = np.fromiter((s.lat_deg for s in states), float, n)
        lon = np.fromiter((s.lon_deg for s in states), float, n)
        alt = np.fromiter((s.rel_alt_m for s in states), float, n)
        vel_ned = np.array([s.vel_ned_mps for s in states], dtype=float).reshape(n, 3)
        flying = np.fromiter((s.armed and s.in_air for s in states), bool, n)
        role = [s.mode_role for s in states]
        seq = np.fromiter((s.mission_seq for s in states), int, n)
        vt = np.fromiter((s.vehicle_time_s for s in states), float, n)
        lost = np.fromiter((self.records[vid].lost for vid in self.ids), bool, n)
        valid = flying & ~lost & np.isfinite(lat) & np.isfinite(lon) & np.isfinite(alt)
        e, nn = self.plan.area.frame.to_en(np.nan_to_num(lon), np.nan_to_num(lat))
        pos = np.column_stack([e, nn, np.nan_to_num(alt)])
        vel = np.column_stack([vel_ned[:, 1], vel_ned[:, 0], -vel_ned[:, 2]])
        vel = np.where(np.isfinite(vel), vel, 0.0)
        on_waypoint = np.array(
            [int(seq[i]) in self.records[vid].seq_points for i, vid in enumerate(self.ids)],
            dtype=bool,
        )
        scanning = np.array(
            [int(seq[i]) in self.records[vid].scan_seqs for i, vid in enumerate(self.ids)],
            dtype=bool,
        )
        in_mission = np.array([r == MISSION for r in role], dtype=bool)
        managed = np.zeros(n, dtype=bool)
        managed[list(self.active)] = True
        held = np.zeros(n, dtype=bool)
        held[list(self.held)] = True
        # a correction starts only over a good link: in guided mode the vehicle depends on the
        # stream of setpoints and on the commands that end it, where in its mission it flies on
        # by itself (a degraded link left vehicles holding, their mission abandoned)
        link_ok = np.array([self._link_ok(i) for i in range(n)], dtype=bool)
        # nor while a command of another concern decides what it does (its start, a hold, a
        # return): the guided mode would overtake it (seen: MISSION_START, its ACK lost under
        # 10 % loss, overtaken by a correction, and the whole fleet sent home)
        free = np.array([not v.commands.deciding for v in self.vehicles], dtype=bool)
        correctable = valid & ~held & ((in_mission & on_waypoint & link_ok & free) | managed)
        return {
            "pos": pos,
            "vel": vel,
            "valid": valid,
            "correctable": correctable,
            "managed": managed,
            "scanning": scanning,
            "seq": seq,
            "vt": vt,
        }

    def _link_ok(self, i: int) -> bool:
        """The vehicle's link is good enough for velocity control: under
        ``CORRECTION_MAX_LOSS`` lost and a round trip under ``CORRECTION_MAX_RTT_S``. The first
        refusal is noted in the vehicle's events."""
        link = self.vehicles[i].link
        loss, rtt = link.loss_fraction(), link.rtt_s
        ok = loss < CORRECTION_MAX_LOSS and (rtt is None or rtt < CORRECTION_MAX_RTT_S)
        if not ok and i not in self._bad_link_noted:
            self._bad_link_noted.add(i)
            self.records[self.ids[i]].event(
                f"chemistry: no corrections over this link (loss {loss:.0%}, round trip "
                f"{(rtt or 0.0) * 1000:.0f} ms): it flies its mission"
            )
        return ok

    def tick(self) -> None:
        """One step: detect, start, steer, end corrections (never awaits)."""
        n = len(self.vehicles)
        if n == 0:
            return
        self._release_orphans()
        cfg = self.config
        for act in list(self._late):
            vehicle = self.vehicles[act.index]
            if vehicle.state.mode_role == MISSION:
                act.log.resumed_seq = _reported_seq(act, vehicle)
                self._late.remove(act)
                continue
            if vehicle.state.mode_role not in (GUIDED, HOLD):  # a failsafe, the operator
                self._late.remove(act)
                continue
            why = _resume_failure(act, vehicle)
            if why is not None:
                if act.resume_tries >= _RESUME_TRIES:
                    self._late.remove(act)
                    self.records[act.log.vehicle_id].event(f"chemistry: resume failed: {why}")
                    continue
                act.task = self._resume_task(act, vehicle)
            if vehicle.state.mode_role == GUIDED:
                _brake(vehicle)  # hold still until the mission mode is back
        self._watch_abandoned()
        snap = self._snapshot()
        pos, vel, valid = snap["pos"], snap["vel"], snap["valid"]
        correctable, managed = snap["correctable"], snap["managed"]
        r = cfg.safety_radius_m
        d_now, t_cpa, d_cpa, dz_cpa = closest_approach(pos, vel, pos, vel, cfg.horizon_s)
        dz_now = pos[:, None, 2] - pos[None, :, 2]
        away = np.hypot(pos[:, 0] - self.home_en[0], pos[:, 1] - self.home_en[1])
        out = away > cfg.launch_zone_m
        pair = valid[:, None] & valid[None, :] & ~np.eye(n, dtype=bool)
        pair &= out[:, None] | out[None, :]
        same_layer = pair & (
            (np.abs(dz_now) < cfg.vertical_clearance_m)
            | (np.abs(dz_cpa) < cfg.vertical_clearance_m)
        )
        # the figure the report gives: the closest two airborne vehicles of one layer came
        layer_now = pair & (np.abs(dz_now) < cfg.vertical_clearance_m)
        if layer_now.any():
            masked = np.where(layer_now, d_now, np.inf)
            k = int(np.argmin(masked))
            i, j = divmod(k, n)
            if masked[i, j] < self.log.min_separation_m:
                self.log.min_separation_m = float(masked[i, j])
                self.log.min_separation_pair = (self.ids[i], self.ids[j])
        prio = priority_over(snap["scanning"], self.order, correctable)
        yields = same_layer & prio.T  # yields[i, j]: j has priority, i gives way
        keeps = np.where(yields, YIELD_KEEP * r, PRIORITY_KEEP * r)
        closing = (t_cpa > 0) | (d_now < r)
        must_yield = yields & closing & (d_cpa < YIELD_TRIGGER * r)
        # the vehicle with priority corrects only if the gap is about to close anyway (the
        # other one could not keep it); a vehicle that cannot correct has priority itself
        imminent = t_cpa < _IMMINENT_S
        must_dodge = same_layer & prio & closing & imminent & (d_cpa < PRIORITY_TRIGGER * r)
        if self.log.ticks % max(round(cfg.rate_hz), 1) == 0 or self._stray is None:
            self._stray = straying(pos, valid, self.home_en, cfg.comm_range_m)  # about 1 Hz
        stray, stray_to = self._stray
        if self.plan_strays_at is not None:
            stray = np.zeros(n, dtype=bool)  # the plan itself leaves the range: not corrected
        elif self._stray_spent:
            stray = stray.copy()
            stray[list(self._stray_spent)] = False
        wants = must_yield.any(axis=1) | must_dodge.any(axis=1)
        for i in np.flatnonzero(correctable & ~managed & (wants | stray)):
            self._start(int(i), snap, must_yield | must_dodge, d_cpa, stray[i])
        if not self.active:
            return
        self._steer(snap, same_layer, keeps, d_now, stray, stray_to)

    def _watch_abandoned(self) -> None:
        now = time.monotonic()
        for i, (seq, since) in list(self._abandoned.items()):
            if i in self.active or now - since > _ABANDONED_WATCH_S:
                del self._abandoned[i]
                continue
            vehicle = self.vehicles[i]
            role = vehicle.state.mode_role
            if vehicle.state.armed and role in (GUIDED, HOLD):
                del self._abandoned[i]
                _spawn(
                    vehicle.autopilot.resume_mission(vehicle.commands, seq),
                    f"resume-{self.ids[i]}",
                )
                self.records[self.ids[i]].event(
                    f"chemistry: the guided mode came late ({vehicle.state.mode}); "
                    f"mission resumed at item {seq}"
                )

    # ---------------------------------------------------------------------- corrections
    def _start(
        self, i: int, snap: dict[str, np.ndarray], conflict: np.ndarray, d_cpa: np.ndarray, stray
    ) -> None:
        vid = self.ids[i]
        record = self.records[vid]
        seq = int(snap["seq"][i])
        others = np.flatnonzero(conflict[i])
        if len(others):
            j = int(others[np.argmin(d_cpa[i, others])])
            reason, other = SEPARATION, self.ids[j]
        else:
            reason, other = STRAYING, None
        vt = float(snap["vt"][i])
        armed_at = record.armed_at_s if record.armed_at_s is not None else 0.0
        log = Correction(
            vehicle_id=vid,
            reason=reason,
            other=other,
            start_s=vt - armed_at,
            bound_s=self.config.max_correction_s,
            seq=seq,
            scanning_leg=bool(snap["scanning"][i]),
        )
        act = _Active(index=i, log=log, start_vt=vt)
        act.s_exit = self._progress(vid, seq, snap["pos"][i])
        self.active[i] = act
        self.log.corrections.append(log)
        record.event(
            f"chemistry: {reason} correction"
            + (f" (giving way to {other})" if other else "")
            + f" at item {seq}"
        )

    def _leg(self, vid: str, seq: int) -> tuple[np.ndarray, np.ndarray]:
        """The planned leg into mission item ``seq`` (ENU metres, start and end)."""
        route = self.vplans[vid].route
        k = self.records[vid].seq_points.get(seq, 1)
        k = min(max(k, 1), len(route.points_en) - 1)
        return route.points_en[k - 1], route.points_en[k]

    def _progress(self, vid: str, seq: int, pos: np.ndarray) -> float:
        """Metres along the leg into ``seq`` that a vehicle at ``pos`` has flown."""
        a, b = self._leg(vid, seq)
        seg = b - a
        length = float(np.hypot(*seg))
        if length <= 1e-6:
            return 0.0
        return float(np.clip((pos[:2] - a) @ (seg / length), 0.0, length))

    def _leg_speed(self, vid: str, seq: int) -> float:
        vp = self.vplans[vid]
        k = self.records[vid].seq_points.get(seq, 1)
        speeds = vp.route.segment_speeds(vp.vehicle.speed_mps)
        return float(speeds[min(max(k - 1, 0), len(speeds) - 1)])

    def _ahead(self, snap: dict[str, np.ndarray]) -> np.ndarray:
        """Where each vehicle will be when a setpoint sent now takes effect (ENU m): its
        reported position moved on at its reported velocity for the link's round trip in
        vehicle seconds (the report's way in, the setpoint's way out), at most
        ``_MAX_LEAD_S``. Steering from the stale position brakes too late: at 20x a 0.6 s
        round trip is 13 vehicle s, and a correction braking for its leg's end at home
        overshot by 70 m, through the fence."""
        pos, vel, valid = snap["pos"], snap["vel"], snap["valid"]
        rtt = np.array([v.link.rtt_s or 0.0 for v in self.vehicles])
        lead = np.clip(rtt * self.speedup, 0.0, _MAX_LEAD_S)
        ahead = pos.copy()
        moving = valid & np.all(np.isfinite(vel[:, :2]), axis=1)
        ahead[moving, :2] += vel[moving, :2] * lead[moving, None]
        return ahead

    def _steer(
        self,
        snap: dict[str, np.ndarray],
        same_layer: np.ndarray,
        keeps: np.ndarray,
        d_now: np.ndarray,
        stray: np.ndarray,
        stray_to: np.ndarray,
    ) -> None:
        cfg = self.config
        pos, vel, valid = self._ahead(snap), snap["vel"], snap["valid"]
        rows = sorted(self.active)
        idx = np.array(rows)
        v_des = np.zeros((len(rows), 2))
        on_line = np.zeros(len(rows), dtype=bool)
        for m, i in enumerate(rows):
            act = self.active[i]
            vid = self.ids[i]
            a, b = self._leg(vid, act.log.seq)
            speed = self._leg_speed(vid, act.log.seq)
            v, act.s_exit, on_line[m] = path_velocity(
                pos[i, :2], a, b, act.s_exit, speed, cfg.rejoin_tolerance_m
            )
            if act.log.reason == STRAYING and stray[i] and np.all(np.isfinite(stray_to[i])):
                to = stray_to[i] - pos[i, :2]
                dist = float(np.hypot(*to))
                v = to / max(dist, 1e-6) * speed
            v_des[m] = v
        v_des += self._chemistry(pos, vel, valid, idx)
        # the mission's own velocity, to judge whether flying it again is clear
        path_v = np.column_stack([v_des, np.zeros(len(rows))])
        _, _, d_path, _ = closest_approach(pos[idx], path_v, pos, vel, cfg.horizon_s)
        neighbours = same_layer[idx] & valid[None, :]
        speeds = np.array([self._leg_speed(self.ids[i], self.active[i].log.seq) for i in rows])
        cmd, _ = choose_velocity(
            pos[idx, :2],
            vel[idx, :2],
            v_des,
            speeds,
            self.vmax[idx],
            self.accel[idx],
            pos[:, :2],
            vel[:, :2],
            neighbours,
            keeps[idx],
            cfg.horizon_s,
            self.limits,
            cfg.fence_horizon_s,
        )
        cmd, _ = fence_filter(pos[idx, :2], cmd, self.limits, cfg.fence_horizon_s, self.accel[idx])
        cmd = limit_speed(cmd, self.vmax[idx])
        if any(self.active[i].log.reason == STRAYING for i in rows):
            tight, _ = straying(pos, valid, self.home_en, 0.9 * cfg.comm_range_m)
        else:
            tight = np.zeros(len(valid), dtype=bool)
        for m, i in enumerate(rows):
            act = self.active[i]
            vehicle = self.vehicles[i]
            state = vehicle.state
            others = neighbours[m] & (np.arange(len(valid)) != i)
            if others.any():
                act.log.min_distance_m = min(
                    act.log.min_distance_m, float(np.min(d_now[i][others]))
                )
            vz_up = float(np.clip(_VZ_GAIN * (self._layer(i) - pos[i, 2]), -_VZ_MAX, _VZ_MAX))
            h = float(np.hypot(cmd[m, 0], cmd[m, 1]))
            vmax = float(self.vmax[i])
            if h * h + vz_up * vz_up > vmax * vmax:  # the 3D speed within Vmax too
                vz_up = float(np.clip(vz_up, -vmax, vmax))
                scale = math.sqrt(max(vmax * vmax - vz_up * vz_up, 0.0)) / max(h, 1e-9)
                cmd[m] *= scale
            vel_ned = (float(cmd[m, 1]), float(cmd[m, 0]), -vz_up)
            self._advance(act, vehicle, snap, d_path[m], others, tight[i], on_line[m])
            if i not in self.active:
                continue
            act.last_vt = state.vehicle_time_s
            act.last_vel_ned = vel_ned
            if vehicle.autopilot.send_velocity(vehicle.link, vel_ned, state.time_boot_ms):
                act.sent += 1
                act.log.setpoints += 1
                act.log.max_setpoint_mps = max(
                    act.log.max_setpoint_mps, math.sqrt(sum(x * x for x in vel_ned))
                )

    def _chemistry(
        self, pos: np.ndarray, vel: np.ndarray, valid: np.ndarray, idx: np.ndarray
    ) -> np.ndarray:
        """Velocity change (M, 2) the swarm chemistry (``mission.chemistry``, over every
        airborne vehicle) asks of the corrected vehicles ``idx``: its acceleration over
        ``_CHEM_TAU_S``, at most what the vehicle can do in that time."""
        members = np.flatnonzero(valid)
        if len(members) == 0:
            return np.zeros((len(idx), 2))
        kin = Kinetics(
            **{name: getattr(self.kin, name)[members] for name in self.kin.__dataclass_fields__}
        )
        accel = swarm_acceleration(
            pos[members, :2], vel[members, :2], kin, self.rng, 1.0 / self.config.rate_hz
        )
        where = np.searchsorted(members, idx)
        ok = (where < len(members)) & (members[np.minimum(where, len(members) - 1)] == idx)
        a = np.where(ok[:, None], accel[np.minimum(where, len(members) - 1)], 0.0)
        return limit_speed(a * _CHEM_TAU_S, self.accel[idx] * _CHEM_TAU_S)

    def _layer(self, i: int) -> float:
        record = self.records[self.ids[i]]
        alt = record.altitude_m
        return float(alt) if math.isfinite(alt) else float(self.plan.fleet.altitude_m)

    def _advance(
        self,
        act: _Active,
        vehicle: Vehicle,
        snap: dict[str, np.ndarray],
        d_path: np.ndarray,
        others: np.ndarray,
        still_stray: bool,
        on_line: bool,
    ) -> None:
        """Move one correction along enter → active → resume → done."""
        state = vehicle.state
        vt = state.vehicle_time_s
        elapsed = vt - act.start_vt
        cfg = self.config
        if act.phase == "enter":
            if state.mode_role == MISSION and int(snap["seq"][act.index]) in (
                self.records[act.log.vehicle_id].seq_points
            ):
                seq = int(snap["seq"][act.index])  # still flying the mission
                if seq != act.log.seq:  # passed a waypoint meanwhile: the next leg
                    act.log.seq = seq
                    act.log.scanning_leg = bool(snap["scanning"][act.index])
                    act.s_exit = self._progress(act.log.vehicle_id, seq, snap["pos"][act.index])
            if act.task is None and act.sent >= vehicle.autopilot.setpoints_before_guided:
                act.task = _spawn(
                    vehicle.autopilot.enter_guided(vehicle.commands), f"guided-{act.log.vehicle_id}"
                )
            if state.mode_role == GUIDED:
                act.phase = "active"
                act.active_since_vt = vt
                act.log.guided_after_s = elapsed
                if act.task is not None and not act.task.done():
                    # its ACK was lost: a retry still to come would put the vehicle back in
                    # guided after the resume (seen under 10 % loss: stuck guided till RTL)
                    act.task.cancel()
                act.task = None
            elif act.task is not None and act.task.done():
                exc = act.task.exception()
                if exc is not None:
                    self._finish(act, f"guided mode refused: {exc}")
                    self._abandoned[act.index] = (act.log.seq, time.monotonic())
                    return
            if elapsed >= cfg.max_correction_s - self.resume_margin_s:
                # the mode never changed: nothing to resume, the vehicle flies its mission
                # (and should the guided mode still come, it holds still until resumed)
                _brake(vehicle)
                self._finish(act, "guided mode not confirmed in time")
                self._abandoned[act.index] = (act.log.seq, time.monotonic())
            return
        if act.phase == "active":
            if state.mode_role != GUIDED:
                self._finish(act, f"vehicle left guided for {state.mode}")
                return
            if elapsed >= cfg.max_correction_s - self.resume_margin_s:
                if act.log.reason == STRAYING and act.index not in self._stray_spent:
                    self._stray_spent.add(act.index)
                    self.records[act.log.vehicle_id].event(
                        "chemistry: still out of reach at the bound: no more straying "
                        "corrections on this mission (it leads there)"
                    )
                self._resume(act, vehicle, "bound")
                return
            if not self._link_ok(act.index):
                # the link got worse after the correction began (loss, or a round trip that
                # grew under load): the setpoints come too late to steer by, its mission is
                # safer (soak: 20 vehicles, the round trip up to 1.1 s, two fence breaches)
                self._resume(act, vehicle, "link")
                return
            if vt - act.active_since_vt < _MIN_ACTIVE_S:
                return
            clear = not others.any() or bool(np.min(d_path[others]) >= CLEAR * cfg.safety_radius_m)
            if act.log.reason == STRAYING:
                clear = clear and not still_stray
            if clear and (on_line or not act.log.scanning_leg):
                self._resume(act, vehicle, "clear")
            return
        if act.phase == "resume":
            if state.mode_role == MISSION and (act.task is None or act.task.done()):
                self._finish(act, act.log.ended or "clear", resumed=True)
                return
            if elapsed + 1.0 / cfg.rate_hz >= cfg.max_correction_s:
                # the bound: no more setpoints, whatever the vehicle does (PX4 holds after
                # COM_OF_LOSS_T, ArduPilot brakes after GUID_TIMEOUT); the resume goes on,
                # and until it lands the vehicle is held still
                _brake(vehicle)
                self._finish(act, "bound: " + act.log.ended, keep_task=True)
                self._late.append(act)
                return
            why = _resume_failure(act, vehicle)
            if why is not None:
                if act.resume_tries >= _RESUME_TRIES:
                    self._finish(act, f"resume failed: {why}")
                    return
                act.task = self._resume_task(act, vehicle)

    def _resume(self, act: _Active, vehicle: Vehicle, why: str) -> None:
        act.phase = "resume"
        act.log.resume_after_s = vehicle.state.vehicle_time_s - act.start_vt
        act.log.ended = why
        act.task = self._resume_task(act, vehicle)

    def _resume_task(self, act: _Active, vehicle: Vehicle) -> asyncio.Task:
        act.resume_tries += 1
        act.resume_done_wall = math.nan
        return _spawn(
            vehicle.autopilot.resume_mission(vehicle.commands, act.log.seq),
            f"resume-{act.log.vehicle_id}",
        )

    def _finish(
        self, act: _Active, ended: str, resumed: bool = False, keep_task: bool = False
    ) -> None:
        """End the velocity control: its duration runs from the first to the last setpoint."""
        last = act.last_vt if math.isfinite(act.last_vt) else act.start_vt
        act.log.duration_s = last - act.start_vt
        act.log.ended = ended
        if resumed:
            act.log.resumed_seq = _reported_seq(act, self.vehicles[act.index])
        if act.task is not None and not act.task.done() and not keep_task:
            act.task.cancel()
        self.records[act.log.vehicle_id].event(
            f"chemistry: correction ended after {act.log.duration_s:.1f} s ({ended})"
            + (f", mission resumed at item {act.log.resumed_seq}" if resumed else "")
        )
        del self.active[act.index]
