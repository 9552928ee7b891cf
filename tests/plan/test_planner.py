"""The mission planner: every rewrite implies the spec, every choice is the one that can be met."""

from __future__ import annotations

import itertools
import math
import random

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from payloadstl.barriers.synthesis import DeadlineError, SynthesisOptions, compile_spec
from payloadstl.control.force_qp import ForceLimits, ForceQP, SafetyRow
from payloadstl.control.hocbf_qp import HOCBFOptions
from payloadstl.model.payload import PayloadModel
from payloadstl.params import SystemParams
from payloadstl.plan.fragment import FragmentError, InsideUnion, OutsideBox, analyse
from payloadstl.plan.path import Corridor, PathError
from payloadstl.plan.planner import PlanError, plan_spec
from payloadstl.stl import Trace, parse, robustness
from payloadstl.stl.syntax import And

START = np.array([0.0, 0.0, 3.0])
#: an L: along x, then along y (the straight line from the start to (10.5, 10) leaves it)
L_CORRIDOR = ("(abs(x - 5.5) <= 6.5 and abs(y) <= 1.5 and abs(z - 3) <= 1.5) or "
              "(abs(x - 10.5) <= 1.5 and abs(y - 5) <= 6.5 and abs(z - 3) <= 1.5)")  # fmt: skip


def _trace(t: np.ndarray, x: np.ndarray) -> dict[str, np.ndarray]:
    return {"t": t, "x": x, "y": np.zeros_like(x), "z": np.full_like(x, 3.0)}


def test_a_spec_inside_the_fragment_is_its_own_plan():
    ball = "dist(x, y, z, 5, 0, 3) <= 1"
    spec = parse(f"eventually[0:10]({ball}) and always[10:20]({ball})")
    plan = plan_spec(spec, START, 20.0)
    assert not plan.planned and plan.formula == spec and len(plan.candidates) == 1


def test_either_or_chooses_the_branch_that_fits_its_window():
    near, far = "dist(x, y, z, 6, 0, 3) <= 1", "dist(x, y, z, 60, 0, 3) <= 1"
    spec = parse(f"eventually[0:12]({far}) or eventually[0:12]({near})")
    plan = plan_spec(spec, START, 20.0)
    assert plan.planned and len(plan.candidates) == 2
    assert near in str(plan.formula) and far not in str(plan.formula)
    assert plan.candidates[0].late == 0.0 and plan.candidates[1].late > 0.0
    # F (A or B) is distributed the same way
    again = plan_spec(parse(f"eventually[0:12]({far} or {near})"), START, 20.0)
    assert near in str(again.formula) and far not in str(again.formula)


def test_reach_and_stay_enters_within_its_window_and_holds():
    spec = parse("eventually[10:40](always[0:6](dist(x, y, z, 9, 0, 3) <= 1))")
    plan = plan_spec(spec, START, 50.0)
    f = analyse(plan.formula)  # inside the fragment
    (q,) = f.requirements
    (a, b, _), = q.hold
    assert 10.0 <= a <= 40.0 and b == pytest.approx(a + 6.0)


@pytest.mark.parametrize(
    ("text", "shifted"),
    [
        ("eventually[0:20](always[2:5](dist(x, y, z, 9, 0, 3) <= 1))",
         "eventually[2:22](always[0:3](dist(x, y, z, 9, 0, 3) <= 1))"),
        ("always[0:20](eventually[3:9](dist(x, y, z, 4, 0, 3) <= 1))",
         "always[3:23](eventually[0:6](dist(x, y, z, 4, 0, 3) <= 1))"),
    ],
)
def test_a_delayed_inner_window_is_shifted_to_start_at_zero(text, shifted):
    """F[a:b] G[c:d] = F[a+c:b+c] G[0:d-c] and G[a:b] F[c:d] = G[a+c:b+c] F[0:d-c]: the same
    plan as the shifted form, and on random traces the same robustness."""
    spec, same = parse(text), parse(shifted)
    assert [c.formula for c in plan_spec(spec, START, 60.0).candidates] == [
        c.formula for c in plan_spec(same, START, 60.0).candidates
    ]
    rng = np.random.default_rng(4)
    t = np.arange(0.0, 40.0, 0.25)
    for _ in range(20):
        x = np.cumsum(rng.normal(0.0, 0.8, t.size))
        assert robustness(spec, _trace(t, x)) == pytest.approx(robustness(same, _trace(t, x)))


