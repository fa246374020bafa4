"""``fleetctl mission optimize``: tune the fleet's recipe defaults for an area, write the results.

Reads the area (and no-fly zones) and the fleet, plans the area with the default recipes (the
reference: its lane direction and launch point shape the optimiser's surrogate), runs the GA or
CMA-ES of ``mission.optimize`` on worker processes with a rich progress bar, then plans the
area again with the optimised recipes and simulates both plans with chemistry drift
(``mission.simulate``). Writes into ``DIR``:

- ``<fleet>_optimised.yaml`` — the fleet file with the optimised defaults (``mission plan`` and
  ``mission fly`` accept it);
- ``ga_progress.png`` — best and mean mission time per generation (the paper's Fig. 4);
- ``optimize.json`` — options, genes and their values, the history, evaluations, wall time,
  and the default vs optimised plan's predicted and simulated times.
"""

from __future__ import annotations

import json
import math
import os
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import TYPE_CHECKING, Any

from fleetctl.cli import _Failure, _os_reason, load_scan_inputs

if TYPE_CHECKING:
    from mission.recipes import Fleet

__all__ = ["run_optimize"]


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def _progress_png(history: list[Any], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    gens = [h.generation for h in history]
    fig, ax = plt.subplots(figsize=(7, 4), dpi=110)
    ax.plot(gens, [h.best_time_s for h in history], "o-", ms=3, label="best mission time")
    ax.plot(gens, [h.mean_time_s for h in history], "--", label="average mission time")
    ax.set_xlabel("generation")
    ax.set_ylabel("time to target coverage (s)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def run_optimize(
    *,
    area_path: Path,
    fleet_path: Path,
    no_fly_path: Path | None,
    out_dir: Path,
    generations: int,
    population: int,
    optimizer: str,
    seed: int,
    workers: int | None,
    patience: int | None,
    quiet: bool = False,
) -> dict[str, Any]:
    """Run the command; returns the optimize.json content. Raises MissionError or _Failure."""
    if generations < 1:
        raise _Failure(f"--generations {generations}: give at least 1")
    if population < 4:
        raise _Failure(f"--population {population}: give at least 4")
    if workers is not None and workers < 1:
        raise _Failure(f"--workers {workers}: give at least 1")
    from mission.optimize import (
        OptimizeOptions,
        fleet_genes,
        optimise,
        optimised_fleet_yaml,
    )
    from mission.plan import PlanOptions
    from mission.plan import plan as make_plan
    from mission.recipes import parse_fleet
    from mission.simulate import SimOptions, simulate_plan

    def check_tunable(fleet: Fleet) -> None:
        if not fleet_genes(fleet):
            raise _Failure(
                f"{fleet_path}: no recipe has a tunable kinetic parameter; give some of them a "
                "range {min, max, default}"
            )

    area, fleet, fleet_text = load_scan_inputs(
        area_path, fleet_path, no_fly_path, out_dir, check_tunable
    )
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise _Failure(
            f"{out_dir}: cannot create the output directory: {_os_reason(exc)}"
        ) from None

    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    console = Console(stderr=True, highlight=False, quiet=quiet)
    t0 = time.perf_counter()
    plan_opts = PlanOptions(seed=seed)
    with console.status("planning with the default recipes"):
        reference = make_plan(area, fleet, plan_opts)
    opts = OptimizeOptions(
        optimizer=optimizer,
        population=population,
        generations=generations,
        seed=seed,
        patience=patience,
    )
    n_workers = workers or max(1, min(2, os.cpu_count() or 1))
    progress = Progress(
        TextColumn(f"{optimizer}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("best {task.fields[best]}"),
        TimeElapsedColumn(),
        console=console,
        transient=False,
    )
    total = generations
    with progress, ProcessPoolExecutor(max_workers=n_workers) as pool:
        task = progress.add_task("optimise", total=total, best="-")

        def tick(stats: Any) -> None:
            progress.update(task, completed=stats.generation + 1, best=f"{stats.best_time_s:.1f} s")

        result = optimise(area, fleet, reference, opts, executor=pool, progress=tick)
        progress.update(task, completed=total)
    optimised_text = optimised_fleet_yaml(fleet_text, result.genes, result.genome)
    out_fleet = parse_fleet(optimised_text, "optimised fleet")  # must round-trip
    with console.status("planning with the optimised recipes"):
        optimised_plan = make_plan(area, out_fleet, plan_opts)
    sim = SimOptions(keep_rasters=False)
    sim_default = simulate_plan(reference, sim, seed=seed)[0]
    sim_opt = simulate_plan(optimised_plan, sim, seed=seed)[0]

    stem = fleet_path.stem
    fleet_out = out_dir / f"{stem}_optimised.yaml"
    summary: dict[str, Any] = {
        "area": str(area_path),
        "fleet": str(fleet_path),
        "no_fly": str(no_fly_path) if no_fly_path is not None else None,
        "optimised_fleet": str(fleet_out),
        "optimizer": optimizer,
        "population": population,
        "generations": generations,
        "generations_run": len(result.history),
        "stopped": result.stopped,
        "seed": seed,
        "workers": n_workers,
        "evaluations": result.evaluations,
        "optimise_wall_s": round(result.wall_s, 3),
        "total_wall_s": round(time.perf_counter() - t0, 3),
        "fitness": {
            "formula": "F = a*C + b*E/E0 + g*T/T0 (minimised; E0, T0 of the default recipes)",
            "a_coverage": opts.weights.coverage,
            "b_energy": opts.weights.energy,
            "g_time": opts.weights.time,
            "best": _finite(result.fitness),
        },
        "genes": [
            {
                "recipe": g.recipe,
                "param": g.param,
                "min": g.lo,
                "max": g.hi,
                "default": g.default,
                "optimised": round(g.decode(u), 4),
            }
            for g, u in zip(result.genes, result.genome, strict=True)
        ],
        "surrogate": {
            "default": {k: _finite(v) for k, v in result.baseline_metrics.items()},
            "optimised": {k: _finite(v) for k, v in result.metrics.items()},
        },
        "history": [
            {
                "generation": h.generation,
                "best_fitness": _finite(h.best_fitness),
                "mean_fitness": _finite(h.mean_fitness),
                "best_time_s": _finite(h.best_time_s),
                "mean_time_s": _finite(h.mean_time_s),
                "evaluations": h.evaluations,
                "wall_s": round(h.wall_s, 3),
            }
            for h in result.history
        ],
        "default_plan": {
            "strategy": reference.strategy,
            "predicted_mission_time_s": _finite(reference.predicted_mission_time_s),
            "simulated_time_s": _finite(sim_default.time_to_target_s),
            "simulated_coverage": sim_default.coverage,
            "lower_bound_time_s": reference.lower_bound_time_s,
        },
        "optimised_plan": {
            "strategy": optimised_plan.strategy,
            "predicted_mission_time_s": _finite(optimised_plan.predicted_mission_time_s),
            "simulated_time_s": _finite(sim_opt.time_to_target_s),
            "simulated_coverage": sim_opt.coverage,
            "lower_bound_time_s": optimised_plan.lower_bound_time_s,
        },
    }
    try:
        fleet_out.write_text(optimised_text, encoding="utf-8")
        _progress_png(
            list(result.history),
            out_dir / "ga_progress.png",
            f"{optimizer.upper()} progress: {area_path.name} × {fleet_path.name}",
        )
        (out_dir / "optimize.json").write_text(
            json.dumps(summary, indent=2, allow_nan=False) + "\n", encoding="utf-8"
        )
    except OSError as exc:
        where = exc.filename or out_dir
        raise _Failure(f"{where}: cannot write the outputs: {_os_reason(exc)}") from None
    return summary


def print_summary(summary: dict[str, Any]) -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console(highlight=False)
    table = Table(title=f"mission optimize ({summary['optimizer']}): {summary['area']}")
    for col in ("recipe", "parameter", "range", "default", "optimised"):
        table.add_column(col, justify="right" if col in ("default", "optimised") else "left")
    for g in summary["genes"]:
        table.add_row(
            g["recipe"],
            g["param"],
            f"{g['min']:g}..{g['max']:g}",
            f"{g['default']:g}",
            f"{g['optimised']:g}",
        )
    console.print(table)
    d, o = summary["default_plan"], summary["optimised_plan"]

    def fmt(x: float | None) -> str:
        return "never" if x is None else f"{x:,.1f} s"

    console.print(
        f"default recipes:   predicted {fmt(d['predicted_mission_time_s'])}, simulated "
        f"{fmt(d['simulated_time_s'])}\n"
        f"optimised recipes: predicted {fmt(o['predicted_mission_time_s'])}, simulated "
        f"{fmt(o['simulated_time_s'])} (lower bound {fmt(o['lower_bound_time_s'])})\n"
        f"{summary['evaluations']} evaluations in {summary['optimise_wall_s']:.1f} s "
        f"({summary['workers']} workers, stopped: {summary['stopped']})\n"
        f"wrote {summary['optimised_fleet']}, ga_progress.png, optimize.json"
    )
