"""``fakevehicle`` command line: simulate N MAVLink 2 vehicles in one process.

Examples::

    fakevehicle --count 5 --connect udp://127.0.0.1:14540          # like PX4 multi-instance SITL
    fakevehicle --count 3 --autopilot ardupilot --listen udp://0.0.0.0:14550
    fakevehicle --count 5 --speedup 20 --truth-log truth.csv --control udp://127.0.0.1:14600
    fakevehicle --count 2 --signing-store keys.txt    # keys installed by SETUP_SIGNING persist

Bad flags give one ``fakevehicle: error: ...`` line and exit code 2.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import signal
import sys

from fakevehicle.config import ConfigError, load_physics
from fakevehicle.faults import parse_scheduled
from fakevehicle.link import UdpUrl
from fakevehicle.services.signing import KeyStore
from fakevehicle.signing import load_key, load_key_env
from fakevehicle.sim import SimOptions, Simulation, sysid_of


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2
        raise SystemExit(_fail(message))


def _fail(message: str) -> int:
    print(f"fakevehicle: error: {message}", file=sys.stderr)
    return 2


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="fakevehicle", description="SITL-free MAVLink 2 vehicle simulator")
    p.add_argument("--count", type=int, default=1, help="number of vehicles (system ids 1..N)")
    p.add_argument("--first-sysid", type=int, default=1, help="system id of vehicle 0")
    p.add_argument("--connect", help="udp://HOST:PORT: vehicle i sends to PORT+i (default 14540)")
    p.add_argument("--listen", help="udp://ADDR:PORT: vehicle i listens on PORT+i")
    p.add_argument("--same-port", action="store_true", help="all vehicles on PORT (router style)")
    p.add_argument("--autopilot", choices=("px4", "ardupilot"), default="px4")
    p.add_argument("--home", default="47.397742,8.545594,488.0", help="LAT,LON,ALT of vehicle 0")
    p.add_argument("--speedup", type=float, default=1.0, help="simulated time per wall time")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--config", help="vehicles.yaml with per-vehicle physics")
    p.add_argument("--truth-log", help="ground-truth log path (.csv, or .jsonl)")
    p.add_argument("--truth-rate", type=float, default=10.0, help="truth rows per simulated s")
    p.add_argument("--control", help="udp://127.0.0.1:PORT for run-time fault injection")
    p.add_argument("--loss", type=float, default=0.0, help="packet loss rate 0..1, both ways")
    p.add_argument("--latency-ms", type=float, default=0.0)
    p.add_argument("--jitter-ms", type=float, default=0.0)
    p.add_argument("--duplicate", type=float, default=0.0, help="duplication rate 0..1")
    p.add_argument("--reorder", type=float, default=0.0, help="reordering rate 0..1")
    p.add_argument("--cut", action="append", default=[], help="SYSID@T+SECONDS link cut")
    p.add_argument("--crash", action="append", default=[], help="SYSID@T: vehicle falls at T")
    p.add_argument("--battery-fail", action="append", default=[], help="SYSID@T: battery fails")
    p.add_argument(
        "--safety-on",
        action="append",
        default=[],
        help="SYSID@T: safety switch engaged from T (arming refused)",
    )
    p.add_argument("--wind", default="0@0", help="SPEED@FROM_DEG, e.g. 5@270 (5 m/s from west)")
    p.add_argument("--gust", type=float, default=0.0, help="gust standard deviation, m/s")
    p.add_argument("--gps-noise", type=float, default=0.0, help="GPS error std deviation, m")
    p.add_argument("--boot-s", type=float, default=1.0, help="simulated s until ready")
    p.add_argument("--gps-lock-s", type=float, default=3.0, help="simulated s until GPS fix")
    p.add_argument(
        "--stream-rate",
        type=float,
        default=0.0,
        help="ArduPilot: start every stream group at this rate (as with SRn_* params set)",
    )
    p.add_argument(
        "--quiet-until-gcs",
        action="store_true",
        help="send only HEARTBEATs until a ground station is heard, then the streams (as PX4 "
        "does on a UDP link before it knows its partner)",
    )
    p.add_argument("--duration", type=float, help="stop after this many simulated seconds")
    p.add_argument(
        "--signing-key",
        metavar="FILE",
        help="MAVLink 2 signing with the 32-byte key in FILE (raw or 64 hex digits): every "
        "vehicle signs what it sends and drops unsigned, wrongly signed, replayed and MAVLink 1 "
        "traffic",
    )
    p.add_argument(
        "--signing-key-env",
        metavar="NAME",
        help="as --signing-key, the key (64 hex digits) from environment variable NAME",
    )
    p.add_argument(
        "--signing-store",
        metavar="FILE",
        help="keep keys installed over MAVLink (SETUP_SIGNING) in FILE, as an autopilot keeps "
        "them in its storage: read at start (a vehicle with a stored key signs), written when "
        "a key is installed or removed",
    )
    p.add_argument(
        "--exit-with",
        type=int,
        metavar="PID",
        help="stop once process PID is gone (the orchestrator that started the simulator)",
    )
    p.add_argument(
        "--idle-exit",
        type=float,
        default=None,
        metavar="S",
        help="with --exit-with: once PID is gone, fly on (the missions are on board) and stop "
        "when every vehicle is disarmed on the ground and no ground station has been heard for "
        "S wall seconds (an orchestrator resumed meanwhile keeps the simulator going)",
    )
    return p


def _home(text: str) -> tuple[float, float, float]:
    try:
        lat, lon, alt = (float(x) for x in text.split(","))
    except ValueError:
        raise ValueError(
            f"--home {text!r}: expected LAT,LON,ALT, e.g. 47.397742,8.545594,488"
        ) from None
    if not (-90 <= lat <= 90 and -180 <= lon <= 180 and math.isfinite(alt)):
        raise ValueError(f"--home {text!r}: latitude must be in -90..90 and longitude in -180..180")
    return lat, lon, alt


def _wind(text: str) -> tuple[float, float, float]:
    try:
        speed, from_deg = (float(x) for x in text.split("@"))
    except ValueError:
        raise ValueError(f"--wind {text!r}: expected SPEED@FROM_DEG, e.g. 5@270") from None
    if not 0 <= speed <= 40:
        raise ValueError(f"--wind {text!r}: speed must be 0..40 m/s")
    to = math.radians(from_deg + 180.0)
    return speed * math.cos(to), speed * math.sin(to), 0.0


def _signing_key(args: argparse.Namespace) -> bytes | None:
    if args.signing_key and args.signing_key_env:
        raise ValueError("give either --signing-key or --signing-key-env, not both")
    if args.signing_key_env:
        return load_key_env(args.signing_key_env)
    return load_key(args.signing_key) if args.signing_key else None


def _signing_store(path: str | None) -> str | None:
    if path is not None:
        KeyStore(path).load()  # a malformed store is an error now, not after start-up
    return path


def options_from_args(args: argparse.Namespace) -> SimOptions:
    """Validate the flags into ``SimOptions``; ValueError/ConfigError with one line."""
    if not 1 <= args.count <= 2000:
        raise ValueError(f"--count {args.count}: must be 1..2000")
    if not 1 <= args.first_sysid <= 250:
        raise ValueError(f"--first-sysid {args.first_sysid}: must be 1..250")
    if args.same_port and args.first_sysid + args.count - 1 > 250:
        raise ValueError(
            "--same-port: system ids must stay within 1..250 (MAVLink ids are 8 bit); "
            "use one port per vehicle for bigger swarms"
        )
    if args.connect and args.listen:
        raise ValueError("give either --connect or --listen, not both")
    if not (args.speedup > 0 and args.speedup <= 1000):
        raise ValueError(f"--speedup {args.speedup}: must be in (0, 1000]")
    for name in ("loss", "duplicate", "reorder"):
        value = getattr(args, name)
        if not 0 <= value <= 1:
            raise ValueError(f"--{name} {value}: must be a rate in 0..1")
    for name in ("latency_ms", "jitter_ms", "gust", "gps_noise", "boot_s", "gps_lock_s"):
        value = getattr(args, name)
        if not (math.isfinite(value) and value >= 0):
            raise ValueError(f"--{name.replace('_', '-')} {value}: must be >= 0")
    if not args.truth_rate > 0:
        raise ValueError("--truth-rate must be > 0")
    connect = UdpUrl.parse(args.connect, "--connect") if args.connect else None
    listen = UdpUrl.parse(args.listen, "--listen") if args.listen else None
    if connect is None and listen is None:
        connect = UdpUrl("127.0.0.1", 14540)
    base = (connect or listen).port  # type: ignore[union-attr]
    if not args.same_port and base + args.count - 1 > 65535:
        raise ValueError("the ports PORT..PORT+count-1 must stay below 65536")
    scheduled = [parse_scheduled("crash", s) for s in args.crash]
    scheduled += [parse_scheduled("battery_fail", s) for s in args.battery_fail]
    scheduled += [parse_scheduled("safety_on", s) for s in args.safety_on]
    scheduled += [parse_scheduled("cut", s, with_duration=True) for s in args.cut]
    valid = {sysid_of(args.first_sysid, i) for i in range(args.count)}
    for fault in scheduled:
        if fault.sysid not in valid:
            raise ValueError(f"--{fault.op.replace('_', '-')}: no vehicle with sysid {fault.sysid}")
    physics = load_physics(args.config, args.count)
    return SimOptions(
        count=args.count,
        autopilot=args.autopilot,
        connect=connect,
        listen=listen,
        same_port=args.same_port,
        home=_home(args.home),
        speedup=args.speedup,
        seed=args.seed,
        physics=physics,
        first_sysid=args.first_sysid,
        truth_log=args.truth_log,
        truth_rate_hz=args.truth_rate,
        control=UdpUrl.parse(args.control, "--control") if args.control else None,
        link={
            "loss": args.loss,
            "latency_s": args.latency_ms / 1000.0,
            "jitter_s": args.jitter_ms / 1000.0,
            "duplicate": args.duplicate,
            "reorder": args.reorder,
        },
        scheduled=scheduled,
        wind_ned=_wind(args.wind),
        gust_mps=args.gust,
        gps_noise_m=args.gps_noise,
        boot_s=args.boot_s,
        gps_lock_s=args.gps_lock_s,
        stream_rate_hz=args.stream_rate,
        quiet_until_gcs=args.quiet_until_gcs,
        duration_s=args.duration,
        exit_with_pid=args.exit_with,
        idle_exit_s=args.idle_exit,
        signing_key=_signing_key(args),
        signing_store=_signing_store(args.signing_store),
    )


async def _main(options: SimOptions) -> int:
    sim = Simulation(options)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    try:
        try:
            lines = await sim.start()
        except OSError as exc:
            sim.close()
            return _fail(f"cannot open a UDP socket ({exc.strerror or exc})")
        for line in lines:
            print(line, flush=True)
        await sim.run(stop)
    finally:
        sim.close()
    print(f"fakevehicle: stopped after {sim.t:.1f} simulated s", flush=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        options = options_from_args(args)
    except (ValueError, ConfigError) as exc:
        return _fail(str(exc))
    try:
        return asyncio.run(_main(options))
    except OSError as exc:
        return _fail(f"cannot write the truth log ({exc.strerror or exc})")


if __name__ == "__main__":
    raise SystemExit(main())
