"""Flight benchmark: the pentagon flown against fakevehicle, and orchestrator CPU per vehicle.

Run from the repository root (after ``pip install -e .``):

    .venv/bin/python bench/fly_bench.py            # PX4 and ArduPilot flights, 10/50/100 vehicles
    .venv/bin/python bench/fly_bench.py --quick    # PX4 flight only, 10/50 vehicles, 6 s windows,
                                                   # no profile window

Part A (flight, issue 4): runs the real command as an operator does, as a subprocess,

    python -m fleetctl mission fly --sim --speedup 20 --area configs/pentagon.geojson \\
        --fleet configs/fleet_heterogeneous5.yaml --out DIR --json

once with the fleet as it is (PX4: the fleet's ``autopilot: auto`` and fakevehicle's default
stack) and once with a copy of the fleet YAML that says ``autopilot: ardupilot`` on every
vehicle (``--quick``: PX4 only). It reads ``DIR/report.json`` (coverage, mission time measured
from telemetry, the plan's prediction, retransmissions, per vehicle completed) and recomputes
coverage from fakevehicle's own ground truth (``DIR/sim/truth_*.csv``, 10 Hz simulated), which
does not go through fleetctl's telemetry, runner or ``live_coverage`` at all:

- truth track = each vehicle's rows from its first to its last armed row, projected into the
  plan's local frame; a segment between two consecutive rows "scans" when both rows are at
  mission altitude, its own altitude layer (|alt − home alt − layer altitude| ≤ 2 m);
- truth coverage (at alt) = the planner's raster evaluator (``mission.coverage.
  evaluate_coverage``, the plan's cell size) over those segments with each vehicle's scan width:
  the camera counts whenever the vehicle is at mission altitude, transits included;
- truth coverage (scan legs) = the same, only segments whose midpoint lies within
  max(2 m, scan width / 4) of one of the vehicle's planned scanning legs (the tolerance
  ``live_coverage`` uses), i.e. the report's notion of scanning, applied to the true track;
  truth mission time = its time to the target coverage (seconds from each vehicle's arming,
  simulated), comparable to the report's ``mission_time_s``;
- measured / predicted = report ``mission_time_s`` / ``predicted_mission_time_s``;
- CLI CPU = utime + stime of the ``fleetctl`` process alone (``/proc/PID/stat``, its fakevehicle
  children not included) between its first and last ``state`` JSON event / wall time in between:
  the orchestrator's share of a core while it flies 5 vehicles at 20× (their telemetry arrives
  at 20× the default rates, like 100 vehicles at 1×), live view and JSON lines included; per
  vehicle-equivalent = that / (5 × 20). Informational, not a target.

Part B (orchestrator CPU per vehicle): for N = 10, 50, 100 (``--quick``: 10, 50) the bench
starts N simulated vehicles with ``fleetctl.sim.SimFleet`` at speedup 1 (a generated fleet: the
five recipes of ``fleet_heterogeneous5.yaml`` repeated in order, ids ``v001``…; all PX4, so one
fakevehicle process, default telemetry rates). This process is the orchestrator: it opens a
``fleetctl.link.MavNetwork``, attaches every connection (``fleetctl.connect.attach_links``) and runs
``fleetctl.preflight.run_preflight``, which attaches the ``Vehicle`` objects and calls
``prepare()`` (SET_MESSAGE_INTERVAL for the stack's streams, REQUEST_MESSAGE home) and checks
GPS, home, pre-arm and battery. Two windows follow, each after a 2 s settle:

- ``idle``: every vehicle on the ground, disarmed, streaming; the orchestrator only receives,
  decodes, keeps state and sends its 1 Hz GCS heartbeat;
- ``fly``: the real runner (``fleetctl.runner.fly``) flies the pentagon plan of the 5-vehicle
  fleet, each of the N vehicles given the route of its recipe's twin (vehicle i flies route
  i mod 5: the same tracks overlaid, which costs the orchestrator the same as distinct ones);
  upload, verify, arm and start happen before the window, which opens once every vehicle is in
  the air (2 s later; at 1× they are climbing to 40 m and starting the transit to the area
  during it); the runner records tracks and polls its waits, and the bench redraws the
  CLI's live table (``fleetctl.fly._live_view``, rendered to /dev/null) and builds the
  ``--json`` state event (``fleetctl.fly._state_event``) twice a second, as ``mission fly``
  does; "view" is the CPU of that part alone. Afterwards the flight is cancelled (the runner
  sends everyone RTL) and the simulators are stopped.

At the largest N (not with ``--quick`` or ``--no-profile``) one more ``fly`` window of the same
length runs under cProfile with a CPU-time clock, after the measured one (so it does not slow
the measured figures down); the bench prints the functions with the most own time and own time
per package (pymavlink, rich, asyncio, ...) or fleetctl module, as shares of the profiled CPU.

Definitions (per window):
- orchestrator CPU = Δ(utime + stime) of this process (``getrusage(RUSAGE_SELF)``) / window wall
  seconds, in cores; CPU per vehicle = that / N, in % of a core; µs/msg = Δ CPU / Δ messages;
- marginal CPU per vehicle = Δ orchestrator CPU / Δ N between the smallest and the largest N
  (the fixed cost of the event loop, the heartbeat task and the view taken out);
- msg/s/veh = Δ messages received over every ``VehicleLink`` / window / N (expected: the PX4
  profile's default rates as fleetctl sets them up, ATTITUDE and VFR_HUD off, plus the 1 Hz
  HEARTBEAT); loss = Δ lost / Δ (received + lost) from
  MAVLink sequence numbers; kernel drops = the ``drops`` column of ``/proc/net/udp`` for the
  orchestrator's sockets;
- fake CPU = Δ(utime + stime) of the fakevehicle processes (``/proc/PID/stat``) / window, in
  cores (not counted as orchestrator); machine busy = busy share of all CPUs (``/proc/stat``)
  × CPU count, in cores: everything on the machine, other users included, to show whether it
  was saturated; airborne = vehicles in the air at the end of the window;
- port race errors = attempts of a case that failed before measuring because fleetctl could not
  bind a port ``SimFleet`` had picked (``_free_port_block`` probes free ports and releases
  them; anything on the machine that binds an ephemeral UDP port before fleetctl binds them,
  such as the fakevehicle process's one socket per vehicle, can take one); such a case is
  retried up to 3 times and the errors are listed with the port's owner.

Targets (issue 4): orchestrator CPU ≤ 1 % of a core per vehicle at default telemetry rates, for
every N and window (so 100 vehicles fit on one core); measured mission time within 15 % of the
predicted one, per flight. The rates are PX4's defaults as fleetctl sets them up in preflight,
as in every flight: ATTITUDE (15 Hz) and VFR_HUD (4 Hz), which it never reads, switched off (13
messages a second instead of 32). Sanity checks that make those figures meaningful are listed
too (every vehicle completed, report coverage ≥ the target coverage, telemetry at ≥ 90 % of
those rates in every window, every vehicle in the air in the ``fly`` window). The bench prints
the tables, PASS/FAIL per check and ends with ONE JSON line holding every figure. It is not part
of the test suite.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import cProfile
import csv
import dataclasses
import io
import json
import math
import os
import pstats
import resource
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import shapely
import yaml
from rich import box
from rich.console import Console
from rich.table import Table

from fakevehicle.autopilots.px4 import Px4Profile
from fleetctl.autopilots.px4 import Px4
from fleetctl.connect import attach_links
from fleetctl.fly import _live_view, _state_event
from fleetctl.link import LinkError, MavNetwork
from fleetctl.preflight import FleetMember, run_preflight
from fleetctl.runner import fly
from fleetctl.sim import SimError, SimFleet
from fleetctl.vehicle import Vehicle
from mission.area import build_area, parse_geojson_polygons
from mission.coverage import evaluate_coverage
from mission.model import LegKind, Plan, Route
from mission.plan import PlanOptions, plan
from mission.recipes import Fleet, parse_fleet

ROOT = Path(__file__).resolve().parent.parent
AREA = ROOT / "configs" / "pentagon.geojson"
FLEET = ROOT / "configs" / "fleet_heterogeneous5.yaml"
SPEEDUP = 20.0
TARGET_COVERAGE = 0.95
TIME_TOLERANCE = 0.15  # measured mission time within 15 % of the predicted one
CPU_TARGET_PCT = 1.0  # orchestrator CPU per vehicle, % of one core
ALT_TOLERANCE_M = 2.0
CLK_TCK = os.sysconf("SC_CLK_TCK")


def _expected_msg_hz() -> float:
    """Messages per second a PX4 vehicle sends fleetctl: its default streams as fleetctl
    sets them up (``Autopilot.stream_requests_hz``: ATTITUDE and VFR_HUD, 60 % of the default
    traffic, off), plus the 1 Hz HEARTBEAT."""
    rates = dict(Px4Profile.default_rates_hz) | Px4.stream_requests_hz()
    return 1.0 + sum(rates.values())


EXPECTED_MSG_HZ = _expected_msg_hz()
VIEW_HZ = 2.0  # the CLI's live table refresh and --json state events
FLIGHT_TIMEOUT_S = 240.0
CASE_ATTEMPTS = 3


# ------------------------------------------------------------------------------- helpers


def proc_cpu_s(pid: int) -> float:
    """utime + stime of process ``pid`` alone (not its children), seconds."""
    with open(f"/proc/{pid}/stat", encoding="ascii") as f:
        rest = f.read().rsplit(")", 1)[1].split()
    return (int(rest[11]) + int(rest[12])) / CLK_TCK


def self_cpu_s() -> float:
    ru = resource.getrusage(resource.RUSAGE_SELF)
    return ru.ru_utime + ru.ru_stime


def machine_busy_s() -> tuple[float, float]:
    """(busy, total) seconds summed over all CPUs (/proc/stat)."""
    with open("/proc/stat", encoding="ascii") as f:
        vals = [int(x) for x in f.readline().split()[1:]]
    idle = vals[3] + vals[4]
    total = sum(vals[:8])
    return (total - idle) / CLK_TCK, total / CLK_TCK


def udp_drops(ports: set[int]) -> int:
    total = 0
    with open("/proc/net/udp", encoding="ascii") as f:
        next(f)
        for line in f:
            parts = line.split()
            if int(parts[1].split(":")[1], 16) in ports:
                total += int(parts[-1])
    return total


def port_owners(message: str, sim: SimFleet) -> str:
    """Who holds the UDP port named in a LinkError (``ss -uanp``), for the report."""
    port = message.split("://", 1)[-1].split(":", 1)[-1].split(":", 1)[0]
    fakes = {p.pid for p in sim.processes}
    try:
        listing = subprocess.run(
            ["ss", "-uanp"], capture_output=True, text=True, timeout=5
        ).stdout.splitlines()
    except (OSError, subprocess.SubprocessError):
        return "owner unknown (no ss)"
    owners = []
    for line in listing:
        cols = line.split()
        if len(cols) >= 4 and cols[3].rsplit(":", 1)[-1] == port:
            pid = line.split("pid=", 1)[1].split(",", 1)[0] if "pid=" in line else "?"
            who = "this bench's fakevehicle" if pid.isdigit() and int(pid) in fakes else "other"
            owners.append(f"{cols[3]} held by pid {pid} ({who})")
    return "; ".join(owners) or "no owner found any more"


def load_fleet(path: Path) -> Fleet:
    return parse_fleet(path.read_text(encoding="utf-8"), path.name)


def make_plan(fleet: Fleet) -> Plan:
    """The plan ``mission fly`` makes for the pentagon (its default options)."""
    area_ll = parse_geojson_polygons(AREA.read_text(encoding="utf-8"), AREA.name, role="area")
    area = build_area(area_ll, None, source=AREA.name, reference_lonlat=fleet.home_lonlat)
    return plan(area, fleet, PlanOptions(target_coverage=TARGET_COVERAGE, seed=0))


def _r(x: float | None, nd: int = 3) -> float | None:
    return None if x is None or not math.isfinite(x) else round(float(x), nd)


# ------------------------------------------------------------------------------- part A


def fleet_with_autopilot(src: Path, autopilot: str, dst: Path) -> Path:
    data = yaml.safe_load(src.read_text(encoding="utf-8"))
    for v in data["vehicles"]:
        v["autopilot"] = autopilot
    dst.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return dst


def run_cli_flight(fleet_path: Path, out: Path) -> dict[str, Any]:
    """Fly with the real CLI; returns exit code, wall time, JSON events and CLI CPU samples."""
    cmd = [
        sys.executable, "-m", "fleetctl", "mission", "fly", "--sim", "--speedup", f"{SPEEDUP:g}",
        "--area", str(AREA), "--fleet", str(fleet_path), "--out", str(out), "--json",
    ]  # fmt: skip
    t0 = time.monotonic()
    proc = subprocess.Popen(
        cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    events: list[dict[str, Any]] = []
    state_samples: list[tuple[float, float]] = []  # (wall, cli cpu s) at each state event
    err_chunks: list[str] = []

    def drain_err() -> None:
        assert proc.stderr is not None
        err_chunks.append(proc.stderr.read())

    err_thread = threading.Thread(target=drain_err, daemon=True)
    err_thread.start()
    assert proc.stdout is not None
    for line in proc.stdout:
        if not line.startswith("{"):
            continue
        try:
            event = json.loads(line)
        except json.JSONDecodeError:
            continue
        if event.get("event") == "state":
            with contextlib.suppress(OSError):
                state_samples.append((time.monotonic(), proc_cpu_s(proc.pid)))
            continue  # keep only the first and last few
        events.append(event)
    try:
        rc = proc.wait(timeout=FLIGHT_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        rc = proc.wait()
    err_thread.join(timeout=5)
    wall = time.monotonic() - t0
    cli_core = None
    if len(state_samples) >= 2:
        (w0, c0), (w1, c1) = state_samples[0], state_samples[-1]
        cli_core = (c1 - c0) / (w1 - w0) if w1 > w0 else None
    return {
        "exit_code": rc,
        "wall_s": wall,
        "events": events,
        "state_events": len(state_samples),
        "cli_flight_cpu_core": cli_core,
        "stderr_tail": "".join(err_chunks).strip()[-400:],
    }


def read_truth(sim_dir: Path) -> dict[int, np.ndarray]:
    """sysid -> array of (t, lat, lon, alt, armed) rows from every truth CSV."""
    rows: dict[int, list[tuple[float, ...]]] = {}
    for path in sorted(sim_dir.glob("truth_*.csv")):
        with path.open(encoding="utf-8") as f:
            for row in csv.DictReader(f):
                rows.setdefault(int(row["sysid"]), []).append(
                    (
                        float(row["t"]),
                        float(row["lat"]),
                        float(row["lon"]),
                        float(row["alt"]),
                        float(row["armed"]),
                    )
                )
    return {k: np.array(v) for k, v in rows.items()}


def truth_routes(plan_: Plan, truth: dict[int, np.ndarray], scan_legs_only: bool) -> list:
    """(Route, scan width) per vehicle from the ground truth; sysid k is fleet vehicle k-1."""
    fleet = plan_.fleet
    by_id = {vp.vehicle.id: vp for vp in plan_.vehicles}
    routes = []
    for index, spec in enumerate(fleet.vehicles):
        rows = truth.get(index + 1)
        if rows is None or len(rows) < 2:
            continue
        armed = np.flatnonzero(rows[:, 4] > 0.5)
        if not len(armed):
            continue
        rows = rows[armed[0] : armed[-1] + 2]
        t = rows[:, 0]
        east, north = plan_.area.frame.to_en(rows[:, 2], rows[:, 1])
        points = np.column_stack([np.ravel(east), np.ravel(north)])
        altitude_m = spec.altitude_or(fleet.altitude_m)  # the vehicle's own layer
        at_alt = np.abs(rows[:, 3] - fleet.home_alt_m - altitude_m) <= ALT_TOLERANCE_M
        scanning = at_alt[:-1] & at_alt[1:]
        if scan_legs_only:
            vp = by_id[spec.id]
            pts = vp.route.points_en
            legs = [pts[i : i + 2] for i in range(vp.route.segment_count) if vp.route.scanning[i]]
            if legs:
                mid = (points[1:] + points[:-1]) / 2.0
                tol = max(2.0, spec.scan_width_m / 4.0)
                scanning &= shapely.dwithin(
                    shapely.points(mid), shapely.multilinestrings(legs), tol
                )
        n = len(points) - 1
        route = Route(
            points_en=points,
            kinds=tuple(LegKind.LANE if s else LegKind.TRANSIT for s in scanning),
            scanning=scanning,
            strip_index=np.full(n, -1),
            t_start_s=t[:-1] - t[0],
            t_end_s=t[1:] - t[0],
        )
        routes.append((route, spec.scan_width_m))
    return routes


def truth_coverage(plan_: Plan, sim_dir: Path) -> dict[str, Any]:
    truth = read_truth(sim_dir)
    out: dict[str, Any] = {"truth_vehicles": len(truth)}
    for key, legs_only in (("at_alt", False), ("scan_legs", True)):
        routes = truth_routes(plan_, truth, legs_only)
        if not routes:
            out[f"truth_coverage_{key}"] = None
            out[f"truth_mission_time_s_{key}"] = None
            continue
        cov = evaluate_coverage(
            plan_.area.scan_en,
            routes,
            target_coverage=TARGET_COVERAGE,
            cell_m=plan_.coverage.cell_m,
        )
        out[f"truth_coverage_{key}"] = _r(cov.coverage, 4)
        out[f"truth_overlap_{key}"] = _r(cov.overlap, 4)
        out[f"truth_mission_time_s_{key}"] = _r(cov.time_to_target_s, 1)
    return out


def run_flight_case(
    name: str, fleet_path: Path, plan_: Plan, out: Path, console: Console
) -> dict[str, Any]:
    console.print(f"[dim]flying the pentagon, {name}, at {SPEEDUP:g}× ...[/dim]")
    run = run_cli_flight(fleet_path, out)
    row: dict[str, Any] = {
        "case": name,
        "exit_code": run["exit_code"],
        "wall_s": round(run["wall_s"], 1),
        "cli_flight_cpu_core": _r(run["cli_flight_cpu_core"]),
        "cli_cpu_per_vehicle_equiv_pct": _r(
            None
            if run["cli_flight_cpu_core"] is None
            else 100 * run["cli_flight_cpu_core"] / (len(plan_.vehicles) * SPEEDUP)
        ),
        "state_events": run["state_events"],
    }
    report_path = out / "report.json"
    if not report_path.exists():
        return row | {"status": "no report", "stderr_tail": run["stderr_tail"]}
    report = json.loads(report_path.read_text(encoding="utf-8"))
    measured, predicted = report.get("mission_time_s"), report.get("predicted_mission_time_s")
    vehicles = report.get("vehicles", [])
    row.update(
        status=report.get("status"),
        coverage=report.get("coverage"),
        overlap=report.get("overlap"),
        mission_time_s=measured,
        predicted_mission_time_s=predicted,
        measured_over_predicted=_r(measured / predicted if measured and predicted else None),
        plan_predicted_s=round(plan_.predicted_mission_time_s, 1),
        retransmissions=report.get("retransmissions"),
        completed=sum(1 for v in vehicles if v.get("completed")),
        vehicles=len(vehicles),
        per_vehicle=[
            {
                "id": v["id"],
                "completed": v["completed"],
                "items": v["items"],
                "flight_time_s": v["flight_time_s"],
                "predicted_time_s": v["predicted_time_s"],
                "flight_over_predicted": _r(
                    v["flight_time_s"] / v["predicted_time_s"]
                    if v.get("flight_time_s") and v.get("predicted_time_s")
                    else None
                ),
                "retransmissions": v["retransmissions"],
            }
            for v in vehicles
        ],
    )
    if run["exit_code"] != 0:
        row["stderr_tail"] = run["stderr_tail"]
    row.update(truth_coverage(plan_, out / "sim"))
    truth_t = row.get("truth_mission_time_s_scan_legs")
    row["truth_over_predicted"] = _r(truth_t / predicted if truth_t and predicted else None)
    return row


# ------------------------------------------------------------------------------- part B


def generated_fleet(n: int, work: Path) -> Fleet:
    """N vehicles: the heterogeneous fleet's recipes repeated in order, ids v001..."""
    data = yaml.safe_load(FLEET.read_text(encoding="utf-8"))
    recipes = [v["recipe"] for v in data["vehicles"]]
    data["vehicles"] = [
        {"id": f"v{i + 1:03d}", "recipe": recipes[i % len(recipes)],
         "connection": f"udpin://127.0.0.1:{20000 + i}"}
        for i in range(n)
    ]  # fmt: skip
    work.mkdir(parents=True, exist_ok=True)
    path = work / f"fleet_{n}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return load_fleet(path)


