"""The trace's columns are declared once (payloadstl.columns) and everything reads them by name."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from payloadstl.columns import (
    ESTIMATE_COLUMNS,
    KINDS,
    TRACE_COLUMNS,
    TRACE_SCHEMA,
    row_of,
    schema,
    unit_of,
)


def test_every_column_has_a_kind_a_meaning_and_a_unit_or_none_on_purpose():
    for c in schema(4):
        assert c.kind in KINDS and c.doc, c
        assert c.unit in {"", "s", "m", "m/s", "m/s^2", "rad", "us", "N"}, c
        assert unit_of(c.name) == c.unit
    assert unit_of("uav7_thrust") == "N" and unit_of("zz") is None
    assert len(set(TRACE_COLUMNS + ESTIMATE_COLUMNS)) == len(TRACE_COLUMNS) + len(ESTIMATE_COLUMNS)


def test_a_row_is_built_by_name_and_a_missing_column_is_named():
    values = {c.name: float(k) for k, c in enumerate(TRACE_SCHEMA)}
    assert row_of(values) == [float(k) for k in range(len(TRACE_SCHEMA))]
    del values["lean"]
    with pytest.raises(KeyError, match="lean"):
        row_of(values)


def test_the_readme_lists_every_trace_column():
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text(encoding="utf-8")
    listed = readme[readme.index("- `trace.csv`") : readme.index("- `summary.json`")]
    names = set(re.findall(r"[a-z_0-9]+", listed))
    missing = [c for c in TRACE_COLUMNS if c not in names]
    assert not missing, f"README's trace.csv entry lacks {missing}"


def test_a_flight_writes_the_schema_in_order(tmp_path):
    from payloadstl.flight import fly
    from payloadstl.scenario import load_scenario

    flight = fly(load_scenario("delivery", ["backend.name=analytic", "duration=2"]))
    names = list(flight.trace.keys())
    assert names == [c.name for c in schema(4, sensors=False)]


def test_the_planned_scene_is_read_once_into_typed_objects():
    from payloadstl.barriers.synthesis import SynthesisOptions, compile_spec
    from payloadstl.report.scene import scene_of_terms
    from payloadstl.scenario import load_scenario

    sc = load_scenario("obstacle-on-path")
    start = tuple(sc.initial.position)
    compiled = compile_spec(sc.fragment, start, sc.duration, SynthesisOptions(accel_limit=2.0))
    scene = scene_of_terms(t.to_dict() for t in compiled.barrier.terms)
    (ob,) = scene.obstacles
    assert ob.center == (10.0, 0.0, 3.0) and ob.radius == 2.0 and "10" in ob.label
    (tube,) = scene.tubes
    assert len(tube.points()) == len(tube.t) > 2 and tube.points()[-1] == (tube.x[-1], tube.y[-1], tube.z[-1])
