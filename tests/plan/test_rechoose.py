"""Re-choosing in flight: the judgement of a plan from the trajectory so far, and a flight
that re-plans after a gust makes its first choice late."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from payloadstl.plan.fragment import Fragment, analyse
from payloadstl.plan.planner import plan_spec
from payloadstl.plan.rechoose import History, hopeless, least_time, remaining
from payloadstl.stl import parse

A = "dist(x, y, z, 10, 0, 3) <= 1"
B = "dist(x, y, z, 0, -14, 3) <= 1"


@settings(max_examples=80, deadline=None)
@given(
    d=st.floats(0.0, 50.0),
    v0=st.floats(-3.0, 3.0),
    speed=st.floats(0.5, 4.0),
    accel=st.floats(0.2, 5.0),
)
def test_least_time_is_the_time_of_full_acceleration_then_cruise(d, v0, speed, accel):
    """The profile v(t) = min(v0 + a t, max(v0, speed)), integrated (trapezoid, 20k steps) up to
    the returned time, covers exactly d."""
    t = least_time(d, v0, speed, accel)
    ts = np.linspace(0.0, t, 20001)
    v = np.minimum(v0 + accel * ts, max(v0, speed))
    x = float(np.sum(0.5 * (v[1:] + v[:-1]) * np.diff(ts)))
    assert x == pytest.approx(d, abs=1e-6 * max(1.0, d) + 1e-6)


def _history(points: list[tuple[float, tuple[float, float, float]]]) -> History:
    h = History()
    for t, p in points:
        h.add(t, np.array(p))
    return h


def test_a_reach_met_in_its_window_is_dropped_and_one_closed_unmet_is_refused():
    frag = analyse(parse(f"eventually[0:5]({A}) and eventually[0:30]({B})"))
    met = _history([(float(t), (2.0 * t, 0.0, 3.0)) for t in range(7)])  # at (10, 0) at t = 5
    left = remaining(frag, 6.0, met)
    assert isinstance(left, Fragment)
    assert [str(q.literal.text) for q in left.requirements] == [B]
    assert left.requirements[0].reach[0][:2] == (6.0, 30.0)  # cut to start now
    missed = _history([(float(t), (1.0 * t, 0.0, 3.0)) for t in range(7)])  # only 6 m by t = 6
    why = remaining(frag, 6.0, missed)
    assert isinstance(why, str) and "closed at t = 5 s" in why
    assert "closed" in (hopeless(frag, 6.0, np.array([6.0, 0, 3]), np.zeros(3), missed, 3.0, 2.0) or "")


def test_a_reach_the_airframe_cannot_make_in_time_is_hopeless_and_one_it_can_is_not():
    frag = analyse(parse(f"eventually[0:10]({A})"))
    h = _history([(0.0, (0.0, 0.0, 3.0))])
    p = np.array([0.0, 0.0, 3.0])
    # 9 m to the ball's surface; at 3 m/s and 2 m/s^2 from rest: 0.75 + 2.25 + 9 - 2.25 ... = 3.75 s
    assert least_time(9.0, 0.0, 3.0, 2.0) == pytest.approx(1.5 + (9.0 - 2.25) / 3.0)
    assert hopeless(frag, 5.0, p, np.zeros(3), h, 3.0, 2.0) is None  # 3.75 s of the 5 left
    why = hopeless(frag, 7.0, p, np.zeros(3), h, 3.0, 2.0)
    assert why is not None and "window closes in 3.0 s" in why
    # moving away first costs the stop: hopeless sooner
    assert hopeless(frag, 5.0, p, np.array([-3.0, 0.0, 0.0]), h, 3.0, 2.0) is not None


def test_a_hold_broken_inside_its_window_is_hopeless_and_refused():
    frag = analyse(parse(f"always[0:10]({A})"))
    inside = _history([(0.0, (10.0, 0.0, 3.0)), (1.0, (10.0, 0.0, 3.0))])
    assert hopeless(frag, 1.0, np.array([10.0, 0.0, 3.0]), np.zeros(3), inside, 3.0, 2.0) is None
    broke = _history([(0.0, (10.0, 0.0, 3.0)), (1.0, (12.5, 0.0, 3.0))])
    assert "broken" in (hopeless(frag, 1.0, np.array([12.5, 0.0, 3.0]), np.zeros(3), broke, 3.0, 2.0) or "")
    assert "was broken" in str(remaining(frag, 1.5, broke))


def test_planning_again_from_a_later_time_opens_no_window_before_it():
    spec = parse(f"eventually[0:13](always[0:3]({A})) or eventually[0:35](always[0:5]({B}))")
    again = plan_spec(spec, np.array([12.0, 0.0, 3.0]), 45.0, t_start=12.2)
    for cand in again.candidates:
        for q in analyse(cand.formula).requirements:
            for a, b, _ in q.reach + q.hold:
                assert a >= 12.2 - 1e-9 or b < 12.2, (str(cand.formula), a, b)
    # the branch whose window has closed is last (late), the other first
    assert B in str(again.candidates[0].formula)


def _either_or(tmp_path, gust: float, rechoose: bool = True):
    from payloadstl.flight import fly
    from payloadstl.scenario import load_scenario

    path = tmp_path / "eo.toml"
    path.write_text(
        'name = "eo"\ndescription = "either or, the near one tight"\nduration = 45.0\n'
        "[initial]\nposition = [0.0, 0.0, 3.0]\n"
        f'[spec]\ntext = "(eventually[0:13](always[0:3]({A})) or eventually[0:35](always[0:5]({B}))) '
        'and always[0:45](z >= 1)"\n'
        f"[disturbance]\ngust_speed = {gust}\ngust_heading = 180.0\ngust_start = 1.0\ngust_duration = 10.0\n"
        '[backend]\nname = "mujoco"\n',
        encoding="utf-8",
    )
    sc = load_scenario(str(path), [] if rechoose else ["gamma.rechoose=false"])
    return sc, fly(sc)


def test_a_gust_that_makes_the_first_choice_late_is_flown_out_by_re_planning(tmp_path):
    """A 6 m/s headwind gust (1-cosine, 10 s) makes the near stop's hold miss; the flight plans
    again from where it is, flies the other branch, and meets the spec; the switch is an
    event in the summary and the plan record. Without re-choosing the same flight fails."""
    pytest.importorskip("mujoco")
    from payloadstl.report.summary import summarise
    from payloadstl.stl import robustness

    sc, flight = _either_or(tmp_path, 6.0)
    rho = robustness(sc.formula, flight.trace)
    assert rho > 0.2, flight.reason
    switches = [e for e in flight.events if e.what.startswith("re-planned")]
    assert len(switches) == 1 and 11.0 < switches[0].t < 14.0 and "branch 2 of 2" in switches[0].what
    assert B in str(flight.scenario.plan.formula)  # the record names the candidate flown last
    assert any("left at t =" in r for r in flight.scenario.plan.rejected)
    summary = summarise(flight)
    assert any("re-planned" in e["what"] for e in json.loads(json.dumps(summary.to_json()))["events"])
    _, fixed = _either_or(tmp_path, 6.0, rechoose=False)
    assert robustness(sc.formula, fixed.trace) < 0.0 and not any("re-planned" in e.what for e in fixed.events)


def test_without_the_gust_nothing_is_re_chosen(tmp_path):
    pytest.importorskip("mujoco")
    from payloadstl.stl import robustness

    sc, flight = _either_or(tmp_path, 0.0)
    assert robustness(sc.formula, flight.trace) > 0.5 and not flight.events
    assert A in str(flight.scenario.plan.formula) and math.isfinite(flight.trace["x"][-1])
