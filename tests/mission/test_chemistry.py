"""Swarm chemistry: forces against hand-computed values, clamps, stabilisation, determinism."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from mission.chemistry import KDTREE_MIN_AGENTS, Kinetics, step, swarm_acceleration
from mission.recipes import parse_fleet

ROOT = Path(__file__).resolve().parents[2]


def _rng() -> np.random.Generator:
    return np.random.default_rng(7)


def test_two_agent_forces_match_hand_computation() -> None:
    kin = Kinetics.uniform(2, perception_radius_m=10, cohesion=0.1, alignment=0.2, separation=1)
    pos = np.array([[0.0, 0.0], [3.0, 4.0]])
    vel = np.array([[1.0, 0.0], [0.0, 2.0]])
    a = swarm_acceleration(pos, vel, kin, _rng())
    # agent 0: 0.1·(3, 4) + 0.2·((0, 2) − (1, 0)) + 1·(−3, −4)/25
    assert a[0] == pytest.approx([0.3 - 0.2 - 0.12, 0.4 + 0.4 - 0.16])
    # agent 1: 0.1·(−3, −4) + 0.2·((1, 0) − (0, 2)) + 1·(3, 4)/25
    assert a[1] == pytest.approx([-0.3 + 0.2 + 0.12, -0.4 - 0.4 + 0.16])


def test_three_agents_centroid_and_separation_sum() -> None:
    kin = Kinetics.uniform(3, perception_radius_m=100, cohesion=0.5, separation=2)
    pos = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 20.0]])
    vel = np.zeros((3, 2))
    a = swarm_acceleration(pos, vel, kin, _rng())
    centroid = np.array([5.0, 10.0])
    sep = np.array([-10.0, 0.0]) / 100 + np.array([0.0, -20.0]) / 400
    assert a[0] == pytest.approx(0.5 * centroid + 2 * sep)


def test_own_radius_makes_neighbours_asymmetric_and_loners_stray() -> None:
    kin = Kinetics.uniform(2, cohesion=1.0).replace(perception_radius_m=np.array([10.0, 2.0]))
    pos = np.array([[0.0, 0.0], [5.0, 0.0]])
    a = swarm_acceleration(pos, np.zeros((2, 2)), kin, _rng())
    assert a[0] == pytest.approx([5.0, 0.0])  # sees agent 1
    assert np.all(np.abs(a[1]) <= 0.5)  # alone: straying, uniform in [-0.5, 0.5)
    assert not np.allclose(a[1], 0.0)
    # strict test: exactly at R is not a neighbour
    kin_edge = Kinetics.uniform(2, perception_radius_m=5.0, cohesion=1.0)
    a_edge = swarm_acceleration(pos, np.zeros((2, 2)), kin_edge, _rng())
    assert np.all(np.abs(a_edge) <= 0.5)


def test_pace_keeping_clamps_and_floor() -> None:
    # No forces (c1 = c2 = c3 = 0) but neighbours present, so no straying.
    kin = Kinetics.uniform(2, speed_mps=5, max_speed_mps=10, self_propulsion=0.5)
    pos = np.array([[0.0, 0.0], [1.0, 0.0]])
    vel = np.array([[3.0, 0.0], [0.0, 30.0]])
    new_pos, new_vel = step(pos, vel, kin, 1.0, _rng())
    assert new_vel[0] == pytest.approx([4.0, 0.0])  # 3 + 0.5·(5 − 3)
    assert new_vel[1] == pytest.approx([0.0, 7.5])  # clamped to 10, then 10 + 0.5·(5 − 10)
    assert new_pos[0] == pytest.approx([4.0, 0.0])
    # dt = 2 s: pace-keeping relaxes by 1 − (1 − 0.5)² = 0.75
    p2, v2 = step(pos, vel, kin, 2.0, _rng())
    assert v2[0] == pytest.approx([4.5, 0.0])
    assert p2[0] == pytest.approx([9.0, 0.0])
    # Vmin floor
    slow = Kinetics.uniform(2, speed_mps=5, min_speed_mps=2, max_speed_mps=10)
    _, v3 = step(pos, np.array([[0.5, 0.0], [0.0, -1.0]]), slow, 1.0, _rng())
    assert v3 == pytest.approx(np.array([[2.0, 0.0], [0.0, -2.0]]))


def test_kick_fires_with_probability_one() -> None:
    kin = Kinetics.uniform(2, random_steering=1.0)
    pos = np.array([[0.0, 0.0], [1.0, 0.0]])
    a = swarm_acceleration(pos, np.zeros((2, 2)), kin, _rng(), dt_s=0.5)
    assert np.all(np.abs(a) <= 5.0 / 0.5)
    assert np.all(np.abs(a) > 0)


def test_stabilisation_pulls_back_beyond_comm_range() -> None:
    kin = Kinetics.uniform(2, perception_radius_m=100, comm_range_m=1000, max_speed_mps=40)
    pos = np.array([[0.0, 0.0], [1500.0, 0.0]])
    vel = np.zeros((2, 2))
    _, v = step(pos, vel, kin, 0.1, _rng())
    # both stray (±0.5 m/s² · 0.1 s) and are pulled by 0.05 · 500 = 25 m/s² for 0.1 s
    assert v[0, 0] == pytest.approx(2.5, abs=0.06)
    assert v[1, 0] == pytest.approx(-2.5, abs=0.06)
    near = np.array([[0.0, 0.0], [900.0, 0.0]])
    _, v_near = step(near, vel, kin, 0.1, _rng())
    assert np.all(np.abs(v_near) <= 0.05 + 1e-12)


def _reference_sayama(pos, vel, kin):
    """Sayama's step written out per agent (c4 = 0, every agent has neighbours, dt = 1)."""
    n = len(pos)
    out = []
    for i in range(n):
        nb = [
            j
            for j in range(n)
            if j != i and np.sum((pos[j] - pos[i]) ** 2) < kin.perception_radius_m[i] ** 2
        ]
        assert nb
        xbar = np.mean(pos[nb], axis=0)
        vbar = np.mean(vel[nb], axis=0)
        sep = sum((pos[i] - pos[j]) / max(np.sum((pos[i] - pos[j]) ** 2), 0.001) for j in nb)
        a = (
            kin.cohesion[i] * (xbar - pos[i])
            + kin.alignment[i] * (vbar - vel[i])
            + kin.separation[i] * sep
        )
        v = vel[i] + a
        s = math.hypot(*v)
        if s > kin.max_speed_mps[i]:
            v = v * kin.max_speed_mps[i] / s
        s = max(math.hypot(*v), 0.001)
        v = v + v * (kin.speed_mps[i] - s) / s * kin.self_propulsion[i]
        s = math.hypot(*v)
        if s > kin.max_speed_mps[i]:
            v = v * kin.max_speed_mps[i] / s
        out.append(v)
    v = np.array(out)
    return pos + v, v


