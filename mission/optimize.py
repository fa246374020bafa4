"""Recipe optimisation: the paper's genetic algorithm (and CMA-ES) over swarm-chemistry missions.

Individuals are combinations of the fleet's tunable kinetic parameters (every recipe KP given as
``{min, max, default}`` in the fleet YAML; fixed KPs stay fixed), recipe by recipe in KP1..KP10
order, so the genome holds speed (KP2) before scan width (KP10) and a single-point crossover
can give a child the speed of one parent and the scan width of the other. Genes are normalised
to [0, 1] over their range and decoded into vehicle specs; no operator can leave a range.

Fitness (minimised): F = α·C + β·E/E₀ + γ·T/T₀ — C the final coverage fraction, E the energy
(J), T the time to the target coverage (s; a mission that never reaches it counts as
``never_factor`` × its simulated length), E₀ and T₀ those of the fleet's default recipes, so
the weights compare like with like. Defaults α = −1, β = 0.1, γ = 1 (more coverage, less energy
and less time are better).

Evaluation: every individual flies a fast surrogate of the planner (the scan zone cut into
capability-proportional bands, w·v, along the lane direction the real planner chose for the
default recipes; one boustrophedon per band at the individual's lane spacing, straight
transits from and to home, timed by ``mission.timing``), simulated with chemistry drift by
``mission.simulate`` — a whole chunk of individuals as one batch. Chunks of fixed size go to a
``concurrent.futures.Executor`` (a ``dask.distributed.Client`` is accepted: its executor is
used), so results do not depend on the number of workers. Each chunk index keeps its seed
across generations (common random numbers). The caller plans the winner with ``mission.plan``.

GA: tournament selection (size ``tournament``), single-point crossover (rate
``crossover_rate``), mutation of a gene to a uniform random value within its range (rate
``mutation_rate``, default 1/genes), the ``elite`` best carried over unchanged (not
re-evaluated), stop after ``generations`` or when the best fitness improved by less than
``tolerance`` (relative) for ``patience`` generations. CMA-ES: ``cma.CMAEvolutionStrategy``
on the same normalised genome with bounds [0, 1], the same population size and at most the
same number of evaluations; best-so-far kept (CMA-ES is not elitist).

Pure: no I/O. ``progress`` callbacks receive one ``GenerationStats`` per generation.
"""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import shapely
import yaml
from shapely import affinity

from mission.area import Area
from mission.model import LegKind, Plan, Route
from mission.recipes import KINETIC_PARAMETERS, Fleet, ParamRange, VehicleSpec
from mission.simulate import SimOptions, SimResult, simulate_routes
from mission.timing import segment_times, vertical_time

__all__ = [
    "OPTIMIZERS",
    "FitnessWeights",
    "Gene",
    "GenerationStats",
    "MissionFitness",
    "OptimizeOptions",
    "OptimizeResult",
    "apply_genome",
    "cmaes_search",
    "fleet_genes",
    "ga_search",
    "lane_angle_of",
    "optimise",
    "optimised_fleet_yaml",
]

OPTIMIZERS = ("ga", "cmaes")

# VehicleSpec fields set from each KP's value
_SPEC_FIELD = {
    "perception_radius_m": "perception_radius_m",
    "speed_mps": "speed_mps",
    "min_speed_mps": "min_speed_mps",
    "max_speed_mps": "max_speed_mps",
    "cohesion": "cohesion",
    "alignment": "alignment",
    "separation": "separation",
    "random_steering": "random_steering",
    "self_propulsion": "self_propulsion",
    "scan_width_m": "scan_width_m",
}


@dataclass(frozen=True)
class Gene:
    """One tunable kinetic parameter of one recipe, with its allowed range (its unit)."""

    recipe: str
    param: str
    lo: float
    hi: float
    default: float

    def decode(self, u: float) -> float:
        """A normalised value in [0, 1] → the parameter's value in [lo, hi]."""
        return self.lo + (self.hi - self.lo) * min(1.0, max(0.0, float(u)))

    def encode(self, value: float) -> float:
        return 0.0 if self.hi == self.lo else (value - self.lo) / (self.hi - self.lo)