@settings(max_examples=60, deadline=None)
@given(st.data())
def test_a_patrol_unrolled_implies_the_patrol(data):
    """Any trace that visits the region once in each planned window meets G F: the visits are
    drawn anywhere in their windows (hypothesis), the trace is away from the region elsewhere."""
    c = data.draw(st.floats(6.0, 20.0))
    a, b = data.draw(st.floats(0.0, 10.0)), data.draw(st.floats(12.0, 40.0))
    region = "abs(x) <= 1"
    spec = parse(f"always[{a:.3f}:{b:.3f}](eventually[0:{c:.3f}]({region}))")
    a, b, c = spec.a, spec.b, spec.arg.b  # as parsed
    width = data.draw(st.sampled_from([0, 1, 2]))
    plan = plan_spec(spec, START, b + c)
    unrolled = [c for c in plan.candidates if c.visits and all(v.kind == "patrol" for v in c.visits)]
    assert len(unrolled) == 3 and len(plan.candidates) == 4  # three widths, and held throughout
    cand = unrolled[width]
    f = cand.formula
    windows = [(g.a, g.b) for g in (f.args if isinstance(f, And) else (f,))]  # the windows flown
    assert all(a - 1e-9 <= lo and hi <= a + c * len(windows) for lo, hi in windows)
    dt = 0.01
    t = np.arange(0.0, b + c + dt / 2, dt)
    x = np.full_like(t, 5.0)
    for lo, hi in windows:  # one sample inside each window, drawn
        inside = np.flatnonzero((t >= lo) & (t <= hi))
        x[inside[data.draw(st.integers(0, len(inside) - 1))]] = 0.0
    trace = _trace(t, x)
    assert robustness(cand.formula, trace) > 0.0  # the trace meets the plan ...
    assert robustness(spec, trace) > 0.0  # ... and so the spec


def test_several_targets_are_ordered_by_travel():
    a, b, c = "dist(x, y, z, 4, 0, 3) <= 1", "dist(x, y, z, 8, 0, 3) <= 1", "dist(x, y, z, 12, 0, 3) <= 1"
    spec = parse(f"eventually[0:40]({c}) and eventually[0:40]({a}) and (eventually[0:40]({b}))")
    plan = plan_spec(spec, START, 40.0)
    order = [v.point[0] for v in plan.candidates[0].visits]
    assert order == [4.0, 8.0, 12.0]  # nearest first, no back and forth
    windows = [(v.t_from, v.t_to) for v in plan.candidates[0].visits]
    assert all(w1[1] <= w2[0] + 1e-9 for w1, w2 in itertools.pairwise(windows))


def test_box_goals_fly_as_their_inscribed_ball():
    spec = parse("eventually[0:20](abs(x - 10) <= 1 and abs(y) <= 2 and abs(z - 3) <= 1.5)")
    plan = plan_spec(spec, START, 20.0)
    assert "dist(x, y, z, 10, 0, 3) <= 1" in str(plan.formula)
    # inside the ball implies inside the box: the rewrite is a strengthening
    t = np.array([0.0, 10.0, 20.0])
    x = np.array([0.0, 10.5, 0.0])
    tr = _trace(t, x)
    assert robustness(plan.formula, tr) > 0 and robustness(spec, tr) > 0


def test_a_key_before_its_door_keeps_the_until():
    door = "not (abs(x - 10) <= 1 and abs(y) <= 4 and abs(z - 3) <= 4)"
    key = "dist(x, y, z, 5, 8, 3) <= 1"
    spec = parse(f"({door}) until[0:30]({key}) and eventually[30:60](dist(x, y, z, 20, 0, 3) <= 1)")
    plan = plan_spec(spec, START, 60.0)
    f = analyse(plan.formula)
    lits = {type(q.literal).__name__: q for q in f.requirements}
    assert lits["OutsideBox"].until_left_of  # the door is an obstacle until the key's visit


