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
# shared hypothesis plans, are built once), and the files whose tests load the machine hardest
# (whole fleets flown at 20x, the fuzzer's 200 000 datagrams, the GA) share one group: they run
# one after the other, never two at once. On this 2-core machine two fleet flights side by side
# leave the simulators seconds behind, and the flights' waits fail for the machine's sake.
# Two workers: the heavy chain on one, the rest on the other. (Three were tried again: 540 s
# instead of 650 in the tree, but 665 s in a clean clone, every flight slower, and a pentagon
# vehicle's correction, its setpoints late, ended in a fence breach.)
HEAVY_FILES = frozenset(
    {
        "test_fly_bus.py",
        "test_fly_cli.py",
        "test_fly_operator.py",
        "test_fly_chemistry.py",
        "test_sim_faults.py",
        "test_optimize_cli.py",
    }
)


# xdist hands each worker two groups to start with: the worker that takes the heavy chain gets
# this short file as its second (not a long one that would wait for the whole chain)
SHORT_SECOND_FILE = "test_geo.py"


# the other files that take longest (20 to 90 s each in a local run), longest first
LONG_FILES = (
    "test_fly_lossy.py",
    "test_fly_link_cuts.py",
    "test_fly_resume.py",
    "test_fly_fuzzed.py",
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
)


# single tests that load the machine as hard (the fuzzer's flight, a simulator overloaded on
# purpose), or that measure the simulator's pace against the wall clock (next to a fleet flight
# the simulator is starved and its clock falls behind): they run in the heavy group too
HEAVY_TESTS = frozenset(
    {
        "test_time_follows_speedup",
        "test_fuzz_then_fly",
        "test_overloaded_the_clock_slips_and_commands_are_answered_at_once",
    }
)


def pytest_collection_modifyitems(config, items) -> None:  # type: ignore[no-untyped-def]
    import pytest

    rank = {}
    for item in items:
        heavy = item.path.name in HEAVY_FILES or item.originalname in HEAVY_TESTS
        item.add_marker(pytest.mark.xdist_group("heavy" if heavy else str(item.path)))
        if heavy:
            rank[item.nodeid] = -2
        elif item.path.name == SHORT_SECOND_FILE:
            rank[item.nodeid] = -1
        elif item.path.name in LONG_FILES:
            rank[item.nodeid] = LONG_FILES.index(item.path.name)
        else:
            rank[item.nodeid] = len(LONG_FILES)
    # The heavy chain first, on one worker; the rest on the other, which both share once the
    # chain is done, the longest files first (a short tail).
    # xdist, with --no-loadscope-reorder in pyproject.toml, hands the groups out in this order;
    # its default (most tests first) left the one-test bus flight, then a group of its own, to
    # run alone at the end; run beside the chain instead, it starved the ArduPilot pentagon
    # flight (an arming command unanswered four times), so it is in the chain now.
    items.sort(key=lambda item: rank[item.nodeid])
