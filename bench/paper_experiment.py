"""The paper's experiment: pentagon, 5 heterogeneous drones, 10 runs unoptimised vs 10 optimised.

Run from the repository root (after ``pip install -e .``):

    .venv/bin/python bench/paper_experiment.py           # GA and CMA-ES (a few minutes)
    .venv/bin/python bench/paper_experiment.py --quick   # GA only

* Unoptimised (the paper's first experiment): ``mission.simulate.simulate_flock`` — its exact
  definition is printed (``FLOCK_DEFINITION``): one flock under swarm chemistry, default
  recipes, no routes, subregions, strips or GA. 10 seeded runs (one batch).
* Optimised: the paper's GA (``mission.optimize``, population 30, 48 generations, 2 worker
  processes) tunes the recipes; ``mission.plan`` plans the pentagon with them; 10 seeded runs
  of that plan with chemistry drift (``mission.simulate.simulate_plan``).
* For reference also the plan with the default recipes (no GA), 10 runs, and, without
  ``--quick``, CMA-ES at the GA's evaluation budget.

Times are seconds from launch until 95 % of the pentagon is seen (simulated). Efficiency = the
plan's physical lower bound (``Plan.lower_bound_time_s``) / the mean optimised time. Plots like
the paper's Figs. 4, 6 and 7 and a pass-count heatmap go to ``bench/out/``. The last line is one
JSON object with every figure.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console
from rich.table import Table

from mission.area import build_area, parse_geojson_polygons
from mission.optimize import OptimizeOptions, optimise
from mission.plan import PlanOptions, plan
from mission.recipes import parse_fleet
from mission.simulate import (
    FLOCK_DEFINITION,
    SimOptions,
    SimResult,
    plan_home_en,
    simulate_flock,
    simulate_plan,
)

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "bench" / "out"
RUNS = 10


def _stats(results: list[SimResult]) -> dict[str, Any]:
    t = np.array([r.time_to_target_s for r in results])
    ok = np.isfinite(t)
    return {
        "times_s": [float(x) if math.isfinite(x) else None for x in t],
        "mean_s": float(t[ok].mean()) if ok.any() else None,
        "min_s": float(t[ok].min()) if ok.any() else None,
        "max_s": float(t[ok].max()) if ok.any() else None,
        "spread_s": float(t[ok].max() - t[ok].min()) if ok.any() else None,
        "std_s": float(t[ok].std()) if ok.any() else None,
        "reached": int(ok.sum()),
        "coverage_mean": float(np.mean([r.coverage for r in results])),
        "overlap_mean": float(np.mean([r.overlap for r in results])),
        "energy_mean_j": float(np.mean([r.energy_j for r in results])),
        "min_separation_m": float(min(r.min_separation_m for r in results)),
        "max_drift_m": float(max(r.max_drift_m for r in results)),
        "fence_clips": int(sum(r.fence_clips for r in results)),
    }


def _runs_png(times: list[float | None], title: str, path: Path, colour: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    vals = [t if t is not None else np.nan for t in times]
    fig, ax = plt.subplots(figsize=(7, 3.6), dpi=110)
    ax.bar(range(1, len(vals) + 1), vals, color=colour)
    mean = np.nanmean(vals)
    ax.axhline(mean, color="k", ls="--", lw=1, label=f"mean {mean:.1f} s")
    ax.set_xlabel("run")
    ax.set_ylabel("scan time to 95 % (s)")
    ax.set_title(title)
    ax.set_xticks(range(1, len(vals) + 1))
    ax.legend()
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _progress_png(history: list[Any], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 3.6), dpi=110)
    for label, hist, style in history:
        ax.plot(
            [h.generation for h in hist],
            [h.best_time_s for h in hist],
            style,
            label=f"{label} best",
        )
        ax.plot(
            [h.generation for h in hist],
            [h.mean_time_s for h in hist],
            style[0] + ":",
            label=f"{label} average",
        )
    ax.set_xlabel("generation")
    ax.set_ylabel("surrogate mission time (s)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _heatmap_png(result: SimResult, title: str, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    count = np.where(result.inside, result.pass_count, np.nan).astype(float)
    rows, cols = count.shape
    extent = [
        result.x0_m,
        result.x0_m + cols * result.cell_m,
        result.y0_m,
        result.y0_m + rows * result.cell_m,
    ]
    fig, ax = plt.subplots(figsize=(6, 5.5), dpi=110)
    im = ax.imshow(
        count, origin="lower", extent=extent, cmap="coolwarm", vmin=0, vmax=max(3, np.nanmax(count))
    )
    if result.tracks is not None:
        for j in range(result.tracks.shape[1]):
            ax.plot(result.tracks[:, j, 0], result.tracks[:, j, 1], lw=0.5, color="k", alpha=0.5)
    fig.colorbar(im, ax=ax, label="passes")
    ax.set_title(title)
    ax.set_aspect("equal")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _load() -> tuple[Any, Any]:
    fleet = parse_fleet(
        (ROOT / "configs/fleet_heterogeneous5.yaml").read_text(), "fleet_heterogeneous5.yaml"
    )
    area = build_area(
        parse_geojson_polygons((ROOT / "configs/pentagon.geojson").read_text(), "pentagon.geojson"),
        source="pentagon.geojson",
        reference_lonlat=fleet.home_lonlat,
    )
    return area, fleet


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="GA only (no CMA-ES comparison)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--population", type=int, default=30)
    ap.add_argument("--generations", type=int, default=48)
    args = ap.parse_args(argv)
    console = Console(highlight=False)
    OUT.mkdir(parents=True, exist_ok=True)
    load0 = os.getloadavg()[0]
    area, fleet = _load()
    sim = SimOptions()

    t = time.perf_counter()
    default_plan = plan(area, fleet, PlanOptions(seed=args.seed))
    plan_wall = time.perf_counter() - t

    # one simulated pentagon mission, wall time (best of 3)
    walls, cpus = [], []
    for _ in range(3):
        t, c = time.perf_counter(), time.process_time()
        simulate_plan(default_plan, SimOptions(keep_rasters=False), seed=args.seed)
        walls.append(time.perf_counter() - t)
        cpus.append(time.process_time() - c)
    sim_mission_s = min(walls)
    sim_mission_cpu_s = min(cpus)

    definition = FLOCK_DEFINITION.format(retarget=sim.retarget_s, target=sim.target_coverage)
    console.print(f"[bold]unoptimised[/bold]: {definition}")
    t = time.perf_counter()
    flock = simulate_flock(
        area,
        plan_home_en(default_plan),
        fleet.altitude_m,
        fleet.vehicles,
        RUNS,
        sim,
        seed=args.seed,
    )
    flock_wall = time.perf_counter() - t
    unopt = _stats(flock)

    default_runs = _stats(simulate_plan([default_plan] * RUNS, sim, seed=args.seed))

    histories = []
    compare: dict[str, Any] = {}
    optimisers = ["ga"] if args.quick else ["ga", "cmaes"]
    results = {}
    with ProcessPoolExecutor(max_workers=2) as pool:
        for name in optimisers:
            opts = OptimizeOptions(
                optimizer=name,
                population=args.population,
                generations=args.generations,
                seed=args.seed,
            )
            res = optimise(area, fleet, default_plan, opts, executor=pool)
            results[name] = res
            histories.append((name.upper(), list(res.history), "o-" if name == "ga" else "s-"))
    ga = results["ga"]
    ga_wall_s = ga.wall_s
    opt_plans = {}
    opt_stats = {}
    for name, res in results.items():
        p = plan(area, res.fleet, PlanOptions(seed=args.seed))
        opt_plans[name] = p
        runs = simulate_plan([p] * RUNS, sim, seed=args.seed)
        opt_stats[name] = _stats(runs)
        compare[name] = {
            "evaluations": res.evaluations,
            "wall_s": round(res.wall_s, 2),
            "surrogate_best_s": res.metrics["time_s"],
            "plan_predicted_s": p.predicted_mission_time_s,
            "simulated_mean_s": opt_stats[name]["mean_s"],
        }
        if name == "ga":
            _heatmap_png(
                runs[0],
                "optimised (GA recipes): pass counts, run 1",
                OUT / "paper_heatmap_optimised.png",
            )
    opt = opt_stats["ga"]
    best_plan = opt_plans["ga"]
    _heatmap_png(
        flock[0], "unoptimised flock: pass counts, run 1", OUT / "paper_heatmap_unoptimised.png"
    )
    _runs_png(
        unopt["times_s"],
        "unoptimised swarm: scan time per run (Fig. 6)",
        OUT / "paper_fig6_unoptimised.png",
        "tab:red",
    )
    _runs_png(
        opt["times_s"],
        "optimised swarm: scan time per run (Fig. 7)",
        OUT / "paper_fig7_optimised.png",
        "tab:blue",
    )
    _progress_png(histories, OUT / "paper_fig4_progress.png", "GA progress (Fig. 4)")

    ratio = unopt["mean_s"] / opt["mean_s"] if unopt["mean_s"] and opt["mean_s"] else None
    lb = best_plan.lower_bound_time_s
    efficiency = lb / opt["mean_s"] if opt["mean_s"] else None

    table = Table(title="paper experiment: pentagon × fleet_heterogeneous5, 10 runs each")
    for col in (
        "configuration",
        "mean s",
        "min s",
        "max s",
        "spread s",
        "coverage",
        "overlap",
        "energy MJ",
        "min sep m",
    ):
        table.add_column(col, justify="left" if col == "configuration" else "right")

    def row(label: str, s: dict[str, Any]) -> None:
        f = lambda x: "-" if x is None else f"{x:,.1f}"  # noqa: E731
        table.add_row(
            label,
            f(s["mean_s"]),
            f(s["min_s"]),
            f(s["max_s"]),
            f(s["spread_s"]),
            f"{100 * s['coverage_mean']:.1f} %",
            f"{100 * s['overlap_mean']:.1f} %",
            f"{s['energy_mean_j'] / 1e6:.2f}",
            f"{s['min_separation_m']:.1f}",
        )

    row("unoptimised flock", unopt)
    row("plan, default recipes", default_runs)
    for name in optimisers:
        row(f"plan + {name.upper()} recipes", opt_stats[name])
    console.print(table)
    console.print(
        f"ratio of means {ratio:.2f} (paper: 175 / 82.77 = 2.11); spread "
        f"{unopt['spread_s']:.1f} s → {opt['spread_s']:.1f} s; lower bound {lb:.1f} s, "
        f"efficiency {efficiency:.3f}"
    )
    for name, c in compare.items():
        console.print(
            f"{name}: {c['evaluations']} evaluations in {c['wall_s']:.1f} s, surrogate best "
            f"{c['surrogate_best_s']:.1f} s, plan predicted {c['plan_predicted_s']:.1f} s, "
            f"simulated mean {c['simulated_mean_s']:.1f} s"
        )
    winner = None
    if len(compare) == 2:
        winner = min(compare, key=lambda k: compare[k]["simulated_mean_s"] or math.inf)
        console.print(
            "at equal evaluation budgets the winner (simulated mean of the planned recipes) "
            f"is {winner}"
        )
    load1 = os.getloadavg()[0]
    checks = [
        ("ratio ≥ 2.1", ratio is not None and ratio >= 2.1),
        ("optimised spread < unoptimised spread", opt["spread_s"] < unopt["spread_s"]),
        ("one simulated mission ≤ 0.2 s", sim_mission_s <= 0.2),
        ("48-generation GA (population ≥ 30) ≤ 60 s", ga_wall_s <= 60.0),
    ]
    for name, ok in checks:
        console.print(f"{'PASS' if ok else 'FAIL'}  {name}")
    console.print(
        f"load average (1 min) at start {load0:.2f}, at end {load1:.2f} on {os.cpu_count()} cores"
    )
    line = {
        "unoptimised_definition": definition,
        "unoptimised_mean_s": unopt["mean_s"],
        "unoptimised_min_s": unopt["min_s"],
        "unoptimised_max_s": unopt["max_s"],
        "unoptimised_spread_s": unopt["spread_s"],
        "optimised_mean_s": opt["mean_s"],
        "optimised_min_s": opt["min_s"],
        "optimised_max_s": opt["max_s"],
        "optimised_spread_s": opt["spread_s"],
        "default_plan_mean_s": default_runs["mean_s"],
        "ratio": ratio,
        "efficiency": efficiency,
        "lower_bound_s": lb,
        "sim_mission_s": round(sim_mission_s, 4),
        "sim_mission_cpu_s": round(sim_mission_cpu_s, 4),
        "ga_wall_s": round(ga_wall_s, 2),
        "ga_evaluations": ga.evaluations,
        "flock_10_runs_wall_s": round(flock_wall, 2),
        "plan_wall_s": round(plan_wall, 2),
        "compare": compare,
        "winner_equal_budget": winner,
        "ga_recipes": {k: {kk: round(vv, 3) for kk, vv in v.items()} for k, v in ga.values.items()},
        "load_avg_start": round(load0, 2),
        "load_avg_end": round(load1, 2),
        "checks": {name: ok for name, ok in checks},
    }
    sys.stdout.write(json.dumps(line, ensure_ascii=False, allow_nan=False) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