def replicated_plan(base: Plan, fleet: Fleet) -> Plan:
    """The 5-vehicle plan given to N vehicles: vehicle i flies the route of base vehicle i mod 5
    (same recipe, by construction of ``generated_fleet``)."""
    k = len(base.vehicles)
    vps = []
    for i, spec in enumerate(fleet.vehicles):
        twin = base.vehicles[i % k]
        assert twin.vehicle.recipe_name == spec.recipe_name
        vps.append(dataclasses.replace(twin, vehicle=spec))
    return dataclasses.replace(base, fleet=fleet, vehicles=tuple(vps))


class Meter:
    """Counters at the start of a window, for the deltas at its end."""

    def __init__(self, network: MavNetwork, sim: SimFleet, ports: set[int]) -> None:
        self.network, self.sim, self.ports = network, sim, ports
        self.pids = [p.pid for p in sim.processes]

    def sample(self) -> dict[str, float]:
        links = self.network.vehicles.values()
        busy, total = machine_busy_s()
        fake = 0.0
        for pid in self.pids:
            with contextlib.suppress(OSError):
                fake += proc_cpu_s(pid)
        return {
            "wall": time.monotonic(),
            "cpu": self_cpu_s(),
            "received": float(sum(link.received for link in links)),
            "lost": float(sum(link.lost for link in links)),
            "drops": float(udp_drops(self.ports)),
            "fake": fake,
            "busy": busy,
            "total": total,
        }


