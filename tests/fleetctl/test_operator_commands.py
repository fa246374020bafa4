"""Operator command validation: geometry properties, reasons, the JSON Schema."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

from hypothesis import given, settings
from hypothesis import strategies as st

from fleetctl.operator_commands import (
    COMMAND_TYPES,
    MAX_SPAN_DEG,
    command_schema,
    parse_command,
)

ROOT = Path(__file__).resolve().parents[2]


def _ring(lon: float, lat: float, radius: float, corners: int, phase: float) -> list[list[float]]:
    """A convex polygon (regular, ``corners`` corners) around (lon, lat), closed."""
    ring = [
        [
            lon + radius * math.cos(phase + 2 * math.pi * k / corners),
            lat + radius * math.sin(phase + 2 * math.pi * k / corners),
        ]
        for k in range(corners)
    ]
    return [*ring, ring[0]]


def _nofly(ring: list[list[float]], **extra: object) -> str:
    polygon = {"type": "Polygon", "coordinates": [ring]}
    return json.dumps(
        {"id": "c", "type": "add_no_fly_zone", "zone_id": "z", "polygon": polygon, **extra}
    )


centres = st.tuples(st.floats(-170.0, 170.0), st.floats(-80.0, 80.0))


@settings(max_examples=60, deadline=None, derandomize=True)
@given(
    centres,
    st.floats(1e-4, MAX_SPAN_DEG / 2.5),
    st.integers(3, 24),
    st.floats(0.0, 2 * math.pi),
)
def test_convex_polygons_are_accepted_as_given(
    centre: tuple[float, float], radius: float, corners: int, phase: float
) -> None:
    ring = _ring(*centre, radius, corners, phase)
    verdict = parse_command(_nofly(ring))
    assert verdict.ok, verdict.reason
    assert verdict.command.polygon.exterior_lonlat() == [tuple(p) for p in ring]


@settings(max_examples=60, deadline=None, derandomize=True)
@given(centres, st.integers(4, 12), st.floats(0.0, 2 * math.pi), st.integers(0, 2))
def test_broken_polygons_are_rejected_with_a_reason(
    centre: tuple[float, float], corners: int, phase: float, defect: int
) -> None:
    ring = _ring(*centre, 0.01, corners, phase)
    if defect == 0:  # open ring
        ring, expected = ring[:-1], "not closed"
    elif defect == 1:  # a position off the globe
        ring[1] = [ring[1][0], 95.0]
        expected = "outside lon [-180, 180], lat [-90, 90]"
    else:  # far too big (swapped or mistyped coordinates)
        ring[1] = [ring[1][0] + 3 * MAX_SPAN_DEG, ring[1][1]]
        expected = "plausible"
    verdict = parse_command(_nofly(ring))
    assert not verdict.ok and verdict.id == "c" and verdict.type == "add_no_fly_zone"
    assert expected in verdict.reason and verdict.reason.startswith("polygon: ")
    assert "\n" not in verdict.reason


json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4)
    ),
    max_leaves=20,
)


@settings(max_examples=80, deadline=None, derandomize=True)
@given(
    st.one_of(
        st.binary(max_size=64),
        json_values.map(json.dumps),
        st.fixed_dictionaries(
            {"id": st.text(max_size=4), "type": st.sampled_from(COMMAND_TYPES)},
            optional={"vehicle": json_values, "zone_id": json_values, "polygon": json_values},
        ).map(json.dumps),
    )
)
def test_any_payload_gives_a_verdict_never_an_exception(payload: str | bytes) -> None:
    verdict = parse_command(payload)
    assert verdict.ok or (verdict.reason and "\n" not in verdict.reason)


def test_degenerate_polygons_and_names() -> None:
    flat = [[30.0, 50.0], [30.1, 50.0], [30.2, 50.0], [30.0, 50.0]]
    assert "not a valid polygon" in parse_command(_nofly(flat)).reason
    bow = [[30.0, 50.0], [30.1, 50.1], [30.1, 50.0], [30.0, 50.1], [30.0, 50.0]]
    assert "Self-intersection" in parse_command(_nofly(bow)).reason
    ring = _ring(30.0, 50.0, 0.01, 4, 0.0)
    assert "zone_id: 'a/b' is not a valid name" in parse_command(_nofly(ring, zone_id="a/b")).reason
    verdict = parse_command(json.dumps({"id": "p", "type": "pause"}))
    assert verdict.ok and verdict.command.vehicle is None
    hole = _ring(30.0, 50.0, 0.001, 4, 0.0)
    with_hole = {
        "id": "h",
        "type": "expand_area",
        "polygon": {"type": "Polygon", "coordinates": [ring, hole]},
    }
    verdict = parse_command(json.dumps(with_hole))
    assert verdict.ok and len(verdict.command.polygon.holes_lonlat()) == 1


def test_schema_names_every_command_and_is_written_on_request(tmp_path: Path) -> None:
    schema = command_schema()
    mapping = schema["discriminator"]["mapping"]
    assert sorted(mapping) == sorted(COMMAND_TYPES)
    for ref in mapping.values():
        definition = schema["$defs"][ref.removeprefix("#/$defs/")]
        assert {"id", "type"} <= set(definition["required"])
        assert definition["additionalProperties"] is False
    out = tmp_path / "schema.json"
    result = subprocess.run(
        [sys.executable, "-m", "fleetctl", "mission", "cmd", "schema", str(out)],
        capture_output=True,
        text=True,
        timeout=30,
        cwd=ROOT,
    )
    assert result.returncode == 0, result.stderr
    assert json.loads(out.read_text()) == schema


BAD_INPUT = [
    (["cmd", "--broker", "http://x", "--mission", "m", "abort"], "is not an mqtt:// or mqtts://"),
    (["cmd", "--broker", "mqtt://h", "--mission", "a/b", "abort"], "--mission 'a/b': use"),
    (["cmd", "--mission", "m", "abort"], "no broker; give --broker"),
    (["cmd", "--broker", "mqtt://h", "--mission", "m", "--timeout", "0", "abort"], "(0, 600]"),
    (["cmd", "--broker", "mqtt://h", "--mission", "m", "rtl", "a b"], "rtl: vehicle: 'a b'"),
    (["cmd", "--broker", "mqtt://h", "--mission", "m", "area-shrink", "/nonexist"], "no such"),
    (["watch", "--broker", "mqtt://h:99999", "--mission", "m"], "has a bad port"),
    (["watch", "--bus-config", "/nonexist", "--mission", "m"], "no such bus config file"),
]


def test_watch_and_cmd_bad_input_is_one_line_and_exit_2() -> None:
    from typer.testing import CliRunner

    from fleetctl.cli import app

    runner = CliRunner()
    for args, words in BAD_INPUT:
        result = runner.invoke(app, ["mission", *args])
        assert result.exit_code == 2, (args, result.output)
        assert result.stderr.startswith("error: ") and words in result.stderr, (args, result.stderr)
        assert result.stderr.count("\n") == 1
