"""The operator's command line: ``fleetctl <group> <command>``.

Command groups are typer apps mounted on ``app``: ``mission`` (``plan``, ``fly``, ``optimize``,
``watch`` and ``cmd``) and ``fleet`` (``status`` now, ``keys`` later) — a
new group is one more ``typer.Typer()`` added with ``app.add_typer``.

Errors the operator can fix (a ``mission.errors.MissionError``, or an ``OSError`` on an input
or output path) are printed as ONE line ``error: ...`` on stderr with exit status 2, never a
traceback. Typer's own usage errors (unknown option, bad choice, ...) are left as typer prints
them (also exit status 2).

Start-up is kept fast: the planning library (shapely, pyproj, scikit-learn), the exporters and
matplotlib are imported inside the commands, not at module import, so ``--help`` is instant.
"""

from __future__ import annotations

import json
import math
import sys
from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, NoReturn

import typer

if TYPE_CHECKING:
    import asyncio
    from collections.abc import Callable

    from mission.area import Area
    from mission.model import Plan
    from mission.recipes import Fleet

__all__ = ["EXIT_ERROR", "Split", "Strategy", "app", "fleet_app", "main", "mission_app"]

EXIT_ERROR = 2
"""Exit status of every operator-fixable error (the same as typer's usage errors)."""


class Strategy(StrEnum):
    """Mirror of ``mission.plan.STRATEGIES`` (kept here so ``--help`` needs no heavy import)."""

    auto = "auto"
    regions = "regions"
    swarm = "swarm"


class ArmRefusal(StrEnum):
    """What ``mission fly`` does when vehicles refuse to arm."""

    ask = "ask"
    abort = "abort"
    fly = "fly"


class Split(StrEnum):
    """Mirror of ``mission.plan.SPLITS``."""

    time = "time"
    capability = "capability"
    width = "width"


