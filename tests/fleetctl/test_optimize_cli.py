"""``fleetctl mission optimize``: bad input, and optimise → plan → simulate round trip."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from mission.recipes import parse_fleet
from tests.fleetctl.test_cli import HETERO, PENTAGON, assert_one_line_error, run_cli

HOMOGENEOUS = PENTAGON.parent / "fleet_homogeneous5.yaml"


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (("--area", "nope.geojson", "--fleet", HETERO), ("nope.geojson", "no such")),
        (("--area", PENTAGON, "--fleet", HETERO, "--population", "1"), ("--population",)),
        (("--area", PENTAGON, "--fleet", HETERO, "--generations", "0"), ("--generations",)),
    ],
)
def test_bad_input_is_one_line_exit_2(args, words, tmp_path: Path) -> None:
    proc = run_cli("mission", "optimize", *args, "--out", tmp_path / "out")
    assert_one_line_error(proc, *words)


def test_fleet_without_ranges_is_refused(tmp_path: Path) -> None:
    text = HOMOGENEOUS.read_text()
    fixed = tmp_path / "fixed.yaml"
    assert parse_fleet(text, "x").vehicles  # valid to begin with
    raw = yaml.safe_load(text)
    for recipe in raw["recipes"].values():
        for key, value in list(recipe.items()):
            if isinstance(value, dict):
                recipe[key] = value["default"]
    fixed.write_text(yaml.safe_dump(raw))
    proc = run_cli(
        "mission", "optimize", "--area", PENTAGON, "--fleet", fixed, "--out", tmp_path / "o"
    )
    assert_one_line_error(proc, "fixed.yaml", "tunable")


@pytest.mark.slow
def test_optimise_then_plan_then_simulate(tmp_path: Path) -> None:
    out = tmp_path / "opt"
    proc = run_cli(
        "mission",
        "optimize",
        "--area",
        PENTAGON,
        "--fleet",
        HETERO,
        "--generations",
        "2",
        "--population",
        "4",
        "--seed",
        "1",
        "--out",
        out,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((out / "optimize.json").read_text())
    assert (out / "ga_progress.png").stat().st_size > 1000
    assert summary["generations_run"] == 2
    assert summary["evaluations"] == 4 + 1 * (4 - 2)
    for g in summary["genes"]:
        assert g["min"] <= g["optimised"] <= g["max"]
    fleet_file = out / "fleet_heterogeneous5_optimised.yaml"
    assert summary["optimised_fleet"] == str(fleet_file)
    # optimize planned the area with the tuned recipes and simulated that plan ...
    opt = summary["optimised_plan"]
    assert opt["simulated_time_s"] is not None and opt["simulated_coverage"] >= 0.95
    assert opt["lower_bound_time_s"] <= opt["simulated_time_s"]
    # ... and mission plan accepts the optimised fleet file and makes the same plan
    planned = run_cli(
        "mission",
        "plan",
        "--area",
        PENTAGON,
        "--fleet",
        fleet_file,
        "--seed",
        "1",
        "--json",
        "--out",
        tmp_path / "plan",
        timeout=300,
    )
    assert planned.returncode == 0, planned.stderr
    plan_summary = json.loads(planned.stdout)
    assert plan_summary["predicted_mission_time_s"] == pytest.approx(
        opt["predicted_mission_time_s"], abs=0.051
    )  # summary.json rounds to 0.1 s
    fleet = parse_fleet(fleet_file.read_text(), str(fleet_file))
    tuned = {(g["recipe"], g["param"]): g["optimised"] for g in summary["genes"]}
    for v in fleet.vehicles:
        assert v.speed_mps == pytest.approx(tuned[(v.recipe_name, "speed_mps")], abs=1e-3)
        assert v.scan_width_m == pytest.approx(tuned[(v.recipe_name, "scan_width_m")], abs=1e-3)