def summarise_window(
    n: int, state: str, a: dict[str, float], b: dict[str, float], view_cpu_s: float = 0.0
) -> dict[str, Any]:
    wall = b["wall"] - a["wall"]
    cpu = b["cpu"] - a["cpu"]
    received = b["received"] - a["received"]
    lost = b["lost"] - a["lost"]
    ncpu = os.cpu_count() or 1
    busy_share = (b["busy"] - a["busy"]) / max(b["total"] - a["total"], 1e-9)
    msg_rate = received / wall / n
    return {
        "vehicles": n,
        "state": state,
        "window_s": round(wall, 2),
        "orchestrator_cpu_core": round(cpu / wall, 4),
        "cpu_per_vehicle_pct": round(100 * cpu / wall / n, 4),
        "view_cpu_core": round(view_cpu_s / wall, 4),
        "msgs_per_s_per_vehicle": round(msg_rate, 2),
        "expected_msgs_per_s_per_vehicle": EXPECTED_MSG_HZ,
        "telemetry_ratio": round(msg_rate / EXPECTED_MSG_HZ, 3),
        "cpu_us_per_message": round(1e6 * cpu / received, 1) if received else None,
        "loss": round(lost / (received + lost), 5) if received + lost else 0.0,
        "kernel_drops": int(b["drops"] - a["drops"]),
        "fake_cpu_core": round((b["fake"] - a["fake"]) / wall, 3),
        "machine_busy_cores": round(busy_share * ncpu, 3),
    }