app = typer.Typer(
    name="fleetctl",
    help="Ground-control orchestrator for heterogeneous drone swarms scanning disaster areas.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

mission_app = typer.Typer(
    help="Plan coverage missions for a fleet over an area.",
    no_args_is_help=True,
)
app.add_typer(mission_app, name="mission")

fleet_app = typer.Typer(
    help="Look at the fleet's vehicles.",
    no_args_is_help=True,
)
app.add_typer(fleet_app, name="fleet")


# ------------------------------------------------------------------------------------ helpers


class _Failure(Exception):
    """An operator-fixable problem; ``str()`` is the one line printed after ``error: ``."""


def _fail(message: str) -> NoReturn:
    """Print ``error: <message>`` as one line on stderr and exit with status 2."""
    line = " ".join(str(message).split())  # guarantee one line
    typer.echo(f"error: {line}", err=True)
    raise typer.Exit(code=EXIT_ERROR)


def _os_reason(exc: OSError) -> str:
    return exc.strerror or exc.__class__.__name__


def _read_text(path: Path, what: str) -> str:
    """The UTF-8 text of an input file; a problem → _Failure naming the path."""
    try:
        if path.is_dir():
            raise _Failure(f"{path}: the {what} is a directory, not a file; give the file's path")
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise _Failure(f"{path}: no such {what} file; check the path") from None
    except PermissionError:
        raise _Failure(f"{path}: permission denied reading the {what} file") from None
    except IsADirectoryError:
        raise _Failure(
            f"{path}: the {what} is a directory, not a file; give the file's path"
        ) from None
    except UnicodeDecodeError as exc:
        raise _Failure(
            f"{path}: the {what} file is not UTF-8 text (byte {exc.start}); give a text file"
        ) from None
    except OSError as exc:
        raise _Failure(f"{path}: cannot read the {what} file: {_os_reason(exc)}") from None


def _fmt_s(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "never"
    minutes, secs = divmod(round(seconds), 60)
    return f"{seconds:,.1f} s ({minutes} min {secs:02d} s)"


def _pct(fraction: float) -> str:
    return f"{100.0 * fraction:.2f} %"


def _print_plan(plan: Plan, out_dir: Path, written: int) -> None:
    """The vehicle table and the summary figures, with rich, on stdout."""
    from rich.console import Console
    from rich.table import Table

    console = Console(highlight=False)
    table = Table(title=f"mission plan: {plan.area.source} × {plan.fleet.source}")
    table.add_column("vehicle")
    table.add_column("recipe")
    for name in ("area m²", "path length m", "predicted time s", "return s"):
        table.add_column(name, justify="right")
    for vp in plan.vehicles:
        table.add_row(
            vp.vehicle.id,
            vp.vehicle.recipe_name,
            f"{vp.area_m2:,.0f}",
            f"{vp.path_length_m:,.0f}",
            f"{vp.scan_end_s:,.1f}",
            f"{vp.return_s:,.1f}",
        )
    console.print(table)

    cov = plan.coverage
    others = [
        f"{name} {_fmt_s(t)}"
        for name, t in sorted(plan.alternatives.items())
        if name != plan.strategy
    ]
    strategy = plan.strategy + (f" (other: {', '.join(others)})" if others else "")
    rows = [
        ("strategy", strategy),
        ("coverage", f"{_pct(cov.coverage)} (target {_pct(cov.target_coverage)})"),
        ("overlap", _pct(cov.overlap)),
        ("gap", f"{cov.gap_area_m2:,.0f} m²"),
        ("predicted mission time", _fmt_s(plan.predicted_mission_time_s)),
        ("lower bound", _fmt_s(plan.lower_bound_time_s)),
        ("efficiency", f"{plan.efficiency:.3f}"),
        ("planning time", f"{plan.planning_time_s:.2f} s"),
        ("output", f"{out_dir} ({written} files)"),
    ]
    summary = Table.grid(padding=(0, 2))
    summary.add_column(style="bold")
    summary.add_column()
    for key, value in rows:
        summary.add_row(key, value)
    console.print(summary)
    for note in plan.notes:
        console.print(f"note: {note}")


# ------------------------------------------------------------------- shared input options

_AREA_HELP = "Scan area: GeoJSON polygon(s), WGS84 lon/lat."
_FLEET_HELP = "Fleet YAML: home, altitude, recipes, vehicles."
_NO_FLY_HELP = "No-fly zones: GeoJSON polygon(s), WGS84 lon/lat."
_OUT_HELP = "Output directory (created if needed)."
_AreaPath = Annotated[Path, typer.Option("--area", help=_AREA_HELP)]
_FleetPath = Annotated[Path, typer.Option("--fleet", help=_FLEET_HELP)]
_NoFlyPath = Annotated[Path | None, typer.Option("--no-fly", help=_NO_FLY_HELP)]
_OutDir = Annotated[Path, typer.Option("--out", help=_OUT_HELP)]


# ----------------------------------------------------------------------------- mission plan


@mission_app.command("plan")
def mission_plan(
    area: _AreaPath,
    fleet: _FleetPath,
    out: _OutDir,
    no_fly: _NoFlyPath = None,
    target_coverage: Annotated[
        float,
        typer.Option(
            "--target-coverage", help="Fraction of the area that counts as scanned, in (0, 1]."
        ),
    ] = 0.95,
    strategy: Annotated[
        Strategy,
        typer.Option(
            "--strategy",
            help="swarm: subregions visited together; regions: one region per drone; "
            "auto: whichever is predicted faster.",
        ),
    ] = Strategy.auto,
    split: Annotated[
        Split,
        typer.Option(
            "--split",
            help="How lanes are shared: time (equal finishing times), capability "
            "(area ∝ width·speed) or width (the paper's, ∝ width).",
        ),
    ] = Split.time,
    sidelap: Annotated[
        float | None,
        typer.Option(
            "--sidelap",
            help="Fraction of scan width shared by neighbouring lanes (default: the fleet's).",
        ),
    ] = None,
    subregions: Annotated[
        int | None,
        typer.Option(
            "--subregions",
            min=1,
            help="Subregions for the swarm strategy (default: one per vehicle).",
        ),
    ] = None,
    sweep_angle: Annotated[
        float | None,
        typer.Option(
            "--sweep-angle",
            metavar="DEG",
            help="Fix the lane direction, degrees counter-clockwise from east "
            "(default: optimised).",
        ),
    ] = None,
    seed: Annotated[int, typer.Option("--seed", help="Random seed (KMeans).")] = 0,
    workers: Annotated[
        int | None,
        typer.Option(
            "--workers",
            min=1,
            help="Planner processes for the lane-direction search; the plan is the same for "
            "any count (default: up to 2, where the platform can fork).",
        ),
    ] = None,
    as_json: Annotated[
        bool, typer.Option("--json", help="Print summary.json to stdout instead of the table.")
    ] = False,
) -> None:
    """Plan per-vehicle coverage missions for an area and a fleet, and write them to --out.

    Writes summary.json, plan.geojson, heatmap.png and per vehicle .plan and .waypoints files.
    """
    from mission.errors import MissionError

    try:
        plan, written = _plan_and_write(
            area_path=area,
            fleet_path=fleet,
            no_fly_path=no_fly,
            out_dir=out,
            target_coverage=target_coverage,
            strategy=str(strategy.value),
            split=str(split.value),
            sidelap=sidelap,
            subregions=subregions,
            sweep_angle_deg=sweep_angle,
            seed=seed,
            workers=_plan_workers() if workers is None else workers,
        )
    except (MissionError, _Failure) as exc:
        _fail(str(exc))

    if as_json:
        from fleetctl.export import summary_dict

        typer.echo(json.dumps(summary_dict(plan), indent=2, allow_nan=False, ensure_ascii=False))
    else:
        _print_plan(plan, out, len(written))


@mission_app.command("fly")
def mission_fly(
    ctx: typer.Context,
    area: Annotated[Path | None, typer.Option("--area", help=f"{_AREA_HELP} Required.")] = None,
    fleet: Annotated[Path | None, typer.Option("--fleet", help=f"{_FLEET_HELP} Required.")] = None,
    out: Annotated[Path | None, typer.Option("--out", help=f"{_OUT_HELP} Required.")] = None,
    no_fly: _NoFlyPath = None,
    sim: Annotated[
        bool,
        typer.Option(
            "--sim/--no-sim",
            help="Fly the bundled fakevehicle simulators instead of the fleet's connections.",
        ),
    ] = False,
    speedup: Annotated[
        float, typer.Option("--speedup", help="With --sim: simulated time per wall time.")
    ] = 1.0,
    target_coverage: Annotated[
        float,
        typer.Option("--target-coverage", help="Fraction of the area that counts as scanned."),
    ] = 0.95,
    as_json: Annotated[
        bool, typer.Option("--json", help="Write the live view as JSON lines on stdout.")
    ] = False,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the planner's clustering.")] = 0,
    if_arm_refused: Annotated[
        ArmRefusal,
        typer.Option(
            "--if-arm-refused",
            help="When vehicles refuse to arm: ask the operator (abort without a terminal), "
            "abort, or fly without them (re-planned).",
        ),
    ] = ArmRefusal.ask,
    geofence: Annotated[
        bool,
        typer.Option(
            "--geofence/--no-geofence",
            help="Upload and enable a fence around the area and routes, with the no-fly zones.",
        ),
    ] = True,
    sim_loss: Annotated[
        float,
        typer.Option("--sim-loss", help="With --sim: packet loss on every link, both ways (0..1)."),
    ] = 0.0,
    sim_link: Annotated[
        str | None,
        typer.Option(
            "--sim-link",
            help="With --sim: every link's radio, e.g. loss=0.3,latency=0.2,jitter=0.02,"
            "dup=0.05,reorder=0.05 (shares; seconds of wall time, each way).",
        ),
    ] = None,
    chemistry: Annotated[
        bool,
        typer.Option(
            "--chemistry/--no-chemistry",
            help="Correct vehicles in flight: separation in a layer, communication range.",
        ),
    ] = True,
    safety_radius: Annotated[
        float, typer.Option("--safety-radius", help="Chemistry: metres kept between vehicles.")
    ] = 20.0,
    comm_range: Annotated[
        float, typer.Option("--comm-range", help="Chemistry: link range, metres.")
    ] = 1500.0,
    replan: Annotated[
        bool,
        typer.Option(
            "--replan/--no-replan",
            help="Hand a lost or low-battery vehicle's remaining work to the others in flight.",
        ),
    ] = True,
    sim_fault: Annotated[
        list[str] | None,
        typer.Option(
            "--sim-fault",
            help="With --sim: VEHICLE:KIND@PROGRESS (repeatable), KIND crash, battery or "
            "linkcut=SECONDS, fired when the measured coverage reaches PROGRESS, e.g. "
            "uav3:crash@0.3.",
        ),
    ] = None,
    broker: Annotated[
        str | None,
        typer.Option(
            "--broker",
            help="MQTT broker (mqtt://HOST[:PORT] or mqtts://...): publish the mission there "
            "and take operator commands (see mission watch, mission cmd).",
        ),
    ] = None,
    bus_config: Annotated[
        Path | None,
        typer.Option("--bus-config", help="YAML: broker, username, password, ca_file, ..."),
    ] = None,
    mission_id: Annotated[
        str | None,
        typer.Option("--mission", help="Mission id on the bus (default: the --out folder's name)."),
    ] = None,
    resume: Annotated[
        Path | None,
        typer.Option(
            "--resume",
            help="Fly on the mission in DIR (its journal) after its orchestrator died: "
            "re-attach to the vehicles in the air and finish it. The area, fleet and options "
            "come from the journal (only --json and the bus options may be given).",
            metavar="DIR",
        ),
    ] = None,
) -> None:
    """Plan, preflight and fly the mission; report measured coverage and times.

    Ctrl-C at a terminal asks whether to keep flying, return all to launch or land all; a
    second Ctrl-C, SIGTERM, or SIGINT without a terminal returns every vehicle to launch."""
    journaled = None  # --resume: the journal as the killed orchestrator left it
    if resume is not None:
        given = [
            f"--{name.replace('_', '-')}"
            for name in ctx.params
            if name not in _RESUME_MAY_GIVE
            and getattr(ctx.get_parameter_source(name), "name", "") == "COMMANDLINE"
        ]
        if given:
            _fail(
                f"--resume takes the area, fleet, output directory and options from the "
                f"journal: drop {', '.join(given)}"
            )
        from fleetctl.journal import JournalError, read_journal
        from fleetctl.resume import ResumeError, check_resumable

        try:
            journaled = read_journal(resume)
            check_resumable(journaled, str(resume))
        except (JournalError, ResumeError) as exc:
            _fail(str(exc))
        out = resume
        try:
            flown = json.loads(journaled.inputs["options"])
            sim, speedup = bool(flown["sim"]), float(flown["speedup"])
            target_coverage, seed = float(flown["target_coverage"]), int(flown["seed"])
            geofence, chemistry = bool(flown["geofence"]), bool(flown["chemistry"])
            safety_radius, comm_range = (
                float(flown["safety_radius_m"]),
                float(flown["comm_range_m"]),
            )
            replan = bool(flown["replan"])
            fired = "\n".join(t for texts in journaled.events.values() for t in texts)
            from fleetctl.sim_faults import parse_sim_fault as fault_of

            sim_fault = [  # those that fired before the crash do not fire again
                f
                for f in flown.get("sim_faults", [])
                if f"sim fault {fault_of(f).label} " not in fired
            ]
        except (KeyError, ValueError, TypeError) as exc:  # a journal edited or damaged by hand
            _fail(f"{resume}: the journal's options are malformed ({exc!r}); cannot resume")
        mission_id = mission_id or flown.get("mission_id")
    else:
        missing = [
            n for n, v in (("--area", area), ("--fleet", fleet), ("--out", out)) if v is None
        ]
        if missing:
            _fail(f"missing {', '.join(missing)}: mission fly needs the area, the fleet and an "
                  "output directory (or --resume DIR)")  # fmt: skip
    assert out is not None
    if not (0.0 < target_coverage <= 1.0):
        _fail(f"--target-coverage {target_coverage}: must be in (0, 1]")
    if not (math.isfinite(speedup) and 0.0 < speedup <= 100.0):
        _fail(f"--speedup {speedup}: must be in (0, 100]")
    if speedup != 1.0 and not sim:
        _fail("--speedup needs --sim: real vehicles fly in real time")
    if not (math.isfinite(sim_loss) and 0.0 <= sim_loss < 1.0):
        _fail(f"--sim-loss {sim_loss}: must be in [0, 1)")
    if sim_loss and not sim:
        _fail("--sim-loss needs --sim: it sets the simulated links' packet loss")
    if sim_link is not None and not sim:
        _fail("--sim-link needs --sim: it sets the simulated links' radio")
    from fleetctl.sim_link import LinkSpecError, parse_sim_link

    try:
        link_settings = parse_sim_link(sim_link or "", loss=sim_loss)
    except LinkSpecError as exc:
        _fail(str(exc))
    from fleetctl.corrections import ChemistryConfig, ChemistryConfigError

    try:
        chem = ChemistryConfig(safety_radius_m=safety_radius, comm_range_m=comm_range)
    except ChemistryConfigError as exc:
        _fail(str(exc))
    if sim_fault and not sim:
        _fail("--sim-fault needs --sim: it scripts faults of the simulated vehicles")
    bus_settings = None
    if broker is not None or bus_config is not None:
        from fleetctl.bus import BusConfigError, check_name, load_bus_config

        try:
            bus_settings = load_bus_config(bus_config, broker=broker)
        except BusConfigError as exc:
            _fail(str(exc))
        try:
            mission_id = check_name(mission_id or out.resolve().name, "--mission")
        except ValueError as exc:
            _fail(f"{exc}; give --mission ID")
    elif mission_id is not None:
        _fail("--mission needs --broker or --bus-config: it names the mission on the bus")
    from fleetctl.sim_faults import SimFaultError, parse_sim_fault

    try:
        for text in sim_fault or []:
            parse_sim_fault(text)  # the form, before planning; the vehicle after
    except SimFaultError as exc:
        _fail(str(exc))
    from mission.errors import MissionError

    faults: list = []
    signing: dict[str, bytes | None] = {"key": None}

    fleet_path_text = str(fleet) if journaled is None else journaled.inputs.get("fleet_path", "")

    def check_before_planning(fleet: Fleet) -> None:
        """The faulted vehicles are in the fleet, its signing key is at hand and every
        vehicle's connection can be opened (before the planning: a typo fails at once)."""
        from fleetctl.link import LinkError, check_connection
        from fleetctl.signing import SigningError, fleet_key

        try:
            ids = [v.id for v in fleet.vehicles]
            faults[:] = [parse_sim_fault(t, ids) for t in sim_fault or []]
            signing["key"] = fleet_key(fleet)
        except (SimFaultError, SigningError) as exc:
            raise _Failure(str(exc)) from None
        if not sim:  # --sim gives every vehicle a connection of its own
            checked: set[str] = set()
            for vehicle in fleet.vehicles:
                if vehicle.connection in checked:
                    continue  # vehicles behind one router share it
                try:
                    check_connection(vehicle.connection)
                except LinkError as exc:
                    raise _Failure(f"{fleet_path_text}: vehicle {vehicle.id}: {exc}") from None
                checked.add(vehicle.connection)

    try:
        if journaled is None:
            assert area is not None and fleet is not None
            scan_area, fleet_spec, _ = load_scan_inputs(
                area, fleet, no_fly, out, check_before_planning
            )
        else:
            scan_area, fleet_spec = _journaled_scan_inputs(journaled, check_before_planning)
    except (MissionError, _Failure) as exc:
        _fail(str(exc))

    def plan_scan() -> Plan:
        if journaled is not None:  # made again as it was flown, then checked against it
            return _plan_again(scan_area, fleet_spec, journaled, target_coverage, seed)
        return _plan_scan(
            scan_area,
            fleet_spec,
            out,
            target_coverage=target_coverage,
            strategy="auto",
            split="time",
            sidelap=None,
            subregions=None,
            sweep_angle_deg=None,
            seed=seed,
            heatmap=False,  # the flown heatmap replaces it at the end
        )[0]

    import asyncio
    import signal

    from rich.console import Console

    from fleetctl.fly import EXIT_INTERRUPTED, boot_sim_fleet, discard_sim_fleet, fly_mission

    plan: Plan  # made in plan_and_fly(), while the simulators boot

    def emit(event: dict) -> None:
        typer.echo(json.dumps(event, default=str, allow_nan=False))

    in_flight_replanning = replan  # the flag (the name is taken by the function below)

    def replan(excluded: frozenset[str]) -> Plan:
        """The same area and options, flown by the fleet without ``excluded`` vehicles."""
        import dataclasses

        from fleetctl.export import write_plan_outputs
        from mission.plan import PlanOptions
        from mission.plan import plan as make_plan

        fleet_left = dataclasses.replace(
            plan.fleet, vehicles=tuple(v for v in plan.fleet.vehicles if v.id not in excluded)
        )
        options = PlanOptions(target_coverage=target_coverage, seed=seed)  # as planned above
        new_plan = make_plan(plan.area, fleet_left, options)
        write_plan_outputs(new_plan, out, heatmap=False)
        return new_plan

    from fleetctl.prompt import is_interactive

    console = Console(stderr=as_json, highlight=False)

    async def plan_and_fly() -> int | str:
        """The exit code, or the planning's one-line error. Simulators boot meanwhile; Ctrl-C
        or SIGTERM while planning stops them and flies nothing."""
        nonlocal plan
        booting = None
        if sim and journaled is None:  # a resumed mission flies on with the simulators it had
            booting = asyncio.create_task(
                boot_sim_fleet(fleet_spec, out, speedup, link_settings.flags(), signing["key"])
            )
        loop = asyncio.get_running_loop()
        planning = _in_daemon_thread(plan_scan)
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, planning.cancel)
        try:
            plan = await planning
        except (MissionError, _Failure) as exc:
            if booting is not None:
                await discard_sim_fleet(booting)
            return str(exc)
        except asyncio.CancelledError:
            if booting is not None:
                await discard_sim_fleet(booting)
            console.print("interrupted while planning: nothing was flown")
            return EXIT_INTERRUPTED
        except BaseException:
            if booting is not None:
                await discard_sim_fleet(booting)
            raise
        finally:
            for sig in (signal.SIGINT, signal.SIGTERM):
                loop.remove_signal_handler(sig)
        if bus_settings is None:
            return await flight(None, booting)
        from fleetctl.bus import MissionBus

        assert mission_id is not None
        console.print(f"bus: mission {mission_id} on {bus_settings.display()}")
        async with MissionBus(bus_settings, mission_id) as bus:
            return await flight(bus, booting)

    async def flight(bus: Any, booting: Any) -> int:
        return await fly_mission(
            plan,
            out,
            sim=sim,
            speedup=speedup,
            target_coverage=target_coverage,
            console=console,
            emit=emit if as_json else None,
            interactive=is_interactive(),
            if_arm_refused=if_arm_refused.value,
            replan=replan,
            geofence=geofence,
            sim_flags=link_settings.flags(),
            signing_key=signing["key"],
            chemistry=chem if chemistry else None,
            sim_faults=faults,
            replanning=in_flight_replanning,
            bus=bus,
            booting=booting,
            journal=journal,
            resume=journaled,
        )

    from fleetctl.journal import JOURNAL_NAME, Journal, JournalError

    try:
        if journaled is not None:  # it goes on writing the same journal
            journal = Journal(out / JOURNAL_NAME)
        else:
            journal = _open_journal(
            out,
            {"area": area, "fleet": fleet, "no_fly": no_fly},
            {
                "sim": sim, "speedup": speedup, "target_coverage": target_coverage,
                "seed": seed, "geofence": geofence, "chemistry": chemistry,
                "safety_radius_m": safety_radius, "comm_range_m": comm_range,
                "replan": in_flight_replanning, "sim_link": link_settings.flags(),
                "sim_faults": list(sim_fault or []), "mission_id": mission_id,
            },
            )  # fmt: skip
    except JournalError as exc:
        _fail(str(exc))
    try:
        code = asyncio.run(plan_and_fly())
    finally:
        journal.close()
    if isinstance(code, str):
        _fail(code)
    if journal.error is not None:
        print(f"warning: {journal.error}", file=sys.stderr)
    raise typer.Exit(code)


_RESUME_MAY_GIVE = {"resume", "as_json", "broker", "bus_config", "mission_id"}


def _journaled_scan_inputs(
    journaled: Any, check_fleet: Callable[[Fleet], None]
) -> tuple[Area, Fleet]:
    """The area and fleet of a journaled mission, from the texts it was made from (named by
    their original paths in errors)."""
    inputs = journaled.inputs
    return scan_inputs_from_texts(
        inputs["area_text"],
        inputs.get("area_path", "area"),
        inputs["fleet_text"],
        inputs.get("fleet_path", "fleet"),
        inputs.get("no_fly_text"),
        inputs.get("no_fly_path"),
        check_fleet,
    )[:2]


def _plan_again(
    scan_area: Area, fleet: Fleet, journaled: Any, target_coverage: float, seed: int
) -> Plan:
    """The plan a journaled mission flew, made again (as ``mission fly`` made it, without the
    vehicles it went on without), checked against the journal's first missions."""
    import dataclasses

    from fleetctl.resume import ResumeError, check_same_plan
    from mission.plan import PlanOptions
    from mission.plan import plan as make_plan

    excluded = {v for body in journaled.records_of("excluded") for v in body.get("vehicles", [])}
    if excluded:
        fleet = dataclasses.replace(
            fleet, vehicles=tuple(v for v in fleet.vehicles if v.id not in excluded)
        )
    options = PlanOptions(target_coverage=target_coverage, seed=seed)
    made = make_plan(scan_area, fleet, options)
    try:
        check_same_plan(made, journaled, "the journal")
    except ResumeError as exc:
        raise _Failure(str(exc)) from None
    return made


def _open_journal(out: Path, files: dict[str, Path | None], options: dict[str, Any]) -> Any:
    """A fresh mission journal in ``out`` (one left by an earlier flight there is replaced),
    with the texts of the input ``files`` and the ``options`` (``fleetctl.journal``)."""
    from fleetctl.journal import JOURNAL_NAME, Journal

    for suffix in ("", "-wal", "-shm"):
        (out / (JOURNAL_NAME + suffix)).unlink(missing_ok=True)
    journal = Journal(out / JOURNAL_NAME)
    inputs = {f"{name}_text": path.read_text() for name, path in files.items() if path is not None}
    inputs.update({f"{name}_path": str(path) for name, path in files.items() if path is not None})
    inputs["options"] = json.dumps(options)
    journal.inputs(inputs)
    return journal


class Optimizer(StrEnum):
    """Mirror of ``mission.optimize.OPTIMIZERS``."""

    ga = "ga"
    cmaes = "cmaes"


@mission_app.command("optimize")
def mission_optimize(
    area: _AreaPath,
    fleet: _FleetPath,
    out: _OutDir,
    no_fly: _NoFlyPath = None,
    generations: Annotated[int, typer.Option("--generations", help="Generations.")] = 48,
    population: Annotated[int, typer.Option("--population", help="Individuals.")] = 30,
    optimizer: Annotated[
        Optimizer, typer.Option("--optimizer", help="ga (the paper's) or cmaes.")
    ] = Optimizer.ga,
    seed: Annotated[int, typer.Option("--seed", help="Random seed.")] = 0,
    workers: Annotated[
        int | None, typer.Option("--workers", help="Worker processes (default: up to 2).")
    ] = None,
    patience: Annotated[
        int | None,
        typer.Option("--patience", help="Stop when the best is stable for this many generations."),
    ] = None,
) -> None:
    """Tune the fleet's recipe defaults (speed, scan width, chemistry) for an area by
    simulation; write the optimised fleet YAML, ga_progress.png and optimize.json to --out."""
    from fleetctl.optimize_cmd import print_summary, run_optimize
    from mission.errors import MissionError

    try:
        summary = run_optimize(
            area_path=area,
            fleet_path=fleet,
            no_fly_path=no_fly,
            out_dir=out,
            generations=generations,
            population=population,
            optimizer=str(optimizer.value),
            seed=seed,
            workers=workers,
            patience=patience,
        )
    except (MissionError, _Failure) as exc:
        _fail(str(exc))
    print_summary(summary)


# -------------------------------------------------------------------- mission watch and cmd

from fleetctl.watch_cmd import cmd_app, mission_watch  # noqa: E402 (light: typer only)

mission_app.command("watch")(mission_watch)
mission_app.add_typer(cmd_app, name="cmd")


# ------------------------------------------------------------------------------ fleet status


@fleet_app.command("status")
def fleet_status(
    fleet: _FleetPath,
    sim: Annotated[
        bool,
        typer.Option(
            "--sim/--no-sim",
            help="Start the bundled fakevehicle simulators instead of the fleet's connections.",
        ),
    ] = False,
    timeout: Annotated[
        float,
        typer.Option(
            "--timeout",
            metavar="S",
            help="Wall seconds to wait for heartbeats and telemetry (after --sim starts).",
        ),
    ] = 10.0,
    as_json: Annotated[
        bool, typer.Option("--json", help="Print one JSON object instead of the table.")
    ] = False,
) -> None:
    """Connect to every vehicle of the fleet and show its state and whether it is ready.

    Exit status 0 if every vehicle answered and is ready, 3 if some are not, 2 on bad input.
    """
    if not (math.isfinite(timeout) and 0.0 < timeout <= 600.0):
        _fail(f"--timeout {timeout}: must be in (0, 600] seconds")
    from fleetctl.signing import SigningError, fleet_key
    from mission.errors import MissionError
    from mission.recipes import parse_fleet

    try:
        parsed = parse_fleet(_read_text(fleet, "fleet"), str(fleet))
        key = fleet_key(parsed)
    except (MissionError, _Failure, SigningError) as exc:
        _fail(str(exc))

    import asyncio

    from fleetctl.link import LinkError
    from fleetctl.sim import SimError
    from fleetctl.status import (
        EXIT_NOT_READY,
        StatusInterrupted,
        collect_status,
        status_json,
        status_table,
    )

    try:
        rows = asyncio.run(collect_status(parsed, sim=sim, timeout_s=timeout, signing_key=key))
    except (LinkError, SimError) as exc:
        _fail(str(exc))
    except StatusInterrupted as exc:
        typer.echo(str(exc), err=True)
        raise typer.Exit(130) from None
    if as_json:
        typer.echo(json.dumps(status_json(rows, str(fleet), sim), allow_nan=False))
    else:
        from rich.console import Console

        title = f"fleet status: {fleet}" + (" (simulated)" if sim else "")
        console = Console(highlight=False)
        if not console.is_terminal:  # piped or logged: no terminal width to fit into
            console.width = max(console.width, 200)
        console.print(status_table(rows, title))
    raise typer.Exit(0 if all(r.ready for r in rows) else EXIT_NOT_READY)


@fleet_app.command("keys")
def fleet_keys(
    fleet: Annotated[
        Path, typer.Option("--fleet", help="Fleet YAML whose signing.key_file gets the key.")
    ],
    sim: Annotated[
        bool,
        typer.Option(
            "--sim/--no-sim",
            help="Install on bundled fakevehicle simulators started here (a rehearsal: they "
            "forget the key when they stop).",
        ),
    ] = False,
    timeout: Annotated[
        float,
        typer.Option("--timeout", metavar="S", help="Wall seconds to wait for heartbeats."),
    ] = 10.0,
) -> None:
    """Make the fleet's MAVLink 2 signing key (if its key file does not exist yet) and install
    it on every vehicle with SETUP_SIGNING, over the fleet's connections as they are now.

    Run it over a link you trust (a cable, a radio nobody else can reach): until a vehicle has
    the key, anyone on its link could install another. The key is never printed. Exit status 0
    if every vehicle signs with the key, 3 if some do not, 2 on bad input.
    """
    if not (math.isfinite(timeout) and 0.0 < timeout <= 600.0):
        _fail(f"--timeout {timeout}: must be in (0, 600] seconds")
    from fleetctl.signing import SigningError, fleet_key, fleet_key_path
    from mission.errors import MissionError
    from mission.recipes import parse_fleet

    try:
        parsed = parse_fleet(_read_text(fleet, "fleet"), str(fleet))
    except (MissionError, _Failure) as exc:
        _fail(str(exc))
    path = fleet_key_path(parsed)
    if path is None and parsed.signing_key_env is None:
        _fail(
            f"{fleet}: no signing: section to keep the key in; add "
            "`signing: {key_file: fleet.key}` to the fleet file"
        )
    from fleetctl.keys import install_keys, make_key_file

    made = False
    if path is not None:
        try:
            made = make_key_file(path)
        except OSError as exc:
            _fail(f"{fleet}: signing.key_file: cannot write {path} ({_os_reason(exc)})")
    try:
        key = fleet_key(parsed)
    except SigningError as exc:
        _fail(str(exc))
    assert key is not None
    if made:
        typer.echo(f"made a new signing key in {path} (owner-only; keep it safe)")

    import asyncio

    from fleetctl.link import LinkError
    from fleetctl.sim import SimError

    try:
        rows = asyncio.run(install_keys(parsed, key, sim=sim, timeout_s=timeout))
    except (LinkError, SimError) as exc:
        _fail(str(exc))
    except KeyboardInterrupt:
        typer.echo("interrupted: some vehicles may not have the key", err=True)
        raise typer.Exit(130) from None
    for row in rows:
        sysid = "-" if row.sysid is None else str(row.sysid)
        typer.echo(f"{row.vehicle_id:<12} sysid {sysid:>3}  {row.connection}  {row.result}")
    done = sum(r.ok for r in rows)
    typer.echo(f"{done}/{len(rows)} vehicles sign with the fleet's key")
    raise typer.Exit(0 if done == len(rows) else 3)


def load_scan_inputs(
    area_path: Path,
    fleet_path: Path,
    no_fly_path: Path | None,
    out_dir: Path,
    check_fleet: Callable[[Fleet], None] | None = None,
) -> tuple[Area, Fleet, str]:
    """The scan area (local frame around the fleet's home), the fleet and its YAML text, read
    and validated for a command writing into ``out_dir``; ``check_fleet`` adds the command's
    own fleet check before the area is built. Raises MissionError or _Failure (one line)."""
    area_text = _read_text(area_path, "area")
    fleet_text = _read_text(fleet_path, "fleet")
    no_fly_text = _read_text(no_fly_path, "no-fly zone") if no_fly_path is not None else None
    if out_dir.exists() and not out_dir.is_dir():
        raise _Failure(f"{out_dir}: the output path exists and is not a directory; give --out DIR")
    return scan_inputs_from_texts(
        area_text,
        str(area_path),
        fleet_text,
        str(fleet_path),
        no_fly_text,
        str(no_fly_path) if no_fly_path is not None else None,
        check_fleet,
    )


def scan_inputs_from_texts(
    area_text: str,
    area_source: str,
    fleet_text: str,
    fleet_source: str,
    no_fly_text: str | None,
    no_fly_source: str | None,
    check_fleet: Callable[[Fleet], None] | None = None,
) -> tuple[Area, Fleet, str]:
    """``load_scan_inputs`` from the files' texts (``*_source``: their names in errors)."""
    from mission.area import build_area, check_coverable, parse_geojson_polygons
    from mission.recipes import parse_fleet

    fleet = parse_fleet(fleet_text, fleet_source)
    if check_fleet is not None:
        check_fleet(fleet)
    area_lonlat = parse_geojson_polygons(area_text, area_source, role="area")
    no_fly_lonlat = None
    if no_fly_text is not None:
        no_fly_lonlat = parse_geojson_polygons(
            no_fly_text, no_fly_source or "no-fly zones", role="no-fly zone"
        )
    scan_area = build_area(
        area_lonlat,
        no_fly_lonlat,
        source=area_source,
        reference_lonlat=fleet.home_lonlat,
        no_fly_source=no_fly_source,
    )
    check_coverable(scan_area, fleet)
    return scan_area, fleet, fleet_text


def _plan_and_write(
    *,
    area_path: Path,
    fleet_path: Path,
    no_fly_path: Path | None,
    out_dir: Path,
    check_fleet: Callable[[Fleet], None] | None = None,
    **options: Any,
) -> tuple[Plan, list[Path]]:
    """Read, validate, plan and write; raises MissionError or _Failure (one line).
    ``check_fleet``: the command's own fleet check, before the planning; ``options``: those
    of ``_plan_scan``."""
    scan_area, fleet, _ = load_scan_inputs(area_path, fleet_path, no_fly_path, out_dir, check_fleet)
    return _plan_scan(scan_area, fleet, out_dir, **options)


def _plan_workers() -> int:
    """``mission plan``'s default planner processes: up to 2 (this project's machines have
    two cores; the search gains little from more), 1 where processes cannot be forked."""
    import multiprocessing
    import os

    if "fork" not in multiprocessing.get_all_start_methods():
        return 1
    return max(1, min(2, os.cpu_count() or 1))


def _in_daemon_thread(fn: Callable[[], Any]) -> asyncio.Future[Any]:
    """``fn()`` in a daemon thread; its result or exception in the returned future of the
    running loop. Unlike ``asyncio.to_thread`` the process need not wait for it to exit: a
    plan given up (Ctrl-C) is not finished first."""
    import asyncio
    import threading

    loop = asyncio.get_running_loop()
    future: asyncio.Future[Any] = loop.create_future()

    def settle(result: Any, error: BaseException | None) -> None:
        if future.done():  # cancelled meanwhile
            return
        if error is not None:
            future.set_exception(error)
        else:
            future.set_result(result)

    def run() -> None:
        try:
            result = fn()
        except BaseException as exc:  # handed to the waiting task
            loop.call_soon_threadsafe(settle, None, exc)
        else:
            loop.call_soon_threadsafe(settle, result, None)

    threading.Thread(target=run, name="planner", daemon=True).start()
    return future


def _plan_scan(
    scan_area: Area,
    fleet: Fleet,
    out_dir: Path,
    *,
    target_coverage: float,
    strategy: str,
    split: str,
    sidelap: float | None,
    subregions: int | None,
    sweep_angle_deg: float | None,
    seed: int,
    heatmap: bool = True,
    workers: int = 1,
) -> tuple[Plan, list[Path]]:
    """Plan ``scan_area`` with ``fleet`` and write the outputs into ``out_dir``; raises
    MissionError or _Failure (one line). ``workers``: forked planner processes
    (``PlanOptions.workers``); only from a process with no other threads (``mission fly``
    plans beside its event loop, so with one)."""
    from mission.plan import PlanOptions
    from mission.plan import plan as make_plan

    options = PlanOptions(
        target_coverage=target_coverage,
        strategy=strategy,
        split=split,
        sidelap=sidelap,
        subregions=subregions,
        sweep_angle_deg=sweep_angle_deg,
        seed=seed,
        workers=workers,
    )
    result = make_plan(scan_area, fleet, options)

    from fleetctl.export import write_plan_outputs

    try:
        written = write_plan_outputs(result, out_dir, heatmap=heatmap)
    except OSError as exc:
        where = exc.filename or out_dir
        raise _Failure(f"{where}: cannot write the plan outputs: {_os_reason(exc)}") from None
    return result, written


def main() -> None:
    """Console-script entry point (``fleetctl``, ``python -m fleetctl``)."""
    app(prog_name="fleetctl")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