def test_a_row_of_stones_that_is_one_box_flies_as_that_box():
    stones = " or ".join(f"(abs(x - {4 * k}) <= 2.5 and abs(y) <= 2.5 and abs(z - 3) <= 2)" for k in range(4))
    spec = parse(f"always[0:30]({stones}) and eventually[0:20](dist(x, y, z, 12, 0, 3) <= 1)")
    plan = plan_spec(spec, START, 30.0)
    union = analyse(plan.formula).requirements[0].literal
    assert isinstance(union, InsideUnion) and union.boxes == (((-2.5, -2.5, 1.0), (14.5, 2.5, 5.0)),)
    t = np.linspace(0.0, 30.0, 301)
    x = np.clip(t, 0.0, 12.0)
    assert robustness(plan.formula, _trace(t, x)) > 0 and robustness(spec, _trace(t, x)) > 0


def test_a_place_an_until_forbids_is_visited_after_the_until_is_met():
    """(not B) until A and F G B: B lies on the way to A and is nearer, but it is forbidden
    until A: A is visited first (travel alone would put B first)."""
    b_ball, a_ball = "dist(x, y, z, 6, 0, 3) <= 1", "dist(x, y, z, 12, 0, 3) <= 1"
    until = f"(dist(x, y, z, 6, 0, 3) >= 1.5) until[0:30] ({a_ball})"
    spec = parse(f"{until} and eventually[0:45](always[0:3]({b_ball}))")
    plan = plan_spec(spec, START, 50.0)
    visits = plan.candidates[0].visits
    assert [v.kind for v in visits] == ["until", "stay"]
    assert "12" in visits[0].region and visits[0].t_to <= visits[1].t_from + 1e-9


@pytest.mark.parametrize(
    ("stones", "match"),
    [
        ("always[0:30](abs(x) <= 2 or abs(x - 4) <= 2)", "not a bounded axis-aligned box"),
        ("always[0:30](dist(x, y, z, 0, 0, 3) <= 2 or dist(x, y, z, 4, 0, 3) <= 2)", "not a bounded"),
        ("eventually[0:10](always[0:5](eventually[0:2](x >= 1)))", "three temporal operators deep"),
    ],
)
def test_what_cannot_be_planned_is_refused_naming_it(stones, match):
    spec = parse(f"{stones} and eventually[0:20](dist(x, y, z, 4, 0, 3) <= 1)")
    with pytest.raises(PlanError, match=match):
        plan_spec(spec, START, 30.0)


def test_a_union_of_boxes_is_a_corridor_literal_with_the_disjunctions_robustness():
    """InsideUnion's value, the path planner's Corridor depth and the monitor's robustness of
    the disjunction agree at random points, inside and outside."""
    spec = parse(f"always[0:1]({L_CORRIDOR})")
    (q,) = analyse(spec).requirements
    lit = q.literal
    assert isinstance(lit, InsideUnion) and len(lit.boxes) == 2 and q.hold[0][:2] == (0.0, 1.0)
    corridor = Corridor(lit.boxes)
    rng = np.random.default_rng(3)
    for p in rng.uniform([-3.0, -4.0, 0.0], [15.0, 14.0, 6.0], size=(200, 3)):
        tr = {"t": np.array([0.0, 1.0]), **{c: np.full(2, p[i]) for i, c in enumerate("xyz")}}
        rho = robustness(parse(L_CORRIDOR), tr)
        assert lit.value(p) == pytest.approx(rho, abs=1e-9)
        assert corridor.distance(p) == pytest.approx(rho, abs=1e-9)
    with pytest.raises(FragmentError, match="planner makes it"):
        analyse(parse(f"eventually[0:5]({L_CORRIDOR})"))
    # held from t = 0 by its rows (a strengthening of a later window): a start outside is refused
    with pytest.raises(DeadlineError, match=r"start .* is outside it"):
        compile_spec(parse(f"always[5:9]({L_CORRIDOR})"), np.array([5.0, 5.0, 3.0]), 10.0)