async def cpu_case(
    n: int,
    base_plan: Plan,
    window_s: float,
    work: Path,
    console: Console,
    profile: bool = False,
) -> dict[str, Any]:
    console.print(f"[dim]orchestrator CPU: {n} vehicles at 1× ...[/dim]")
    fleet = generated_fleet(n, work)
    plan_n = replicated_plan(base_plan, fleet)
    network = MavNetwork()
    t_start = time.monotonic()
    sim = await SimFleet.start(fleet, work / f"sim_{n}", speedup=1.0)
    result: dict[str, Any] = {"vehicles": n, "windows": []}
    flight_task: asyncio.Task | None = None
    try:
        result["sim_processes"] = len(sim.processes)
        result["sim_start_s"] = round(time.monotonic() - t_start, 2)
        connections = [(v.vehicle_id, v.connection, v.sysid) for v in sim.vehicles]
        ports = {int(c.rsplit(":", 1)[1]) for _, c, _ in connections}
        try:
            sysids = await attach_links(network, connections)
        except LinkError as exc:
            raise LinkError(f"{exc}; {port_owners(str(exc), sim)}") from None
        members = [
            FleetMember(
                vp.vehicle.id,
                sysids.get(vp.vehicle.id, -1),
                vp.scan_end_s + vp.return_s,
                vp.vehicle.endurance_s,
                vp.vehicle.autopilot,
            )
            for vp in plan_n.vehicles
        ]
        by_sysid: dict[int, Vehicle] = {}
        t_pre = time.monotonic()
        rows = await run_preflight(network, members, by_sysid, timeout_s=60.0)
        result["preflight_s"] = round(time.monotonic() - t_pre, 2)
        result["preflight_ok"] = sum(1 for r in rows if r.ok)
        problems = [f"{r.vehicle_id}: {'; '.join(r.problems)}" for r in rows if not r.ok]
        result["preflight_problems"] = problems[:5]
        meter = Meter(network, sim, ports)

        await asyncio.sleep(2.0)
        a = meter.sample()
        await asyncio.sleep(window_s)
        b = meter.sample()
        result["windows"].append(summarise_window(n, "idle", a, b))

        if problems:
            return result
        vehicles = {vp.vehicle.id: by_sysid[sysids[vp.vehicle.id]] for vp in plan_n.vehicles}
        t_fly = time.monotonic()
        flight_task = asyncio.create_task(fly(plan_n, vehicles, speedup=1.0))
        started = time.monotonic()
        view_console = Console(
            file=open(os.devnull, "w", encoding="utf-8"),  # noqa: SIM115
            width=120,
            force_terminal=True,
        )
        view_cpu = [0.0]
        view_events = [0]

        async def view() -> None:  # what ``mission fly --json`` does twice a second
            while True:
                c0 = self_cpu_s()
                view_console.print(_live_view(plan_n, vehicles, {}, started, 1.0, None, 0.95))
                json.dumps(
                    {"event": "state", "vehicles": {k: _state_event(v) for k, v in
                                                    vehicles.items()}},
                    default=str,
                )  # fmt: skip
                view_cpu[0] += self_cpu_s() - c0
                view_events[0] += 1
                await asyncio.sleep(1.0 / VIEW_HZ)

        view_task = asyncio.create_task(view())
        try:
            deadline = time.monotonic() + 90.0
            while time.monotonic() < deadline and not flight_task.done():
                if all(v.state.in_air for v in vehicles.values()):
                    break
                await asyncio.sleep(0.2)
            result["airborne_after_s"] = round(time.monotonic() - t_fly, 2)
            result["airborne_at_start"] = sum(1 for v in vehicles.values() if v.state.in_air)
            await asyncio.sleep(2.0)
            a = meter.sample()
            v0 = view_cpu[0]
            await asyncio.sleep(window_s)
            b = meter.sample()
            w = summarise_window(n, "fly", a, b, view_cpu[0] - v0)
            w["airborne"] = sum(1 for v in vehicles.values() if v.state.in_air)
            result["windows"].append(w)
            if profile:  # a window of its own: the measured one above is not slowed down
                prof = cProfile.Profile(time.process_time)
                prof.enable()
                await asyncio.sleep(window_s)
                prof.disable()
                result["profile"] = profile_top(prof)
                result["profile"]["airborne"] = sum(1 for v in vehicles.values() if v.state.in_air)
        finally:
            view_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await view_task
            view_console.file.close()
        result["flight_error"] = (
            repr(flight_task.exception()) if flight_task.done() and not flight_task.cancelled()
            and flight_task.exception() else None
        )  # fmt: skip
        return result
    finally:
        if flight_task is not None and not flight_task.done():
            flight_task.cancel()  # the runner sends every vehicle RTL
            with contextlib.suppress(BaseException):
                async with asyncio.timeout(30.0):
                    await flight_task
        await network.close()
        await sim.stop()
        result["case_wall_s"] = round(time.monotonic() - t_start, 1)