def fleet_genes(fleet: Fleet) -> tuple[Gene, ...]:
    """The tunable KPs of the recipes the fleet's vehicles use, recipe by recipe (first use
    order), KP1..KP10 within a recipe."""
    seen: list[str] = []
    for v in fleet.vehicles:
        if v.recipe_name not in seen:
            seen.append(v.recipe_name)
    genes = []
    for name in seen:
        kp = fleet.recipes[name].kinetic()
        for param in KINETIC_PARAMETERS:
            r: ParamRange = kp[param]
            if not r.is_fixed:
                genes.append(Gene(name, param, r.min, r.max, r.default))
    return tuple(genes)


def apply_genome(fleet: Fleet, genes: Sequence[Gene], genome: Sequence[float]) -> Fleet:
    """The fleet with every gene's recipe default set to its decoded value (vehicles and
    recipes both updated)."""
    values: dict[str, dict[str, float]] = {}
    for g, u in zip(genes, genome, strict=True):
        values.setdefault(g.recipe, {})[g.param] = g.decode(u)
    recipes = dict(fleet.recipes)
    for name, params in values.items():
        update = {}
        for param, value in params.items():
            old: ParamRange = getattr(recipes[name], param)
            update[param] = ParamRange(old.min, old.max, value)
        recipes[name] = recipes[name].model_copy(update=update)
    vehicles = []
    for v in fleet.vehicles:
        params = values.get(v.recipe_name, {})
        changes = {_SPEC_FIELD[p]: x for p, x in params.items()}
        vehicles.append(v.with_params(**changes) if changes else v)
    return dataclasses.replace(fleet, recipes=recipes, vehicles=tuple(vehicles))


def _fmt_value(x: float) -> float | int:
    r = round(float(x), 3)
    return int(r) if r.is_integer() else r


def optimised_fleet_yaml(fleet_text: str, genes: Sequence[Gene], genome: Sequence[float]) -> str:
    """The fleet YAML text with each gene's ``default`` replaced by its optimised value (rounded
    to 3 decimals, within the range); everything else as in ``fleet_text`` (comments are not
    kept). ``mission plan`` and ``mission fly`` accept the result like the original."""
    data = yaml.safe_load(fleet_text)
    for g, u in zip(genes, genome, strict=True):
        entry = data["recipes"][g.recipe][g.param]
        value = min(g.hi, max(g.lo, _fmt_value(g.decode(u))))
        entry["default"] = value
    header = (
        "# Optimised by fleetctl mission optimize: recipe defaults tuned within their ranges.\n"
    )
    return header + yaml.safe_dump(data, sort_keys=False, allow_unicode=True)


# ------------------------------------------------------------------------- surrogate plan


def lane_angle_of(plan: Plan) -> float:
    """Direction (radians, counter-clockwise from east) of the plan's longest lane segment."""
    best, angle = -1.0, 0.0
    for vp in plan.vehicles:
        r = vp.route
        for i, kind in enumerate(r.kinds):
            if kind != LegKind.LANE:
                continue
            d = r.points_en[i + 1] - r.points_en[i]
            length = float(np.hypot(*d))
            if length > best:
                best, angle = length, math.atan2(d[1], d[0])
    return angle % math.pi


