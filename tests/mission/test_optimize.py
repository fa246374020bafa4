"""The GA and CMA-ES drivers, genome decoding within the recipes' ranges, the optimised YAML."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest

from mission.optimize import (
    OptimizeOptions,
    apply_genome,
    cmaes_search,
    fleet_genes,
    ga_search,
    optimised_fleet_yaml,
)
from mission.recipes import parse_fleet

ROOT = Path(__file__).resolve().parents[2]
FLEET_TEXT = (ROOT / "configs/fleet_heterogeneous5.yaml").read_text()


class Sphere:
    """Squared distance to a fixed point; records every genome it is asked about."""

    def __init__(self, n: int) -> None:
        self.target = np.linspace(0.1, 0.9, n)
        self.seen: list[np.ndarray] = []

    def __call__(self, genomes: np.ndarray):
        self.seen.append(np.array(genomes))
        f = ((genomes - self.target) ** 2).sum(axis=1)
        return f, [{"time_s": float(x)} for x in f]


def test_ga_stays_in_range_keeps_the_elite_and_improves() -> None:
    n = 12
    fn = Sphere(n)
    opts = OptimizeOptions(population=20, generations=30, elite=2, seed=3)
    best, metrics, history, stopped = ga_search(n, np.full(n, 0.5), fn, opts)
    seen = np.vstack(fn.seen)
    assert seen.min() >= 0.0 and seen.max() <= 1.0
    assert len(history) == 30 and stopped == "generations"
    bests = [h.best_fitness for h in history]
    assert all(b1 <= b0 for b0, b1 in itertools.pairwise(bests))  # elitism
    assert bests[-1] < 0.5 * bests[0]
    all_f = ((seen - fn.target) ** 2).sum(axis=1)
    assert metrics["time_s"] == pytest.approx(all_f.min())  # the best ever seen is kept
    assert ((best - fn.target) ** 2).sum() == pytest.approx(all_f.min())
    # children only: elites are carried, not evaluated again
    assert len(seen) == 20 + 29 * 18
    again, *_ = ga_search(n, np.full(n, 0.5), Sphere(n), opts)
    assert np.array_equal(best, again)  # seeded


def test_ga_stops_when_the_best_is_stable() -> None:
    fn = Sphere(3)
    opts = OptimizeOptions(population=6, generations=200, patience=5, tolerance=0.5, seed=1)
    _, _, history, stopped = ga_search(3, None, fn, opts)
    assert len(history) < 200
    assert "stable for 5" in stopped


def test_cmaes_same_interface_and_budget() -> None:
    n = 12
    fn = Sphere(n)
    opts = OptimizeOptions(population=10, generations=8, elite=2, seed=0)
    _, metrics, history, _ = cmaes_search(n, np.full(n, 0.5), fn, opts)
    seen = np.vstack(fn.seen)
    assert len(seen) <= 10 + 7 * 8
    assert seen.min() >= 0.0 and seen.max() <= 1.0
    assert metrics["time_s"] == pytest.approx(((seen - fn.target) ** 2).sum(axis=1).min())
    assert history[-1].best_fitness < 0.5 * history[0].best_fitness


def test_genomes_decode_within_every_range_and_yaml_round_trips() -> None:
    fleet = parse_fleet(FLEET_TEXT, "fleet")
    genes = fleet_genes(fleet)
    assert len(genes) == 25  # 5 recipes × (speed, cohesion, alignment, separation, width)
    params = [g.param for g in genes[:5]]
    assert params.index("speed_mps") < params.index("scan_width_m")
    rng = np.random.default_rng(0)
    for genome in [np.zeros(25), np.ones(25), *rng.random((5, 25))]:
        tuned = apply_genome(fleet, genes, genome)
        for v in tuned.vehicles:
            recipe = fleet.recipes[v.recipe_name]
            for name in ("speed_mps", "scan_width_m", "cohesion", "alignment", "separation"):
                r = getattr(recipe, name)
                assert r.min <= getattr(v, name) <= r.max
        text = optimised_fleet_yaml(FLEET_TEXT, genes, genome)
        parsed = parse_fleet(text, "optimised")
        for a, b in zip(parsed.vehicles, tuned.vehicles, strict=True):
            assert a.speed_mps == pytest.approx(b.speed_mps, abs=1e-3)
            assert a.scan_width_m == pytest.approx(b.scan_width_m, abs=1e-3)
            assert a.cohesion == pytest.approx(b.cohesion, abs=1e-3)
            assert a.connection == b.connection
