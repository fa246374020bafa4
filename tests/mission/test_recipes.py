"""Recipes and fleet YAML: normalisation to ParamRange, resolution, one-line errors."""

from __future__ import annotations

import dataclasses
import pickle
from typing import Any

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from mission.errors import FleetConfigError
from mission.recipes import (
    KINETIC_PARAMETERS,
    Fleet,
    ParamRange,
    Recipe,
    VehicleSpec,
    parse_fleet,
)

BASE = """\
home: {lat: 50.4501, lon: 30.5234, alt: 0}
altitude_m: 40
sidelap: 0.05
recipes:
  wide:
    perception_radius_m: 200
    speed_mps:    {min: 6, max: 12, default: 10}
    cohesion: 0.2
    alignment: 0.3
    separation: 0.8
    random_steering: 0.02
    self_propulsion: 0.5
    scan_width_m: {min: 40, max: 60, default: 50}
    endurance_s: 1800
vehicles:
  - {id: uav1, recipe: wide, connection: "udpin://0.0.0.0:14541"}
"""


def data() -> dict[str, Any]:
    return yaml.safe_load(BASE)


def dump(d: dict[str, Any]) -> str:
    return yaml.safe_dump(d, sort_keys=False)


def error_of(text: str) -> str:
    with pytest.raises(FleetConfigError) as info:
        parse_fleet(text, "configs/f.yaml")
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith("configs/f.yaml: ")
    return message


# --------------------------------------------------------------------------- valid


def test_base_fleet_resolves_to_recipe_defaults() -> None:
    fleet = parse_fleet(BASE, "configs/f.yaml")
    assert isinstance(fleet, Fleet)
    assert fleet.source == "configs/f.yaml"
    assert fleet.home_lonlat == (30.5234, 50.4501)
    assert (fleet.home_alt_m, fleet.altitude_m, fleet.sidelap) == (0.0, 40.0, 0.05)
    (v,) = fleet.vehicles
    assert isinstance(v, VehicleSpec)
    assert (v.id, v.recipe_name, v.connection, v.autopilot) == (
        "uav1",
        "wide",
        "udpin://0.0.0.0:14541",
        "auto",
    )
    assert (v.scan_width_m, v.speed_mps, v.max_scan_speed_mps) == (50.0, 10.0, 12.0)
    # omitted KP3/KP4: 0.2 x speed default, 1.25 x speed max
    assert v.min_speed_mps == pytest.approx(2.0)
    assert v.max_speed_mps == pytest.approx(15.0)
    assert (v.accel_mps2, v.climb_rate_mps, v.corner_tolerance_m, v.cruise_power_w) == (
        3.0,
        3.0,
        2.0,
        400.0,
    )
    assert v.endurance_s == 1800.0


def test_kinetic_parameters_are_the_ten_kps_as_ranges() -> None:
    assert len(KINETIC_PARAMETERS) == 10
    assert KINETIC_PARAMETERS[0] == "perception_radius_m"
    assert KINETIC_PARAMETERS[1] == "speed_mps" and KINETIC_PARAMETERS[-1] == "scan_width_m"
    recipe = parse_fleet(BASE, "f.yaml").recipes["wide"]
    assert isinstance(recipe, Recipe)
    for name in KINETIC_PARAMETERS:
        assert isinstance(getattr(recipe, name), ParamRange)
    assert recipe.cohesion == ParamRange(0.2, 0.2, 0.2) and recipe.cohesion.is_fixed
    assert recipe.speed_mps == ParamRange(6.0, 12.0, 10.0) and not recipe.speed_mps.is_fixed
    assert list(recipe.kinetic()) == list(KINETIC_PARAMETERS)
    with pytest.raises(ValueError):
        recipe.model_copy().__setattr__("endurance_s", 5.0)


def test_param_range_helpers() -> None:
    r = ParamRange(6.0, 12.0, 10.0)
    assert r.clip(20.0) == 12.0 and r.clip(1.0) == 6.0 and r.contains(7.0)
    assert ParamRange.fixed(3.0) == ParamRange(3.0, 3.0, 3.0)
    with pytest.raises(ValueError):
        ParamRange(1.0, 2.0, 3.0)


def test_optional_fields_and_explicit_speed_limits() -> None:
    d = data()
    d["recipes"]["wide"].update(
        min_speed_mps={"min": 1, "max": 3, "default": 2},
        max_speed_mps=14,
        accel_mps2=2.5,
        climb_rate_mps=4,
        corner_tolerance_m=1,
        cruise_power_w=550,
    )
    d["vehicles"][0]["autopilot"] = "px4"
    v = parse_fleet(dump(d), "f.yaml").vehicles[0]
    assert (v.min_speed_mps, v.max_speed_mps, v.accel_mps2, v.climb_rate_mps) == (2, 14, 2.5, 4)
    assert (v.corner_tolerance_m, v.cruise_power_w, v.autopilot) == (1, 550, "px4")