def test_a_corridors_rows_are_the_faces_of_the_box_the_payload_is_in():
    """Along the L: the rows are box 1's faces until the payload is deeper in box 2 (and box
    2's faces already meet their first-order condition), then box 2's; the point is inside
    the active box (less the margin) at every step, and a point moving fast toward box 2's
    far face does not switch."""
    boxes = ((( -1.0, -1.5, 1.5), (12.0, 1.5, 4.5)), ((9.0, -1.5, 1.5), (12.0, 11.5, 4.5)))
    rows = tuple(SafetyRow((0.0, 0.0, 1.0), 0.0, "corridor", union=boxes, face=k) for k in range(6))
    qp = _qp(rows)
    normals, offsets = np.zeros((6, 3)), np.zeros(6)
    path = [np.array([x, 0.0, 3.0]) for x in np.linspace(0.0, 10.5, 60)]
    path += [np.array([10.5, y, 3.0]) for y in np.linspace(0.0, 10.0, 60)]
    seen = []
    for a, b in itertools.pairwise(path):
        v = (b - a) / 0.1
        qp.update_rows(0.0, a, v, normals, offsets)
        k = qp.corridor_box[boxes]
        seen.append(k)
        lo, hi = boxes[k]
        assert np.all(np.asarray(lo) <= a) and np.all(a <= np.asarray(hi))
        assert np.all(normals @ a <= offsets + 1e-12)  # the rows hold at the point
        face = [(-1, 0, 0), (1, 0, 0), (0, -1, 0), (0, 1, 0), (0, 0, -1), (0, 0, 1)]
        assert np.array_equal(normals, np.array(face, dtype=float))
        assert np.allclose(offsets, [-lo[0], hi[0], -lo[1], hi[1], -lo[2], hi[2]])
    assert seen[0] == 0 and seen[-1] == 1 and qp.corridor_switches == 1
    fresh = _qp(rows)
    fresh.update_rows(0.0, np.array([10.0, 0.0, 3.0]), np.zeros(3), normals, offsets)
    assert fresh.corridor_box[boxes] == 0
    fresh.update_rows(0.0, np.array([10.5, 1.2, 3.0]), np.array([0.0, 0.0, 60.0]), normals, offsets)
    assert fresh.corridor_box[boxes] == 0  # deeper in box 2, but rushing at its ceiling: not ready


def _qp(rows: tuple[SafetyRow, ...]) -> ForceQP:
    params = SystemParams.paper()
    share = params.total_mass * params.gravity / 4
    limits = ForceLimits(0.25 * share, tuple(0.9 * u.max_thrust for u in params.uavs))
    return ForceQP(PayloadModel(params), HOCBFOptions(k1=2.0, k2=3.0), limits, rows, dt=0.02)


@pytest.mark.parametrize("tubes", [True, False])
def test_an_l_corridor_is_flown_inside_the_union(tubes, tmp_path):
    """The straight line to the stop leaves the L: with the planned tube the payload follows
    the corridor; with tubes off (the funnel pulls it straight at the wall) the corridor's
    rows still keep it inside, the mission met or not."""
    from payloadstl.flight import fly
    from payloadstl.scenario import load_scenario

    path = tmp_path / "l.toml"
    path.write_text(
        'name = "l"\ndescription = "an L corridor"\nduration = 30.0\n[initial]\nposition = [0.0, 0.0, 3.0]\n'
        f'[spec]\ntext = "always[0:30]({L_CORRIDOR}) and eventually[0:22](always[0:5]'
        '(dist(x, y, z, 10.5, 10, 3) <= 1))"\n[backend]\nname = "analytic"\n',
        encoding="utf-8",
    )
    overrides = [] if tubes else ["gamma.tubes=false", "gamma.check_deadlines=false"]
    sc = load_scenario(str(path), overrides)
    flight = fly(sc)
    lit = analyse(parse(f"always[0:30]({L_CORRIDOR})")).requirements[0].literal
    pts = np.column_stack([flight.trace["x"], flight.trace["y"], flight.trace["z"]])
    depth = min(lit.value(p) for p in pts)
    assert depth > 0.0, f"left the corridor by {-depth:.3f} m"
    assert (pts[:, 1] > 2.0).any() and (pts[:, 0] < 8.0).any()  # in each box alone: the rows moved
    if tubes:
        assert robustness(sc.formula, flight.trace) > 0.5