def profile_top(prof: cProfile.Profile, top: int = 20) -> dict[str, Any]:
    """Where the window's CPU went (cProfile with a CPU-time clock): the functions with the most
    own time, and own time summed per package or fleetctl module; shares of the profiled total."""
    stats = pstats.Stats(prof, stream=io.StringIO())
    entries = stats.stats.items()  # type: ignore[attr-defined]
    total = sum(tottime for _, (_, _, tottime, _, _) in entries) or 1e-9
    rows = []
    groups: dict[str, float] = {}
    for (filename, line, func), (_, ncalls, tottime, cumtime, _) in entries:
        rows.append(
            {
                "function": f"{_short_path(filename)}:{line}({func})",
                "calls": ncalls,
                "own_share": round(tottime / total, 4),
                "cum_share": round(cumtime / total, 4),
            }
        )
        group = _group(filename)
        groups[group] = groups.get(group, 0.0) + tottime
    rows.sort(key=lambda r: -r["own_share"])
    by_group = sorted(groups.items(), key=lambda kv: -kv[1])
    return {
        "profiled_cpu_s": round(total, 3),
        "top": rows[:top],
        "by_group": {k: round(v / total, 4) for k, v in by_group[:12]},
    }


def _short_path(filename: str) -> str:
    for marker in ("site-packages/", "/work/wt-bench/", "lib/python3.11/", "lib/python3"):
        if marker in filename:
            return filename.split(marker, 1)[1]
    return filename