def test_default_min_speed_never_exceeds_speed_min() -> None:
    d = data()
    d["recipes"]["wide"]["speed_mps"] = {"min": 1, "max": 20, "default": 20}
    recipe = parse_fleet(dump(d), "f.yaml").recipes["wide"]
    assert recipe.min_speed_mps.default == 1.0  # not 0.2 x 20 = 4 > speed min
    assert recipe.max_speed_mps.default == 25.0


def test_sidelap_defaults_to_zero_and_home_alt_to_zero() -> None:
    d = data()
    del d["sidelap"]
    del d["home"]["alt"]
    fleet = parse_fleet(dump(d), "f.yaml")
    assert fleet.sidelap == 0.0 and fleet.home_alt_m == 0.0


def test_with_params_and_pickling() -> None:
    fleet = parse_fleet(BASE, "f.yaml")
    v = fleet.vehicles[0]
    w = v.with_params(speed_mps=11.0, scan_width_m=55.0)
    assert (w.speed_mps, w.scan_width_m, v.speed_mps) == (11.0, 55.0, 10.0)
    assert w == dataclasses.replace(v, speed_mps=11.0, scan_width_m=55.0)
    clone = pickle.loads(pickle.dumps(fleet))
    assert clone.vehicles == fleet.vehicles and clone.recipes["wide"] == fleet.recipes["wide"]
    with pytest.raises(dataclasses.FrozenInstanceError):
        v.speed_mps = 1.0  # type: ignore[misc]


# --------------------------------------------------------------------------- errors


def replaced(old: str, new: str) -> str:
    assert old in BASE
    return BASE.replace(old, new, 1)


