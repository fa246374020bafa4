"""Session-wide test settings.

pymavlink's ``mavutil`` picks its global dialect (MAVLink 1 or 2) from ``MAVLINK20`` when it
first loads one. Several tests use mavutil (the fakevehicle GCS helper, the QGC WPL parser), so
the variable is fixed here, before any test module imports pymavlink, instead of by whichever
test happens to run first.
"""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"


# ------------------------------------------------------------------ parallel workers (xdist)
# Each test file runs on one worker (its module fixtures, such as the capture replay or the
# shared hypothesis plans, are built once), and the files whose tests load the machine hardest
# (whole fleets flown at 20x, the fuzzer's 200 000 datagrams, the GA) share one group: they run
# one after the other, never two at once. On this 2-core machine two fleet flights side by side
# leave the simulators seconds behind, and the flights' waits fail for the machine's sake.
HEAVY_FILES = frozenset(
    {
        "test_fly_cli.py",
        "test_fly_operator.py",
        "test_fly_chemistry.py",
        "test_sim_faults.py",
        "test_robustness.py",
        "test_optimize_cli.py",
    }
)


# single tests that measure the simulator's pace against the wall clock: next to a fleet flight
# the simulator is starved and its clock falls behind, so they run in the heavy group too
HEAVY_TESTS = frozenset({"test_time_follows_speedup"})


def pytest_collection_modifyitems(config, items) -> None:  # type: ignore[no-untyped-def]
    import pytest

    for item in items:
        heavy = item.path.name in HEAVY_FILES or item.originalname in HEAVY_TESTS
        item.add_marker(pytest.mark.xdist_group("heavy" if heavy else str(item.path)))
