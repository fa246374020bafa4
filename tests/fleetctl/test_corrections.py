"""The pure part of chemistry in flight: conflict prediction, priority, straying, velocities."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.geometry import Polygon, box

from fleetctl.corrections import (
    ChemistryConfig,
    ChemistryConfigError,
    FenceLimits,
    choose_velocity,
    closest_approach,
    fence_filter,
    path_velocity,
    planned_stray_time,
    priority_over,
    straying,
)


def test_closest_approach_head_on_and_clipped_to_the_horizon() -> None:
    pos = np.array([[0.0, 0.0, 30.0], [100.0, 0.0, 31.0]])
    vel = np.array([[5.0, 0.0, 0.0], [-5.0, 0.0, 0.0]])
    d_now, t, d_cpa, dz = closest_approach(pos, vel, pos, vel, horizon_s=30.0)
    assert d_now[0, 1] == pytest.approx(100.0)
    assert t[0, 1] == pytest.approx(10.0) and d_cpa[0, 1] == pytest.approx(0.0)
    assert dz[0, 1] == pytest.approx(-1.0)
    _, t, d_cpa, _ = closest_approach(pos, vel, pos, vel, horizon_s=4.0)
    assert t[0, 1] == pytest.approx(4.0) and d_cpa[0, 1] == pytest.approx(60.0)
    # perpendicular: A east along y=0, B north along x=50 arriving 20 m late
    pos = np.array([[-50.0, 0.0, 0.0], [50.0, -120.0, 0.0]])
    vel = np.array([[10.0, 0.0, 0.0], [0.0, 10.0, 0.0]])
    _, t, d_cpa, _ = closest_approach(pos, vel, pos, vel, horizon_s=60.0)
    # relative position (-100, 120) + (10, -10) t: closest at t = 11 s, |(10, 10)| = 14.14 m
    assert t[0, 1] == pytest.approx(11.0) and d_cpa[0, 1] == pytest.approx(np.hypot(10, 10))


def test_priority_scanning_then_fleet_order_and_the_uncorrectable_never_yield() -> None:
    scanning = np.array([False, True, False])
    order = np.arange(3)
    correctable = np.array([True, True, False])
    prio = priority_over(scanning, order, correctable)
    assert prio[1, 0] and not prio[0, 1]  # scanning beats transit
    assert prio[2, 0] and prio[2, 1]  # taking off / returning: the others give way
    assert not prio.diagonal().any()
    prio = priority_over(np.zeros(3, bool), order, np.ones(3, bool))
    assert prio[0, 1] and prio[1, 2] and not prio[2, 0]


def test_straying_follows_relays_to_the_ground_station() -> None:
    home = np.array([0.0, 0.0])
    pos = np.array([[900.0, 0, 40], [1800.0, 0, 40], [5000.0, 0, 40], [0.0, 500, 40]])
    airborne = np.array([True, True, True, True])
    stray, target = straying(pos, airborne, home, comm_range_m=1000.0)
    # 1 reaches home through 0; 2 is 3200 m from 1, the nearest node in reach
    assert stray.tolist() == [False, False, True, False]
    assert target[2].tolist() == [1800.0, 0.0]
    stray, _ = straying(pos, np.array([True, False, True, True]), home, 1000.0)
    assert stray.tolist() == [False, False, True, False]  # 1 on the ground is not straying


def test_a_plan_that_leaves_the_range_is_found_with_its_time() -> None:
    home = np.array([0.0, 0.0])
    # vehicle 0 hovers near home, vehicle 1 flies east at 10 m/s for 100 s
    routes = [
        (np.array([[0.0, 0.0], [0.0, 10.0]]), np.array([0.0]), np.array([100.0])),
        (np.array([[0.0, 0.0], [1000.0, 0.0]]), np.array([0.0]), np.array([100.0])),
    ]
    altitudes = np.array([40.0, 43.0])
    assert planned_stray_time(routes, altitudes, home, 2000.0) is None
    at = planned_stray_time(routes, altitudes, home, 600.0, step_s=1.0)
    assert at is not None and 59.0 <= at <= 61.0  # 600 m out (3D, 43 m up) after about 60 s


def test_path_velocity_goes_back_to_where_it_left_the_leg() -> None:
    a, b = np.array([0.0, 0.0]), np.array([100.0, 0.0])
    v, s_exit, on = path_velocity(np.array([40.0, 0.5]), a, b, 30.0, 10.0, tol=3.0)
    assert on and s_exit == pytest.approx(40.0) and v[0] > 9.0
    v, s_exit, on = path_velocity(np.array([60.0, 20.0]), a, b, 40.0, 10.0, tol=3.0)
    assert not on and s_exit == 40.0
    direction = np.array([40.0, 0.0]) - np.array([60.0, 20.0])
    assert np.allclose(v / np.linalg.norm(v), direction / np.linalg.norm(direction))


def test_path_velocity_stops_at_the_end_of_the_leg() -> None:
    """Past the leg's end lies what the mission flies next (or, after the last leg, home at
    the fence's edge): the correction brakes for the end and comes back to it if past."""
    a, b = np.array([0.0, 0.0]), np.array([100.0, 0.0])
    speeds = [path_velocity(np.array([x, 0.0]), a, b, 0.0, 10.0, tol=3.0)[0][0] for x in
              (50.0, 90.0, 98.0, 100.0, 104.0)]  # fmt: skip
    assert speeds[0] == pytest.approx(10.0) and speeds[1] == pytest.approx(5.0)
    assert speeds[2] == pytest.approx(1.0) and speeds[3] == pytest.approx(0.0)
    assert speeds[4] == pytest.approx(-2.0)  # beyond it: back


