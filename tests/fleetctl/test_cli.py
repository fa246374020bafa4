"""``fleetctl mission plan`` end to end, in a subprocess (``python -m fleetctl``).

A good plan on the bundled pentagon with the heterogeneous fleet writes every output file;
every bad input listed in issue 2 gives its one-line ``error: ...`` on stderr, exit status 2
and no traceback. The bad inputs are small files written into tmp_path (``Corpus``); they all
fail before planning, so each run costs only the interpreter's start-up.
"""

from __future__ import annotations

import json
import math
import os
import socket
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[2]
CONFIGS = ROOT / "configs"
PENTAGON = CONFIGS / "pentagon.geojson"
HETERO = CONFIGS / "fleet_heterogeneous5.yaml"

SUMMARY_KEYS = {
    "coverage",
    "overlap",
    "gap_area_m2",
    "predicted_mission_time_s",
    "lower_bound_time_s",
    "efficiency",
    "strategy",
    "alternatives",
    "subregions",
    "vehicles",
}
VEHICLE_KEYS = {"id", "recipe", "waypoint_count", "path_length_m", "predicted_time_s", "area_m2"}


def run_cli(*args: str | Path, timeout: float = 120.0) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
    env.setdefault("COLUMNS", "120")
    return subprocess.run(
        [sys.executable, "-m", "fleetctl", *map(str, args)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
        stdin=subprocess.DEVNULL,
    )


def assert_one_line_error(proc: subprocess.CompletedProcess[str], *words: str) -> str:
    """Exit 2, nothing but ``error: <one line>`` on stderr, no traceback; returns the line."""
    assert proc.returncode == 2, (proc.returncode, proc.stdout, proc.stderr)
    assert "Traceback" not in proc.stderr + proc.stdout, proc.stderr
    lines = proc.stderr.splitlines()
    assert len(lines) == 1, proc.stderr
    line = lines[0]
    assert line.startswith("error: "), line
    for word in words:
        assert word in line, (word, line)
    return line


# ------------------------------------------------------------------------------- corpus

HOME_LON, HOME_LAT = 30.5234, 50.4501  # home of every configs/ fleet
# A ~700 m x 1100 m square just north-east of home (lon, lat).
SQUARE = [[30.525, 50.452], [30.535, 50.452], [30.535, 50.462], [30.525, 50.462], [30.525, 50.452]]

FLEET = """\
home: {lat: 50.4501, lon: 30.5234, alt: 0}
altitude_m: 40
sidelap: 0.05
recipes:
  wide:
    perception_radius_m: 200
    speed_mps: {min: 6, max: 12, default: 10}
    cohesion: 0.2
    alignment: 0.3
    separation: 0.8
    random_steering: 0.02
    self_propulsion: 0.5
    scan_width_m: {min: 40, max: 60, default: 50}
    endurance_s: 1800
vehicles:
  - {id: uav1, recipe: wide, connection: "udpin://0.0.0.0:14541"}
  - {id: uav2, recipe: wide, connection: "udpin://0.0.0.0:14542"}
"""


def polygon(*rings: list[list[float]]) -> str:
    return json.dumps({"type": "Polygon", "coordinates": [list(r) for r in rings]})


def fleet_with(old: str, new: str) -> str:
    assert old in FLEET
    return FLEET.replace(old, new, 1)


@dataclass(frozen=True)
class Case:
    """One bad input: the files' texts (None = a good default / no file) and the words its
    error line must contain."""

    area: str | None = None
    fleet: str | None = None
    no_fly: str | None = None
    words: tuple[str, ...] = ()


class Corpus:
    """Writes a case's files into a directory and gives the CLI arguments for them."""

    def __init__(self, root: Path) -> None:
        self.root = root

    def write(self, name: str, text: str) -> Path:
        path = self.root / name
        path.write_text(text, encoding="utf-8")
        return path

    def args(self, case: Case) -> list[str | Path]:
        area = self.write("area.geojson", case.area if case.area is not None else polygon(SQUARE))
        fleet = self.write("fleet.yaml", case.fleet if case.fleet is not None else FLEET)
        args: list[str | Path] = ["mission", "plan", "--area", area, "--fleet", fleet]
        if case.no_fly is not None:
            args += ["--no-fly", self.write("no_fly.geojson", case.no_fly)]
        return [*args, "--out", self.root / "out"]


@pytest.fixture
def corpus(tmp_path: Path) -> Corpus:
    return Corpus(tmp_path)


BOWTIE = [[30.525, 50.452], [30.535, 50.462], [30.535, 50.452], [30.525, 50.462], [30.525, 50.452]]
BIG_NO_FLY = [[30.52, 50.451], [30.54, 50.451], [30.54, 50.47], [30.52, 50.47], [30.52, 50.451]]
SMALL_NO_FLY = [[30.53, 50.455], [30.531, 50.455], [30.531, 50.456], [30.53, 50.455]]
AROUND_HOME = [
    [30.52, 50.449],
    [30.527, 50.449],
    [30.527, 50.451],
    [30.52, 50.451],
    [30.52, 50.449],
]
# ~43 km x 44 km around home: far more than two drones scan on one battery.
HUGE = [[30.3, 50.3], [30.9, 50.3], [30.9, 50.7], [30.3, 50.7], [30.3, 50.3]]

BAD_INPUTS: dict[str, Case] = {
    "invalid json": Case(
        area='{"type": "Polygon", "coordinates": [[',
        words=("area.geojson: not valid JSON at line 1", "GeoJSON"),
    ),
    "not geojson": Case(area='{"name": "my area"}', words=("area.geojson: not GeoJSON",)),
    "not geojson (array)": Case(area="[1, 2, 3]", words=("not GeoJSON", "an array")),
    "point instead of polygon": Case(
        area=json.dumps({"type": "Point", "coordinates": [HOME_LON, HOME_LAT]}),
        words=("'Point'", "not supported"),
    ),
    "self-intersecting ring": Case(
        area=polygon(BOWTIE),
        words=("self-intersecting", "coordinates[0]", "at lon 30.530000, lat 50.457000"),
    ),
    "fewer than 3 distinct points": Case(
        area=polygon([SQUARE[0], SQUARE[1], SQUARE[0], SQUARE[1]]),
        words=("only 2 distinct points", "at least 3"),
    ),
    "empty after no-fly": Case(
        no_fly=polygon(BIG_NO_FLY), words=("nothing left to scan", "no-fly zones cover")
    ),
    "coordinates out of range": Case(
        area=polygon([[200.0, 50.452], *SQUARE[1:4], [200.0, 50.452]]),
        words=("coordinates[0][0] = [200, 50.452]", "outside lon ±180 / lat ±90"),
    ),
    "swapped lat/lon (far from home)": Case(
        area=polygon([[lat, lon] for lon, lat in SQUARE]),
        words=("swapped", "[lat, lon] order", "km from home"),
    ),
    "swapped lat/lon (latitude beyond 90)": Case(
        area=polygon([[50.45, 130.5], [50.46, 130.5], [50.46, 130.52], [50.45, 130.5]]),
        words=("swapped", "[lat, lon] order", "latitude 130.5"),
    ),
    "swapped no-fly zone": Case(
        no_fly=polygon([[lat, lon] for lon, lat in BIG_NO_FLY]),
        words=("no-fly zone", "swapped"),
    ),
    "area too big for endurance": Case(
        area=polygon(HUGE), words=("too big for fleet", "km²", "on one battery")
    ),
    "invalid yaml": Case(
        fleet=fleet_with("altitude_m: 40", "altitude_m: [40"),
        words=("fleet.yaml: invalid YAML at line 3",),
    ),
    "unknown recipe": Case(
        fleet=fleet_with("recipe: wide", "recipe: narrow"),
        words=("fleet.yaml", "vehicles[0].recipe = 'narrow'", "wide"),
    ),
    "out-of-range value": Case(
        fleet=fleet_with("{min: 40, max: 60, default: 50}", "{min: 40, max: 600, default: 50}"),
        words=("fleet.yaml", "recipes.wide.scan_width_m.max = 600", "[1, 500] m"),
    ),
    "default outside its own range": Case(
        fleet=fleet_with("default: 10}", "default: 14}"),
        words=("recipes.wide.speed_mps.default = 14", "[6, 12]"),
    ),
    "duplicate vehicle ids": Case(
        fleet=fleet_with(
            '{id: uav2, recipe: wide, connection: "udpin://0.0.0.0:14542"}',
            '{id: uav1, recipe: wide, connection: "udpin://0.0.0.0:14542"}',
        ),
        words=("vehicles[1].id = 'uav1'", "already used by vehicles[0]"),
    ),
    "empty fleet file": Case(fleet="", words=("fleet.yaml: the file is empty",)),
    "home inside a no-fly zone": Case(
        no_fly=polygon(AROUND_HOME),
        words=("home", "inside a no-fly zone"),
    ),
    "ring across the antimeridian": Case(
        area=polygon([[179.99, -16.5], [-179.99, -16.5], [-179.99, -16.49], [179.99, -16.5]]),
        words=("crosses the antimeridian", "coordinates[0][0]", "split it there"),
    ),
    "absurd vehicle speed": Case(
        fleet=fleet_with("{min: 6, max: 12, default: 10}", "{min: 6, max: 1200, default: 10}"),
        words=("recipes.wide.speed_mps.max = 1200",),
    ),
}


@pytest.mark.parametrize("name", list(BAD_INPUTS))
def test_bad_input_gives_one_line_error_and_exit_2(name: str, corpus: Corpus) -> None:
    case = BAD_INPUTS[name]
    proc = run_cli(*corpus.args(case))
    assert_one_line_error(proc, *case.words)
    assert not (corpus.root / "out").exists()  # nothing is written for a rejected input


# ------------------------------------------------------------------ mission fly: connections
def _fly_args(corpus: Corpus, first: str, second: str) -> list[str | Path]:
    fleet = FLEET.replace('"udpin://0.0.0.0:14541"', f'"{first}"').replace(
        '"udpin://0.0.0.0:14542"', f'"{second}"'
    )
    args = corpus.args(Case(fleet=fleet))
    args[1] = "fly"
    return args


def test_fly_with_a_port_already_in_use_is_one_line_before_planning(corpus: Corpus) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as holder:
        holder.bind(("127.0.0.1", 0))
        port = holder.getsockname()[1]
        args = _fly_args(corpus, f"udpin://127.0.0.1:{port}", "udpout://127.0.0.1:9")
        line = assert_one_line_error(run_cli(*args), "vehicle uav1", f"127.0.0.1:{port}")
    assert "Address already in use" in line and "another port" in line
    assert not (corpus.root / "out").exists()  # failed before the planning


def test_fly_with_a_host_that_does_not_resolve_is_one_line_before_planning(
    corpus: Corpus,
) -> None:
    args = _fly_args(corpus, "udpout://127.0.0.1:9", "udpout://no-such-host.invalid:14550")
    line = assert_one_line_error(run_cli(*args), "vehicle uav2", "cannot resolve host")
    assert "no-such-host.invalid" in line
    assert not (corpus.root / "out").exists()


# ------------------------------------------------------------------------ file problems


@pytest.mark.parametrize("which", ["--area", "--fleet", "--no-fly"])
def test_missing_input_file_is_named(which: str, corpus: Corpus) -> None:
    args = corpus.args(Case(no_fly=polygon(SMALL_NO_FLY)))
    missing = corpus.root / "nowhere" / "missing.file"
    args[args.index(which) + 1] = missing
    what = {"--area": "area", "--fleet": "fleet", "--no-fly": "no-fly zone"}[which]
    assert_one_line_error(run_cli(*args), f"{missing}: no such {what} file")


def test_directory_instead_of_file_is_named(corpus: Corpus) -> None:
    args = corpus.args(Case())
    args[args.index("--fleet") + 1] = corpus.root
    assert_one_line_error(run_cli(*args), f"{corpus.root}: the fleet is a directory")


def test_binary_file_is_not_text(corpus: Corpus) -> None:
    args = corpus.args(Case())
    binary = corpus.root / "area.bin"
    binary.write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe\x00")
    args[args.index("--area") + 1] = binary
    assert_one_line_error(run_cli(*args), f"{binary}: the area file is not UTF-8 text")


@pytest.mark.skipif(
    not hasattr(os, "geteuid") or os.geteuid() == 0, reason="root reads unreadable files"
)
def test_unreadable_file_is_named(corpus: Corpus) -> None:
    args = corpus.args(Case())
    area = Path(args[args.index("--area") + 1])
    area.chmod(0)
    try:
        assert_one_line_error(run_cli(*args), f"{area}: permission denied")
    finally:
        area.chmod(0o644)


def test_output_path_that_is_a_file_is_refused_before_planning(corpus: Corpus) -> None:
    args = corpus.args(Case())
    taken = corpus.write("taken.txt", "not a directory")
    args[args.index("--out") + 1] = taken
    assert_one_line_error(run_cli(*args), f"{taken}: the output path exists and is not a directory")


@pytest.mark.parametrize(
    ("option", "value", "words"),
    [
        ("--target-coverage", "1.5", ("target coverage 1.5", "(0, 1]")),
        ("--sidelap", "0.7", ("sidelap 0.7", "[0, 0.5)")),
    ],
)
def test_out_of_range_plan_option_is_one_line(
    option: str, value: str, words: tuple[str, ...], corpus: Corpus
) -> None:
    assert_one_line_error(run_cli(*corpus.args(Case()), option, value), *words)


@pytest.mark.parametrize(
    "extra",
    [
        ["--strategy", "fastest"],
        ["--split", "equal"],
        ["--subregions", "0"],
        ["--workers", "0"],
        ["--bogus"],
    ],
)
def test_usage_errors_exit_2_without_traceback(extra: list[str], corpus: Corpus) -> None:
    proc = run_cli(*corpus.args(Case()), *extra)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    assert "Usage:" in proc.stderr


def test_missing_required_option_is_a_usage_error() -> None:
    proc = run_cli("mission", "plan", "--area", PENTAGON)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert "--fleet" in proc.stderr or "--out" in proc.stderr


# ------------------------------------------------------------------------------ help & fast


def test_help_of_every_level() -> None:
    top = run_cli("--help")
    assert top.returncode == 0 and "mission" in top.stdout
    mission = run_cli("mission", "--help")
    assert mission.returncode == 0 and "plan" in mission.stdout
    plan = run_cli("mission", "plan", "--help")
    assert plan.returncode == 0
    options = "--area --fleet --no-fly --target-coverage --strategy --split --sidelap"
    for option in [*options.split(), "--subregions", "--sweep-angle", "--seed", "--out", "--json"]:
        assert option in plan.stdout, option


def test_cli_module_imports_no_heavy_library() -> None:
    code = (
        "import sys, fleetctl.cli; "
        "heavy = [m for m in ('matplotlib', 'shapely', 'sklearn', 'pyproj', 'mission.plan') "
        "if m in sys.modules]; print(heavy); sys.exit(1 if heavy else 0)"
    )
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_choices_mirror_the_planner() -> None:
    from fleetctl.cli import Split, Strategy
    from mission.plan import SPLITS, STRATEGIES

    assert tuple(s.value for s in Strategy) == STRATEGIES
    assert tuple(s.value for s in Split) == SPLITS


# ------------------------------------------------------------------------------ good plans


def _read_json(path: Path) -> Any:
    return json.loads(path.read_text(encoding="utf-8"))


def test_good_plan_writes_every_output(tmp_path: Path) -> None:
    out = tmp_path / "pentagon"
    proc = run_cli("mission", "plan", "--area", PENTAGON, "--fleet", HETERO, "--out", out)
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr

    summary = _read_json(out / "summary.json")
    assert summary.keys() >= SUMMARY_KEYS
    assert summary["strategy"] in ("regions", "swarm")
    assert set(summary["alternatives"]) == {"regions", "swarm"}
    assert 0.95 <= summary["coverage"] <= 1.0
    assert 0.0 < summary["efficiency"] <= 1.0
    ids = [v["id"] for v in summary["vehicles"]]
    assert ids == ["uav1", "uav2", "uav3", "uav4", "uav5"]
    for v in summary["vehicles"]:
        assert v.keys() >= VEHICLE_KEYS
    for s in summary["subregions"]:
        assert s.keys() >= {"id", "order", "area_m2"}

    for vid in ids:
        qgc = _read_json(out / f"{vid}.plan")
        assert qgc["fileType"] == "Plan" and qgc["mission"]["items"]
        wpl = (out / f"{vid}.waypoints").read_text(encoding="utf-8").splitlines()
        assert wpl[0].startswith("QGC WPL 110") and len(wpl) > 3
    geo = _read_json(out / "plan.geojson")
    assert geo["type"] == "FeatureCollection" and geo["features"]
    assert (out / "heatmap.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    # The table and the summary figures.
    figures = ["coverage", "overlap", "gap", "lower bound", "efficiency", "planning time"]
    for word in ["uav1", "uav5", "scout", "heavy", *figures, out.name]:
        assert word in proc.stdout, word
    other = "swarm" if summary["strategy"] == "regions" else "regions"
    assert f"other: {other}" in proc.stdout


def _rectangle(path: Path, east_m: float = 600.0, north_m: float = 400.0) -> Path:
    """A rectangle 100 m north-east of the bundled fleets' home (50.4501 N, 30.5234 E)."""
    lat0, lon0 = 50.4501, 30.5234
    d_lat, d_lon = 1 / 111_132, 1 / (111_132 * math.cos(math.radians(lat0)))
    x0, y0 = lon0 + 100 * d_lon, lat0 + 100 * d_lat
    x1, y1 = x0 + east_m * d_lon, y0 + north_m * d_lat
    ring = [[x0, y0], [x1, y0], [x1, y1], [x0, y1], [x0, y0]]
    path.write_text(json.dumps({"type": "Polygon", "coordinates": [ring]}), encoding="utf-8")
    return path


def test_json_output_and_options_reach_the_planner(tmp_path: Path) -> None:
    out = tmp_path / "swarm"
    area = _rectangle(tmp_path / "area.geojson")
    proc = run_cli(
        "mission", "plan", "--area", area, "--fleet", HETERO, "--out", out,
        "--strategy", "swarm", "--subregions", "3", "--seed", "1", "--target-coverage", "0.9",
        "--json",
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    printed = json.loads(proc.stdout)
    assert printed == _read_json(out / "summary.json")
    assert printed["strategy"] == "swarm"
    assert set(printed["alternatives"]) == {"swarm"}
    assert len(printed["subregions"]) == 3
    assert printed["target_coverage"] == 0.9
    assert printed["coverage"] >= 0.9


def test_planner_processes_do_not_change_the_plan(tmp_path: Path) -> None:
    """``--workers`` forks the lane-direction search; one or two processes write the same
    plan (all but the planning time)."""
    area = _rectangle(tmp_path / "area.geojson")
    summaries = []
    for workers in ("1", "2"):
        out = tmp_path / f"w{workers}"
        proc = run_cli(
            "mission", "plan", "--area", area, "--fleet", HETERO, "--out", out,
            "--strategy", "regions", "--workers", workers,
        )  # fmt: skip
        assert proc.returncode == 0, proc.stderr
        summary = _read_json(out / "summary.json")
        summary.pop("planning_time_s")
        summaries.append(summary)
    assert summaries[0] == summaries[1]
    assert (tmp_path / "w1" / "plan.geojson").read_text() == (
        tmp_path / "w2" / "plan.geojson"
    ).read_text()