@dataclass(frozen=True, eq=False)
class _Profile:
    """The scan zone seen along the lane direction: for each height y (rotated frame, metres)
    the extent [xa, xb] and the total length of its chord."""

    angle: float
    ys: np.ndarray
    xa: np.ndarray
    xb: np.ndarray
    chord: np.ndarray
    cum_area: np.ndarray

    @classmethod
    def of(cls, zone_en: Any, angle: float, step_m: float = 2.0) -> _Profile:
        zone = affinity.rotate(zone_en, -angle, origin=(0.0, 0.0), use_radians=True)
        minx, miny, maxx, maxy = zone.bounds
        ys = np.arange(miny + step_m / 2, maxy, step_m)
        lines = shapely.linestrings(
            np.stack(
                [
                    np.stack([np.full_like(ys, minx - 10), ys], 1),
                    np.stack([np.full_like(ys, maxx + 10), ys], 1),
                ],
                axis=1,
            )
        )
        cuts = shapely.intersection(zone, lines)
        chord = shapely.length(cuts)
        xa = np.full(len(ys), np.nan)
        xb = np.full(len(ys), np.nan)
        for i, c in enumerate(cuts):
            if not c.is_empty:
                b = c.bounds
                xa[i], xb[i] = b[0], b[2]
        cum = np.concatenate([[0.0], np.cumsum(chord * step_m)])
        return cls(angle, ys, xa, xb, chord, cum)

    def edges(self, shares: np.ndarray) -> np.ndarray:
        """Band boundaries (y) with zone areas ∝ ``shares``."""
        lo, hi = (
            self.ys[0] - (self.ys[1] - self.ys[0]) / 2,
            self.ys[-1] + (self.ys[1] - self.ys[0]) / 2,
        )
        grid = np.concatenate([[lo], (self.ys[:-1] + self.ys[1:]) / 2, [hi]])
        goal = np.cumsum(shares / shares.sum())[:-1] * self.cum_area[-1]
        return np.concatenate([[lo], np.interp(goal, self.cum_area, grid), [hi]])


