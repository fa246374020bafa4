"""``--sim``: the bundled fakevehicle processes standing in for a fleet.

``SimFleet.start(fleet, ...)`` writes a fakevehicle ``vehicles.yaml`` from the fleet's recipes
(maximum speed, acceleration, climb rate, battery energy for the recipe's endurance at its
cruise power, scan width), starts one ``python -m fakevehicle`` per autopilot stack at the
fleet's home (vehicles a few metres apart, system ids 1..N in fleet order), each vehicle
sending to its own free UDP port on 127.0.0.1, and gives back the connection string fleetctl
listens on for each vehicle. ``stop()`` ends the processes (SIGTERM, then SIGKILL).

The simulators outlive an orchestrator that is killed (kill -9, a crashed laptop) as real
vehicles would: they fly their uploaded missions on, and stop by themselves once every vehicle
is disarmed on the ground and no ground station has talked to them for ``IDLE_EXIT_S`` wall
seconds. ``describe()`` gives what a resumed orchestrator needs to find them again
(``SimFleet.adopt``), which the mission journal keeps.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import os
import random
import signal
import socket
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from mission.recipes import Fleet, VehicleSpec

__all__ = ["SimError", "SimFleet", "SimVehicle", "physics_of"]

_READY_TIMEOUT_S = 20.0
IDLE_EXIT_S = 30.0  # wall s an orphaned simulator waits, all landed, for a resumed orchestrator
_STOP_TIMEOUT_S = 10.0  # wall s after SIGTERM before SIGKILL
_HOVER_SHARE = 0.8  # share of the recipe's cruise power spent hovering; the rest is drag


class SimError(Exception):
    """The simulated fleet could not be started (one line, for the CLI)."""


@dataclass(frozen=True)
class SimVehicle:
    """One simulated vehicle: fleet id, system id, stack and the connection fleetctl uses."""

    vehicle_id: str
    sysid: int
    autopilot: str
    connection: str
    control_port: int  # its simulator's fault-injection channel (fakevehicle --control)
    pid: int = 0  # its simulator's process id


def physics_of(spec: VehicleSpec) -> dict[str, float]:
    """fakevehicle physics (SI units) matching a fleet vehicle's recipe."""
    cruise_w = spec.cruise_power_w
    speed = max(spec.speed_mps, 1.0)
    return {
        "max_speed_mps": spec.max_speed_mps,
        "accel_mps2": spec.accel_mps2,
        "climb_rate_mps": spec.climb_rate_mps,
        "battery_wh": cruise_w * spec.endurance_s / 3600.0,
        "hover_power_w": _HOVER_SHARE * cruise_w,
        "drag_power_w_per_mps2": (1.0 - _HOVER_SHARE) * cruise_w / speed**2,
        "scan_width_m": spec.scan_width_m,
    }


_PORT_FLOOR = 10_000  # lowest port a simulated fleet uses


def _ephemeral_floor() -> int:
    """The lowest port the OS hands out for port-0 binds (Linux: ip_local_port_range)."""
    try:
        text = Path("/proc/sys/net/ipv4/ip_local_port_range").read_text()
        return int(text.split()[0])
    except (OSError, ValueError, IndexError):
        return 49_152  # the IANA dynamic range: macOS and Windows defaults


def _free_port_block(count: int) -> int:
    """A base port such that base..base+count-1 are free on 127.0.0.1 (UDP).

    The block lies below the OS's ephemeral range: fakevehicle's own sockets (and every other
    port-0 bind on the machine) come from that range, and one landing inside the block between
    this probe and the orchestrator's bind would take a vehicle's port.
    """
    top = _ephemeral_floor() - count
    if top <= _PORT_FLOOR:
        raise SimError(f"no room below the ephemeral port range for {count} simulated vehicles")
    pick = random.Random()  # which free ports we use does not change any result
    for _ in range(200):
        base = pick.randrange(_PORT_FLOOR, top)
        held = []
        try:
            for k in range(count):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                held.append(s)
                s.bind(("127.0.0.1", base + k))
            return base
        except OSError:
            continue
        finally:
            for s in held:
                s.close()
    raise SimError("no block of free UDP ports on 127.0.0.1 for the simulated fleet")