def _group(filename: str) -> str:
    short = _short_path(filename)
    if short.startswith(("fleetctl/", "mission/", "bench/")):
        return short.removesuffix(".py")
    if filename == "~":
        return "C builtins (called from all of them)"
    return short.split("/", 1)[0].removesuffix(".py")


# ------------------------------------------------------------------------------- output


def _f(x: Any, fmt: str = ".3f") -> str:
    return "-" if x is None else format(x, fmt)


def print_flights(console: Console, rows: list[dict[str, Any]]) -> None:
    table = Table(
        title=f"part A: pentagon × fleet_heterogeneous5 flown with fakevehicle at {SPEEDUP:g}× "
        "(times in simulated s)",
        box=box.SIMPLE_HEAD,
    )
    heads = [
        "autopilot", "exit", "done", "wall s", "predicted s", "measured s", "meas/pred",
        "truth s", "truth/pred", "cov report", "cov truth legs", "cov truth alt", "retrans",
        "cli cpu core", "cli cpu/veh-eq %",
    ]  # fmt: skip
    for h in heads:
        table.add_column(h, justify="left" if h == "autopilot" else "right")
    for r in rows:
        table.add_row(
            r["case"],
            str(r["exit_code"]),
            f"{r.get('completed', 0)}/{r.get('vehicles', '?')}",
            _f(r["wall_s"], ".1f"),
            _f(r.get("predicted_mission_time_s"), ".1f"),
            _f(r.get("mission_time_s"), ".1f"),
            _f(r.get("measured_over_predicted")),
            _f(r.get("truth_mission_time_s_scan_legs"), ".1f"),
            _f(r.get("truth_over_predicted")),
            _pct(r.get("coverage")),
            _pct(r.get("truth_coverage_scan_legs")),
            _pct(r.get("truth_coverage_at_alt")),
            str(r.get("retransmissions", "-")),
            _f(r.get("cli_flight_cpu_core")),
            _f(r.get("cli_cpu_per_vehicle_equiv_pct")),
        )
    console.print(table)
    for r in rows:
        per = ", ".join(
            f"{v['id']} {_f(v['flight_over_predicted'], '.2f')}" for v in r.get("per_vehicle", [])
        )
        if per:
            console.print(f"  {r['case']}: flight time / predicted per vehicle: {per}")
        if r.get("stderr_tail"):
            console.print(f"  {r['case']} stderr: {r['stderr_tail']}")


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.2f} %"


