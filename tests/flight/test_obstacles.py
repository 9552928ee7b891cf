"""Missions with obstacles, revisits and impossible deadlines: flown, never lost."""

from __future__ import annotations

import math

import numpy as np
import pytest

from payloadstl.barriers import SynthesisOptions, compile_spec
from payloadstl.barriers.terms import BallTerm, TubeTerm
from payloadstl.bench.missions import run_missions
from payloadstl.flight import FlightStatus, fly
from payloadstl.scenario import load_scenario
from payloadstl.stl import check, parse

pytest.importorskip("ruckig")
pytest.importorskip("ompl")

CASES = {
    # a goal behind a ball on the straight line (ended "a UAV tilted 90 deg" in version 2)
    "behind": """
        always[0:40](dist(x, y, z, 8, 0, 3) >= 1.5)
        and eventually[0:20](dist(x, y, z, 16, 0, 3) <= 0.5) and always[20:40](dist(x, y, z, 16, 0, 3) <= 0.5)
    """,
    # two balls on alternate sides of the line
    "alternate": """
        always[0:40](dist(x, y, z, 6, 0.6, 3) >= 1.2) and always[0:40](dist(x, y, z, 12, -0.6, 3) >= 1.2)
        and eventually[0:22](dist(x, y, z, 18, 0, 3) <= 0.6) and always[22:40](dist(x, y, z, 18, 0, 3) <= 0.6)
    """,
    # a shuttle A, B, A (refused as an empty safe set in version 2)
    "shuttle": """
        eventually[0:10](dist(x, y, z, 5, 0, 3) <= 0.5) and always[10:15](dist(x, y, z, 5, 0, 3) <= 0.5)
        and eventually[15:25](dist(x, y, z, 5, 6, 3) <= 0.5) and always[25:30](dist(x, y, z, 5, 6, 3) <= 0.5)
        and eventually[30:40](dist(x, y, z, 5, 0, 3) <= 0.5) and always[40:45](dist(x, y, z, 5, 0, 3) <= 0.5)
    """,
}


def _scenario(tmp_path, name, spec, duration, extra=""):
    path = tmp_path / f"{name}.toml"
    path.write_text(
        f'name = "{name}"\nduration = {duration}\n[initial]\nposition = [0.0, 0.0, 3.0]\n'
        f'[spec]\ntext = """\n{spec}\n"""\n{extra}[backend]\nname = "analytic"\n'
    )
    return load_scenario(str(path))


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(CASES))
def test_hand_written_obstacle_missions_fly(tmp_path, name):
    sc = _scenario(tmp_path, name, CASES[name], 45.0 if name == "shuttle" else 40.0)
    flight = fly(sc)
    result = check(sc.formula, flight.trace)
    assert flight.status is FlightStatus.COMPLETED, flight.reason
    assert result.satisfied, [(c.spec, c.robustness) for c in result.conjuncts]


def test_a_revisit_is_two_terms():
    phi = parse(" ".join(CASES["shuttle"].split()))
    compiled = compile_spec(phi, np.array([0.0, 0.0, 3.0]), 45.0, SynthesisOptions(accel_limit=4.0))
    stops = [t for t in compiled.barrier.terms if isinstance(t, BallTerm | TubeTerm)]
    a = [t for t in stops if t.center == (5.0, 0.0, 3.0)]
    assert len(stops) == 3 and len(a) == 2
    first, second = sorted(a, key=lambda t: t.t_on)
    assert first.t_off == 15.0 and second.t_on == 30.0  # A is not held while the payload is at B
    assert compiled.slack is not None and compiled.slack > 0.05


def test_the_straight_funnel_is_kept_where_nothing_is_in_the_way():
    sc = load_scenario("delivery")
    compiled = compile_spec(sc.fragment, np.zeros(3), 90.0, SynthesisOptions(accel_limit=4.39))
    funnels = compile_spec(sc.fragment, np.zeros(3), 90.0, SynthesisOptions(accel_limit=4.39, tubes=False))
    assert not compiled.tubes()
    assert compiled.barrier.terms == funnels.barrier.terms  # the paper's delivery compiles as before


def test_an_obstacle_on_the_line_makes_a_tube_that_keeps_clear(tmp_path):
    sc = _scenario(tmp_path, "behind", CASES["behind"], 40.0)
    compiled = compile_spec(sc.fragment, np.array([0.0, 0.0, 3.0]), 40.0, SynthesisOptions(accel_limit=1.7))
    (tube,) = compiled.tubes()
    ts = np.linspace(tube.timing.t0, tube.timing.t1, 400)
    gap = [
        math.dist(tube.reference(float(t))[0], (8.0, 0.0, 3.0)) - 1.5 - tube.radius(float(t))[0] for t in ts
    ]
    assert min(gap) > 0.0  # the whole tube ball stays outside the obstacle
    _, amax = tube.timing.peak()
    assert amax <= SynthesisOptions().accel_fraction * 1.7 + 1e-9