@pytest.mark.parametrize(
    "text",
    [
        "always[0:9](not (abs(x - 5) <= 1 and abs(y) <= 2 and abs(z - 3) <= 3))",
        "always[0:9](norminf(x - 5, y, z - 3) >= 1)",
    ],
)
def test_the_outside_of_a_box_is_a_box_obstacle(text):
    (q,) = analyse(parse(text)).requirements
    assert isinstance(q.literal, OutsideBox)
    assert q.literal.value(np.array([0.0, 0.0, 3.0])) == pytest.approx(4.0)
    assert q.literal.value(np.array([5.0, 0.0, 3.0])) < 0.0


def test_a_box_row_is_the_exact_second_order_barrier_of_its_exterior_distance():
    """Face, edge and corner regions: the row equals h'' + (k1 + k2) h' + k1 k2 h of the
    exterior distance, by finite differences along r(t) = r + v t + a t^2 / 2."""
    params = SystemParams.paper()
    share = params.total_mass * params.gravity / 4
    limits = ForceLimits(0.25 * share, tuple(0.9 * u.max_thrust for u in params.uavs))
    k1, k2 = 2.0, 3.0
    lo, hi = (4.0, -1.0, 2.0), (6.0, 1.0, 4.0)
    row = SafetyRow((0.0, 0.0, 1.0), 0.0, "box", box=(lo, hi))
    qp = ForceQP(PayloadModel(params), HOCBFOptions(k1=k1, k2=k2), limits, (row,), dt=0.02)
    rng = np.random.default_rng(5)
    lit = OutsideBox(lo, hi)
    normals, offsets = np.zeros((1, 3)), np.zeros(1)
    for r in ([3.0, 0.0, 3.0], [3.0, 2.0, 3.0], [3.0, 2.0, 5.0], [5.0, 0.0, 5.5]):  # face, edge, corner, top
        r = np.array(r) + 0.05 * rng.normal(size=3)
        v, a = rng.normal(size=3), rng.normal(size=3)
        qp.update_rows(0.0, r, v, normals, offsets)
        n, off = normals[0], offsets[0]
        value = -n @ a - (k1 + k2) * (n @ v) + k1 * k2 * (off - n @ r)
        e = 1e-4
        h = [lit.value(r + v * s + 0.5 * a * s * s) for s in (-e, 0.0, e)]
        exact = (h[2] - 2 * h[1] + h[0]) / e**2 + (k1 + k2) * (h[2] - h[0]) / (2 * e) + k1 * k2 * h[1]
        assert value == pytest.approx(exact, abs=1e-4 * max(1.0, abs(exact)))


@pytest.mark.parametrize("family", ["either-or", "door-puzzle", "patrol", "box-behind-ball"])
def test_a_family_instance_flies_satisfied_with_safety_kept(family, tmp_path):
    from payloadstl.bench.missions import fly_mission
    from payloadstl.bench.suite import FAMILIES, instance

    draw = instance(family, random.Random(f"test-{family}"), FAMILIES.index(family), 99)
    out = fly_mission(draw, "analytic", str(tmp_path))
    assert out.outcome == "satisfied", out.reason
    assert out.safety in ("kept", "none") and math.isfinite(out.robustness)


def test_the_plan_is_written_with_the_run(tmp_path):
    import json

    from payloadstl.cli import main

    path = tmp_path / "m.toml"
    path.write_text(
        'name = "m"\ndescription = "either or"\nduration = 20.0\n[initial]\nposition = [0.0, 0.0, 3.0]\n'
        '[spec]\ntext = "eventually[0:12](dist(x, y, z, 60, 0, 3) <= 1) or '
        'eventually[0:12](dist(x, y, z, 6, 0, 3) <= 1)"\n'
        '[backend]\nname = "ideal"\n',
        encoding="utf-8",
    )
    assert main(["run", str(path), "--no-figures", "--quiet", "--out", str(tmp_path / "r")]) == 0
    plan = json.loads((tmp_path / "r" / "plan.json").read_text())
    assert plan["planned"] and "dist(x, y, z, 6, 0, 3)" in plan["formula"]
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert summary["satisfied"] is True and "60" in summary["spec"]  # judged against the spec as written
    assert Trace.from_csv(tmp_path / "r" / "trace.csv")["x"][-1] == pytest.approx(6.0, abs=1.0)