@pytest.mark.parametrize(
    ("text", "words"),
    [
        (
            replaced("default: 10}", "default: 14}"),
            ["recipes.wide.speed_mps.default = 14 is outside min..max [6, 12]", "set it within"],
        ),
        (
            replaced("{min: 6, max: 12", "{min: 6, max: 50"),
            ["recipes.wide.speed_mps.max = 50", "allowed range [0.1, 40] m/s"],
        ),
        (
            replaced("{min: 6, max: 12", "{min: 13, max: 12"),
            ["recipes.wide.speed_mps.min = 13", "greater than max = 12"],
        ),
        (replaced("cohesion: 0.2", "cohesion: 1.5"), ["recipes.wide.cohesion = 1.5", "[0, 1]"]),
        (replaced("alignment: 0.3", "alignment: -0.1"), ["recipes.wide.alignment = -0.1"]),
        (replaced("separation: 0.8", "separation: 101"), ["separation = 101", "[0, 100]"]),
        (
            replaced("random_steering: 0.02", "random_steering: 0.6"),
            ["random_steering = 0.6", "[0, 0.5]"],
        ),
        (replaced("self_propulsion: 0.5", "self_propulsion: 2"), ["self_propulsion = 2"]),
        (replaced("perception_radius_m: 200", "perception_radius_m: 1001"), ["[0, 1000] m"]),
        (
            replaced("{min: 40, max: 60", "{min: 0.5, max: 60"),
            ["recipes.wide.scan_width_m.min = 0.5", "[1, 500] m"],
        ),
        (replaced("endurance_s: 1800", "endurance_s: 5"), ["endurance_s = 5", "[10, 86400] s"]),
        (replaced("altitude_m: 40", "altitude_m: 1"), ["altitude_m = 1", "[2, 500] m"]),
        (replaced("sidelap: 0.05", "sidelap: 0.5"), ["sidelap = 0.5", "[0, 0.5)"]),
        (replaced("lat: 50.4501", "lat: 95"), ["home.lat = 95", "[-90, 90]"]),
        (replaced("lon: 30.5234", "lon: -181"), ["home.lon = -181", "[-180, 180]"]),
        (replaced("cohesion: 0.2", "cohesion: strong"), ["recipes.wide.cohesion = 'strong'"]),
        (
            replaced("cohesion: 0.2", "cohesion: {min: 0, max: 1}"),
            ["recipes.wide.cohesion.default is missing"],
        ),
        (
            replaced("cohesion: 0.2", "cohesion: {min: 0, max: 1, default: 0.2, step: 1}"),
            ["recipes.wide.cohesion.step is not a known key"],
        ),
        (
            replaced("cohesion: 0.2", "cohesion: {min: 0, max: 1, default: x}"),
            ["recipes.wide.cohesion.default = 'x' is not a number"],
        ),
        (
            replaced("cohesion: 0.2", "cohesion: 0.2\n    colour: red"),
            ["recipes.wide.colour is not a known key", "allowed here", "scan_width_m"],
        ),
        (replaced("altitude_m: 40", "altitude_m: 40\nmode: fast"), ["mode is not a known key"]),
        (replaced("    endurance_s: 1800\n", ""), ["recipes.wide.endurance_s is missing"]),
        (replaced("altitude_m: 40\n", ""), ["altitude_m is missing"]),
        (replaced("recipe: wide", "recipe: narrow"), ["vehicles[0].recipe = 'narrow'", "wide"]),
        (
            replaced("connection:", "autopilot: inav, connection:"),
            ["vehicles[0].autopilot = 'inav'", "auto, px4, ardupilot"],
        ),
        (replaced("{id: uav1", "{id: 'uav 1'"), ["vehicles[0].id = 'uav 1'", "letters"]),
        (replaced("{id: uav1", "{id: 7"), ["vehicles[0].id = 7", "not a text string"]),
        (
            replaced("    endurance_s: 1800\n", "    endurance_s: 1800\n    min_speed_mps: 7\n"),
            ["recipes.wide.min_speed_mps = 7", "speed_mps.min = 6"],
        ),
        (
            replaced("    endurance_s: 1800\n", "    endurance_s: 1800\n    max_speed_mps: 11\n"),
            ["recipes.wide.max_speed_mps = 11", "speed_mps.max = 12"],
        ),
        (
            replaced("endurance_s: 1800", "endurance_s: 1800\n    accel_mps2: 0"),
            ["recipes.wide.accel_mps2 = 0", "[0.1, 20]"],
        ),
        (
            replaced("endurance_s: 1800", "endurance_s: 1800\n    climb_rate_mps: 25"),
            ["recipes.wide.climb_rate_mps = 25", "[0.1, 20] m/s"],
        ),
        (replaced("vehicles:", "  7: {}\nvehicles:"), ["recipes has the key 7", "quote it"]),
        (
            replaced("home: {lat: 50.4501, lon: 30.5234, alt: 0}", "home: [50.4, 30.5]"),
            ["home = [50.4, 30.5] should be a mapping"],
        ),
        (replaced("recipes:\n", "recipes: {}\nx:\n"), ["recipes is empty"]),
    ],
)
def test_bad_values_name_key_path_value_and_range(text: str, words: list[str]) -> None:
    msg = error_of(text)
    for w in words:
        assert w in msg, msg


def test_vehicles_empty_duplicate_ids_and_connections() -> None:
    d = data()
    d["vehicles"] = []
    assert "vehicles is empty" in error_of(dump(d))
    d = data()
    d["vehicles"].append(dict(d["vehicles"][0], connection="udpin://0.0.0.0:14542"))
    msg = error_of(dump(d))
    assert "vehicles[1].id = 'uav1' is already used by vehicles[0]" in msg
    d = data()
    d["vehicles"].append(dict(d["vehicles"][0], id="uav2"))
    msg = error_of(dump(d))
    assert "vehicles[1].connection" in msg and "already used by vehicles[0]" in msg


def test_invalid_yaml_gives_line_number() -> None:
    msg = error_of(BASE.replace("altitude_m: 40", "altitude_m: [40", 1))
    assert "invalid YAML" in msg and "line 3" in msg
    msg = error_of("home:\n  lat: 1\n   lon: 2\n")
    assert "invalid YAML at line" in msg


def test_duplicate_keys_are_rejected() -> None:
    msg = error_of(BASE.replace("sidelap: 0.05", "sidelap: 0.05\nsidelap: 0.1", 1))
    assert "duplicate key 'sidelap' at line 4" in msg and "first at line 3" in msg


@pytest.mark.parametrize(
    ("text", "words"),
    [("", ["empty"]), ("- a\n- b\n", ["top level is a list"]), ("42\n", ["top level"])],
)
def test_top_level_must_be_a_mapping(text: str, words: list[str]) -> None:
    msg = error_of(text)
    assert "must be a mapping" in msg
    for w in words:
        assert w in msg


def test_yaml_merge_keys_are_allowed() -> None:
    text = BASE.replace("recipes:\n  wide:\n", "recipes:\n  wide: &w\n", 1).replace(
        "vehicles:", "  wide2:\n    <<: *w\n    endurance_s: 900\nvehicles:", 1
    )
    fleet = parse_fleet(text, "f.yaml")
    assert fleet.recipes["wide2"].endurance_s == 900 and fleet.recipes["wide"].endurance_s == 1800