def _crossing(offset: float) -> tuple[np.ndarray, ...]:
    pos_i = np.array([[0.0, -120.0 - offset]])
    vel_i = np.array([[0.0, 12.0]])
    pos_j = np.array([[-120.0, 0.0]])
    vel_j = np.array([[12.0, 0.0]])
    return pos_i, vel_i, pos_j, vel_j


def test_choose_velocity_keeps_its_desire_when_clear_and_gives_way_otherwise() -> None:
    pos_i, vel_i, pos_j, vel_j = _crossing(offset=0.0)
    args = dict(speed=np.array([12.0]), vmax=np.array([15.0]), accel=np.array([3.0]))
    cmd, dmin = choose_velocity(
        pos_i, vel_i, vel_i, **args, pos_j=pos_j, vel_j=vel_j,
        neighbours=np.array([[True]]), keep_m=np.array([[26.0]]), horizon_s=12.0,
    )  # fmt: skip
    assert not np.allclose(cmd, vel_i) and dmin[0] >= 26.0
    assert np.hypot(*cmd[0]) <= 15.0 + 1e-9
    far = pos_i - np.array([[0.0, 400.0]])  # far behind: no conflict within the horizon
    cmd, _ = choose_velocity(
        far, vel_i, vel_i, **args, pos_j=pos_j, vel_j=vel_j,
        neighbours=np.array([[True]]), keep_m=np.array([[26.0]]), horizon_s=12.0,
    )  # fmt: skip
    assert np.allclose(cmd, vel_i)


def test_choose_velocity_head_on_steps_to_the_right() -> None:
    cmd, _ = choose_velocity(
        np.array([[0.0, 0.0]]), np.array([[0.0, 10.0]]), np.array([[0.0, 10.0]]),
        np.array([10.0]), np.array([15.0]), np.array([3.0]),
        np.array([[0.0, 150.0]]), np.array([[0.0, -10.0]]), np.array([[True]]),
        np.array([[26.0]]), 12.0,
    )  # fmt: skip
    assert cmd[0, 0] > 0.5  # heading north, the right is east


@settings(max_examples=60, deadline=None)
@given(
    x=st.floats(-300, 300),
    y=st.floats(-300, 300),
    angle=st.floats(0, 2 * np.pi),
    speed=st.floats(0.5, 20),
    vmax=st.floats(1, 18),
)
def test_chosen_velocities_respect_vmax_and_the_fence(x, y, angle, speed, vmax) -> None:
    """Never faster than Vmax; from inside the allowed area, never heading out of it within
    the fence horizon (half-way and at the end)."""
    limits = FenceLimits.from_polygons(
        box(-400, -400, 400, 400), [Polygon([(50, 50), (150, 50), (150, 150), (50, 150)])], 5.0
    )
    pos = np.array([[x, y]])
    v_des = np.array([[np.cos(angle) * speed, np.sin(angle) * speed]])
    cmd, _ = choose_velocity(
        pos, v_des, v_des, np.array([speed]), np.array([vmax]), np.array([3.0]),
        np.zeros((0, 2)), np.zeros((0, 2)), np.zeros((1, 0), bool), np.zeros((1, 0)), 12.0,
        limits, 5.0,
    )  # fmt: skip
    cmd, _ = fence_filter(pos, cmd, limits, 5.0, np.array([3.0]))
    assert np.hypot(*cmd[0]) <= vmax + 1e-9
    if limits.ok(pos)[0]:
        stop = cmd * np.hypot(*cmd[0]) / (2 * 3.0)  # where it stops, braking at 3 m/s²
        for frac in (0.5, 1.0):
            assert limits.ok(pos + cmd * 5.0 * frac + stop)[0]


def test_config_is_validated_in_one_line() -> None:
    with pytest.raises(ChemistryConfigError, match=r"--safety-radius 0\.5: must be within"):
        ChemistryConfig(safety_radius_m=0.5)
    with pytest.raises(ChemistryConfigError, match="--comm-range 60"):
        ChemistryConfig(safety_radius_m=20, comm_range_m=60)
    assert ChemistryConfig().rate_hz >= 5.0


def test_fly_rejects_a_bad_safety_radius_with_exit_2(tmp_path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "fleetctl", "mission", "fly", "--area", "a.geojson",
         "--fleet", "f.yaml", "--out", str(tmp_path), "--safety-radius", "-3"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and "--safety-radius -3" in proc.stderr