@dataclass
class SimFleet:
    """Running fakevehicle processes for a fleet."""

    vehicles: list[SimVehicle]
    processes: list[asyncio.subprocess.Process] = field(default_factory=list)
    truth_logs: list[Path] = field(default_factory=list)
    adopted_pids: list[int] = field(default_factory=list)  # started by an earlier orchestrator

    def describe(self) -> list[dict[str, Any]]:
        """The vehicles and their simulators' processes, JSON-able, for ``adopt``."""
        return [dataclasses.asdict(v) for v in self.vehicles]

    @classmethod
    def adopt(cls, described: list[dict[str, Any]]) -> SimFleet:
        """The simulators an earlier orchestrator started (``describe()``), to fly on with
        and stop at the end. SimError if one is gone (it stopped, or was never there)."""
        try:
            vehicles = [SimVehicle(**entry) for entry in described]
        except TypeError as exc:
            raise SimError(f"the journal's simulated fleet is malformed ({exc})") from None
        pids = sorted({v.pid for v in vehicles})
        for pid in pids:
            if not _is_fakevehicle(pid):
                gone = ", ".join(v.vehicle_id for v in vehicles if v.pid == pid)
                raise SimError(
                    f"the simulator of {gone} (process {pid}) is no longer running: "
                    "it stopped after its vehicles landed"
                )
        return cls(vehicles=sorted(vehicles, key=lambda v: v.sysid), adopted_pids=pids)

    @classmethod
    async def start(
        cls,
        fleet: Fleet,
        work_dir: Path,
        speedup: float = 1.0,
        extra_flags: Sequence[str] = (),
        per_vehicle: dict[str, dict[str, Any]] | None = None,
        env: Mapping[str, str] | None = None,
    ) -> SimFleet:
        """Start the fleet's simulators; ``per_vehicle`` adds fakevehicle config keys by id;
        ``env``: their environment (None: this process's)."""
        work_dir.mkdir(parents=True, exist_ok=True)
        groups: dict[str, list[tuple[int, VehicleSpec]]] = {}
        for index, spec in enumerate(fleet.vehicles):
            stack = "ardupilot" if spec.autopilot == "ardupilot" else "px4"
            groups.setdefault(stack, []).append((index + 1, spec))
        sim = cls(vehicles=[])
        try:
            for stack, members in groups.items():
                await sim._start_group(
                    fleet, stack, members, work_dir, speedup, extra_flags, per_vehicle or {}, env
                )
        except BaseException:
            await sim.stop()
            raise
        sim.vehicles.sort(key=lambda v: v.sysid)
        return sim

    async def _start_group(
        self,
        fleet: Fleet,
        stack: str,
        members: list[tuple[int, VehicleSpec]],
        work_dir: Path,
        speedup: float,
        extra_flags: Sequence[str],
        per_vehicle: dict[str, dict[str, Any]],
        env: Mapping[str, str] | None = None,
    ) -> None:
        # fakevehicle numbers a process's vehicles first_sysid, first_sysid+1, ...: give each
        # vehicle its own process when the sysids of a stack are not consecutive
        runs: list[list[tuple[int, VehicleSpec]]] = []
        for sysid, spec in members:
            if runs and runs[-1][-1][0] == sysid - 1:
                runs[-1].append((sysid, spec))
            else:
                runs.append([(sysid, spec)])
        for run in runs:
            first = run[0][0]
            config = {
                "vehicles": {
                    k + 1: {**physics_of(spec), **per_vehicle.get(spec.id, {})}
                    for k, (_, spec) in enumerate(run)
                }
            }
            config_path = work_dir / f"fakevehicle_{stack}_{first}.yaml"
            config_path.write_text(yaml.safe_dump(config, sort_keys=False), encoding="utf-8")
            truth = work_dir / f"truth_{stack}_{first}.csv"
            base = _free_port_block(len(run) + 1)  # the vehicles' ports, then the control port
            control_port = base + len(run)
            home = f"{fleet.home_lat_deg},{fleet.home_lon_deg},{fleet.home_alt_m}"
            args = [
                sys.executable,
                "-m",
                "fakevehicle",
                "--count",
                str(len(run)),
                "--first-sysid",
                str(first),
                "--autopilot",
                stack,
                "--connect",
                f"udp://127.0.0.1:{base}",
                "--home",
                home,
                "--speedup",
                str(speedup),
                "--config",
                str(config_path),
                "--truth-log",
                str(truth),
                "--control",
                f"udp://127.0.0.1:{control_port}",
                "--exit-with",  # once this orchestrator is gone: fly on, then stop when idle
                str(os.getpid()),
                "--idle-exit",
                str(IDLE_EXIT_S),
                "--quiet-until-gcs",  # the boot's telemetry, while fleetctl plans, goes nowhere
                *extra_flags,
            ]
            proc = await asyncio.create_subprocess_exec(
                *args,
                stdout=asyncio.subprocess.PIPE,
                stderr=asyncio.subprocess.PIPE,
                start_new_session=True,  # Ctrl-C at the terminal goes to fleetctl, not to them
                env=None if env is None else dict(env),
            )
            self.processes.append(proc)
            self.truth_logs.append(truth)
            await self._wait_ready(proc, len(run))
            for k, (sysid, spec) in enumerate(run):
                self.vehicles.append(
                    SimVehicle(
                        spec.id,
                        sysid,
                        stack,
                        f"udpin://127.0.0.1:{base + k}",
                        control_port,
                        proc.pid,
                    )
                )

    @staticmethod
    async def _wait_ready(proc: asyncio.subprocess.Process, count: int) -> None:
        assert proc.stdout is not None and proc.stderr is not None
        ready = 0
        try:
            async with asyncio.timeout(_READY_TIMEOUT_S):
                while ready < count:
                    line = await proc.stdout.readline()
                    if not line:
                        err = (await proc.stderr.read()).decode(errors="replace").strip()
                        raise SimError(
                            f"fakevehicle exited: {err.splitlines()[-1] if err else '?'}"
                        )
                    if b" ready on " in line:
                        ready += 1
        except TimeoutError:
            raise SimError(f"fakevehicle not ready after {_READY_TIMEOUT_S:g} s") from None
        # keep draining its output so the pipe never fills up
        asyncio.get_running_loop().create_task(_drain(proc))

    async def stop(self) -> None:
        """Stop every simulator process (they flush their truth logs on SIGTERM)."""
        for proc in self.processes:
            if proc.returncode is None:
                with contextlib.suppress(ProcessLookupError):
                    proc.send_signal(signal.SIGTERM)
        for proc in self.processes:
            try:
                async with asyncio.timeout(_STOP_TIMEOUT_S):
                    await proc.wait()
            except TimeoutError:
                with contextlib.suppress(ProcessLookupError):
                    proc.kill()
                await proc.wait()
        for pid in self.adopted_pids:  # not our children: signalled, then polled
            if _is_fakevehicle(pid):
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGTERM)
        deadline = time.monotonic() + _STOP_TIMEOUT_S
        while any(_is_fakevehicle(pid) for pid in self.adopted_pids):
            if time.monotonic() >= deadline:
                for pid in self.adopted_pids:
                    with contextlib.suppress(ProcessLookupError):
                        if _is_fakevehicle(pid):
                            os.kill(pid, signal.SIGKILL)
                break
            await asyncio.sleep(0.1)


def _is_fakevehicle(pid: int) -> bool:
    """Whether process ``pid`` runs and is a fakevehicle simulator (not a reused pid)."""
    if pid <= 0:
        return False
    try:
        cmdline = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except OSError:
        return False
    return b"fakevehicle" in cmdline and not _is_zombie(pid)


def _is_zombie(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return True
    return stat.rsplit(")", 1)[-1].split()[0] == "Z"


async def _drain(proc: asyncio.subprocess.Process) -> None:
    assert proc.stdout is not None
    with contextlib.suppress(Exception):
        while await proc.stdout.readline():
            pass
