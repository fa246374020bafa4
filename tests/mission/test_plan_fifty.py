"""The 50-drone fleet on the bundled campus with its no-fly zone (a file of its own: at about
a minute the slowest plan of the mission tests, it runs on a worker beside the others)."""

from __future__ import annotations

from pathlib import Path

from mission.area import build_area, parse_geojson_polygons
from mission.plan import PlanOptions, plan
from mission.recipes import parse_fleet

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def test_fifty_drones_on_the_campus_with_its_no_fly_zone_sweep_little_twice() -> None:
    """Issue 2's targets for the 50-drone fleet on the campus with its no-fly zone: ≥ 99.5 %
    covered, overlap ≤ 3 % beyond the sidelap, efficiency ≥ 0.60. Fifty vehicles split many
    cells' top lanes between them, and the cell above each started at its bottom, sweeping
    a band along the join twice: 4.86 % beyond the sidelap. A plan sweeping too much twice is
    searched again with the cells above meeting split top lanes (``meet_split_tops``), and
    kept when it ranks better: 2.6 %."""
    fleet = parse_fleet((CONFIGS / "fleet_50.yaml").read_text(), "configs/fleet_50.yaml")
    area_ll = parse_geojson_polygons(
        (CONFIGS / "campus_with_hole.geojson").read_text(), "configs/campus_with_hole.geojson"
    )
    no_fly_ll = parse_geojson_polygons(
        (CONFIGS / "campus_no_fly.geojson").read_text(), "campus_no_fly.geojson",
        role="no-fly zone",
    )  # fmt: skip
    area = build_area(
        area_ll, no_fly_ll, source="campus_with_hole.geojson",
        reference_lonlat=fleet.home_lonlat, no_fly_source="campus_no_fly.geojson",
    )  # fmt: skip
    p = plan(area, fleet, PlanOptions(strategy="regions"))
    s = p.sidelap
    assert p.coverage.coverage >= 0.995
    assert p.coverage.overlap - s / (1 - s) <= 0.03
    assert p.efficiency >= 0.60, f"efficiency {p.efficiency:.4f}"
    assert any("split top lane" in note for note in p.notes), p.notes