def test_stones_overlapping_less_than_the_tube_fly_on_their_rows(tmp_path):
    """Stones stepping diagonally overlap by 0.8 m (a 0.4 m deep junction: no tube fits in one
    box there): the leg is planned keeping 0.15 m inside the corridor, the rows keep the
    payload in one box at a time, the mission is met and the payload never leaves the stones."""
    from payloadstl.flight import fly
    from payloadstl.scenario import load_scenario

    stones = " or ".join(f"(abs(x - {3.2 * k:g}) <= 2 and abs(y - {3.2 * k:g}) <= 2 and abs(z - 3) <= 2)"
                         for k in range(4))  # fmt: skip
    spec = f"always[0:40]({stones}) and eventually[0:30](always[0:5](dist(x, y, z, 9.6, 9.6, 3) <= 1))"
    path = tmp_path / "d.toml"
    path.write_text(
        'name = "d"\ndescription = "diagonal stones"\nduration = 40.0\n'
        f'[initial]\nposition = [0.0, 0.0, 3.0]\n[spec]\ntext = "{spec}"\n[backend]\nname = "analytic"\n',
        encoding="utf-8",
    )
    sc = load_scenario(str(path))
    flight = fly(sc)
    lit = analyse(parse(f"always[0:40]({stones})")).requirements[0].literal
    pts = np.column_stack([flight.trace["x"], flight.trace["y"], flight.trace["z"]])
    assert min(lit.value(p) for p in pts) > 0.0
    assert robustness(sc.formula, flight.trace) > 0.1
    assert any(p.tube is not None for p in flight.compiled.plans)


def test_a_corridor_that_leaves_no_room_is_refused_saying_why_and_briefly():
    """Boxes overlapping by 0.2 m leave a 0.1 m deep junction: no tube fits in one box there,
    nor the 0.15 m the rows need to switch boxes; the refusal says so, names the corridor
    shortly, and a union of too many boxes is refused before anything is planned."""
    from payloadstl.plan.fragment import MAX_UNION_BOXES

    stone = "(abs(x - {}) <= 1.5 and abs(y - {}) <= 1.5 and abs(z - 3) <= 1.5)"
    boxes = " or ".join(stone.format(2.8 * k, (k % 2) * 0.5) for k in range(10))
    goal = "eventually[0:150](dist(x, y, z, 25.2, 0, 3) <= 1)"
    spec = parse(f"always[0:200]({boxes}) and {goal}")
    with pytest.raises(PathError, match=r"inside the corridor .*\(10 boxes\).*only 0.15 m inside") as info:
        compile_spec(spec, START, 200.0, SynthesisOptions(accel_limit=2.0))
    assert len(str(info.value)) < 1200
    many = " or ".join(f"(abs(x - {2 * k}) <= 1.5 and abs(y - {k % 3}) <= 1.5 and abs(z - 3) <= 1.5)"
                       for k in range(MAX_UNION_BOXES + 1))  # fmt: skip
    with pytest.raises(FragmentError, match=f"at most {MAX_UNION_BOXES} boxes"):
        analyse(parse(f"always[0:10]({many})"))


def test_a_row_released_by_a_set_down_stays_released():
    """A set-down releases the safety rows the payload was carried past (docs/controller.md);
    a dynamic row (a ball, a box, a corridor's face) is written anew every step, and must
    stay released, not come back the next step."""
    ball = SafetyRow((0.0, 0.0, 1.0), 0.0, "spec: obstacle", center=(5.0, 0.0, 3.0), radius=1.0)
    wall = SafetyRow((1.0, 0.0, 0.0), 10.0, "spec: wall")
    qp = _qp((ball, wall))
    inside = np.array([5.0, 0.0, 3.2])  # 0.8 m inside the ball
    qp.update_rows(0.0, inside, np.zeros(3))
    qp.release_rows_behind(inside, 0.3)
    assert qp.released == {0}
    qp.update_rows(0.02, inside, np.zeros(3))
    h = qp._offsets - qp._normals @ inside
    assert h[0] > 1e5 and h[1] == pytest.approx(5.0)  # the ball released, the wall kept