def test_step_at_one_second_is_sayamas_update_and_batches() -> None:
    rng = np.random.default_rng(3)
    n = 6
    kin = Kinetics(
        perception_radius_m=rng.uniform(150, 300, n),
        speed_mps=rng.uniform(1, 20, n),
        min_speed_mps=np.zeros(n),
        max_speed_mps=rng.uniform(20, 40, n),
        cohesion=rng.uniform(0, 1, n),
        alignment=rng.uniform(0, 1, n),
        separation=rng.uniform(0, 100, n),
        random_steering=np.zeros(n),
        self_propulsion=rng.uniform(0, 1, n),
        comm_range_m=np.full(n, np.inf),
        stabilisation_gain=np.zeros(n),
    )
    pos = rng.uniform(0, 100, (2, n, 2))
    vel = rng.uniform(-5, 5, (2, n, 2))
    p, v = step(pos, vel, kin, 1.0, _rng())  # batch of 2 swarms
    for b in range(2):
        rp, rv = _reference_sayama(pos[b], vel[b], kin)
        assert p[b] == pytest.approx(rp)
        assert v[b] == pytest.approx(rv)


def test_seeded_runs_repeat_and_kdtree_matches_dense() -> None:
    fleet = parse_fleet((ROOT / "configs/fleet_heterogeneous5.yaml").read_text(), "fleet")
    kin = Kinetics.from_vehicles(fleet.vehicles)
    assert kin.speed_mps.tolist() == [15, 13, 12, 10, 8]
    assert kin.cohesion.tolist() == [0.2] * 5

    def run(seed: int) -> np.ndarray:
        rng = np.random.default_rng(seed)
        pos = rng.uniform(0, 500, (3, 5, 2))
        vel = np.zeros((3, 5, 2))
        for _ in range(50):
            pos, vel = step(pos, vel, kin, 0.5, rng)
        return pos

    assert np.array_equal(run(1), run(1))
    assert not np.array_equal(run(1), run(2))

    n = KDTREE_MIN_AGENTS + 50
    big = Kinetics.uniform(n, perception_radius_m=40, cohesion=0.3, alignment=0.2, separation=5)
    rng = np.random.default_rng(0)
    pos = rng.uniform(0, 600, (n, 2))
    vel = rng.uniform(-3, 3, (n, 2))
    tree = swarm_acceleration(pos, vel, big, np.random.default_rng(9))  # KD-tree path
    dense = swarm_acceleration(pos[None], vel[None], big, np.random.default_rng(9))[0]
    assert tree == pytest.approx(dense, abs=1e-9)