@pytest.mark.slow
def test_a_mission_that_cannot_be_met_ends_violated_with_the_payload_safe(tmp_path):
    spec = "eventually[0:4](dist(x, y, z, 25, 0, 3) <= 0.5) and always[4:20](dist(x, y, z, 25, 0, 3) <= 0.5)"
    sc = _scenario(tmp_path, "impossible", spec, 20.0, "[gamma]\ncheck_deadlines = false\n")
    flight = fly(sc)
    tr = flight.trace
    assert flight.status is FlightStatus.COMPLETED, flight.reason  # completed, not diverged
    assert not check(sc.formula, tr).satisfied
    assert tr["z"].min() > 0.2  # above the ground row's 0.3 m, less its slack
    assert np.max(np.hypot(tr["roll"], tr["pitch"])) < math.radians(30)
    # the limits held: every UAV kept lifting (no tumbling at ~0 N)
    thrusts = np.column_stack([tr[f"uav{i + 1}_thrust"] for i in range(4)])
    assert thrusts.min() > 1.0


@pytest.mark.slow
def test_generated_missions_are_never_lost(tmp_path):
    result = run_missions(4, seed=11, workers=1, keep=str(tmp_path / "kept"))
    counts = result.counts()
    assert counts["lost"] == 0, result.lines()
    assert sum(counts.values()) == 4
    for o in result.outcomes:
        if o.outcome != "satisfied":  # kept to replay
            assert (tmp_path / "kept" / f"{o.name}.toml").exists()


def test_a_hurried_leg_from_a_wide_stop_flies_a_radius_law_that_keeps_the_shrink_condition(tmp_path):
    """A 4 m hop in 4.5 s from a stop of R = 1.4 m to one of R = 0.35 m: the radius planned in
    the progress would shrink 1 m in a few seconds, faster than the HOCBF row follows at the
    centre. The tube flies a radius law of time instead; summary.json says so per tube, with
    the margin of the condition on the radius flown (>= 0) and the centre's peak acceleration."""
    from payloadstl.report.summary import summarise

    spec = (
        "eventually[0:8](dist(x, y, z, 3, 0, 3) <= 1.4) and always[8:12](dist(x, y, z, 3, 0, 3) <= 1.4) and "
        "eventually[12:16.5](dist(x, y, z, 7, 0, 3) <= 0.35) and "
        "always[16.5:20](dist(x, y, z, 7, 0, 3) <= 0.35)"
    )
    sc = _scenario(tmp_path, "hurried", spec, 20.0)
    flight = fly(sc)
    assert flight.status is FlightStatus.COMPLETED, flight.reason
    tubes = flight.compiled.tubes()
    assert any(t.radius_law is not None for t in tubes)
    summary = summarise(flight)
    entries = [t for t in summary.barrier_terms if t.get("kind") == "tube"]
    assert entries and any(t["radius_in_time"] for t in entries)
    assert all(t["shrink_margin"] >= 0.0 for t in entries)
    assert all(0.0 < t["peak_accel"] < 10.0 for t in entries)
    assert summary.least_tube_margin is not None and summary.least_tube_margin >= 0.0
    assert check(sc.formula, flight.trace).satisfied


def test_a_wide_stop_behind_an_obstacle_flies_its_tube(tmp_path):
    """A stop of R = 4 m behind a ball: its tube grows from 0.5 m at the start to r* = 2 m. Its
    smoothing eps from r* alone (1 m) made b = 0.5 - 1 < 0 at the tube's own start, and the
    mission was refused ("the safe set is empty there"); eps now stays below both radii."""
    spec = (
        "eventually[0:25](dist(x, y, z, 20, 0, 3) <= 4) and always[25:40](dist(x, y, z, 20, 0, 3) <= 4) "
        "and always[0:40](dist(x, y, z, 10, 0, 3) >= 2)"
    )
    sc = _scenario(tmp_path, "wide", spec, 40.0)
    flight = fly(sc)
    (tube,) = flight.compiled.tubes()
    assert tube.radius_start < tube.radius_end and tube.eps < tube.radius_start
    assert flight.status is FlightStatus.COMPLETED, flight.reason
    assert check(sc.formula, flight.trace).satisfied