def _surrogate_routes(
    profile: _Profile,
    home_en: np.ndarray,
    altitude_m: float,
    vehicles: Sequence[VehicleSpec],
    sidelap: float,
) -> list[Route]:
    """Fast stand-in for ``mission.plan`` (see the module doc), ENU metres, seconds: bands
    sized for equal predicted finishing times (scan area / (w·v) plus the transit from and to
    home and the turns, three fixed-point rounds), slowest vehicle in the band nearest home."""
    ca, sa = math.cos(profile.angle), math.sin(profile.angle)
    home_r = np.array([home_en[0] * ca + home_en[1] * sa, -home_en[0] * sa + home_en[1] * ca])
    cap = np.array([v.scan_width_m * v.speed_mps for v in vehicles])
    spacing = np.array([max(v.scan_width_m * (1.0 - sidelap), 1.0) for v in vehicles])
    vtop = np.array([max(v.max_speed_mps, v.speed_mps) for v in vehicles])
    turn = np.array([2.0 * v.speed_mps / v.accel_mps2 for v in vehicles])
    speed_order = np.argsort([v.speed_mps for v in vehicles], kind="stable")
    mid_x = float(np.nanmean((profile.xa + profile.xb) / 2))
    total = profile.cum_area[-1]
    shares = cap.copy()
    for _ in range(3):
        edges = profile.edges(shares)
        centres = 0.5 * (edges[:-1] + edges[1:])
        band_order = np.argsort(np.abs(centres - home_r[1]), kind="stable")
        band_of = np.empty(len(vehicles), dtype=int)
        band_of[speed_order] = band_order
        heights = np.diff(edges)[band_of]
        dist = np.hypot(centres[band_of] - home_r[1], mid_x - home_r[0])
        overhead = 2 * dist / vtop + heights / spacing * turn
        t_eq = (total + (cap * overhead).sum()) / cap.sum()
        area = np.maximum(cap * (t_eq - overhead), 0.05 * total / len(vehicles))
        shares = np.zeros(len(vehicles))
        shares[band_of] = area
    edges = profile.edges(shares)
    centres = 0.5 * (edges[:-1] + edges[1:])
    routes = []
    for i, v in enumerate(vehicles):
        y0, y1 = edges[band_of[i]], edges[band_of[i] + 1]
        m = max(math.ceil((y1 - y0) / spacing[i]), 1)
        ys = y0 + (np.arange(m) + 0.5) * (y1 - y0) / m
        if abs(home_r[1] - y1) < abs(home_r[1] - y0):
            ys = ys[::-1]
        xa = np.interp(ys, profile.ys, np.nan_to_num(profile.xa, nan=mid_x)) + 0.5
        xb = np.interp(ys, profile.ys, np.nan_to_num(profile.xb, nan=mid_x)) - 0.5
        keep = xb > xa
        ys, xa, xb = ys[keep], xa[keep], xb[keep]
        fwd = (np.arange(len(ys)) % 2) == 0
        start = np.where(fwd, xa, xb)
        end = np.where(fwd, xb, xa)
        lane_pts = np.stack([np.stack([start, ys], 1), np.stack([end, ys], 1)], 1).reshape(-1, 2)
        pts_r = np.vstack([home_r[None], lane_pts, home_r[None]])
        n_lanes = len(ys)
        kinds = [LegKind.TRANSIT]
        for j in range(n_lanes):
            kinds.append(LegKind.LANE)
            kinds.append(LegKind.CONNECTOR if j < n_lanes - 1 else LegKind.TRANSIT)
        if n_lanes == 0:
            kinds = [LegKind.TRANSIT]
        p = np.stack([pts_r[:, 0] * ca - pts_r[:, 1] * sa, pts_r[:, 0] * sa + pts_r[:, 1] * ca], 1)
        is_transit = np.array([k == LegKind.TRANSIT for k in kinds])
        speeds = np.where(is_transit, vtop[i], v.speed_mps)
        dt = segment_times(p, v, speeds)
        climb = vertical_time(v.altitude_or(altitude_m), v)
        t_end = climb + np.cumsum(dt)
        routes.append(
            Route(
                points_en=p,
                kinds=tuple(kinds),
                scanning=~is_transit,
                strip_index=np.where(is_transit, -1, np.arange(len(kinds)) // 2),
                t_start_s=t_end - dt,
                t_end_s=t_end,
                speeds_mps=speeds,
            )
        )
    return routes


# -------------------------------------------------------------------------------- fitness


@dataclass(frozen=True)
class FitnessWeights:
    """F = coverage·C + energy·E/E₀ + time·T/T₀, minimised."""

    coverage: float = -1.0
    energy: float = 0.1
    time: float = 1.0
    never_factor: float = 2.0


@dataclass(frozen=True, eq=False)
class MissionFitness:
    """Picklable evaluator of genomes (B, G) on ``area`` with ``fleet``; returns one metrics
    dict per genome (time_s, coverage, energy_j, overlap, min_separation_m)."""

    area: Area
    fleet: Fleet
    genes: tuple[Gene, ...]
    home_en: tuple[float, float]
    angle: float
    sim: SimOptions

    def profile(self) -> _Profile:
        cached = self.__dict__.get("_profile")
        if cached is None:
            cached = _Profile.of(self.area.scan_en, self.angle)
            object.__setattr__(self, "_profile", cached)
        return cached

    def routes(self, genome: Sequence[float]) -> list[Route]:
        """The surrogate routes of one genome (fleet order)."""
        f = apply_genome(self.fleet, self.genes, genome)
        home = np.asarray(self.home_en)
        return _surrogate_routes(self.profile(), home, f.altitude_m, f.vehicles, f.sidelap)

    def __call__(self, genomes: np.ndarray, seed: int) -> list[dict[str, float]]:
        fleets = [apply_genome(self.fleet, self.genes, g) for g in genomes]
        home = np.asarray(self.home_en)
        prof = self.profile()
        routes = [
            _surrogate_routes(prof, home, f.altitude_m, f.vehicles, self.fleet.sidelap)
            for f in fleets
        ]
        results: list[SimResult] = simulate_routes(
            self.area,
            self.home_en,
            self.fleet.altitude_m,
            routes,
            [f.vehicles for f in fleets],
            self.sim,
            seed,
        )
        return [
            {
                "time_s": r.time_to_target_s if math.isfinite(r.time_to_target_s) else math.nan,
                "end_s": r.end_s,
                "coverage": r.coverage,
                "energy_j": r.energy_j,
                "overlap": r.overlap,
                "min_separation_m": r.min_separation_m,
            }
            for r in results
        ]


def _score(m: dict[str, float], ref: dict[str, float], w: FitnessWeights) -> float:
    t = m["time_s"] if math.isfinite(m["time_s"]) else w.never_factor * m["end_s"]
    return (
        w.coverage * m["coverage"]
        + w.energy * m["energy_j"] / ref["energy_j"]
        + w.time * t / ref["time_s"]
    )


# ------------------------------------------------------------------------------- driver


@dataclass(frozen=True)
class OptimizeOptions:
    optimizer: str = "ga"
    population: int = 30
    generations: int = 48
    tournament: int = 3
    crossover_rate: float = 0.9
    mutation_rate: float | None = None
    """Per gene; None = 1 / number of genes."""
    elite: int = 2
    patience: int | None = None
    """Stop when the best improved by less than ``tolerance`` for this many generations."""
    tolerance: float = 1e-3
    chunk: int = 14
    """Individuals per simulated batch (one executor task)."""
    seed: int = 0
    weights: FitnessWeights = field(default_factory=FitnessWeights)
    sim: SimOptions = field(
        default_factory=lambda: SimOptions(
            stop_at_target=True, keep_rasters=False, cell_m=8.0, count_passes=False, dt_s=1.5
        )
    )
    """The fitness simulation: stops at the target; coarser raster (8 m) and step (1.5 s)
    than the reports (5 m or the smallest width / 4, 1 s)."""
    max_evaluations: int | None = None
    """CMA-ES budget; None = the GA's: population + (generations − 1)·(population − elite)."""


@dataclass(frozen=True)
class GenerationStats:
    generation: int
    best_fitness: float
    mean_fitness: float
    best_time_s: float
    """Mission time (s) of the best individual so far."""
    mean_time_s: float
    """Mean mission time (s) of this generation (individuals that reached the target)."""
    evaluations: int
    wall_s: float


@dataclass(frozen=True, eq=False)
class OptimizeResult:
    optimizer: str
    fleet: Fleet
    genes: tuple[Gene, ...]
    genome: np.ndarray
    values: dict[str, dict[str, float]]
    """recipe → KP → optimised value."""
    fitness: float
    metrics: dict[str, float]
    baseline_metrics: dict[str, float]
    history: tuple[GenerationStats, ...]
    evaluations: int
    wall_s: float
    stopped: str


class _Evaluator:
    def __init__(self, fitness: MissionFitness, executor: Any, chunk: int, seed: int) -> None:
        if executor is not None and hasattr(executor, "get_executor"):
            executor = executor.get_executor()  # dask.distributed.Client
        self.fitness = fitness
        self.executor: cf.Executor | None = executor
        self.chunk = max(1, int(chunk))
        self.seed = int(seed)
        self.evaluations = 0

    def __call__(self, genomes: np.ndarray) -> list[dict[str, float]]:
        parts = [genomes[i : i + self.chunk] for i in range(0, len(genomes), self.chunk)]
        seeds = [self.seed * 1000 + j for j in range(len(parts))]
        if self.executor is None:
            out = [self.fitness(p, s) for p, s in zip(parts, seeds, strict=True)]
        else:
            futures = [
                self.executor.submit(self.fitness, p, s) for p, s in zip(parts, seeds, strict=True)
            ]
            out = [f.result() for f in futures]
        self.evaluations += len(genomes)
        return [m for part in out for m in part]


def _values(genes: Sequence[Gene], genome: np.ndarray) -> dict[str, dict[str, float]]:
    out: dict[str, dict[str, float]] = {}
    for g, u in zip(genes, genome, strict=True):
        out.setdefault(g.recipe, {})[g.param] = g.decode(u)
    return out


def _mean_time(ms: Sequence[dict[str, float]]) -> float:
    ts = [m["time_s"] for m in ms if math.isfinite(m["time_s"])]
    return float(np.mean(ts)) if ts else math.inf


def optimise(
    area: Area,
    fleet: Fleet,
    reference_plan: Plan,
    options: OptimizeOptions | None = None,
    *,
    executor: Any = None,
    progress: Callable[[GenerationStats], None] | None = None,
) -> OptimizeResult:
    """Tune the fleet's recipe defaults for ``area`` (see the module doc).

    ``reference_plan`` is ``mission.plan`` of the area with the fleet's default recipes: its
    lane direction and launch point shape the surrogate. ``executor``: any
    ``concurrent.futures.Executor`` or a ``dask.distributed.Client``; None evaluates in this
    process.
    """
    opts = options or OptimizeOptions()
    if opts.optimizer not in OPTIMIZERS:
        raise ValueError(f"unknown optimizer {opts.optimizer!r}; choose ga or cmaes")
    if opts.population < 2 or opts.generations < 1:
        raise ValueError("population must be at least 2 and generations at least 1")
    genes = fleet_genes(fleet)
    if not genes:
        raise ValueError(
            f"{fleet.source}: no recipe has a tunable parameter ({{min, max, default}}); "
            "give some kinetic parameters a range"
        )
    from mission.simulate import plan_home_en

    fitness = MissionFitness(
        area=area,
        fleet=fleet,
        genes=genes,
        home_en=plan_home_en(reference_plan),
        angle=lane_angle_of(reference_plan),
        sim=opts.sim,
    )
    t0 = time.perf_counter()
    evaluate = _Evaluator(fitness, executor, opts.chunk, opts.seed)
    default = np.array([g.encode(g.default) for g in genes])
    ref = evaluate(default[None])[0]
    if not math.isfinite(ref["time_s"]):
        ref = dict(ref, time_s=ref["end_s"])
    evaluate.evaluations = 0
    # Individuals still short of the target this long after the default's time are
    # scored as never reaching it (bounds the batch's simulated length).
    cap = dataclasses.replace(opts.sim, max_time_s=min(opts.sim.max_time_s, 1.25 * ref["time_s"]))
    evaluate.fitness = dataclasses.replace(fitness, sim=cap)

    def scored(genomes: np.ndarray) -> tuple[np.ndarray, list[dict[str, float]]]:
        ms = evaluate(genomes)
        return np.array([_score(m, ref, opts.weights) for m in ms]), ms

    run = ga_search if opts.optimizer == "ga" else cmaes_search
    genome, best_m, history, stopped = run(len(genes), default, scored, opts, progress, t0)
    best_fleet = apply_genome(fleet, genes, genome)
    return OptimizeResult(
        optimizer=opts.optimizer,
        fleet=best_fleet,
        genes=genes,
        genome=genome,
        values=_values(genes, genome),
        fitness=_score(best_m, ref, opts.weights),
        metrics=best_m,
        baseline_metrics=ref,
        history=tuple(history),
        evaluations=evaluate.evaluations,
        wall_s=time.perf_counter() - t0,
        stopped=stopped,
    )


def _stats(gen, best_f, fs, best_m, ms, evals, t0) -> GenerationStats:
    return GenerationStats(
        generation=gen,
        best_fitness=float(best_f),
        mean_fitness=float(np.mean(fs)),
        best_time_s=float(best_m["time_s"]),
        mean_time_s=_mean_time(ms),
        evaluations=evals,
        wall_s=time.perf_counter() - t0,
    )


def ga_search(
    n_genes: int,
    default: np.ndarray | None,
    scored: Callable[[np.ndarray], tuple[np.ndarray, list[dict[str, float]]]],
    opts: OptimizeOptions,
    progress: Callable[[GenerationStats], None] | None = None,
    t0: float | None = None,
) -> tuple[np.ndarray, dict[str, float], list[GenerationStats], str]:
    """The paper's GA on normalised genomes in [0, 1]^n_genes (see the module doc).

    ``scored(genomes (B, n))`` → (fitness (B,), metrics dicts with at least ``time_s``);
    lower fitness is better. ``default`` (or None) is put into the first population. Returns
    (best genome, its metrics, per-generation stats, why it stopped).
    """
    t0 = time.perf_counter() if t0 is None else t0
    evaluations = 0

    def evaluate(genomes: np.ndarray) -> tuple[np.ndarray, list[dict[str, float]]]:
        nonlocal evaluations
        evaluations += len(genomes)
        return scored(genomes)

    rng = np.random.default_rng(opts.seed)
    pop_n = opts.population
    elite = min(max(opts.elite, 0), pop_n - 1)
    p_mut = opts.mutation_rate if opts.mutation_rate is not None else 1.0 / n_genes
    pop = rng.random((pop_n, n_genes))
    if default is not None:
        pop[0] = default  # the fleet's own recipes take part
    fit, metrics = evaluate(pop)
    history = []
    best_hist: list[float] = []
    stopped = "generations"
    for gen in range(opts.generations):
        order = np.argsort(fit, kind="stable")
        best = order[0]
        history.append(_stats(gen, fit[best], fit, metrics[best], metrics, evaluations, t0))
        if progress is not None:
            progress(history[-1])
        best_hist.append(float(fit[best]))
        if opts.patience and len(best_hist) > opts.patience:
            old = best_hist[-1 - opts.patience]
            if old - best_hist[-1] <= opts.tolerance * abs(old):
                stopped = f"best stable for {opts.patience} generations"
                break
        if gen == opts.generations - 1:
            break
        children = []
        while len(children) < pop_n - elite:
            pa = _tournament(rng, fit, opts.tournament)
            pb = _tournament(rng, fit, opts.tournament)
            a, b = pop[pa].copy(), pop[pb].copy()
            if n_genes > 1 and rng.random() < opts.crossover_rate:
                cut = int(rng.integers(1, n_genes))
                a[cut:], b[cut:] = pop[pb][cut:].copy(), pop[pa][cut:].copy()
            for child in (a, b):
                mask = rng.random(n_genes) < p_mut
                child[mask] = rng.random(int(mask.sum()))
                children.append(child)
        children = np.array(children[: pop_n - elite])
        child_f, child_m = evaluate(children)
        keep = order[:elite]
        pop = np.vstack([pop[keep], children])
        metrics = [metrics[i] for i in keep] + child_m
        fit = np.concatenate([fit[keep], child_f])
    best = int(np.argmin(fit))
    return pop[best].copy(), metrics[best], history, stopped


def _tournament(rng: np.random.Generator, fit: np.ndarray, k: int) -> int:
    picks = rng.integers(0, len(fit), size=max(1, k))
    return int(picks[np.argmin(fit[picks])])


def cmaes_search(
    n_genes: int,
    default: np.ndarray,
    scored: Callable[[np.ndarray], tuple[np.ndarray, list[dict[str, float]]]],
    opts: OptimizeOptions,
    progress: Callable[[GenerationStats], None] | None = None,
    t0: float | None = None,
) -> tuple[np.ndarray, dict[str, float], list[GenerationStats], str]:
    """CMA-ES (pycma) with the same interface as ``ga_search``: bounds [0, 1], population
    ``opts.population``, at most ``opts.max_evaluations`` (default: the GA's count)
    evaluations, starting at ``default`` with σ 0.3; best-so-far kept."""
    t0 = time.perf_counter() if t0 is None else t0
    import cma

    budget = opts.max_evaluations or (
        opts.population + (opts.generations - 1) * (opts.population - max(opts.elite, 0))
    )
    es = cma.CMAEvolutionStrategy(
        default.tolist(),
        0.3,
        {
            "bounds": [0.0, 1.0],
            "popsize": opts.population,
            "seed": opts.seed + 1,
            "verbose": -9,
            "maxfevals": budget,
        },
    )
    best_x, best_f, best_m = default.copy(), math.inf, None
    history = []
    gen = 0
    evaluations = 0
    stopped = "evaluation budget"
    while evaluations < budget:
        xs = np.clip(np.array(es.ask()), 0.0, 1.0)
        left = budget - evaluations
        xs_eval = xs[:left]
        fs, ms = scored(xs_eval)
        evaluations += len(xs_eval)
        i = int(np.argmin(fs))
        if fs[i] < best_f:
            best_x, best_f, best_m = xs_eval[i].copy(), float(fs[i]), ms[i]
        history.append(_stats(gen, best_f, fs, best_m, ms, evaluations, t0))
        if progress is not None:
            progress(history[-1])
        if len(xs_eval) < len(xs):
            break
        es.tell(xs.tolist(), fs.tolist())
        gen += 1
        if es.stop():
            stopped = "cma: " + ", ".join(str(k) for k in es.stop())
            break
    return best_x, best_m, history, stopped