def print_cpu(console: Console, cases: list[dict[str, Any]]) -> None:
    table = Table(
        title="part B: orchestrator (this process) CPU at 1×, PX4 rates as fleetctl sets them",
        box=box.SIMPLE_HEAD,
    )
    heads = [
        "N", "state", "window s", "orch core", "cpu/veh %", "of which view", "µs/msg",
        "msg/s/veh", "loss", "k.drops", "fake core", "machine busy", "airborne",
    ]  # fmt: skip
    for h in heads:
        table.add_column(h, justify="left" if h == "state" else "right")
    for c in cases:
        for w in c["windows"]:
            table.add_row(
                str(w["vehicles"]),
                w["state"],
                _f(w["window_s"], ".1f"),
                _f(w["orchestrator_cpu_core"]),
                _f(w["cpu_per_vehicle_pct"]),
                _f(w["view_cpu_core"]) if w["state"] == "fly" else "-",
                _f(w["cpu_us_per_message"], ".1f"),
                f"{w['msgs_per_s_per_vehicle']:.1f}/{w['expected_msgs_per_s_per_vehicle']:g}",
                f"{100 * w['loss']:.2f} %",
                str(w["kernel_drops"]),
                _f(w["fake_cpu_core"]),
                f"{w['machine_busy_cores']:.2f}/{os.cpu_count()}",
                f"{w.get('airborne', 0)}/{w['vehicles']}" if w["state"] == "fly" else "-",
            )
    console.print(table)
    for c in cases:
        console.print(
            f"  N={c['vehicles']}: simulators up in {c.get('sim_start_s')} s "
            f"({c.get('sim_processes')} process), preflight {c.get('preflight_ok')}/"
            f"{c['vehicles']} ok in {c.get('preflight_s')} s, all airborne "
            f"{c.get('airborne_after_s', '-')} s after the runner started, case "
            f"{c.get('case_wall_s')} s"
            + (f"; flight error {c['flight_error']}" if c.get("flight_error") else "")
            + (f"; port race errors {len(c['port_race_errors'])}: {c['port_race_errors']}"
               if c.get("port_race_errors") else "")
            + (f"; preflight problems {c['preflight_problems']}" if c.get("preflight_problems")
               else "")
        )  # fmt: skip


def print_profile(console: Console, case: dict[str, Any]) -> None:
    prof = case["profile"]
    table = Table(
        title=f"cProfile (CPU clock) of the orchestrator, fly window, N={case['vehicles']}: "
        f"{prof['profiled_cpu_s']} CPU s profiled; shares of that (profiling inflates it)",
        box=box.SIMPLE_HEAD,
    )
    for h in ("function", "calls", "own", "cum"):
        table.add_column(h, justify="left" if h == "function" else "right")
    for p in prof["top"]:
        table.add_row(
            p["function"], str(p["calls"]), _pct(p["own_share"]), _pct(p["cum_share"])
        )  # fmt: skip
    console.print(table)
    console.print(
        "  own time by package / fleetctl module: "
        + ", ".join(f"{k} {_pct(v)}" for k, v in prof["by_group"].items())
    )


def checks(flights: list[dict[str, Any]], cases: list[dict[str, Any]]) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []

    def check(name: str, value: Any, ok: bool) -> None:
        out.append({"target": name, "value": value, "pass": bool(ok)})

    for r in flights:
        ratio = r.get("measured_over_predicted")
        check(
            f"{r['case']} flight: measured mission time within {TIME_TOLERANCE:.0%} of predicted",
            ratio,
            ratio is not None and abs(ratio - 1.0) <= TIME_TOLERANCE,
        )
        check(
            f"{r['case']} flight: exit 0 and every vehicle completed (sanity)",
            f"{r.get('completed', 0)}/{r.get('vehicles', '?')}",
            r["exit_code"] == 0 and r.get("vehicles") and r["completed"] == r["vehicles"],
        )
        same = r.get("plan_predicted_s") == r.get("predicted_mission_time_s")
        check(
            f"{r['case']} flight: the bench's plan (truth check) is the CLI's (sanity)",
            r.get("plan_predicted_s"),
            same,
        )
        cov = r.get("coverage")
        check(
            f"{r['case']} flight: report coverage ≥ {TARGET_COVERAGE:.0%} (sanity)",
            cov,
            cov is not None and cov >= TARGET_COVERAGE,
        )
    for c in cases:
        for w in c["windows"]:
            label = f"{w['vehicles']} vehicles {w['state']}"
            check(
                f"{label}: orchestrator CPU ≤ {CPU_TARGET_PCT:g} % of a core per vehicle",
                w["cpu_per_vehicle_pct"],
                w["cpu_per_vehicle_pct"] <= CPU_TARGET_PCT,
            )
            check(
                f"{label}: telemetry ≥ 90 % of the rates fleetctl asks for (sanity)",
                w["telemetry_ratio"],
                w["telemetry_ratio"] >= 0.9,
            )
            if w["state"] == "fly":
                check(
                    f"{label}: every vehicle in the air in the window (sanity)",
                    f"{w['airborne']}/{w['vehicles']}",
                    w["airborne"] == w["vehicles"],
                )
        if not any(w["state"] == "fly" for w in c["windows"]):
            check(f"{c['vehicles']} vehicles: preflight passed and flew", None, False)
    return out


