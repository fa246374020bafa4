"""Session-wide test settings.

pymavlink's ``mavutil`` picks its global dialect (MAVLink 1 or 2) from ``MAVLINK20`` when it
first loads one. Several tests use mavutil (the fakevehicle GCS helper, the QGC WPL parser), so
the variable is fixed here, before any test module imports pymavlink, instead of by whichever
test happens to run first.
"""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"


# ------------------------------------------------------------------ bytecode for subprocesses
def pytest_sessionstart(session) -> None:  # type: ignore[no-untyped-def]
    """Compile the project's packages once, before the workers start: the suite starts some
    hundreds of fleetctl and fakevehicle processes, and where PYTHONDONTWRITEBYTECODE is set
    (CI's container sets it) each would compile the sources it imports again (about 0.3 s of
    CPU each). compileall writes the ``__pycache__`` files regardless of that setting."""
    if hasattr(session.config, "workerinput"):  # an xdist worker: the controller did it
        return
    import compileall
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    for package in ("fleetctl", "mission", "fakevehicle"):
        compileall.compile_dir(root / package, quiet=1)


# ------------------------------------------------------------------ parallel workers (xdist)
# Each test file runs on one worker (its module fixtures, such as the capture replay or the
# shared hypothesis plans, are built once). The files whose tests fly whole fleets share a
# chain: its files run one after the other on one worker, never two at once. On this 2-core
# machine two whole-fleet flights at 20x side by side left the simulators seconds behind, and
# the flights' waits failed for the machine's sake. There are two chains: the heaviest (whole
# fleets at 20x, the fuzzer's 200 000 datagrams, the GA) and the lighter flights (one to three
# vehicles, or slow radios: mostly waiting). Most other tests wait on simulated time too (with
# two workers a whole suite kept the two cores about half busy), so a third worker runs the
# rest beside the chains, and the chain workers share it once their chains are done. The two
# chains start together (about 350 and 340 s of tests here), and with the others the three
# workers end within half a minute of each other (about 470 s in all).
CHAINS = {
    "heavy": frozenset(
        {
            "test_fly_bus.py",
            "test_fly_cli.py",
            "test_fly_operator.py",
            "test_optimize_cli.py",
        }
    ),
    "flights": frozenset(
        {
            "test_fly_lossy.py",
            "test_fly_link_cuts.py",
            "test_fly_resume.py",
            "test_fly_fuzzed.py",
            "test_fly_chemistry.py",  # two vehicles
            "test_sim_faults.py",  # three vehicles over the small area
        }
    ),
}
CHAIN_ORDER = ("heavy", "flights")


# single tests that load the machine as hard (the fuzzer's flight, a simulator overloaded on
# purpose), or that measure the simulator's pace against the wall clock (next to a fleet flight
# the simulator is starved and its clock falls behind): they run in the heavy chain
HEAVY_TESTS = frozenset(
    {
        "test_time_follows_speedup",
        "test_fuzz_then_fly",
        "test_overloaded_the_clock_slips_and_commands_are_answered_at_once",
    }
)


# xdist hands each worker two groups to start with: a worker that takes a chain gets one of
# these short files as its second (not a long one that would wait for the whole chain)
SHORT_FILES = ("test_geo.py", "test_geofence.py", "test_recipes.py")


# the other files that take longest (10 to 40 s each in a local run), longest first
LONG_FILES = (
    "test_protocol.py",
    "test_plan_properties.py",
    "test_faults_cli.py",
    "test_ardupilot_capture.py",
    "test_cli.py",
    "test_mavsdk_interop.py",
    "test_fleet_keys.py",
    "test_vehicle_link.py",
    "test_runner.py",
    "test_preflight.py",
    "test_client_mission.py",
    "test_mission_swap.py",
    "test_robustness.py",
    "test_signing.py",
)


def _group(item) -> str:  # type: ignore[no-untyped-def]
    if item.originalname in HEAVY_TESTS:
        return "heavy"
    for chain, files in CHAINS.items():
        if item.path.name in files:
            return chain
    return str(item.path)


def _workers(config) -> int:  # type: ignore[no-untyped-def]
    """How many xdist workers run the suite. The items are ordered in each worker's own
    collection, where xdist has set ``numprocesses`` to None: the count comes from its
    ``workerinput`` there (reading the option alone ordered every run for one worker, so the
    second chain started only once most other files were done)."""
    workerinput = getattr(config, "workerinput", None)
    if workerinput is not None:
        return max(int(workerinput.get("workercount", 1)), 1)
    n = getattr(config.option, "numprocesses", None)
    return n if isinstance(n, int) and n > 0 else 1


def group_order(groups: list[tuple[str, str]], workers: int) -> list[str]:
    """The groups (name, file name) in the order xdist should hand them out to ``workers``
    workers: it gives each worker one group, then each a second, then the rest as they free
    up. So the chains come first (one per worker), long files for the other workers; then a
    short file as each chain worker's second and long ones for the others; then the rest,
    longest first."""
    names = list(dict.fromkeys(g for g, _ in groups))
    file_of = dict(groups)
    chains = [c for c in CHAIN_ORDER if c in names][:workers]
    rest = [g for g in names if g not in chains]
    shorts = [g for g in rest if file_of[g] in SHORT_FILES]
    longs = sorted(
        (g for g in rest if file_of[g] in LONG_FILES), key=lambda g: LONG_FILES.index(file_of[g])
    )
    others = [g for g in rest if g not in shorts and g not in longs]
    longs += others
    order = list(chains)
    order += [longs.pop(0) for _ in range(workers - len(chains)) if longs]
    for k in range(workers):
        pool = shorts if k < len(chains) else longs
        if pool:
            order.append(pool.pop(0))
    order += longs + shorts
    return order + [g for g in names if g not in order]


def pytest_collection_modifyitems(config, items) -> None:  # type: ignore[no-untyped-def]
    import pytest

    groups = [(_group(item), item.path.name) for item in items]
    for item, (group, _) in zip(items, groups, strict=True):
        item.add_marker(pytest.mark.xdist_group(group))
    # xdist, with --no-loadscope-reorder in pyproject.toml, hands the groups out in the order
    # their first tests come; its default (most tests first) left a one-test flight, a group
    # of its own, to run alone at the end.
    rank = {g: k for k, g in enumerate(group_order(groups, _workers(config)))}
    keyed = {item.nodeid: rank[group] for item, (group, _) in zip(items, groups, strict=True)}
    items.sort(key=lambda item: keyed[item.nodeid])