yaml_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(10**6), 10**6)
    | st.floats(allow_nan=True)
    | st.text(max_size=8),
    lambda children: (
        st.lists(children, max_size=3) | st.dictionaries(st.text(max_size=6), children, max_size=3)
    ),
    max_leaves=6,
)
KEY_PATHS = [
    ("home",),
    ("home", "lat"),
    ("altitude_m",),
    ("sidelap",),
    ("recipes",),
    ("recipes", "wide"),
    ("recipes", "wide", "speed_mps"),
    ("recipes", "wide", "speed_mps", "max"),
    ("recipes", "wide", "scan_width_m"),
    ("recipes", "wide", "cohesion"),
    ("vehicles",),
    ("vehicles", 0),
    ("vehicles", 0, "id"),
    ("vehicles", 0, "autopilot"),
]


@settings(max_examples=150, deadline=None)
@given(st.sampled_from(KEY_PATHS), yaml_values)
def test_any_value_anywhere_parses_or_gives_one_line_fleet_error(
    path: tuple[str | int, ...], value: Any
) -> None:
    d: Any = data()
    node = d
    for part in path[:-1]:
        node = node[part]
    node[path[-1]] = value
    try:
        parse_fleet(yaml.safe_dump(d), "f.yaml")
    except FleetConfigError as exc:
        assert "\n" not in str(exc) and str(exc).startswith("f.yaml: ")


def test_vehicles_behind_a_router_share_a_connection_with_distinct_sysids() -> None:
    d = data()
    d["vehicles"] = [
        dict(d["vehicles"][0], id="a", connection="udpin://0.0.0.0:14550", sysid=1),
        dict(d["vehicles"][0], id="b", connection="udpin://0.0.0.0:14550", sysid=2),
    ]
    fleet = parse_fleet(dump(d), "f.yaml")
    assert [v.sysid for v in fleet.vehicles] == [1, 2]
    d["vehicles"][1]["sysid"] = 1
    msg = error_of(dump(d))
    assert "vehicles[1].sysid = 1 is already used by vehicles[0]" in msg
    del d["vehicles"][1]["sysid"]
    assert "or a sysid to each vehicle sharing one" in error_of(dump(d))
    d["vehicles"][1]["sysid"] = 2.5
    assert "vehicles[1].sysid = 2.5 is not a whole number" in error_of(dump(d))
    d["vehicles"][1]["sysid"] = 251
    assert "outside the allowed range 1..250" in error_of(dump(d))


def test_altitude_layers_stagger_vehicles_in_fleet_order() -> None:
    d = data()
    d["vehicles"] = [
        dict(d["vehicles"][0], id=f"v{i}", connection=f"udpin://0.0.0.0:{14541 + i}")
        for i in range(7)
    ]
    d["altitude_step_m"] = 4
    d["altitude_layers"] = 3
    fleet = parse_fleet(dump(d), "f.yaml")
    base = d["altitude_m"]
    assert [v.altitude_m for v in fleet.vehicles] == [base + 4 * (i % 3) for i in range(7)]
    d["altitude_layers"] = 0
    assert "altitude_layers = 0 is outside the allowed range 1..50" in error_of(dump(d))
    d["altitude_layers"], d["altitude_step_m"], d["altitude_m"] = 50, 50, 400
    assert "top layer" in error_of(dump(d))


def test_on_reappear_is_the_fleets_unless_a_vehicle_says_otherwise() -> None:
    d = data()
    d["vehicles"] = [
        dict(d["vehicles"][0], id="v1", connection="udpin://0.0.0.0:14541"),
        dict(d["vehicles"][0], id="v2", connection="udpin://0.0.0.0:14542", on_reappear="rtl"),
    ]
    assert [v.on_reappear for v in parse_fleet(dump(d), "f.yaml").vehicles] == ["rtl", "rtl"]
    d["on_reappear"] = "rejoin"
    assert [v.on_reappear for v in parse_fleet(dump(d), "f.yaml").vehicles] == ["rejoin", "rtl"]
    d["on_reappear"] = "land"
    assert "on_reappear = 'land' is not one of rtl, rejoin" in error_of(dump(d))
    d["on_reappear"] = "rtl"
    d["vehicles"][1]["on_reappear"] = "stay"
    assert "vehicles[1].on_reappear = 'stay' is not one of rtl, rejoin" in error_of(dump(d))