def print_checks(console: Console, results: list[dict[str, Any]]) -> None:
    for c in results:
        mark = "[green]PASS[/green]" if c["pass"] else "[red]FAIL[/red]"
        value = c["value"]
        shown = f"{value:.4g}" if isinstance(value, float) else str(value)
        console.print(f"{mark}  {c['target']}  ({shown})")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="PX4 flight only, N = 10 and 50")
    parser.add_argument("--out", type=Path, help="keep every output here (default: a temp dir)")
    parser.add_argument("--window", type=float, help="CPU window, wall s (default 15, quick 6)")
    parser.add_argument(
        "--no-profile",
        action="store_true",
        help="skip the extra cProfile window at the largest N (always skipped with --quick)",
    )
    args = parser.parse_args(argv)
    window = args.window or (6.0 if args.quick else 15.0)
    sizes = (10, 50) if args.quick else (10, 50, 100)
    console = Console(highlight=False, width=None if sys.stdout.isatty() else 200)
    tmp = None
    if args.out is None:
        tmp = tempfile.TemporaryDirectory(prefix="fly_bench_")
        out = Path(tmp.name)
    else:
        out = args.out.resolve()
        out.mkdir(parents=True, exist_ok=True)
    loadavg = Path("/proc/loadavg").read_text(encoding="ascii").split()[:3]
    console.print(f"[dim]{os.cpu_count()} CPUs, loadavg {loadavg}, outputs in {out}[/dim]")
    t0 = time.perf_counter()
    try:
        fleet5 = load_fleet(FLEET)
        base_plan = make_plan(fleet5)
        flight_cases = [("px4", FLEET)]
        if not args.quick:
            ap = fleet_with_autopilot(FLEET, "ardupilot", out / "fleet_heterogeneous5_ap.yaml")
            flight_cases.append(("ardupilot", ap))
        flights = [
            run_flight_case(name, path, base_plan, out / f"flight_{name}", console)
            for name, path in flight_cases
        ]
        cases = []
        for n in sizes:
            prof = not (args.quick or args.no_profile) and n == sizes[-1]
            errors: list[str] = []
            for attempt in range(1, CASE_ATTEMPTS + 1):
                work = out / "cpu" / f"n{n}_try{attempt}"
                try:
                    case = asyncio.run(cpu_case(n, base_plan, window, work, console, prof))
                except (LinkError, SimError) as exc:  # see port_race_errors in the docstring
                    errors.append(str(exc))
                    console.print(f"[yellow]N={n} attempt {attempt}: {exc}[/yellow]")
                    continue
                break
            else:
                case = {"vehicles": n, "windows": []}
            case["port_race_errors"] = errors
            cases.append(case)
    finally:
        if tmp is not None:
            tmp.cleanup()

    def window_figure(state: str, key: str) -> dict[int, Any]:
        return {w["vehicles"]: w[key] for c in cases for w in c["windows"] if w["state"] == state}

    by_n = {w["vehicles"]: w for c in cases for w in c["windows"] if w["state"] == "fly"}
    lo, hi = min(sizes), max(sizes)
    marginal = {}
    for state in ("idle", "fly"):
        cores = window_figure(state, "orchestrator_cpu_core")
        if lo in cores and hi in cores:
            marginal[state] = round(100 * (cores[hi] - cores[lo]) / (hi - lo), 4)

    print_flights(console, flights)
    print_cpu(console, cases)
    if marginal:
        console.print(
            f"  marginal orchestrator CPU per vehicle ({lo} → {hi} vehicles): "
            + ", ".join(f"{k} {v:.3f} %" for k, v in marginal.items())
        )
    for c in cases:
        if c.get("profile"):
            print_profile(console, c)
    target_checks = checks(flights, cases)
    print_checks(console, target_checks)
    total = time.perf_counter() - t0
    console.print(f"bench wall time {total:.1f} s")

    line = {
        "bench": "fly",
        "quick": bool(args.quick),
        "window_s": window,
        "cpus": os.cpu_count(),
        "loadavg_start": loadavg,
        "speedup": SPEEDUP,
        "flights": flights,
        "measured_over_predicted": {r["case"]: r.get("measured_over_predicted") for r in flights},
        "truth_over_predicted": {r["case"]: r.get("truth_over_predicted") for r in flights},
        "coverage_report": {r["case"]: r.get("coverage") for r in flights},
        "coverage_truth_scan_legs": {r["case"]: r.get("truth_coverage_scan_legs") for r in flights},
        "coverage_truth_at_alt": {r["case"]: r.get("truth_coverage_at_alt") for r in flights},
        "cpu_cases": cases,
        "cpu_per_vehicle_pct": {
            "idle": window_figure("idle", "cpu_per_vehicle_pct"),
            "fly": window_figure("fly", "cpu_per_vehicle_pct"),
        },
        "orchestrator_cpu_core": {
            "idle": window_figure("idle", "orchestrator_cpu_core"),
            "fly": window_figure("fly", "orchestrator_cpu_core"),
        },
        "cpu_per_vehicle_over_target": {
            n: round(w["cpu_per_vehicle_pct"] / CPU_TARGET_PCT, 3) for n, w in by_n.items()
        },
        "marginal_cpu_per_vehicle_pct": marginal,
        f"cpu_per_vehicle_{hi}_over_{lo}_fly": (
            round(by_n[hi]["cpu_per_vehicle_pct"] / by_n[lo]["cpu_per_vehicle_pct"], 3)
            if hi in by_n and lo in by_n and by_n[lo]["cpu_per_vehicle_pct"]
            else None
        ),
        "checks": target_checks,
        "all_targets_met": all(c["pass"] for c in target_checks),
        "wall_s": round(total, 2),
    }
    sys.stdout.write(json.dumps(line, ensure_ascii=False, allow_nan=False) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
